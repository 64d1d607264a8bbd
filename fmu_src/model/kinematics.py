"""The five-bar's closed-form kinematics: its fast path beside the generic derivation.

The plant and controller run the generated derivation of fmu_src/robots/fivebar.xml for the
closure, its Jacobians and rates (generated_plant.py, generated_torque.py); what stays here is
the five-bar's closed forms they use instead of a Newton solve or a linear solve: the passive
directions and angles in an assembly mode (circle intersection), the chain inverse kinematics in
a working mode, the passive rates, the elbows (the plant's branch-point message), the Newton
polish of the start, and wrap_near. tests/test_fivebar_fast_paths.py holds the closed forms
(passive directions and angles, chain inverse kinematics, passive rates) to the generic
derivation of fivebar.xml at asymmetric parameters. The hand derivation of the closure itself
(eq. 20) and its derivatives is the tests' oracle, tests/handwritten_kinematics.py.

Joint vector q = (th11, th21, th12, th22), absolute angles from the x axis; th11, th21 are
actuated, th12, th22 passive (docs/method.md section 1); assembly mode "up" puts E left of the
vector elbow1 -> elbow2 (sin(th22 - th12) > 0). Everything here is scalar `math` code on
floats: the plant evaluates it thousands of times per simulated second, and numpy's per-call
overhead on 2-vectors would dominate.
"""

from __future__ import annotations

import math

from .errors import SingularConfiguration, UnreachablePose
from .parameters import FiveBarParameters

WORKING_MODES = ("left", "right")  # elbow left/right of the vector base_i -> E


def base_points(p: FiveBarParameters) -> tuple[float, float, float, float]:
    """(b1x, b1y, b2x, b2y): b1 = (-d/2, 0), b2 = (d/2, 0)."""
    half = 0.5 * p.base_distance
    return -half, 0.0, half, 0.0


def elbows(p: FiveBarParameters, th11: float, th21: float) -> tuple[float, float, float, float]:
    """Elbow points A1, A2 as (A1x, A1y, A2x, A2y)."""
    b1x, b1y, b2x, b2y = base_points(p)
    return (
        b1x + p.l11 * math.cos(th11),
        b1y + p.l11 * math.sin(th11),
        b2x + p.l21 * math.cos(th21),
        b2y + p.l21 * math.sin(th21),
    )


def end_effector(p: FiveBarParameters, q) -> tuple[float, float]:
    """E, taken as the tip of chain 1 (equal to chain 2's tip when the closure holds)."""
    a1x, a1y, _, _ = elbows(p, q[0], q[1])
    return a1x + p.l12 * math.cos(q[2]), a1y + p.l12 * math.sin(q[2])


def _closure_residual(p: FiveBarParameters, q) -> tuple[float, float]:
    """Phi(q) = E1 - E2 (paper eq. 20) [m]: the Newton polish's residual only (the plant's and
    controller's closure outputs come from the generated code)."""
    th11, th21, th12, th22 = q
    a1x, a1y, a2x, a2y = elbows(p, th11, th21)
    return (a1x + p.l12 * math.cos(th12) - (a2x + p.l22 * math.cos(th22)),
            a1y + p.l12 * math.sin(th12) - (a2y + p.l22 * math.sin(th22)))


def _circle_intersection(
    ax: float, ay: float, ra: float, bx: float, by: float, rb: float, left: bool
) -> tuple[float, float] | str:
    """Point at distance ra from A and rb from B, left (or right) of the vector A -> B.

    Returns a reason string instead when there is none (the callers raise with context;
    building the message only on failure keeps this hot path cheap).
    """
    dx, dy = bx - ax, by - ay
    d2 = dx * dx + dy * dy
    d = math.sqrt(d2)
    if d <= 1e-12 * (ra + rb) and ra == rb:
        return "coincide"
    if d > ra + rb or d < abs(ra - rb) or d == 0.0:
        return (f"distance {d:.6g} m is outside [{abs(ra - rb):.6g}, {ra + rb:.6g}] m, so the "
                "links cannot close; choose angles or a tip position inside the workspace")
    a = (d2 + ra * ra - rb * rb) / (2.0 * d)
    h = math.sqrt(max(ra * ra - a * a, 0.0))
    ux, uy = dx / d, dy / d
    sign = 1.0 if left else -1.0
    return ax + a * ux - sign * h * uy, ay + a * uy + sign * h * ux


def _no_intersection(reason: str, what: str) -> Exception:
    if reason == "coincide":
        return SingularConfiguration(
            f"{what}: the two points coincide, the branch point where both chains fold onto "
            "each other; the closure does not determine the configuration there"
        )
    return UnreachablePose(f"{what}: {reason}")


def passive_directions(
    p: FiveBarParameters, s11: float, c11: float, s21: float, c21: float, up: bool
) -> tuple[float, float, float, float]:
    """(c12, s12, c22, s22): unit vectors of the distal links in the given assembly mode.

    The integrator's hot path: no angle is formed, so no trigonometric call is needed.
    """
    b = 0.5 * p.base_distance
    a1x, a1y = -b + p.l11 * c11, p.l11 * s11
    a2x, a2y = b + p.l21 * c21, p.l21 * s21
    e = _circle_intersection(a1x, a1y, p.l12, a2x, a2y, p.l22, up)
    if isinstance(e, str):
        th11, th21 = math.atan2(s11, c11), math.atan2(s21, c21)
        raise _no_intersection(e, f"elbows at th11 = {th11:.6g} rad, th21 = {th21:.6g} rad")
    return (e[0] - a1x) / p.l12, (e[1] - a1y) / p.l12, (e[0] - a2x) / p.l22, (e[1] - a2y) / p.l22


def passive_angles(
    p: FiveBarParameters, th11: float, th21: float, mode: str = "up"
) -> tuple[float, float]:
    """Closed-form passive angles (th12, th22) in the given assembly mode, in (-pi, pi]."""
    c12, s12, c22, s22 = passive_directions(
        p, math.sin(th11), math.cos(th11), math.sin(th21), math.cos(th21), mode == "up")
    return math.atan2(s12, c12), math.atan2(s22, c22)


def solve_passive_newton(
    p: FiveBarParameters, th11: float, th21: float, guess12: float, guess22: float,
    tol: float = 1e-15, max_iter: int = 50,
) -> tuple[float, float, int]:
    """Newton on Phi(th11, th21, th12, th22) = 0 for the passive angles, from the guesses.

    Returns (th12, th22, iterations). Raises UnreachablePose when it does not converge
    (no assembly exists near the guess, or none at all).
    """
    th12, th22 = guess12, guess22
    scale = p.l11 + p.l12 + p.l21 + p.l22
    for it in range(1, max_iter + 1):
        q = (th11, th21, th12, th22)
        rx, ry = _closure_residual(p, q)
        # Phi_p = [[-l12 s12, l22 s22], [l12 c12, -l22 c22]], det = l12 l22 sin(th12 - th22)
        s12, c12, s22, c22 = math.sin(th12), math.cos(th12), math.sin(th22), math.cos(th22)
        det = p.l12 * p.l22 * math.sin(th12 - th22)
        if abs(det) < 1e-14 * p.l12 * p.l22:
            break
        d12 = (-p.l22 * c22 * rx - p.l22 * s22 * ry) / det
        d22 = (-p.l12 * c12 * rx - p.l12 * s12 * ry) / det
        # cap the step: Newton far from the solution may jump between branches
        norm = math.hypot(d12, d22)
        if norm > 0.5:
            d12, d22 = 0.5 * d12 / norm, 0.5 * d22 / norm
        th12 -= d12
        th22 -= d22
        if math.hypot(rx, ry) <= tol * scale and norm < 1e-12:
            return th12, th22, it
    rx, ry = _closure_residual(p, (th11, th21, th12, th22))
    if math.hypot(rx, ry) <= 1e-13 * scale:
        return th12, th22, max_iter
    raise UnreachablePose(
        f"no assembly found near the passive guesses th12 = {guess12:.6g}, th22 = {guess22:.6g} "
        f"rad for th11 = {th11:.6g}, th21 = {th21:.6g} rad "
        f"(closure residual {math.hypot(rx, ry):.3g} m)"
    )


def passive_rates(p: FiveBarParameters, q, w11: float, w21: float) -> tuple[float, float]:
    """Passive rates from the velocity constraint Phi_a w_a + Phi_p w_p = 0."""
    th11, th21, th12, th22 = q
    det = p.l12 * p.l22 * math.sin(th12 - th22)
    if det == 0.0:
        raise SingularConfiguration("passive rates undetermined: distal links are aligned")
    # v = Phi_a w_a
    vx = -p.l11 * math.sin(th11) * w11 + p.l21 * math.sin(th21) * w21
    vy = p.l11 * math.cos(th11) * w11 - p.l21 * math.cos(th21) * w21
    # w_p = -Phi_p^{-1} v, Phi_p^{-1} = [[-l22 c22, -l22 s22], [-l12 c12, -l12 s12]] / det
    w12 = (p.l22 * math.cos(th22) * vx + p.l22 * math.sin(th22) * vy) / det
    w22 = (p.l12 * math.cos(th12) * vx + p.l12 * math.sin(th12) * vy) / det
    return w12, w22


def chain_inverse_kinematics(
    p: FiveBarParameters, chain: int, x: float, y: float, mode: str
) -> tuple[float, float]:
    """Angles (th_i1, th_i2) of chain i (1 or 2) that put its tip at (x, y).

    mode 'left' puts the elbow left of the vector base_i -> E, 'right' to its right.
    """
    if mode not in WORKING_MODES:
        raise ValueError(f"working mode {mode!r} must be one of {WORKING_MODES}")
    b1x, b1y, b2x, b2y = base_points(p)
    bx, by, l1, l2 = (b1x, b1y, p.l11, p.l12) if chain == 1 else (b2x, b2y, p.l21, p.l22)
    elbow = _circle_intersection(bx, by, l1, x, y, l2, mode == "left")
    if isinstance(elbow, str):
        raise _no_intersection(elbow, f"tip ({x:.6g}, {y:.6g}) m from the base of chain {chain}")
    ax, ay = elbow
    return math.atan2(ay - by, ax - bx), math.atan2(y - ay, x - ax)


def wrap_near(angle: float, reference: float) -> float:
    """angle + 2 pi k closest to reference (keeps outputs continuous across +-pi)."""
    return reference + math.remainder(angle - reference, 2.0 * math.pi)
