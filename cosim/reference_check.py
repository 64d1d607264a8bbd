"""Before a run: the whole reference of every controller and trajectory instance is feasible.

An instance whose FMU declares `reference_kind` gets its path checked from its parameter
values (the FMU's start values, overridden by the scenario's) by
fmu_src.model.feasibility: reachable, clear of the parallel singularity by a margin, within
the torque limit. A trajectory instance has no tau_max of its own: the limit is that of the
instances its outputs drive. A failing path is a ScenarioError (exit 2), nothing runs.
"""

from __future__ import annotations

from typing import Any

from fmu_src.model.errors import ModelError
from fmu_src.model.feasibility import check_fivebar_reference

from .errors import ScenarioError
from .system import SystemPlan


def instance_values(plan: SystemPlan, name: str) -> dict[str, Any]:
    """Every parameter and input of the instance: start values, then the scenario's."""
    inst = plan.instances[name]
    values: dict[str, Any] = {}
    for var in inst.archive.variables.values():
        if var.causality in ("parameter", "input") and var.start is not None:
            values[var.name] = float(var.start) if var.type == "Real" else var.start
    values.update(inst.parameters)
    return values


def check_references(plan: SystemPlan) -> None:
    for name, inst in plan.instances.items():
        if "reference_kind" not in inst.archive.variables:
            continue
        values = instance_values(plan, name)
        if "tau_max" not in values:  # a trajectory: the limit of the instances it drives
            driven = {target for target, other in plan.instances.items()
                      for src, _ in other.connected_inputs.values() if src == name}
            limits = [instance_values(plan, t).get("tau_max", 0.0) for t in sorted(driven)]
            values["tau_max"] = min((t for t in limits if t > 0.0), default=0.0)
        try:
            check_fivebar_reference(values)
        except ModelError as exc:
            raise ScenarioError(f"{name}: the reference is not feasible, nothing was run: "
                                f"{exc}") from None

