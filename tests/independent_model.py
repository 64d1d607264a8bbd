"""An asymmetric five-bar and the mechanics of docs/method.md sections 1-2 written out again in
numpy, independently of fmu_src/model, for the tests to check the model against.

The paper's example has equal chains (l11 = l21, l12 = l22), both bases at the origin, no
friction, rate 1 rad/s and phase 0: a swapped length, a missing chain-rule factor or a sign
of the phase all vanish there. Everything here differs from chain to chain.
"""

from __future__ import annotations

import math

import numpy as np

from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference

P_ASYM = FiveBarParameters(
    l11=0.11, l21=0.095, l12=0.19, l22=0.17, base_distance=0.03,
    m11=0.8, m21=0.7, m12=1.2, m22=1.05,
    Iz11=0.0027, Iz21=0.0022, Iz12=0.0013, Iz22=0.0011,
    r11=0.05, r21=0.045, r12=0.09, r22=0.08,
    friction11=0.004, friction21=0.003, friction12=0.0015, friction22=0.001,
)
P_ASYM_FREE = FiveBarParameters(**{**P_ASYM.as_dict(), "friction11": 0.0, "friction21": 0.0,
                                   "friction12": 0.0, "friction22": 0.0})
# reachable by P_ASYM in the default working modes (left, right), assembly mode 'up'
# (checked by test_asymmetric_fivebar.test_the_asymmetric_reference_is_reachable)
REF_ASYM = CircleReference(center_x=0.005, center_y=0.2, radius=0.012, angular_rate=1.7,
                           phase=0.4)
START_ASYM = (2.3, 1.1, 0.3, -0.2, 0.7, 1.9)  # th11, th21, w11, w21, guesses th12, th22

PLANT_PARAMETERS_ASYM = {**P_ASYM.as_dict(), "theta11_start": START_ASYM[0],
                         "theta21_start": START_ASYM[1], "omega11_start": START_ASYM[2],
                         "omega21_start": START_ASYM[3], "theta12_start": START_ASYM[4],
                         "theta22_start": START_ASYM[5]}
REFERENCE_PARAMETERS_ASYM = {"center_x": REF_ASYM.center_x, "center_y": REF_ASYM.center_y,
                             "radius": REF_ASYM.radius, "angular_rate": REF_ASYM.angular_rate,
                             "phase": REF_ASYM.phase}


def mass_matrix(p: FiveBarParameters, q) -> np.ndarray:
    """M(q) of the cut-open chains, from T_i (docs/method.md section 1),
    q = (th11, th21, th12, th22)."""
    m = np.zeros((4, 4))
    for i, (a, b) in enumerate(((0, 2), (1, 3))):  # chain i: active index a, passive index b
        c = "12"[i]
        m1, m2 = getattr(p, f"m{c}1"), getattr(p, f"m{c}2")
        l1 = getattr(p, f"l{c}1")
        r1, r2 = getattr(p, f"r{c}1"), getattr(p, f"r{c}2")
        alpha = m1 * r1**2 + getattr(p, f"Iz{c}1") + m2 * l1**2
        beta = m2 * l1 * r2
        delta = m2 * r2**2 + getattr(p, f"Iz{c}2")
        m[a, a], m[b, b] = alpha, delta
        m[a, b] = m[b, a] = beta * math.cos(q[a] - q[b])
    return m


def velocity_and_friction(p: FiveBarParameters, q, w) -> np.ndarray:
    """V(q, q') + F q': [beta_i S_i w_i2^2, -beta_i S_i w_i1^2] per chain, plus viscous friction."""
    v = np.zeros(4)
    for i, (a, b) in enumerate(((0, 2), (1, 3))):
        c = "12"[i]
        beta_s = (getattr(p, f"m{c}2") * getattr(p, f"l{c}1") * getattr(p, f"r{c}2")
                  * math.sin(q[a] - q[b]))
        v[a] = beta_s * w[b] ** 2
        v[b] = -beta_s * w[a] ** 2
    # each joint's viscous torque on its own rate: the passive hinge i2 on w_i2 - w_i1, with
    # its reaction on link i1 (the joint's power f (w_i2 - w_i1)^2)
    w = np.asarray(w, dtype=float)
    relative = np.array([w[0], w[1], w[2] - w[0], w[3] - w[1]])
    torque = np.array([p.friction11, p.friction21, p.friction12, p.friction22]) * relative
    return v + torque @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [-1, 0, 1, 0], [0, -1, 0, 1]])


def tips(p: FiveBarParameters, q) -> np.ndarray:
    """(E1x, E1y, E2x, E2y), bases at (-d/2, 0) and (d/2, 0)."""
    h = 0.5 * p.base_distance
    return np.array([
        -h + p.l11 * math.cos(q[0]) + p.l12 * math.cos(q[2]),
        p.l11 * math.sin(q[0]) + p.l12 * math.sin(q[2]),
        h + p.l21 * math.cos(q[1]) + p.l22 * math.cos(q[3]),
        p.l21 * math.sin(q[1]) + p.l22 * math.sin(q[3]),
    ])


def jacobian(p: FiveBarParameters, q) -> np.ndarray:
    """Phi_q of Phi = E1 - E2 (2x4)."""
    lengths = np.array([p.l11, -p.l21, p.l12, -p.l22])
    q = np.asarray(q, dtype=float)
    return np.vstack([-lengths * np.sin(q), lengths * np.cos(q)])


def gamma(p: FiveBarParameters, q, w) -> np.ndarray:
    """(d/dt Phi_q) q'."""
    lengths = np.array([p.l11, -p.l21, p.l12, -p.l22])
    q, w2 = np.asarray(q, dtype=float), np.asarray(w, dtype=float) ** 2
    return np.array([-np.sum(lengths * np.cos(q) * w2), -np.sum(lengths * np.sin(q) * w2)])


def passive_rates(p: FiveBarParameters, q, w11: float, w21: float) -> np.ndarray:
    """w_p from Phi_p w_p = -Phi_a w_a (numpy solve)."""
    jac = jacobian(p, q)
    return np.linalg.solve(jac[:, 2:], -jac[:, :2] @ np.array([w11, w21]))


def kkt_solve(p: FiveBarParameters, q, w, tau) -> tuple[np.ndarray, np.ndarray]:
    """(q'', lambda) from [[M, -Phi_q^T], [Phi_q, 0]] [q''; lambda] = [B tau - V - F q'; -gamma]
    (docs/method.md section 2)."""
    jac = jacobian(p, q)
    kkt = np.zeros((6, 6))
    kkt[:4, :4] = mass_matrix(p, q)
    kkt[:4, 4:] = -jac.T
    kkt[4:, :4] = jac
    rhs = np.concatenate([np.array([tau[0], tau[1], 0.0, 0.0]) - velocity_and_friction(p, q, w),
                          -gamma(p, q, w)])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:4], sol[4:]


def kinetic_energy(p: FiveBarParameters, q, w) -> float:
    w = np.asarray(w, dtype=float)
    return 0.5 * float(w @ mass_matrix(p, q) @ w)


def passive_angles(p: FiveBarParameters, th11: float, th21: float, up: bool = True
                   ) -> tuple[float, float]:
    """(th12, th22) closing the chains, E left of elbow1 -> elbow2 when up (circle
    intersection in numpy)."""
    h = 0.5 * p.base_distance
    a1 = np.array([-h + p.l11 * math.cos(th11), p.l11 * math.sin(th11)])
    a2 = np.array([h + p.l21 * math.cos(th21), p.l21 * math.sin(th21)])
    d = a2 - a1
    dist = float(np.hypot(*d))
    u = d / dist
    along = (dist**2 + p.l12**2 - p.l22**2) / (2.0 * dist)
    across = math.sqrt(p.l12**2 - along**2)
    e = a1 + along * u + (1.0 if up else -1.0) * across * np.array([-u[1], u[0]])
    return math.atan2(e[1] - a1[1], e[0] - a1[0]), math.atan2(e[1] - a2[1], e[0] - a2[0])


def active_rhs(p: FiveBarParameters, tau, up: bool = True):
    """f(t, y) of the ODE in y = (th11, th21, w11, w21) with the torque tau held, through the
    closure and the KKT solve above: for scipy's solve_ivp."""
    def f(_t: float, y: np.ndarray) -> np.ndarray:
        th12, th22 = passive_angles(p, y[0], y[1], up)
        q = (y[0], y[1], th12, th22)
        w = (y[2], y[3], *passive_rates(p, q, y[2], y[3]))
        qdd, _ = kkt_solve(p, q, w, tau)
        return np.array([y[2], y[3], qdd[0], qdd[1]])
    return f


def open_loop_torque(t: float) -> tuple[float, float]:
    """A torque [N.m] that drives P_ASYM from START_ASYM through 3 rad in a few seconds,
    clear of its singularities."""
    return 0.02 * math.sin(1.3 * t + 0.2), -0.015 * math.cos(0.9 * t)


# --set overrides that put the shipped paper scenario on P_ASYM, START_ASYM and REF_ASYM
ASYMMETRIC_OVERRIDES = (
    [f"plant.{n}={v!r}" for n, v in PLANT_PARAMETERS_ASYM.items()]
    + [f"controller.{n}={v!r}" for n, v in
       {**P_ASYM.as_dict(), **REFERENCE_PARAMETERS_ASYM}.items()]
)
