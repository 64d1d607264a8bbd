"""Computed torque on the reduced model (paper eqs. 2-3 and 7-8, docs/method.md section 3).

tau = M~(q~)(q~d'' - u) + V~(q~, q~'),  u = -Kp e - Kv e' - Ki z,  e = q~d - q~,
so that with a perfect model the error obeys e'' = u = -Kp e - Kv e' (paper eq. 16) when
Ki = 0 (the default). z = int(e) is the controller's integral state (docs/robust.md,
integral action), held by the FMU and advanced by its do_step.
Only the active joints are measured: the passive angles and rates are reconstructed from
the closure with the controller's own parameters, in a given assembly mode.

M~ and h = V~ + G~ + F~ q_a' come from generated_torque.py, generated from
fmu_src/robots/fivebar.xml (the same CasADi functions as the native controller's
five_bar_torque_model.c, at the closed form's sines and cosines as there), so both back-ends
run one derivation; the hand-written reduced terms are the tests' oracle
(tests/handwritten_dynamics.py). The version with the defaults folded in
runs while the 21 parameters are bit for bit FiveBarParameters' defaults, the run-time-p
one otherwise (a study's `--set controller.m11=...` takes effect), as five_bar_control.c.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from operator import attrgetter

from . import generated_torque
from .errors import InvalidParameter, ModelError, SingularConfiguration
from .kinematics import passive_directions
from .parameters import PARAMETER_NAMES, FiveBarParameters

if generated_torque.PARAMETER_NAMES != PARAMETER_NAMES:  # a module generated for another table
    raise ImportError("fmu_src/model/generated_torque.py is stale (its parameter names are "
                      "not FiveBarParameters'): regenerate it with `python -m "
                      "fmu_src.native.five_bar_torque --python`")
# bit for bit, as the C's memcmp: -0.0 is not 0.0 to the folded constants' signs
_PACK = struct.Struct(f"{len(PARAMETER_NAMES)}d").pack
_BUILT_BITS = _PACK(*generated_torque.BUILT)
_VALUES = attrgetter(*PARAMETER_NAMES)

Matrix2 = tuple[tuple[float, float], tuple[float, float]]

BASELINE_KP: Matrix2 = ((1.5, 0.0), (0.0, 1.5))  # paper section IV, ordinary computed torque
BASELINE_KV: Matrix2 = ((2.5, 0.0), (0.0, 2.5))
PAPER_KP: Matrix2 = ((1.78, -3.56), (3.56, 1.78))  # paper's LMI gains
PAPER_KV: Matrix2 = ((2.78, -3.56), (3.56, 2.78))
ZERO_KI: Matrix2 = ((0.0, 0.0), (0.0, 0.0))  # no integral action: today's law exactly


@dataclass(frozen=True)
class Gains:
    """Full 2x2 outer-loop gains Kp [1/s^2], Kv [1/s] and integral gain Ki [1/s^3]."""

    Kp: Matrix2 = BASELINE_KP
    Kv: Matrix2 = BASELINE_KV
    Ki: Matrix2 = ZERO_KI

    @property
    def integral(self) -> bool:
        return any(k != 0.0 for row in self.Ki for k in row)

    def __post_init__(self) -> None:
        for name in ("Kp", "Kv", "Ki"):
            m = getattr(self, name)
            for i in range(2):
                for j in range(2):
                    if not math.isfinite(m[i][j]):
                        raise InvalidParameter(
                            f"gain {name}[{i + 1},{j + 1}] = {m[i][j]} is not finite; "
                            "set a finite gain or run `fivebar design`"
                        )


@dataclass(frozen=True)
class ControlOutput:
    tau: tuple[float, float]
    error: tuple[float, float]
    error_rate: tuple[float, float]
    u: tuple[float, float]
    passive: tuple[float, float]
    saturated: bool = False  # a torque was clipped at tau_max (anti-windup: z is held)


def computed_torque(
    p: FiveBarParameters,
    gains: Gains,
    q: tuple[float, float],
    w: tuple[float, float],
    qd: tuple[float, float],
    qd_dot: tuple[float, float],
    qd_ddot: tuple[float, float],
    assembly_mode: str = "up",
    tau_max: float = 0.0,
    singularity_threshold: float = 1e-3,
    integral: tuple[float, float] = (0.0, 0.0),
) -> ControlOutput:
    """The control law on measured active angles q and rates w (tau_max <= 0: no saturation);
    integral is the state z = int(e) dt that Ki multiplies."""
    for name, value in (("theta11", q[0]), ("theta21", q[1]),
                        ("omega11", w[0]), ("omega21", w[1])):
        if not math.isfinite(value):
            raise ModelError(f"measurement {name} = {value} is not finite; check the plant")
    # kinematics.passive_angles, keeping the sines and cosines for the dynamics
    s11, c11, s21, c21 = math.sin(q[0]), math.cos(q[0]), math.sin(q[1]), math.cos(q[1])
    c12, s12, c22, s22 = passive_directions(p, s11, c11, s21, c21, assembly_mode == "up")
    th12, th22 = math.atan2(s12, c12), math.atan2(s22, c22)
    measure = abs(math.sin(th12 - th22))
    if measure < singularity_threshold:
        raise SingularConfiguration(
            f"measured posture th11 = {q[0]:.6g}, th21 = {q[1]:.6g} rad is at a parallel "
            f"singularity (|sin(theta12 - theta22)| = {measure:.3g}): the passive angles "
            "cannot be reconstructed reliably there"
        )
    m11, m12, m22, v1, v2 = torque_terms(p, (c11, s11, c12, s12, c21, s21, c22, s22), w)
    # the IK gives desired angles in (-pi, pi] while the plant's angles are continuous: the
    # error is the shortest angular difference, so a reference crossing pi is no 2 pi jump
    e1 = math.remainder(qd[0] - q[0], 2.0 * math.pi)
    e2 = math.remainder(qd[1] - q[1], 2.0 * math.pi)
    ed1, ed2 = qd_dot[0] - w[0], qd_dot[1] - w[1]
    kp, kv = gains.Kp, gains.Kv
    u1 = -(kp[0][0] * e1 + kp[0][1] * e2) - (kv[0][0] * ed1 + kv[0][1] * ed2)
    u2 = -(kp[1][0] * e1 + kp[1][1] * e2) - (kv[1][0] * ed1 + kv[1][1] * ed2)
    # -Ki z enters as q~d'' + Ki z - u_PD, the order the C mirror computes it in; with
    # Ki = 0 both additions are of +0.0, so the torque is today's to the bit
    ki, z = gains.Ki, integral
    kiz1 = ki[0][0] * z[0] + ki[0][1] * z[1]
    kiz2 = ki[1][0] * z[0] + ki[1][1] * z[1]
    a1, a2 = (qd_ddot[0] + kiz1) - u1, (qd_ddot[1] + kiz2) - u2
    u1, u2 = u1 - kiz1, u2 - kiz2
    tau1 = m11 * a1 + m12 * a2 + v1
    tau2 = m12 * a1 + m22 * a2 + v2
    saturated = False
    if tau_max > 0.0:
        saturated = abs(tau1) >= tau_max or abs(tau2) >= tau_max
        tau1 = max(-tau_max, min(tau_max, tau1))
        tau2 = max(-tau_max, min(tau_max, tau2))
    return ControlOutput((tau1, tau2), (e1, e2), (ed1, ed2), (u1, u2), (th12, th22),
                         saturated)


def generated_values(p: FiveBarParameters) -> tuple[tuple[float, ...], bool]:
    """(p's 21 values in PARAMETER_NAMES' order, the generated functions' p; whether they
    are bit for bit the BUILT ones, so that the `_built` versions apply). The generated
    modules share one table and one BUILT (simulation.py checks generated_plant's)."""
    values = _VALUES(p)
    return values, _PACK(*values) == _BUILT_BITS


def _values(p: FiveBarParameters) -> tuple[tuple[float, ...], bool]:
    """generated_values, kept for the last p seen: FiveBarParameters is frozen and a loop
    passes the same object at every step, so the check (3 us, about as much as the terms)
    is made once per parameter set."""
    global _last
    last = _last  # one read: another thread may replace it meanwhile
    if last[0] is not p:
        last = _last = (p, *generated_values(p))
    return last[1], last[2]


_last: tuple = (None, (), False)


def torque_terms(p: FiveBarParameters, sc, w) -> tuple[float, float, float, float, float]:
    """(M~11, M~12, M~22, h1, h2) from the generated derivation at sc = (c11, s11, c12, s12,
    c21, s21, c22, s22) of the absolute angles and the active rates w; the built version
    while p's values are bit for bit the defaults. Raises SingularConfiguration where the
    terms are undefined (distal links aligned: Phi_p^-1 is inside), as the C."""
    values, built = _values(p)
    terms = generated_torque.torque_terms_built if built else generated_torque.torque_terms
    try:
        (m11, _, m12, m22), (h1, h2) = terms(w, values, sc)
    except ZeroDivisionError:
        m11 = math.nan
    # one test for all five: a sum with a NaN or an infinity in it is not finite
    if not math.isfinite(m11 + m12 + m22 + h1 + h2):
        raise SingularConfiguration("reduced model undefined: distal links are aligned")
    return m11, m12, m22, h1, h2
