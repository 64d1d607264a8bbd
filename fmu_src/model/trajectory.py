"""Robot-agnostic paths: where a robot must be at time t, with exact first and second derivatives.

A path lives in one space: "task" (the end-effector site, e.g. (x, y)) or "joint" (the
actuated joints). It knows nothing about a robot: the robot-specific part (inverse kinematics
from a task-space point with its rates to the actuated joints, inverse dynamics for the torque
check) is passed in by the caller (reference.py for the five-bar, fmu_src/robot/ later).

Waypoints are interpolated rest to rest: on each segment [t_k, t_k+1] the blend
h(s) = 10 s^3 - 15 s^4 + 6 s^5, s = (t - t_k) / (t_k+1 - t_k), the quintic with h(0) = 0,
h(1) = 1 and zero first and second derivatives at both ends. So position, velocity and
acceleration are continuous everywhere and the robot is at rest (zero velocity and
acceleration) at every waypoint; before the first arrival time the path rests at the first
point, after the last at the last point. (A C2 spline through moving points is not built.)

The arithmetic is written out operation by operation, because the native controller
(fmu_src/native/c/controller_model.c) mirrors it to the bit.
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .errors import InvalidParameter

SPACES = ("task", "joint")
MAX_WAYPOINTS = 8  # waypoints that the controller and trajectory FMUs carry as parameters
# the columns a waypoint file names for each space, after the arrival time "t"
COLUMNS = {"task": ("x", "y"), "joint": ("theta11", "theta21")}
UNITS = {"task": "m", "joint": "rad"}

Triple = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]


def quintic_blend(s: float) -> tuple[float, float, float]:
    """h(s), h'(s), h''(s) of the rest-to-rest quintic, s in [0, 1] (derivatives in s)."""
    s2 = s * s
    h = s2 * s * (10.0 + s * (-15.0 + 6.0 * s))
    dh = s2 * (30.0 + s * (-60.0 + 30.0 * s))
    ddh = s * (60.0 + s * (-180.0 + 120.0 * s))
    return h, dh, ddh


@dataclass(frozen=True)
class WaypointPath:
    """Points (one tuple per waypoint, all of one dimension) reached at increasing times."""

    times: tuple[float, ...]
    points: tuple[tuple[float, ...], ...]
    space: str = "task"

    def __post_init__(self) -> None:
        if self.space not in SPACES:
            raise InvalidParameter(f"path space {self.space!r} must be one of {SPACES}")
        n = len(self.times)
        if n < 1 or len(self.points) != n:
            raise InvalidParameter(
                f"a waypoint path needs at least one waypoint and one arrival time per point "
                f"(got {n} times for {len(self.points)} points)")
        dim = len(self.points[0])
        for k, (t, point) in enumerate(zip(self.times, self.points, strict=True), start=1):
            if len(point) != dim:
                raise InvalidParameter(f"waypoint {k} has {len(point)} coordinates, waypoint 1 "
                                       f"has {dim}; give every waypoint the same coordinates")
            for value in (t, *point):
                if not math.isfinite(value):
                    raise InvalidParameter(f"waypoint {k} has a non-finite value {value}; give "
                                           "finite times and coordinates")
            if k > 1 and not t > self.times[k - 2]:
                raise InvalidParameter(
                    f"waypoint {k} arrives at t = {t} s, not after waypoint {k - 1} (t = "
                    f"{self.times[k - 2]} s); arrival times must increase")

    @property
    def start_time(self) -> float:
        return self.times[0]

    @property
    def end_time(self) -> float:
        return self.times[-1]

    def segment(self, t: float) -> int:
        """Index k of the segment [t_k, t_k+1] holding t; -1 before the first arrival, and
        the last index at or after the last arrival (the path rests there)."""
        k = -1
        for i, ti in enumerate(self.times):
            if ti <= t:
                k = i
        return k

    def evaluate(self, t: float) -> Triple:
        """(position, velocity, acceleration) at time t, each a tuple of the path's dimension."""
        k = self.segment(t)
        dim = len(self.points[0])
        if k < 0 or k == len(self.times) - 1:
            rest = self.points[0] if k < 0 else self.points[-1]
            return tuple(rest), (0.0,) * dim, (0.0,) * dim
        t0, t1 = self.times[k], self.times[k + 1]
        span = t1 - t0
        h, dh, ddh = quintic_blend((t - t0) / span)
        p0, p1 = self.points[k], self.points[k + 1]
        pos = tuple(a + (b - a) * h for a, b in zip(p0, p1, strict=True))
        vel = tuple((b - a) * dh / span for a, b in zip(p0, p1, strict=True))
        acc = tuple((b - a) * ddh / (span * span) for a, b in zip(p0, p1, strict=True))
        return pos, vel, acc

    def point(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(x, y, x', y', x'', y'') of a planar task-space path: CircleReference's form, so
        the five-bar's inverse kinematics (reference.desired_active) takes either."""
        (x, y), (xd, yd), (xdd, ydd) = self.evaluate(t)
        return x, y, xd, yd, xdd, ydd

    def sample_times(self, per_segment: int = 64) -> list[tuple[float, int | None]]:
        """Times to check the path at: every waypoint (with its 1-based number) first, so that
        a bad waypoint is named as such, then `per_segment` - 1 interior points of every
        segment in time order (number None)."""
        out: list[tuple[float, int | None]] = [(t, k + 1) for k, t in enumerate(self.times)]
        for k, t0 in enumerate(self.times[:-1]):
            span = self.times[k + 1] - t0
            out.extend((t0 + span * j / per_segment, None) for j in range(1, per_segment))
        return out


def load_waypoints(path: Path) -> WaypointPath:
    """A waypoint file: CSV with a header `t,x,y` (task space) or `t,theta11,theta21` (joint
    space), or TOML with `space = "task"|"joint"` and `waypoints = [[t, a, b], ...]`."""
    path = Path(path)
    if not path.is_file():
        raise InvalidParameter(f"reference file {path} does not exist")
    if path.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise InvalidParameter(f"{path}: not valid TOML: {exc}") from None
        return waypoints_from_table(data, str(path))
    rows = [r for r in csv.reader(path.read_text().splitlines()) if r and any(c.strip() for c in r)]
    if not rows:
        raise InvalidParameter(f"{path}: empty; expected a header t,x,y or t,theta11,theta21")
    header = tuple(c.strip() for c in rows[0])
    space = next((s for s, cols in COLUMNS.items() if header == ("t", *cols)), None)
    if space is None:
        raise InvalidParameter(f"{path}: header {','.join(header)} must be t,x,y (task space) "
                               "or t,theta11,theta21 (joint space)")
    values = []
    for line, row in enumerate(rows[1:], start=2):
        try:
            values.append([float(c) for c in row])
        except ValueError:
            raise InvalidParameter(f"{path}, line {line}: {','.join(row)} is not three "
                                   "numbers") from None
        if len(row) != 3:
            raise InvalidParameter(f"{path}, line {line}: expected 3 values (t and two "
                                   f"coordinates), got {len(row)}")
    return _checked(values, space, str(path))


def waypoints_from_table(data: dict, where: str) -> WaypointPath:
    """{"space": "task"|"joint", "waypoints": [[t, a, b], ...]} (a TOML file or the
    scenario's [reference] table)."""
    space = data.get("space", "task")
    if space not in SPACES:
        raise InvalidParameter(f"{where}: space = {space!r} must be 'task' or 'joint'")
    raw = data.get("waypoints")
    if not isinstance(raw, list) or not all(
            isinstance(r, list) and len(r) == 3 and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in r) for r in raw):
        raise InvalidParameter(f"{where}: waypoints must be a list of [t, "
                               f"{', '.join(COLUMNS[space])}] triples of numbers")
    return _checked([[float(v) for v in r] for r in raw], space, where)


def _checked(values: list[list[float]], space: str, where: str) -> WaypointPath:
    if not 1 <= len(values) <= MAX_WAYPOINTS:
        raise InvalidParameter(f"{where}: {len(values)} waypoints; the FMUs carry 1 to "
                               f"{MAX_WAYPOINTS}")
    try:
        return WaypointPath(tuple(r[0] for r in values), tuple((r[1], r[2]) for r in values),
                            space)
    except InvalidParameter as exc:
        raise InvalidParameter(f"{where}: {exc}") from None
