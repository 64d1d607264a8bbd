"""Desired trajectory of the five-bar in active angles, from a path (trajectory.py).

Reference kinds (the controller's `reference_kind`): "circle", the end effector on a circle
(paper section IV, the default); "waypoints", a task-space WaypointPath of the end effector;
"joint", a WaypointPath of the active angles; "external", q~d and its derivatives given as
inputs. A task-space point is mapped to desired active angles by each chain's inverse
kinematics in a fixed working mode, with exact rates and accelerations from the
differentiated chain kinematics (tip Jacobian J_i of chain i: J_i w = E', J_i a + J_i' w = E'').
This module is the five-bar's side of the path: its inverse kinematics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InvalidParameter, SingularConfiguration, UnreachablePose
from .kinematics import (
    WORKING_MODES,
    chain_inverse_kinematics,
    end_effector,
    passive_angles,
    passive_rates,
)
from .parameters import FiveBarParameters
from .trajectory import WaypointPath

KINDS = ("circle", "waypoints", "joint", "external")


@dataclass(frozen=True)
class CircleReference:
    """E(t) = centre + radius (cos(rate t + phase), sin(rate t + phase)); paper's defaults."""

    center_x: float = 0.0
    center_y: float = 0.19
    radius: float = 0.01
    angular_rate: float = 1.0
    phase: float = 0.0
    space = "task"  # a task-space path (not a dataclass field)

    def __post_init__(self) -> None:
        for name in ("center_x", "center_y", "radius", "angular_rate", "phase"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise InvalidParameter(f"reference parameter {name} = {value} is not finite")
        if self.radius < 0.0:
            raise InvalidParameter(f"reference radius = {self.radius} m must not be negative")

    def point(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(x, y, x', y', x'', y'') at time t [m, m/s, m/s^2]."""
        a = self.angular_rate * t + self.phase
        c, s = math.cos(a), math.sin(a)
        r, w = self.radius, self.angular_rate
        return (self.center_x + r * c, self.center_y + r * s, -r * w * s, r * w * c,
                -r * w * w * c, -r * w * w * s)


def _chain_rates(
    l1: float, l2: float, th1: float, th2: float, xd: float, yd: float, xdd: float, ydd: float,
    chain: int,
) -> tuple[float, float]:
    """Active rate and acceleration of chain i from the tip's velocity and acceleration."""
    s1, c1, s2, c2 = math.sin(th1), math.cos(th1), math.sin(th2), math.cos(th2)
    # J = [[-l1 s1, -l2 s2], [l1 c1, l2 c2]], det J = l1 l2 sin(th2 - th1)
    det = l1 * l2 * (c1 * s2 - s1 * c2)
    if abs(det) < 1e-9 * l1 * l2:
        raise SingularConfiguration(
            f"chain {chain} is stretched or folded (serial singularity) on the reference; "
            "move the reference away from the workspace boundary"
        )
    w1 = (l2 * c2 * xd + l2 * s2 * yd) / det
    w2 = (-l1 * c1 * xd - l1 * s1 * yd) / det
    # J a = E'' - J' w, J' w = [-(l1 c1 w1^2 + l2 c2 w2^2), -(l1 s1 w1^2 + l2 s2 w2^2)]
    bx = xdd + l1 * c1 * w1 * w1 + l2 * c2 * w2 * w2
    by = ydd + l1 * s1 * w1 * w1 + l2 * s2 * w2 * w2
    a1 = (l2 * c2 * bx + l2 * s2 * by) / det
    return w1, a1


def desired_active(
    p: FiveBarParameters, ref: CircleReference, t: float,
    mode1: str = "left", mode2: str = "right",
) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """(q~d, q~d', q~d'') = ((th11, th21), rates, accelerations) of the reference at time t.

    `ref` is a CircleReference or a WaypointPath, task-space (through the inverse kinematics)
    or joint-space (taken as it is)."""
    if ref.space == "joint":
        (th11, th21), (w11, w21), (a11, a21) = ref.evaluate(t)
        return (th11, th21), (w11, w21), (a11, a21)
    for name, mode in (("working_mode1", mode1), ("working_mode2", mode2)):
        if mode not in WORKING_MODES:
            raise InvalidParameter(f"{name} = {mode!r} must be one of {WORKING_MODES}")
    x, y, xd, yd, xdd, ydd = ref.point(t)
    th11, th12 = chain_inverse_kinematics(p, 1, x, y, mode1)
    th21, th22 = chain_inverse_kinematics(p, 2, x, y, mode2)
    w11, a11 = _chain_rates(p.l11, p.l12, th11, th12, xd, yd, xdd, ydd, 1)
    w21, a21 = _chain_rates(p.l21, p.l22, th21, th22, xd, yd, xdd, ydd, 2)
    return (th11, th21), (w11, w21), (a11, a21)


def check_reference_reachable(
    p: FiveBarParameters, ref: CircleReference, mode1: str = "left", mode2: str = "right",
    samples: int = 720, singularity_threshold: float = 1e-3,
) -> str:
    """Check one revolution of the circle (`samples` points) and return the assembly mode of
    the desired posture ('up' or 'down').

    Raises UnreachablePose where a chain cannot reach the circle in its working mode, and
    SingularConfiguration where the desired posture reaches a parallel singularity (its
    assembly mode would have to change there, which no controller can track through).
    """
    mode = None
    for k in range(samples + 1):
        a = 2.0 * math.pi * k / samples
        t = (a - ref.phase) / ref.angular_rate if ref.angular_rate != 0.0 else 0.0
        x, y = ref.point(t)[:2]
        try:
            desired_active(p, ref, t, mode1, mode2)
        except UnreachablePose as exc:
            raise UnreachablePose(
                f"the reference circle (centre ({ref.center_x}, {ref.center_y}) m, radius "
                f"{ref.radius} m) leaves the workspace at ({x:.4g}, {y:.4g}) m: {exc}"
            ) from None
        th12 = chain_inverse_kinematics(p, 1, x, y, mode1)[1]
        th22 = chain_inverse_kinematics(p, 2, x, y, mode2)[1]
        measure = math.sin(th22 - th12)
        if abs(measure) < singularity_threshold:
            raise SingularConfiguration(
                f"the reference reaches a parallel singularity at ({x:.4g}, {y:.4g}) m "
                f"(|sin(theta12 - theta22)| = {abs(measure):.3g}); move or shrink the circle"
            )
        here = "up" if measure > 0.0 else "down"
        if mode is not None and here != mode:
            raise SingularConfiguration(
                f"the reference changes assembly mode at ({x:.4g}, {y:.4g}) m; move or shrink "
                "the circle")
        mode = here
        if ref.angular_rate == 0.0:
            break
    return mode


def desired_point(p: FiveBarParameters, ref, t: float, assembly: str = "up") -> tuple[float, float]:
    """The desired end-effector position at time t: the path's own point in task space, the
    forward kinematics of the desired active angles (in the given assembly mode) in joint
    space."""
    if ref.space == "joint":
        return point_of_active(p, ref.evaluate(t)[0], assembly)
    return ref.point(t)[:2]


def point_of_active(p: FiveBarParameters, qd, assembly: str = "up") -> tuple[float, float]:
    """E of the desired active angles qd = (th11, th21) in the given assembly mode."""
    th12, th22 = passive_angles(p, qd[0], qd[1], assembly)
    return end_effector(p, (qd[0], qd[1], th12, th22))


def describe_place(path: WaypointPath, t: float, number: int | None) -> str:
    """'waypoint 3 (t = 2.5 s, x = 0.31 m, y = 0.05 m)' or 'the path at t = 1.2 s (...)'."""
    a, b = path.evaluate(t)[0]
    names, unit = (("x", "y"), "m") if path.space == "task" else (("theta11", "theta21"), "rad")
    coords = f"{names[0]} = {a:.4g} {unit}, {names[1]} = {b:.4g} {unit}"
    head = f"waypoint {number}" if number is not None else "the path"
    return f"{head} (t = {t:.4g} s, {coords})" if number is not None else \
        f"{head} at t = {t:.4g} s ({coords})"


def _chain_reach(
    p: FiveBarParameters, chain: int, x: float, y: float
) -> tuple[float, float, float]:
    """(distance of (x, y) from the base of chain i, its shortest and longest reach)."""
    half = 0.5 * p.base_distance
    bx, l1, l2 = (-half, p.l11, p.l12) if chain == 1 else (half, p.l21, p.l22)
    return math.hypot(x - bx, y), abs(l1 - l2), l1 + l2


def check_path_reachable(
    p: FiveBarParameters, path: WaypointPath, mode1: str = "left", mode2: str = "right",
    assembly: str = "up", singularity_threshold: float = 1e-3, per_segment: int = 64,
) -> str:
    """Check a waypoint path at every waypoint and `per_segment` points per segment; return
    the assembly mode of the desired posture ('up' or 'down').

    Task space: every point reachable by each chain in its working mode (UnreachablePose
    names the waypoint or the time and the chain), no serial singularity on the way. Joint
    space: the closure has a solution in `assembly` mode at every point. Both: the parallel
    singularity measure |sin(theta12 - theta22)| stays above the threshold and the assembly
    mode does not change (SingularConfiguration names the place).
    """
    for name, mode in (("working_mode1", mode1), ("working_mode2", mode2)):
        if mode not in WORKING_MODES:
            raise InvalidParameter(f"{name} = {mode!r} must be one of {WORKING_MODES}")
    found = None
    for t, number in path.sample_times(per_segment):
        where = describe_place(path, t, number)
        if path.space == "task":
            x, y = path.point(t)[:2]
            passive = []
            for chain, mode in ((1, mode1), (2, mode2)):
                distance, near, far = _chain_reach(p, chain, x, y)
                if not near <= distance <= far:
                    raise UnreachablePose(
                        f"{where} is outside the workspace of chain {chain}: it is "
                        f"{distance:.4g} m from the chain's base, which reaches {near:.4g} to "
                        f"{far:.4g} m; move the point or change the path")
                try:
                    passive.append(chain_inverse_kinematics(p, chain, x, y, mode)[1])
                except (UnreachablePose, SingularConfiguration) as exc:
                    raise type(exc)(f"{where}: {exc}") from None
            try:
                desired_active(p, path, t, mode1, mode2)
            except SingularConfiguration as exc:
                raise SingularConfiguration(f"{where}: {exc}") from None
            th12, th22 = passive
        else:
            th11, th21 = path.evaluate(t)[0]
            try:
                th12, th22 = passive_angles(p, th11, th21, assembly)
            except (UnreachablePose, SingularConfiguration) as exc:
                raise type(exc)(f"{where} cannot be assembled: {exc}") from None
        measure = math.sin(th22 - th12)
        if abs(measure) < singularity_threshold:
            raise SingularConfiguration(
                f"{where} is at a parallel singularity (|sin(theta12 - theta22)| = "
                f"{abs(measure):.3g}, below {singularity_threshold:.3g}); move the path away "
                "from it")
        here = "up" if measure > 0.0 else "down"
        if found is not None and here != found:
            raise SingularConfiguration(
                f"{where}: the path changes assembly mode there (it crosses a parallel "
                "singularity); move the path away from it")
        found = here
    return found


def task_of_active(
    p: FiveBarParameters, qd, qd_dot, qd_ddot, assembly: str = "up",
) -> tuple[float, float, float, float, float, float]:
    """(x, y, x', y', x'', y'') of the end effector moving with the active angles, rates and
    accelerations (qd, qd_dot, qd_ddot), assembled in the given mode: forward kinematics of
    chain 1, with the passive rates from Phi_q q' = 0 and the passive accelerations from the
    second derivative of the closure."""
    th11, th21 = qd
    w11, w21 = qd_dot
    th12, th22 = passive_angles(p, th11, th21, assembly)
    q = (th11, th21, th12, th22)
    w12, w22 = passive_rates(p, q, w11, w21)
    s11, c11, s21, c21 = math.sin(th11), math.cos(th11), math.sin(th21), math.cos(th21)
    s12, c12, s22, c22 = math.sin(th12), math.cos(th12), math.sin(th22), math.cos(th22)
    # E_i'' = (known part k_i) + l_i2 a_i2 (-s_i2, c_i2); E_1'' = E_2'' gives a12, a22
    k1x = -p.l11 * s11 * qd_ddot[0] - p.l11 * c11 * w11 * w11 - p.l12 * c12 * w12 * w12
    k1y = p.l11 * c11 * qd_ddot[0] - p.l11 * s11 * w11 * w11 - p.l12 * s12 * w12 * w12
    k2x = -p.l21 * s21 * qd_ddot[1] - p.l21 * c21 * w21 * w21 - p.l22 * c22 * w22 * w22
    k2y = p.l21 * c21 * qd_ddot[1] - p.l21 * s21 * w21 * w21 - p.l22 * s22 * w22 * w22
    rx, ry = k2x - k1x, k2y - k1y
    det = p.l12 * p.l22 * math.sin(th12 - th22)
    a12 = (-rx * p.l22 * c22 - ry * p.l22 * s22) / det
    x, y = end_effector(p, q)
    return (x, y, -p.l11 * s11 * w11 - p.l12 * s12 * w12, p.l11 * c11 * w11 + p.l12 * c12 * w12,
            k1x - p.l12 * s12 * a12, k1y + p.l12 * c12 * a12)


def task_and_joint(
    p: FiveBarParameters, ref, t: float, mode1: str = "left", mode2: str = "right",
    assembly: str = "up",
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The reference at time t in both spaces: ((x, y, x', y', x'', y''), (th11, th21, w11,
    w21, a11, a21)), whichever space the path is given in."""
    qd, qd_dot, qd_ddot = desired_active(p, ref, t, mode1, mode2)
    task = task_of_active(p, qd, qd_dot, qd_ddot, assembly) if ref.space == "joint" else \
        ref.point(t)
    return tuple(task), (qd[0], qd[1], qd_dot[0], qd_dot[1], qd_ddot[0], qd_ddot[1])


def path_times(ref, n: int, endpoint: bool = True) -> list[float]:
    """n times spanning the reference: one revolution of a circle from t = 0 (the whole
    reference, it repeats), the waypoints' span [t_1, t_n] of a waypoint path (outside it the
    path rests on its end points)."""
    if isinstance(ref, WaypointPath):
        t0, span = ref.start_time, ref.end_time - ref.start_time
    else:
        rate = abs(ref.angular_rate)
        t0, span = 0.0, 2.0 * math.pi / rate if rate else 1.0
    m = n - 1 if endpoint else n
    return [t0 + span * k / m for k in range(n)] if m > 0 else [t0]
