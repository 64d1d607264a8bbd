"""Desired trajectory: the end effector on a circle (paper section IV), in active angles.

The circle is mapped to desired active angles by each chain's inverse kinematics in a fixed
working mode, with exact rates and accelerations from the differentiated chain kinematics
(tip Jacobian J_i of chain i: J_i w = E', J_i a + J_i' w = E'').
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InvalidParameter, SingularConfiguration, UnreachablePose
from .kinematics import WORKING_MODES, chain_inverse_kinematics
from .parameters import FiveBarParameters


@dataclass(frozen=True)
class CircleReference:
    """E(t) = centre + radius (cos(rate t + phase), sin(rate t + phase)); paper's defaults."""

    center_x: float = 0.0
    center_y: float = 0.19
    radius: float = 0.01
    angular_rate: float = 1.0
    phase: float = 0.0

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
    """(q~d, q~d', q~d'') = ((th11, th21), rates, accelerations) of the reference at time t."""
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
