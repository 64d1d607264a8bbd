"""Dynamics of the opened tree (paper eq. 4) and the constrained DAE.

    M(q) q'' + V(q, q') + G(q) + F q' = B u + Phi_q^T lambda,   Phi(q) = 0,

with, summed over bodies b (centre of mass c_b, Jacobians Jv_b = dc_b/dq, Jw_b = dtheta_b/dq):
    M = sum m_b Jv_b^T Jv_b + Izz_b Jw_b^T Jw_b          (kinetic energy 1/2 q'^T M q')
    V = sum m_b Jv_b^T a_b   (a_b: c_b's acceleration at q'' = 0; no gyroscopic term about z)
    G = -sum m_b Jv_b^T g     (potential energy U = -sum m_b g . c_b)
    F = diag(damping) on each joint's own coordinate rate (MJCF damping: relative rates)
B u puts gear_i * u_i on actuator i's joint. lambda (two per connect) is the force that the
site2 body exerts on the site1 body at the closure (the sign of docs/method.md section 2).

`mass_matrix`, `velocity_terms`, `gravity_terms` and `dynamics_terms` are scalar core (see
kinematics.py); `constrained_accelerations` is the numeric KKT solve.
"""

from __future__ import annotations

import math

import numpy as np

from .kinematics import (
    closure_bias_from_frames,
    closure_jacobian_from_frames,
    frames,
    motion,
    point_bias_acceleration,
    point_jacobian,
    point_position,
)
from .model import RobotModel


def _com(fr, b: int, body):
    return point_position(fr, b, body.com)


def dynamics_terms(model: RobotModel, fr, mo) -> tuple[list[list], list, list]:
    """(M, V, G) from a positions pass `fr` and a velocity pass `mo` (None: V = 0)."""
    n = len(model.joints)
    mass = [[0.0] * n for _ in range(n)]
    v = [0.0] * n
    g = [0.0] * n
    gx, gy = model.gravity
    for b, body in enumerate(model.bodies):
        cx, cy = _com(fr, b, body)
        jx, jy = point_jacobian(model, fr, b, cx, cy)
        jw = model.hinge_signs  # d theta_b / d q_k for the joints k that move b
        cols = model.ancestors[b]
        m, izz = body.mass, body.izz
        for ii, i in enumerate(cols):
            row, xi, yi, wi = mass[i], m * jx[i], m * jy[i], izz * jw[i]
            for j in cols[ii:]:
                row[j] = row[j] + (xi * jx[j] + yi * jy[j] + wi * jw[j])
        if mo is not None:
            ax, ay = point_bias_acceleration(fr, mo, b, cx, cy)
            for i in cols:
                v[i] = v[i] + m * (jx[i] * ax + jy[i] * ay)
        if gx != 0.0 or gy != 0.0:
            for i in cols:
                g[i] = g[i] - m * (jx[i] * gx + jy[i] * gy)
    for i in range(n):
        for j in range(i):
            mass[i][j] = mass[j][i]
    return mass, v, g


def mass_matrix(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list[list]:
    """M(q) (n x n) = sum_b m_b Jv_b^T Jv_b + Izz_b Jw_b^T Jw_b."""
    return dynamics_terms(model, frames(model, q, sin, cos), None)[0]


def velocity_terms(model: RobotModel, q, qd, sin=math.sin, cos=math.cos) -> list:
    """V(q, q') (n,) = sum_b m_b Jv_b^T a_b (Coriolis and centripetal forces)."""
    fr = frames(model, q, sin, cos)
    return dynamics_terms(model, fr, motion(model, fr, qd))[1]


def gravity_terms(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list:
    """G(q) (n,) = -sum_b m_b Jv_b^T g."""
    return dynamics_terms(model, frames(model, q, sin, cos), None)[2]


def friction_terms(model: RobotModel, qd) -> list:
    """F q' (n,): viscous damping on each joint's own rate."""
    return [j.damping * v for j, v in zip(model.joints, qd, strict=True)]


def input_matrix(model: RobotModel) -> np.ndarray:
    """B (n x n_a): gear_i in row (actuator i's joint), column i."""
    b = np.zeros((model.nq, len(model.actuators)))
    for i, a in enumerate(model.actuators):
        b[a.joint, i] = a.gear
    return b


def kinetic_energy(model: RobotModel, q, qd) -> float:
    """T = 1/2 q'^T M(q) q' [J]."""
    qd = np.asarray(qd, dtype=float)
    return 0.5 * float(qd @ np.array(mass_matrix(model, q)) @ qd)


def potential_energy(model: RobotModel, q) -> float:
    """U = -sum_b m_b g . c_b [J] (zero at the world origin)."""
    return potential_energy_from_frames(model, frames(model, q))


def potential_energy_from_frames(model: RobotModel, fr) -> float:
    """potential_energy from a positions pass."""
    gx, gy = model.gravity
    total = 0.0
    for b, body in enumerate(model.bodies):
        cx, cy = _com(fr, b, body)
        total -= body.mass * (gx * cx + gy * cy)
    return total


def constrained_accelerations(model: RobotModel, q, qd, u) -> tuple[np.ndarray, np.ndarray]:
    """Index-1 solve of the DAE: (q'' (n,), lambda (m,)) from
    [[M, -Phi_q^T], [Phi_q, 0]] [q''; lambda] = [B u - V - G - F q'; -gamma]."""
    fr = frames(model, q)
    return kkt_from_frames(model, fr, motion(model, fr, qd), qd, u)[:2]


def kkt_from_frames(model: RobotModel, fr, mo, qd, u):
    """constrained_accelerations from the passes: (q'', lambda, M) (M as an array)."""
    mass, v, g = dynamics_terms(model, fr, mo)
    jac = np.array(closure_jacobian_from_frames(model, fr)).reshape(model.nc, model.nq)
    gamma = np.array(closure_bias_from_frames(model, fr, mo))
    n, m = model.nq, model.nc
    kkt = np.zeros((n + m, n + m))
    kkt[:n, :n] = mass
    kkt[:n, n:] = -jac.T
    kkt[n:, :n] = jac
    rhs = np.concatenate([
        input_matrix(model) @ np.asarray(u, dtype=float) - np.array(v) - np.array(g)
        - np.array(friction_terms(model, qd)), -gamma])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:n], sol[n:], kkt[:n, :n]
