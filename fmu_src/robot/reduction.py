"""Partition and reduction (paper eq. 7), the closure solve and the singularity measures.

Partition: the actuated coordinates q_a are the motors' joints in actuator order, the passive
q_p the others in file order; model compilation checked m = n - n_a. With Phi_q = [Phi_a Phi_p]
(columns split that way), the velocity constraint Phi_q q' = 0 gives q_p' = -Phi_p^-1 Phi_a q_a',
i.e. q' = S q_a' with S = [I; -Phi_p^-1 Phi_a] (rows reordered to q). Differentiating once
more, q'' = S q_a'' + c with c = S' q_a' = [0; -Phi_p^-1 gamma]. Substituting into the DAE and
premultiplying by S^T (which annihilates Phi_q^T lambda, since Phi_q S = 0):

    M~ q_a'' + V~ + G~ + F~ q_a' = S^T B u,
    M~ = S^T M S,  V~ = S^T (M c + V),  G~ = S^T G,  F~ = S^T F S,

and S^T B = diag(gear) because S's actuated rows are the identity. Numeric linear algebra
(numpy) only; the scalar terms come from kinematics.py and dynamics.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import dynamics_terms
from .errors import AssemblyError, SingularConfiguration
from .kinematics import (
    closure_bias_from_frames,
    closure_from_frames,
    closure_jacobian_from_frames,
    end_effector_jacobian,
    frames,
    motion,
)
from .model import RobotModel

NEWTON_TOLERANCE = 1e-14  # closure residual, relative to the model's length scale
NEWTON_MAX_ITERATIONS = 50


def merge(model: RobotModel, q_a, q_p) -> list[float]:
    """Full q (file order) from the actuated (actuator order) and passive (file order) parts."""
    q = [0.0] * model.nq
    for k, v in zip(model.actuated, q_a, strict=True):
        q[k] = float(v)
    for k, v in zip(model.passive, q_p, strict=True):
        q[k] = float(v)
    return q


def split(model: RobotModel, q) -> tuple[list[float], list[float]]:
    """(q_a, q_p) of a full q."""
    return [q[k] for k in model.actuated], [q[k] for k in model.passive]


def _columns(model: RobotModel, jac) -> tuple[np.ndarray, np.ndarray]:
    jac = np.array(jac, dtype=float).reshape(model.nc, model.nq)
    return jac[:, list(model.actuated)], jac[:, list(model.passive)]


def solve_passive(model: RobotModel, q_a, guess_p, tol: float = NEWTON_TOLERANCE,
                  max_iter: int = NEWTON_MAX_ITERATIONS) -> tuple[list[float], int]:
    """Passive coordinates with Phi(q_a, q_p) = 0 by damped Newton from `guess_p`.

    Step: q_p <- q_p - t Phi_p^-1 Phi, t = 1, halved while max|Phi| does not decrease (a full
    Newton step far from the solution may jump to another assembly). Converged when
    max|Phi| <= tol * length_scale. Returns (q_p, iterations); AssemblyError when it fails.
    """
    q, _, it = newton_closure(model, q_a, guess_p, tol, max_iter)
    return [q[k] for k in model.passive], it


def newton_closure(model: RobotModel, q_a, guess_p, tol: float = NEWTON_TOLERANCE,
                   max_iter: int = NEWTON_MAX_ITERATIONS):
    """solve_passive's work: (full q, its positions pass, iterations)."""
    q = merge(model, q_a, guess_p)
    passive = model.passive
    limit = tol * model.length_scale
    best = math.inf
    step = None
    t = 1.0
    for it in range(max_iter + 1):
        fr = frames(model, q)
        phi = closure_from_frames(model, fr)
        r = max(abs(v) for v in phi) if phi else 0.0
        if r <= limit:
            return q, fr, it
        if not math.isfinite(r) or (step is not None and r >= best):
            if step is None or t < 1e-6:
                break
            t *= 0.5  # back off along the last direction
            for k, d in zip(passive, step, strict=True):
                q[k] += float(t * d)
            continue
        best, t = r, 1.0
        _, phi_p = _columns(model, closure_jacobian_from_frames(model, fr))
        try:
            step = np.linalg.solve(phi_p, np.array(phi))
        except np.linalg.LinAlgError:
            break
        for k, d in zip(passive, step, strict=True):
            q[k] -= float(d)
    guess = ", ".join(f"{model.joints[k].name} = {g:.6g}"
                      for k, g in zip(passive, guess_p, strict=True))
    given = ", ".join(f"{model.joints[k].name} = {v:.6g}"
                      for k, v in zip(model.actuated, q_a, strict=True))
    raise AssemblyError(
        f"robot {model.name}: no assembly found near the passive guess ({guess}) for the "
        f"actuated coordinates ({given}): closure residual {best:.3g} m after Newton; the "
        "actuated coordinates may be outside the workspace, or the guess too far from a "
        "solution")


def passive_rates(model: RobotModel, q, qd_a) -> list[float]:
    """q_p' from Phi_a q_a' + Phi_p q_p' = 0."""
    phi_a, phi_p = _columns(model, closure_jacobian_from_frames(model, frames(model, q)))
    return list(np.linalg.solve(phi_p, -phi_a @ np.asarray(qd_a, dtype=float)))


def projection(model: RobotModel, q) -> np.ndarray:
    """S(q) (n x n_a) = [I; -Phi_p^-1 Phi_a], rows in q's order."""
    phi_a, phi_p = _columns(model, closure_jacobian_from_frames(model, frames(model, q)))
    s = np.zeros((model.nq, len(model.actuated)))
    s[list(model.actuated), :] = np.eye(len(model.actuated))
    s[list(model.passive), :] = -np.linalg.solve(phi_p, phi_a)
    return s


def equilibrated_smallest_singular_value(a: np.ndarray) -> float:
    """sigma_min of A with every column scaled to unit length (0 for a zero column)."""
    norms = np.sqrt((a * a).sum(axis=0))
    if np.any(norms == 0.0):
        return 0.0
    return float(np.linalg.svd(a / norms, compute_uv=False)[-1])


def parallel_singularity_measure(model: RobotModel, q) -> float:
    """sigma_min(Phi_p D), D scaling each column of Phi_p to unit length.

    Dimensionless (hinge columns are in m/rad, slide columns in m/m: the scaling removes both
    the units and the robot's size), in [0, 1], zero exactly where Phi_p is singular (the
    passive joints can move with the actuated ones locked: a parallel singularity).
    """
    _, phi_p = _columns(model, closure_jacobian_from_frames(model, frames(model, q)))
    return equilibrated_smallest_singular_value(phi_p)


def serial_singularity_measure(model: RobotModel, q) -> float:
    """sigma_min of [Phi_q; J_E] with unit columns, J_E the end effector's position rows (and
    its body's angle for three or more degrees of freedom).

    Zero where some joint motion keeps the closure and leaves the end effector still, i.e. the
    actuated Jacobian of the end effector (J_E S) loses rank: a serial singularity (a leg
    stretched or folded). Unlike J_E S it stays finite at parallel singularities, so the two
    measures tell the kinds apart.
    """
    fr = frames(model, q)
    jac = np.array(closure_jacobian_from_frames(model, fr)).reshape(model.nc, model.nq)
    task = np.array(end_effector_jacobian(model, q))
    rows = task if model.dof >= 3 else task[:2]
    # the angle row is in rad/rad: scale it by the robot's size to compare with m/rad rows
    if model.dof >= 3:
        rows = rows.copy()
        rows[2] *= model.length_scale
    return equilibrated_smallest_singular_value(np.vstack([jac, rows]))


@dataclass(frozen=True)
class ReducedDynamics:
    """Everything eq. 7 gives at one state (q full, q_a' given)."""

    q: np.ndarray  # (n,)
    qd_a: np.ndarray  # (n_a,)
    qd: np.ndarray  # (n,) with q_p' = S_p q_a'
    S: np.ndarray  # (n, n_a)
    c: np.ndarray  # (n,) = S' q_a'
    M: np.ndarray  # M~ (n_a, n_a)
    V: np.ndarray  # V~ (n_a,)
    G: np.ndarray  # G~ (n_a,)
    F: np.ndarray  # F~ (n_a, n_a)
    gear: np.ndarray  # diag of S^T B
    phi_p: np.ndarray  # (m, m)
    det_phi_p: float  # its sign labels the assembly mode

    def accelerations(self, u) -> np.ndarray:
        """q_a'' = M~^-1 (gear u - V~ - G~ - F~ q_a')."""
        return np.linalg.solve(self.M, self.gear * np.asarray(u, dtype=float) - self.V - self.G
                               - self.F @ self.qd_a)


def reduced_dynamics(model: RobotModel, q, qd_a) -> ReducedDynamics:
    """M~, V~, G~, F~, S, S' q_a' at a configuration q that satisfies the closure (eq. 7).

    Raises SingularConfiguration where Phi_p is singular.
    """
    fr = frames(model, q)
    return reduce_from_frames(model, fr, np.asarray(q, dtype=float), np.asarray(qd_a, dtype=float))


def reduce_from_frames(model: RobotModel, fr, q: np.ndarray, qd_a: np.ndarray) -> ReducedDynamics:
    act, pas = list(model.actuated), list(model.passive)
    phi_a, phi_p = _columns(model, closure_jacobian_from_frames(model, fr))
    det = float(np.linalg.det(phi_p))
    if det == 0.0 or not math.isfinite(det):
        raise SingularConfiguration(
            f"robot {model.name}: Phi_p is singular at q = {list(q)} (a parallel singularity): "
            "the passive rates are not determined there")
    sp = -np.linalg.solve(phi_p, phi_a)
    qd = np.zeros(model.nq)
    qd[act] = qd_a
    qd[pas] = sp @ qd_a
    mo = motion(model, fr, qd)
    gamma = np.array(closure_bias_from_frames(model, fr, mo))
    mass, v, g = dynamics_terms(model, fr, mo)
    mass = np.array(mass)
    s = np.zeros((model.nq, len(act)))
    s[act, :] = np.eye(len(act))
    s[pas, :] = sp
    c = np.zeros(model.nq)
    c[pas] = -np.linalg.solve(phi_p, gamma)
    damping = np.array([j.damping for j in model.joints])
    st = s.T
    red = ReducedDynamics(
        q=q, qd_a=qd_a, qd=qd, S=s, c=c, M=st @ mass @ s, V=st @ (mass @ c + np.array(v)),
        G=st @ np.array(g), F=st @ (damping[:, None] * s),
        gear=np.array([a.gear for a in model.actuators]), phi_p=phi_p, det_phi_p=det)
    return red
