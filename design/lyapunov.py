"""The sound alternative: state-feedback synthesis for e'' = u with a full Lyapunov matrix.

x = [e; e'], x' = A x + B u, A = [[0, I], [0, 0]], B = [0; I], u = K x = -[Kp Kv] x.
With Q = P^{-1} > 0 and Y = K Q (the standard change of variables, Boyd et al. 1994, 7.2):
  decay rate alpha:  He(A Q + B Y) + 2 alpha Q < 0        (V = x' Q^-1 x, V' <= -2 alpha V)
  x0 in the invariant ellipsoid {x' Q^-1 x <= 1}:  [[1, x0'], [x0, Q]] >= 0
  |u_k| <= sqrt(gamma) on that ellipsoid:  [[gamma, e_k' Y], [Y' e_k, Q]] >= 0
and the design minimises gamma (the peak input it certifies), with gamma <= u_max^2 when an
input bound is asked. Unlike Theorem 1's P = [[P1, P2], [P2, P2]], a full P has no cap on
the decay rate. Gain check: with K fixed, find P >= I with He(P A_cl) + 2 alpha P < 0.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from .solving import Attempt, Timings, compile_problem, solve_at
from .verify import A_OPEN, B_IN, closed_loop, error_system_matrices


def cross_joint(n: int) -> list[tuple[int, int]]:
    """Entries (upper triangle) of Q coupling joint i (e_i, e_i') with joint j (e_j, e_j'),
    i < j: zero for diagonal gains."""
    out = []
    for i in range(n):
        for j in range(i + 1, n):
            out += [(i, j), (i, n + j), (j, n + i), (n + i, n + j)]
    return out


def cross_joint_gain(n: int) -> list[tuple[int, int]]:
    """Entries of Y = K Q (n x 2n) coupling actuator r with joint c != r."""
    return [(r, k) for r in range(n) for c in range(n) if c != r for k in (c, n + c)]


CROSS_JOINT = cross_joint(2)  # the five-bar's: [(0, 1), (0, 3), (1, 2), (2, 3)]


@dataclass(frozen=True)
class LyapunovOptions:
    diagonal: bool = False  # decoupled Q and Y: diagonal Kp, Kv
    margin: float = 1e-6  # strict LMIs as <= -margin I


def he(x: cp.Expression) -> cp.Expression:
    return x + x.T


def decay_lmi(q: cp.Expression, y: cp.Expression, alpha: cp.Parameter,
              margin: float, a: np.ndarray = A_OPEN, b: np.ndarray = B_IN
              ) -> list[cp.Constraint]:
    """He(A Q + B Y) + 2 alpha Q < 0 (A, B: the error system's, or another's, e.g. the
    integral-augmented one of design/robust.py)."""
    return [he(a @ q + b @ y) + 2 * alpha * q << -margin * np.eye(a.shape[0])]


def ellipsoid_lmis(q: cp.Expression, initial_errors: np.ndarray,
                   margin: float) -> list[cp.Constraint]:
    """x0' Q^-1 x0 < 1 for every initial error (Schur complement)."""
    n = q.shape[0] + 1
    return [cp.bmat([[np.ones((1, 1)), x0[None, :]], [x0[:, None], q]]) >> margin * np.eye(n)
            for x0 in initial_errors]


def input_lmis(q: cp.Expression, y: cp.Expression, gamma: cp.Expression,
               margin: float) -> list[cp.Constraint]:
    """|u_k|^2 = |e_k' Y Q^-1 x|^2 < gamma on {x' Q^-1 x <= 1}."""
    g = cp.reshape(gamma, (1, 1), order="C")
    n = q.shape[0] + 1
    return [cp.bmat([[g, y[k:k + 1, :]], [y[k:k + 1, :].T, q]]) >> margin * np.eye(n)
            for k in range(y.shape[0])]


@dataclass
class LyapunovProblem:
    problem: cp.Problem
    expressions: dict[str, cp.Expression]
    alpha: cp.Parameter
    fixed_gains: tuple[np.ndarray, np.ndarray] | None = None
    timings: Timings = field(default_factory=Timings)
    solver: str = "CLARABEL"
    n_lmis: int = 0
    diagonal: bool = False

    def compile(self, solver: str) -> None:
        self.solver = solver
        compile_problem(self.problem, solver, self.timings)

    def solve(self, alpha: float) -> Attempt:
        return solve_at(self.problem, self.alpha, alpha, self.solver, self.timings, self._values)

    def _values(self) -> dict[str, np.ndarray]:
        v = {k: np.asarray(e.value, dtype=float) for k, e in self.expressions.items()}
        if self.fixed_gains is not None:
            v["Kp"], v["Kv"] = (np.array(g, dtype=float) for g in self.fixed_gains)
            v["P"] = 0.5 * (v["P"] + v["P"].T)
            return v
        v["Q"] = 0.5 * (v["Q"] + v["Q"].T)
        k = np.linalg.solve(v["Q"], v["Y"].T).T  # K = Y Q^-1 (Q symmetric)
        n = k.shape[0]
        v["Kp"], v["Kv"] = -k[:, :n], -k[:, n:]
        if self.diagonal:  # zero up to round-off by the structure of Q and Y: make it exact
            v["Kp"], v["Kv"] = np.diag(np.diag(v["Kp"])), np.diag(np.diag(v["Kv"]))
        v["input_bound"] = np.sqrt(max(float(v["gamma"]), 0.0))
        return v


def build_lyapunov(options: LyapunovOptions, initial_errors: np.ndarray,
                   u_max: float | None = None) -> LyapunovProblem:
    """Synthesis: minimise the certified peak input for decay rate alpha (a Parameter).

    The number of actuated joints n is that of the initial errors' rows [e; e'] (2n
    entries each): 2 for the five-bar, len(model.actuated) for a robot file."""
    start = time.perf_counter()
    initial_errors = np.atleast_2d(np.asarray(initial_errors, dtype=float))
    if initial_errors.shape[1] % 2:
        raise ValueError(f"initial errors have {initial_errors.shape[1]} entries per row; "
                         "give [e; e'] with 2 n entries (n actuated joints)")
    n = initial_errors.shape[1] // 2
    a_open, b_in = (A_OPEN, B_IN) if n == 2 else error_system_matrices(n)
    q = cp.Variable((2 * n, 2 * n), symmetric=True, name="Q")
    y = cp.Variable((n, 2 * n), name="Y")
    gamma = cp.Variable(nonneg=True, name="gamma")
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    constraints = [q >> options.margin * np.eye(2 * n)]
    constraints += decay_lmi(q, y, alpha, options.margin, a_open, b_in)
    constraints += ellipsoid_lmis(q, initial_errors, options.margin)
    constraints += input_lmis(q, y, gamma, options.margin)
    if u_max is not None:
        constraints.append(gamma <= u_max**2)
    if options.diagonal:  # the joints decoupled in Q and in Y = K Q
        constraints += [q[i, j] == 0 for i, j in cross_joint(n)]
        constraints += [y[r, k] == 0 for r, k in cross_joint_gain(n)]
    problem = cp.Problem(cp.Minimize(gamma), constraints)
    result = LyapunovProblem(problem, {"Q": q, "Y": y, "gamma": gamma}, alpha,
                             n_lmis=2 + len(initial_errors) + n, diagonal=options.diagonal)
    result.timings.build += time.perf_counter() - start
    return result


def build_lyapunov_check(kp: np.ndarray, kv: np.ndarray,
                         options: LyapunovOptions) -> LyapunovProblem:
    """Gain check: is there P >= I with He(P A_cl) + 2 alpha P < 0 for these gains?"""
    start = time.perf_counter()
    a_cl = closed_loop(np.asarray(kp, dtype=float), np.asarray(kv, dtype=float))
    eye = np.eye(a_cl.shape[0])  # 2 n
    p = cp.Variable(a_cl.shape, symmetric=True, name="P")
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    constraints = [p >> eye, he(p @ a_cl) + 2 * alpha * p << -options.margin * eye]
    problem = cp.Problem(cp.Minimize(0), constraints)
    result = LyapunovProblem(problem, {"P": p}, alpha, fixed_gains=(kp, kv), n_lmis=2)
    result.timings.build += time.perf_counter() - start
    return result
