"""The reference the design is made for: the controller FMU's own (its start values), a
waypoint file given with `fivebar design --reference FILE`, else the paper's circle; checked
for feasibility (fmu_src.model.feasibility) before any LMI is built.

The design's boxes follow it: the box check (restrictions.check_box_covers) and the robust
polytope (uncertainty.reference_times) sample this reference, not the circle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmu_src.model.feasibility import check_fivebar_reference
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference
from fmu_src.model.reference_parameters import (
    path_parameters,
    reference_from_values,
    waypoint_parameters,
)
from fmu_src.model.trajectory import WaypointPath, load_waypoints

from .errors import SpecificationError

CIRCLE_NAMES = ("center_x", "center_y", "radius", "angular_rate", "phase")


def default_values() -> dict[str, Any]:
    """The controller's start values as built (the paper's circle, its modes, no limit)."""
    circle = CircleReference()
    return {**FiveBarParameters().as_dict(), **{n: getattr(circle, n) for n in CIRCLE_NAMES},
            **{n: v[0] for n, v in waypoint_parameters().items()},
            "reference_kind": "circle", "working_mode1": "left", "working_mode2": "right",
            "assembly_mode": "up", "singularity_threshold": 1e-3, "tau_max": 0.0}


def fmu_values(fmu: Path) -> dict[str, Any]:
    """A controller FMU's parameter start values (Real as float, String as text)."""
    from fmpy import read_model_description

    values = default_values()
    for v in read_model_description(str(fmu)).modelVariables:
        if v.causality == "parameter" and v.start is not None and v.name in values:
            values[v.name] = float(v.start) if v.type == "Real" else v.start
    return values


def design_reference(controller: Path | None, reference_file: Path | None
                     ) -> CircleReference | WaypointPath:
    """The checked reference of a design run (see the module's docstring)."""
    if controller is not None:
        from .fmu_writer import check_controller_fmu

        check_controller_fmu(controller)  # a missing or foreign file is named as such
    values = fmu_values(controller) if controller is not None else default_values()
    if reference_file is not None:
        given = path_parameters(load_waypoints(reference_file))
        if controller is not None and values["reference_kind"] != "circle" and any(
                values[n] != v for n, v in given.items()):
            raise SpecificationError(
                f"--reference {reference_file} is not the reference {controller} carries; "
                "design for the FMU's own reference (drop --reference) or build the FMU with "
                f"`fivebar build --reference {reference_file}`")
        values.update(given)
    if values["reference_kind"] == "external":
        raise SpecificationError(
            "the controller's reference_kind is 'external': the design cannot see the path "
            "another FMU will send; give it with --reference FILE")
    check_fivebar_reference(values)  # raises naming the place
    circle = CircleReference(**{n: float(values[n]) for n in CIRCLE_NAMES})
    return reference_from_values(values, circle)[1]



BOX_PAD = 0.1  # rad around the reference's range: room for the tracking error


def reference_box(reference: CircleReference | WaypointPath, params: FiveBarParameters,
                  initial_active: tuple[float, float], samples: int = 720):
    """The default box of a waypoint reference: the range of its desired active angles over
    the whole path and the initial state, widened by BOX_PAD on each side (the circle keeps
    the paper's [0, pi]: its figures are the paper's)."""
    from fmu_src.model.reference import desired_active, path_times

    from .config import Box

    if not isinstance(reference, WaypointPath):
        return Box()
    qd = [desired_active(params, reference, t)[0] for t in path_times(reference, samples + 1)]
    lo = [min(min(q[k] for q in qd), initial_active[k]) - BOX_PAD for k in range(2)]
    hi = [max(max(q[k] for q in qd), initial_active[k]) + BOX_PAD for k in range(2)]
    return Box((lo[0], hi[0]), (lo[1], hi[1]))
