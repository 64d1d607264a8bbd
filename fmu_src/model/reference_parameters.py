"""The FMU parameters that describe the five-bar's reference (both the controller and the
trajectory FMU declare them; names and units are a contract), and their reading.

reference_kind chooses the path (reference.KINDS); the circle has its own parameters
(center_x, ..., phase: CIRCLE_PARAMETERS); waypoints are carried as waypoint_count and
waypoint_<column>[k], k = 1..MAX_WAYPOINTS, filled from resources/reference.csv when the FMU
was built with `fivebar build --reference FILE`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from . import reference, trajectory
from .errors import InvalidParameter

# resources/reference.csv: the waypoints `fivebar build --reference FILE` carried in (their
# values are also the start values of the waypoint parameters in modelDescription.xml)
REFERENCE_FILE = "reference.csv"
REFERENCE_KIND = ("circle", "Reference: 'circle' (center_x, ..., phase), 'waypoints' "
                            "(end-effector waypoints, quintic rest to rest), 'joint' (waypoints "
                            "of the active angles) or 'external' (the *_d inputs)")

WAYPOINT_COLUMNS = {"t": "s", "x": "m", "y": "m", "theta11": "rad", "theta21": "rad"}


def waypoint_parameters() -> dict[str, tuple[float, str, str]]:
    """waypoint_count and waypoint_<column>[k], k = 1..MAX_WAYPOINTS: name -> (start, unit,
    description)."""
    out = {"waypoint_count": (0.0, "1", "Number of waypoints used by reference_kind "
                                        "'waypoints' or 'joint' (1 to "
                                        f"{trajectory.MAX_WAYPOINTS})")}
    text = {"t": "arrival time", "x": "end-effector x (kind 'waypoints')",
            "y": "end-effector y (kind 'waypoints')",
            "theta11": "angle of joint 11 (kind 'joint')",
            "theta21": "angle of joint 21 (kind 'joint')"}
    for k in range(1, trajectory.MAX_WAYPOINTS + 1):
        for col, unit in WAYPOINT_COLUMNS.items():
            out[f"waypoint_{col}[{k}]"] = (0.0, unit, f"Waypoint {k}: {text[col]}")
    return out


def waypoint_path(v: dict[str, Any], kind: str):
    """The WaypointPath the waypoint parameters describe, for kind 'waypoints' or 'joint'."""
    n = v["waypoint_count"]
    if not (math.isfinite(n) and n == int(n) and 1 <= n <= trajectory.MAX_WAYPOINTS):
        raise InvalidParameter(
            f"waypoint_count = {n!r} must be a whole number from 1 to "
            f"{trajectory.MAX_WAYPOINTS} for reference_kind = {kind!r}; set the waypoint_* "
            "parameters or build with --reference FILE")
    space = "task" if kind == "waypoints" else "joint"
    a, b = trajectory.COLUMNS[space]
    ks = range(1, int(n) + 1)
    return trajectory.WaypointPath(
        tuple(float(v[f"waypoint_t[{k}]"]) for k in ks),
        tuple((float(v[f"waypoint_{a}[{k}]"]), float(v[f"waypoint_{b}[{k}]"])) for k in ks),
        space)


def path_parameters(path) -> dict[str, Any]:
    """The parameter values (reference_kind, waypoint_*) that carry a WaypointPath."""
    a, b = trajectory.COLUMNS[path.space]
    out: dict[str, Any] = {"reference_kind": "waypoints" if path.space == "task" else "joint",
                           "waypoint_count": float(len(path.times))}
    for k, (t, (pa, pb)) in enumerate(zip(path.times, path.points, strict=True), start=1):
        out[f"waypoint_t[{k}]"] = t
        out[f"waypoint_{a}[{k}]"] = pa
        out[f"waypoint_{b}[{k}]"] = pb
    return out


def load_reference_resource(resources: str | None) -> dict[str, Any]:
    """Parameter values from resources/reference.csv (empty when the FMU carries none)."""
    path = Path(resources) / REFERENCE_FILE if resources else None
    if path is None or not path.is_file():
        return {}
    return path_parameters(trajectory.load_waypoints(path))


# the circle (reference_kind = "circle"): name -> (start, unit, description)
CIRCLE_PARAMETERS = {
    "center_x": (0.0, "m", "Centre of the reference circle, x"),
    "center_y": (0.19, "m", "Centre of the reference circle, y"),
    "radius": (0.01, "m", "Radius of the reference circle"),
    "angular_rate": (1.0, "rad/s", "Angular rate along the reference circle"),
    "phase": (0.0, "rad", "Phase of the reference at t = 0"),
}


def circle_from_values(v: dict[str, Any]) -> reference.CircleReference:
    """The circle of the parameters center_x, ..., phase (read whatever the kind, as the
    native models read it)."""
    return reference.CircleReference(**{n: float(v[n]) for n in CIRCLE_PARAMETERS})


def reference_from_values(v: dict[str, Any], circle: reference.CircleReference):
    """(kind, path) from the parameter values: the circle, a WaypointPath, or None for the
    external kind (q~d comes from inputs)."""
    kind = v["reference_kind"]
    if kind not in reference.KINDS:
        raise InvalidParameter(f"reference_kind = {kind!r} must be one of {reference.KINDS}")
    if kind in ("waypoints", "joint"):
        return kind, waypoint_path(v, kind)
    return kind, None if kind == "external" else circle


def check_reference(p, kind: str, ref, v: dict[str, Any]) -> str:
    """The FMU's own check of its reference at set-up: the assembly mode of its posture."""
    if kind == "circle":
        return reference.check_reference_reachable(
            p, ref, v["working_mode1"], v["working_mode2"],
            singularity_threshold=v["singularity_threshold"])
    return reference.check_path_reachable(p, ref, v["working_mode1"], v["working_mode2"],
                                          v["assembly_mode"], v["singularity_threshold"])
