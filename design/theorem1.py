"""Theorem 1 of the paper as cvxpy LMIs (eqs. 14-15), with Remark 2's specifications.

Variables: P1 = P1^T, P2 = P2^T, M1, M2 (n x n) and one Finsler multiplier N_j (2n x m) per
vertex j, n the size of e (restrictions.constant is m x 2n: two for the five-bar, any n for a
robot file, design/robot_restrictions.py);
gains Kp = -P2^{-1} M1, Kv = -P2^{-1} M2. With x = [e; e'] and A_cl = [[0, I], [-Kp, -Kv]]
(eq. 16), P = [[P1, P2], [P2, P2]] (eq. 14) gives P A_cl = [[M1, P1 + M2], [M1, P2 + M2]],
and eq. (15) asks, for every group of vertex pairs (i, j) with the same product w_i w_j,

    sum_{(i, j) in group} He(P A_cl + N_j R_i) + 2 alpha P  <  0,

which with R_i = [[R1_i, 0], [R2_i, R3_i]] and N_j = [[Nj1, Nj2], [Nj3, Nj4]] is exactly the
paper's block [[M1 + Nj1 R1_i + Nj2 R2_i, P1 + M2 + Nj2 R3_i], [M1 + Nj3 R1_i + Nj4 R2_i,
P2 + M2 + Nj4 R3_i]]; 2 alpha P is Remark 2's decay rate (V' <= -2 alpha V).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from .restrictions import N_ERROR, Restrictions
from .solving import Attempt, Timings, compile_problem, solve_at


def error_size(restrictions: Restrictions) -> int:
    """n, the size of e: R is m x 2n (also for m = 0)."""
    return restrictions.constant.shape[1] // 2


@dataclass(frozen=True)
class Theorem1Options:
    finsler: bool = True  # False: every N_j = 0 (Remark 1)
    diagonal: bool = False  # P2, M1, M2 diagonal, hence diagonal Kp, Kv
    margin: float = 1e-6  # strict LMIs as <= -margin I
    # A small price on ||N||_F keeps the optimum attained: without it the solver chases
    # unbounded multipliers and ends "inaccurate".
    n_weight: float = 1e-3
    # Input bound (Remark 2): trial values of sigma / r^2, with sigma >= e_k' P2^-1 e_k and r
    # the largest initial-error norm (see input_bound_lmis)
    sigma_grid: tuple[float, ...] = tuple(10.0 ** (k / 2.0) for k in range(-2, 7))


# ------------------------------------------------------------------ the grouping of (15)
def weight_product_groups(p: int) -> list[tuple[tuple[int, ...], list[tuple[int, int]]]]:
    """Vertex pairs (i, j) grouped by the product w_i w_j (the sets P(kl) of Theorem 1).

    w_i w_j = prod_k w^k_{i_k} w^k_{j_k}, so two pairs have the same product exactly when,
    coordinate by coordinate, the unordered pairs {i_k, j_k} agree; {i_k, j_k} is identified
    by i_k + j_k in {0, 1, 2}, so there are 3^p groups. Returns (key, pairs) per group, the
    key being the tuple of i_k + j_k, and i, j vertex indices (bit k of i is i_k, i_1 first).
    """
    groups: dict[tuple[int, ...], list[tuple[int, int]]] = {}
    bits = list(itertools.product((0, 1), repeat=p))
    for i, bi in enumerate(bits):
        for j, bj in enumerate(bits):
            key = tuple(a + b for a, b in zip(bi, bj, strict=True))
            groups.setdefault(key, []).append((i, j))
    return sorted(groups.items())


def stacked_restriction(pairs: list[tuple[int, int]], vertex_r: list[np.ndarray]) -> np.ndarray:
    """R_g with sum_{(i, j) in group} N_j R_i = [N_0 ... N_{2^p - 1}] R_g.

    In a group every j occurs once (its partner i is fixed by the key), so block j of R_g is
    R_i for the pair (i, j), and zero when j is not in the group.
    """
    m, width = vertex_r[0].shape
    rg = np.zeros((m * len(vertex_r), width))
    for i, j in pairs:
        rg[j * m:(j + 1) * m, :] = vertex_r[i]
    return rg


# ------------------------------------------------------------------ the LMI families
def he(x: cp.Expression) -> cp.Expression:
    """He(X) = X + X^T."""
    return x + x.T


def lyapunov_matrix(p1: cp.Expression, p2: cp.Expression) -> cp.Expression:
    """P = [[P1, P2], [P2, P2]] of V = x' P x (eq. 14)."""
    return cp.bmat([[p1, p2], [p2, p2]])


def lyapunov_times_closed_loop(p1, p2, m1, m2) -> cp.Expression:
    """P A_cl = [[M1, P1 + M2], [M1, P2 + M2]] with M1 = -P2 Kp, M2 = -P2 Kv (proof, eq. 17)."""
    return cp.bmat([[m1, p1 + m2], [m1, p2 + m2]])


def positivity_lmi(p: cp.Expression, margin: float) -> list[cp.Constraint]:
    """(14): P > 0."""
    return [p >> margin * np.eye(p.shape[0])]


def grouped_decay_lmis(derivative: cp.Expression, n_all: cp.Expression | None,
                       groups, vertex_r: list[np.ndarray], margin: float
                       ) -> list[cp.Constraint]:
    """(15) with Remark 2's decay rate: one LMI per group g of |g| pairs,
    |g| (He(P A_cl) + 2 alpha P) + sum_{(i, j) in g} He(N_j R_i) <= -margin |g| I.

    `derivative` stands for He(P A_cl) + 2 alpha P. The margin is scaled by |g| because
    sum_g |g| w_k w_l = 1: then the unreduced condition (18) holds with margin `margin`.
    """
    lmis = []
    eye = np.eye(derivative.shape[0])
    for _, pairs in groups:
        size = len(pairs)
        lhs = size * derivative
        if n_all is not None:
            lhs = lhs + he(n_all @ stacked_restriction(pairs, vertex_r))
        lmis.append(lhs << -margin * size * eye)
    return lmis


def ellipsoid_lmis(p: cp.Expression, initial_errors: np.ndarray,
                   margin: float) -> list[cp.Constraint]:
    """Remark 2: every initial error x0 lies in the invariant ellipsoid {x' P x <= 1}."""
    return [x0 @ p @ x0 <= 1.0 - margin for x0 in initial_errors]


def input_bound_lmis(p: cp.Expression, p2: cp.Expression, m: cp.Expression,
                     rho: cp.Parameter, sigma: cp.Parameter,
                     margin: float) -> list[cp.Constraint]:
    """Remark 2: |u_k| <= u_max on {x' P x <= 1}, with u = P2^{-1} [M1 M2] x.

    The exact condition e_k' P2^-1 M P^-1 M' P2^-1 e_k <= u_max^2 is not jointly convex;
    it follows from the two LMIs  M P^-1 M' <= rho P2  and  e_k' P2^-1 e_k <= sigma  for
    fixed rho sigma = u_max^2 (a line search over sigma picks them).
    """
    n = p2.shape[0]
    lmis = [cp.bmat([[rho * p2, m], [m.T, p]]) >> margin * np.eye(3 * n)]
    for k in range(n):
        ek = np.eye(n)[:, k:k + 1]
        lmis.append(cp.bmat([[cp.reshape(sigma, (1, 1), order="C"), ek.T], [ek, p2]])
                    >> margin * np.eye(n + 1))
    return lmis


# ------------------------------------------------------------------ the problem
def _matrix_variable(name: str, diagonal: bool, symmetric: bool = False,
                     n: int = N_ERROR) -> cp.Expression:
    if diagonal:
        return cp.diag(cp.Variable(n, name=name))
    return cp.Variable((n, n), symmetric=symmetric, name=name)


@dataclass
class Theorem1Problem:
    """The compiled-once LMI problem; `solve(alpha)` re-solves with new parameter values."""

    problem: cp.Problem
    expressions: dict[str, cp.Expression]
    alpha: cp.Parameter
    rho: cp.Parameter | None
    sigma: cp.Parameter | None
    restrictions: Restrictions
    options: Theorem1Options
    n_groups: int
    u_max: float | None = None
    input_scale: float = 1.0  # r^2 in sigma = r^2 * grid value
    fixed_gains: tuple[np.ndarray, np.ndarray] | None = None
    timings: Timings = field(default_factory=Timings)
    solver: str = "CLARABEL"
    _good_sigma: float = 1.0  # grid value of the last feasible input-bound solve

    def compile(self, solver: str) -> None:
        self.solver = solver
        compile_problem(self.problem, solver, self.timings)

    def _solve_once(self, alpha: float) -> Attempt:
        return solve_at(self.problem, self.alpha, alpha, self.solver, self.timings, self._values)

    def solve(self, alpha: float) -> Attempt:
        """Solve at decay rate alpha; with an input bound, search sigma until feasible."""
        if self.rho is None:
            return self._solve_once(alpha)
        last = None
        grid = sorted(self.options.sigma_grid, key=lambda g: abs(np.log(g / self._good_sigma)))
        for g in grid:  # nearest to the last feasible value first
            sigma = g * self.input_scale
            self.sigma.value = sigma
            self.rho.value = self.u_max**2 / sigma
            last = self._solve_once(alpha)
            last.extra = {"sigma": sigma, "rho": float(self.rho.value)}
            if last.values is not None:
                last.values.update(sigma=np.array(sigma), rho=np.array(self.rho.value))
            if last.feasible:
                self._good_sigma = g
                return last
        return last

    def _values(self) -> dict[str, np.ndarray]:
        v = {k: np.asarray(e.value, dtype=float) for k, e in self.expressions.items()
             if k != "N"}
        for k in ("P1", "P2"):
            v[k] = 0.5 * (v[k] + v[k].T)
        if self.fixed_gains is not None:
            v["Kp"], v["Kv"] = (np.array(g, dtype=float) for g in self.fixed_gains)
        else:
            v["Kp"] = -np.linalg.solve(v["P2"], v["M1"])
            v["Kv"] = -np.linalg.solve(v["P2"], v["M2"])
        m = self.restrictions.m
        if "N" in self.expressions:
            n_all = np.asarray(self.expressions["N"].value, dtype=float)
            v["N"] = np.stack([n_all[:, j * m:(j + 1) * m]
                               for j in range(self.restrictions.n_vertices)])
        else:
            v["N"] = np.zeros((self.restrictions.n_vertices, 2 * error_size(self.restrictions),
                               self.restrictions.m))
        return v


def build_theorem1(restrictions: Restrictions, options: Theorem1Options, *,
                   fixed_gains: tuple[np.ndarray, np.ndarray] | None = None,
                   u_max: float | None = None,
                   initial_errors: np.ndarray | None = None) -> Theorem1Problem:
    """Theorem 1's LMIs on the given restrictions.

    fixed_gains: certify these (Kp, Kv) (M1 = -P2 Kp, M2 = -P2 Kv) instead of designing.
    u_max with initial_errors: Remark 2's input bound on an invariant ellipsoid containing
    the initial errors; otherwise the (homogeneous) LMIs are normalised by P >= I.
    """
    start = time.perf_counter()
    n = error_size(restrictions)
    p1 = cp.Variable((n, n), symmetric=True, name="P1")
    p2 = _matrix_variable("P2", options.diagonal, symmetric=True, n=n)
    if fixed_gains is None:
        m1 = _matrix_variable("M1", options.diagonal, n=n)
        m2 = _matrix_variable("M2", options.diagonal, n=n)
    else:
        kp, kv = (np.asarray(g, dtype=float) for g in fixed_gains)
        m1, m2 = -p2 @ kp, -p2 @ kv
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    p = lyapunov_matrix(p1, p2)
    use_n = options.finsler and restrictions.m > 0
    n_all = (cp.Variable((2 * n, restrictions.m * restrictions.n_vertices), name="N")
             if use_n else None)
    # He(P A_cl) + 2 alpha P as one symmetric variable: cvxpy canonicalises it once instead
    # of once in each of the 3^p grouped LMIs (compile time / 3).
    derivative = cp.Variable((2 * n, 2 * n), symmetric=True, name="L")
    groups = weight_product_groups(restrictions.p)
    if n_all is None:
        # N = 0 (Remark 1): the 3^p grouped LMIs are one LMI scaled by |g|; pose it once, since
        # identical copies only make the solver's problem degenerate
        groups = [((), [(0, 0)])]
    constraints = [derivative == he(lyapunov_times_closed_loop(p1, p2, m1, m2)) + 2 * alpha * p]
    constraints += positivity_lmi(p, options.margin)
    constraints += grouped_decay_lmis(derivative, n_all, groups,
                                      restrictions.vertex_matrices(), options.margin)
    rho = sigma = None
    scale = 1.0
    if u_max is not None:
        if initial_errors is None or len(initial_errors) == 0:
            raise ValueError("an input bound needs the initial-error set")
        rho = cp.Parameter(pos=True, name="rho", value=1.0)
        sigma = cp.Parameter(pos=True, name="sigma", value=1.0)
        constraints += ellipsoid_lmis(p, initial_errors, options.margin)
        constraints += input_bound_lmis(p, p2, cp.hstack([m1, m2]), rho, sigma, options.margin)
        scale = float(np.max(np.sum(np.asarray(initial_errors) ** 2, axis=1)))
    else:
        constraints.append(p >> np.eye(2 * n))  # normalisation: the LMIs are homogeneous
    objective = 0
    if fixed_gains is None:
        objective = cp.sigma_max(cp.hstack([m1, m2]))  # smallest gains for the specification
    if n_all is not None:
        objective = objective + options.n_weight * cp.norm(n_all, "fro")
    problem = cp.Problem(cp.Minimize(objective), constraints)
    expressions = {"P1": p1, "P2": p2, "M1": m1, "M2": m2}
    if n_all is not None:
        expressions["N"] = n_all
    result = Theorem1Problem(problem, expressions, alpha, rho, sigma, restrictions, options,
                             len(groups), u_max, scale, fixed_gains)
    result.timings.build += time.perf_counter() - start
    return result
