"""The torque a robust design asks for while its certificate is in force (docs/robust.md 7).

The controller computes tau = M^(q~)(q~d'' + Ki z - u_PD) + V^(q~, q~') with its nominal
model from the measured state alone: the plant's parameters enter only through the state it
reaches. The certificate keeps, for every plant of the parameter box, the state in the
largest level set {V <= c_box} of V = x' P x that fits in the error box (R12, R13), with
q~ = q~d(t) - e, q~' = q~d'(t) - e' along the reference. So the peak |tau_k| over that set
and one period of the reference bounds the torque of every plant in the box once its error
is in the set; below the actuator limit, the saturation never acts there and the
certificate (which assumes none) applies as derived.

The peak is found numerically, like the polytope's bounds: at each of N_TIMES reference
times, for each joint and sign, a fixed-point ascent on the ellipsoid's boundary (the
maximiser of a linear function g'x on {x' P x <= c} is sqrt(c) Q g / sqrt(g' Q g)), started
from the torque's gradient at the reference; tau is nearly linear in x over the small set,
so a few iterations converge. The transient from the paper's large initial error is outside
the set: there the controller clips at tau_max (only measured, by the co-simulations).
"""

from __future__ import annotations

import math

import numpy as np

from fmu_src.model.control import Gains, computed_torque
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active

from .uncertainty import MODES, reference_times

N_TIMES = 48  # reference times over one period, as the polytope's grid
ASCENT_STEPS = 5
FD_STEP = 1e-7  # finite-difference step of the gradient [rad, rad/s]


def certified_level(p: np.ndarray, error_box: tuple[float, float], i: int) -> float:
    """c_box: the largest c with {x' P x <= c} inside the error box (e at state indices
    i, i + 1, e' after it): max |x_k| on it is sqrt(c Q_kk)."""
    q = np.linalg.inv(p)
    rho, rho_v = error_box
    return float(min(min(rho**2 / q[k, k] for k in (i, i + 1)),
                     min(rho_v**2 / q[k, k] for k in (i + 2, i + 3))))


def _gains(values: dict[str, np.ndarray]) -> Gains:
    def m(a) -> tuple[tuple[float, float], tuple[float, float]]:
        a = np.asarray(a, dtype=float)
        return ((float(a[0, 0]), float(a[0, 1])), (float(a[1, 0]), float(a[1, 1])))

    return Gains(m(values["Kp"]), m(values["Kv"]),
                 m(values["Ki"]) if "Ki" in values else ((0.0, 0.0), (0.0, 0.0)))


def torque(nominal: FiveBarParameters, gains: Gains, ref, x: np.ndarray) -> np.ndarray:
    """The controller's unsaturated torque at error state x ([e; e'] or [z; e; e']) about
    the reference point ref = (q~d, q~d', q~d'')."""
    qd, qd_dot, qd_ddot = ref
    i = len(x) - 4
    e, ed = x[i:i + 2], x[i + 2:i + 4]
    z = (float(x[0]), float(x[1])) if i else (0.0, 0.0)
    out = computed_torque(nominal, gains, (qd[0] - e[0], qd[1] - e[1]),
                          (qd_dot[0] - ed[0], qd_dot[1] - ed[1]), qd, qd_dot, qd_ddot,
                          MODES[2], integral=z)
    return np.array(out.tau)


def peak_torque_on_set(values: dict[str, np.ndarray], nominal: FiveBarParameters,
                       reference: CircleReference, level: float,
                       n_times: int = N_TIMES) -> float:
    """max |tau_k| over {x' P x <= level} and n_times points of one reference period."""
    p = values["P"]
    q = np.linalg.inv(p)
    n = p.shape[0]
    gains = _gains(values)
    eye = np.eye(n)
    peak = 0.0
    for t in reference_times(reference, n_times):
        ref = desired_active(nominal, reference, float(t), *MODES[:2])
        for k in (0, 1):
            for sign in (1.0, -1.0):
                x = np.zeros(n)
                for _ in range(ASCENT_STEPS):
                    f0 = torque(nominal, gains, ref, x)[k]
                    g = sign * np.array([(torque(nominal, gains, ref, x + FD_STEP * eye[j])[k]
                                          - f0) / FD_STEP for j in range(n)])
                    x = math.sqrt(level) * (q @ g) / math.sqrt(float(g @ q @ g))
                peak = max(peak, abs(float(torque(nominal, gains, ref, x)[k])))
    return peak


def initial_torque(values: dict[str, np.ndarray], nominal: FiveBarParameters,
                   reference: CircleReference, initial_errors: np.ndarray) -> float:
    """max |tau_k| the law asks at t = 0 from the initial errors (unsaturated; the same for
    every plant, the state being given): the transient the saturation clips."""
    gains = _gains(values)
    ref = desired_active(nominal, reference, 0.0, *MODES[:2])
    n = values["P"].shape[0]
    peak = 0.0
    for x0 in np.asarray(initial_errors, dtype=float):
        x = np.hstack([np.zeros(n - 4), x0])  # the integral starts at 0
        peak = max(peak, float(np.max(np.abs(torque(nominal, gains, ref, x)))))
    return peak
