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
from .verify import A_OPEN, B_IN, closed_loop

I4 = np.eye(4)
# entries of Q coupling joint 1 (e1, e1') with joint 2 (e2, e2'): zero for diagonal gains
CROSS_JOINT = [(0, 1), (0, 3), (1, 2), (2, 3)]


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
            for k in range(2)]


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
        v["Kp"], v["Kv"] = -k[:, :2], -k[:, 2:]
        if self.diagonal:  # zero up to round-off by the structure of Q and Y: make it exact
            v["Kp"], v["Kv"] = np.diag(np.diag(v["Kp"])), np.diag(np.diag(v["Kv"]))
        v["input_bound"] = np.sqrt(max(float(v["gamma"]), 0.0))
        return v


def build_lyapunov(options: LyapunovOptions, initial_errors: np.ndarray,
                   u_max: float | None = None) -> LyapunovProblem:
    """Synthesis: minimise the certified peak input for decay rate alpha (a Parameter)."""
    start = time.perf_counter()
    q = cp.Variable((4, 4), symmetric=True, name="Q")
    y = cp.Variable((2, 4), name="Y")
    gamma = cp.Variable(nonneg=True, name="gamma")
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    constraints = [q >> options.margin * I4]
    constraints += decay_lmi(q, y, alpha, options.margin)
    constraints += ellipsoid_lmis(q, np.asarray(initial_errors, dtype=float), options.margin)
    constraints += input_lmis(q, y, gamma, options.margin)
    if u_max is not None:
        constraints.append(gamma <= u_max**2)
    if options.diagonal:  # joint 1 and joint 2 decoupled in Q and in Y = K Q
        constraints += [q[i, j] == 0 for i, j in CROSS_JOINT]
        constraints += [y[0, 1] == 0, y[0, 3] == 0, y[1, 0] == 0, y[1, 2] == 0]
    problem = cp.Problem(cp.Minimize(gamma), constraints)
    result = LyapunovProblem(problem, {"Q": q, "Y": y, "gamma": gamma}, alpha,
                             n_lmis=2 + len(initial_errors) + 2, diagonal=options.diagonal)
    result.timings.build += time.perf_counter() - start
    return result


def build_lyapunov_check(kp: np.ndarray, kv: np.ndarray,
                         options: LyapunovOptions) -> LyapunovProblem:
    """Gain check: is there P >= I with He(P A_cl) + 2 alpha P < 0 for these gains?"""
    start = time.perf_counter()
    p = cp.Variable((4, 4), symmetric=True, name="P")
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    a_cl = closed_loop(np.asarray(kp, dtype=float), np.asarray(kv, dtype=float))
    constraints = [p >> I4, he(p @ a_cl) + 2 * alpha * p << -options.margin * I4]
    problem = cp.Problem(cp.Minimize(0), constraints)
    result = LyapunovProblem(problem, {"P": p}, alpha, fixed_gains=(kp, kv), n_lmis=2)
    result.timings.build += time.perf_counter() - start
    return result
