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

from . import smalllinalg
from .dynamics import dynamics_terms
from .errors import AssemblyError, SingularConfiguration
from .kinematics import (
    closure_bias_from_frames,
    closure_from_frames,
    closure_jacobian_from_frames,
    end_effector_jacobian_from_frames,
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
    raise _no_assembly(model, q_a, guess_p, best)


def _no_assembly(model: RobotModel, q_a, guess_p, best: float) -> AssemblyError:
    guess = ", ".join(f"{model.joints[k].name} = {g:.6g}"
                      for k, g in zip(model.passive, guess_p, strict=True))
    given = ", ".join(f"{model.joints[k].name} = {v:.6g}"
                      for k, v in zip(model.actuated, q_a, strict=True))
    return AssemblyError(
        f"robot {model.name}: no assembly found near the passive guess ({guess}) for the "
        f"actuated coordinates ({given}): closure residual {best:.3g} m after Newton; the "
        "actuated coordinates may be outside the workspace, or the guess too far from a "
        "solution")


def newton_closure_kernel(model: RobotModel, kernel, q_a, guess_p,
                          tol: float = NEWTON_TOLERANCE,
                          max_iter: int = NEWTON_MAX_ITERATIONS,
                          first=None) -> tuple[list[float], int]:
    """newton_closure on the generated closure (fmu_src/robot/kernel.py): the same damped
    Newton, the same back-off and convergence test, one generated evaluation of (Phi, Phi_p)
    per iteration and the step by smalllinalg's elimination. `first`: (Phi, Phi_p
    column-major) at the guess when already evaluated. Returns (full q, iterations)."""
    q = [0.0] * kernel.n  # merge's work, on floats already
    passive = model.passive
    for k, v in zip(model.actuated, q_a, strict=True):
        q[k] = v
    for k, v in zip(passive, guess_p, strict=True):
        q[k] = v
    m = kernel.m
    limit = tol * model.length_scale
    closure = kernel.closure
    best = math.inf
    step = None
    t = 1.0
    for it in range(max_iter + 1):
        if first is not None:
            (phi, flat), first = first, None
        else:
            phi, flat = closure(q)
        r = max(map(abs, phi)) if phi else 0.0
        if r <= limit:
            return q, it
        if not math.isfinite(r) or (step is not None and r >= best):
            if step is None or t < 1e-6:
                break
            t *= 0.5  # back off along the last direction
            for k, d in zip(passive, step, strict=True):
                q[k] += t * d
            continue
        best, t = r, 1.0
        step, det = smalllinalg.solve_vector([list(flat[i::m]) for i in range(m)], phi)
        if det == 0.0 or not math.isfinite(det):
            break
        for k, d in zip(passive, step, strict=True):
            q[k] -= d
    raise _no_assembly(model, q_a, guess_p, best)


def passive_rates(model: RobotModel, q, qd_a) -> list[float]:
    """q_p' from Phi_a q_a' + Phi_p q_p' = 0."""
    if not model.passive:
        return []
    phi_a, phi_p = _columns(model, closure_jacobian_from_frames(model, frames(model, q)))
    return list(np.linalg.solve(phi_p, -phi_a @ np.asarray(qd_a, dtype=float)))


def projection(model: RobotModel, q) -> np.ndarray:
    """S(q) (n x n_a) = [I; -Phi_p^-1 Phi_a], rows in q's order."""
    phi_a, phi_p = _columns(model, closure_jacobian_from_frames(model, frames(model, q)))
    s = np.zeros((model.nq, len(model.actuated)))
    s[list(model.actuated), :] = np.eye(len(model.actuated))
    s[list(model.passive), :] = -np.linalg.solve(phi_p, phi_a)
    return s


def equilibrated_smallest_singular_value(a) -> float:
    """sigma_min of A (an array or a list of rows) with every column scaled to unit length
    (0 for a zero column; 1 for an empty A: a robot without closures has no parallel
    singularity). The scaling is done on lists and numpy called once: on these few-by-few
    matrices numpy's per-call overhead is most of the cost (the plant's outputs need two)."""
    scaled = _unit_columns(a.tolist() if isinstance(a, np.ndarray) else a)
    if isinstance(scaled, float):
        return scaled
    return float(np.linalg.svd(scaled, compute_uv=False)[-1])


def _unit_columns(rows) -> list[list[float]] | float:
    """rows with every column scaled to unit length, or the measure itself when decided
    without an SVD (1.0 for an empty matrix, 0.0 for a zero column)."""
    if not rows or not rows[0]:
        return 1.0
    inv = []
    for j in range(len(rows[0])):
        norm = math.sqrt(sum(row[j] * row[j] for row in rows))
        if norm == 0.0:
            return 0.0
        inv.append(1.0 / norm)
    return [[v * f for v, f in zip(row, inv, strict=True)] for row in rows]


def _smallest_singular_value_2x2(a) -> float:
    """sigma_min of a 2 x 2 matrix in closed form: sigma_max = Q + R (Q, R the lengths of
    the rotation and reflection parts, no cancellation), sigma_min = |det| / sigma_max, to
    an absolute error of a few eps ||A|| like LAPACK's."""
    (p, q), (r, s) = a
    big = math.hypot(0.5 * (p + s), 0.5 * (r - q)) + math.hypot(0.5 * (p - s), 0.5 * (r + q))
    return abs(p * s - q * r) / big if big > 0.0 else 0.0


try:  # numpy's own gufunc under np.linalg.svd(a, compute_uv=False), without its wrapper
    from numpy.linalg import _umath_linalg

    _SVD_GUFUNC = getattr(_umath_linalg, "svd", None) or getattr(_umath_linalg, "svd_n", None)
except ImportError:  # pragma: no cover - another numpy layout: the public call
    _SVD_GUFUNC = None


def _singular_values(stack: np.ndarray) -> np.ndarray:
    """np.linalg.svd(stack, compute_uv=False) for a float64 stack: the LAPACK gufunc called
    directly (the public wrapper's checks and error state are most of the cost on 4 x 4),
    the public call when that is not there or did not converge (it then raises)."""
    if _SVD_GUFUNC is not None:
        with_values = _SVD_GUFUNC(stack, signature="d->d")
        if math.isfinite(float(with_values.sum())):  # LAPACK's failure leaves NaN
            return with_values
    return np.linalg.svd(stack, compute_uv=False)


def unit_column_measures(matrices) -> list[float]:
    """equilibrated_smallest_singular_value of each matrix given as (column-major entries,
    rows, last row's factor) (the generated functions' layout; the factor scales the last
    row before the columns are normalised, the serial measure's L on the angle row): each
    column scaled to unit length (math.hypot), then sigma_min of the transpose, whose rows
    are those columns (the same singular values), 2 x 2 in closed form, the rest in one
    LAPACK call; 0 for a zero column, 1 for an empty matrix."""
    out: list = []
    pending = []
    for flat, rows, last in matrices:
        if not rows or not flat:
            out.append(1.0)
            continue
        columns = []
        for j in range(0, len(flat), rows):
            col = list(flat[j:j + rows])
            if last != 1.0:
                col[-1] *= last
            norm = math.hypot(*col)
            if norm == 0.0:
                break
            f = 1.0 / norm
            columns.append([v * f for v in col])
        else:
            if len(columns) == 2 == rows:
                out.append(_smallest_singular_value_2x2(columns))
            else:
                pending.append((len(out), columns))
                out.append(None)
            continue
        out.append(0.0)
    square = [(i, a) for i, a in pending if len(a) == len(a[0])]
    for i, v in zip([i for i, _ in square], _smallest_of_unit_squares([a for _, a in square]),
                    strict=True):
        out[i] = v
    for i, a in pending:
        if out[i] is None:  # not square: a call of its own
            out[i] = float(_singular_values(np.array(a))[-1])
    return out


def _smallest_of_unit_squares(matrices) -> list[float]:
    """sigma_min of square matrices with unit columns, in one LAPACK call: each put in the
    diagonal block of a k x k identity (k the largest size), whose smallest singular value
    is the matrix's (sigma_min <= 1 for unit columns)."""
    if not matrices:
        return []
    if len(matrices) == 1:
        return [float(_singular_values(np.array(matrices[0]))[-1])]
    k = max(len(a) for a in matrices)
    stack = np.zeros((len(matrices), k, k))
    for s, a in enumerate(matrices):
        d = len(a)
        stack[s, :d, :d] = a
        for j in range(d, k):
            stack[s, j, j] = 1.0
    return [float(v) for v in _singular_values(stack)[:, -1]]


def parallel_singularity_measure(model: RobotModel, q) -> float:
    """sigma_min(Phi_p D), D scaling each column of Phi_p to unit length.

    Dimensionless (hinge columns are in m/rad, slide columns in m/m: the scaling removes both
    the units and the robot's size), in [0, 1], zero exactly where Phi_p is singular (the
    passive joints can move with the actuated ones locked: a parallel singularity).
    """
    _, phi_p = _columns(model, closure_jacobian_from_frames(model, frames(model, q)))
    return equilibrated_smallest_singular_value(phi_p)


def serial_singularity_measure(model: RobotModel, q, fr=None, jac=None) -> float:
    """sigma_min of [Phi_q; J_E] with unit columns, J_E the end effector's position rows (and
    its body's angle for three or more degrees of freedom).

    Zero where some joint motion keeps the closure and leaves the end effector still, i.e. the
    actuated Jacobian of the end effector (J_E S) loses rank: a serial singularity (a leg
    stretched or folded). Unlike J_E S it stays finite at parallel singularities, so the two
    measures tell the kinds apart. `fr` and `jac` (Phi_q) are reused when given.
    """
    fr = frames(model, q) if fr is None else fr
    jac = closure_jacobian_from_frames(model, fr) if jac is None else jac
    task = end_effector_jacobian_from_frames(model, fr)
    rows = [list(map(float, row)) for row in jac] + [list(task[0]), list(task[1])]
    # the angle row is in rad/rad: scale it by the robot's size to compare with m/rad rows
    if model.dof >= 3:
        rows.append([v * model.length_scale for v in task[2]])
    return equilibrated_smallest_singular_value(rows)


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


def reduced_terms(model: RobotModel, fr, q, qd_a) -> tuple:
    """Eq. 7 on plain lists, the integrator's hot path: (M~, V~, G~, F~ q_a', S, c, q', Phi_p,
    det Phi_p) from a positions pass `fr` at a q that satisfies the closure.

    S and c are n x n_a and n (rows in q's order); V~ = S^T (M c + V), G~ = S^T G and
    F~ q_a' = S^T F q'. Raises SingularConfiguration where Phi_p is singular.
    """
    r = reduce_state(model, fr, q, qd_a)
    return r.mt, r.vt, r.gt, r.ft, r.s, r.c, r.qd, r.phi_p, r.det


@dataclass(frozen=True)
class ReducedState:
    """reduced_terms' results and the intermediate terms they came from (plain lists), so
    that the outputs at a communication point need no second dynamics pass."""

    mt: list  # M~ (n_a x n_a)
    vt: list  # V~
    gt: list  # G~
    ft: list  # F~ q_a'
    s: list  # S (n x n_a, rows in q's order)
    c: list  # S' q_a' (n)
    qd: list  # q' (n)
    phi_p: list  # Phi_p (m x m)
    det: float  # det Phi_p: its sign labels the assembly mode
    q: list  # the configuration (n)
    jac: list  # Phi_q (m x n)
    phi_p_inv: list  # Phi_p^-1 (m x m)
    mass: list  # M (n x n)
    bias: list  # V + G (n)


def reduce_state(model: RobotModel, fr, q, qd_a) -> ReducedState:
    """reduced_terms with its intermediate terms kept (ReducedState)."""
    act, pas = model.actuated, model.passive
    n, na, m = model.nq, len(act), len(pas)
    jac = closure_jacobian_from_frames(model, fr)
    phi_p = [[row[k] for k in pas] for row in jac]
    # one elimination gives Phi_p^-1 [Phi_a | I] and det Phi_p
    rhs = [[row[k] for k in act] + [1.0 if i == j else 0.0 for j in range(m)]
           for i, row in enumerate(jac)]
    x, det = smalllinalg.solve(phi_p, rhs)
    if det == 0.0 or not math.isfinite(det):
        raise SingularConfiguration(
            f"robot {model.name}: Phi_p is singular at q = {[float(v) for v in q]} (a parallel "
            "singularity): the passive rates are not determined there")
    sp = [[-v for v in x[r][:na]] for r in range(m)]  # passive rows of S
    qd = [0.0] * n
    for i, k in enumerate(act):
        qd[k] = qd_a[i]
    for r, k in enumerate(pas):
        row, acc = sp[r], 0.0
        for j in range(na):
            acc += row[j] * qd_a[j]
        qd[k] = acc
    mo = motion(model, fr, qd)
    gamma = closure_bias_from_frames(model, fr, mo)
    c = [0.0] * n
    for r, k in enumerate(pas):
        inv, acc = x[r], 0.0
        for j in range(m):
            acc -= inv[na + j] * gamma[j]
        c[k] = acc
    mass, v, g = dynamics_terms(model, fr, mo)
    # S's actuated rows are unit rows: S^T y = y_a + Sp^T y_p, and M S = M[:, a] + M[:, p] Sp
    ms = []
    for i in range(n):
        mi = mass[i]
        row = [mi[k] for k in act]
        for r, k in enumerate(pas):
            f = mi[k]
            if f != 0.0:
                spr = sp[r]
                for j in range(na):
                    row[j] += f * spr[j]
        ms.append(row)

    def project(y):  # S^T y
        out = [y[k] for k in act]
        for r, k in enumerate(pas):
            f = y[k]
            if f != 0.0:
                spr = sp[r]
                for j in range(na):
                    out[j] += spr[j] * f
        return out

    mt = [project([ms[k][b] for k in range(n)]) for b in range(na)]  # symmetric: rows = cols
    r_v = [v[i] + sum(mass[i][k] * c[k] for k in pas) for i in range(n)]
    vt, gt = project(r_v), project(g)
    ft = project([model.joints[i].damping * qd[i] for i in range(n)])
    s = [None] * n
    for i, k in enumerate(act):
        s[k] = [1.0 if j == i else 0.0 for j in range(na)]
    for r, k in enumerate(pas):
        s[k] = sp[r]
    return ReducedState(mt, vt, gt, ft, s, c, qd, phi_p, det, list(q), jac,
                        [row[na:] for row in x], mass, [a + b for a, b in zip(v, g, strict=True)])


def reduce_from_frames(model: RobotModel, fr, q, qd_a) -> ReducedDynamics:
    """reduced_dynamics from a positions pass, as numpy arrays."""
    mt, vt, gt, _, s, c, qd, phi_p, det = reduced_terms(model, fr, q, qd_a)
    s = np.array(s)
    damping = np.array([j.damping for j in model.joints])
    return ReducedDynamics(
        q=np.asarray(q, dtype=float), qd_a=np.asarray(qd_a, dtype=float), qd=np.array(qd),
        S=s, c=np.array(c), M=np.array(mt), V=np.array(vt), G=np.array(gt),
        F=s.T @ (damping[:, None] * s), gear=np.array([a.gear for a in model.actuators]),
        phi_p=np.array(phi_p), det_phi_p=det)
