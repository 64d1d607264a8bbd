"""Solver plumbing shared by the methods: timed compile and solve, statuses, bisection.

cvxpy compiles a problem once per solver (`get_problem_data` caches the parametrised program);
the problems here are DPP (decay rate and input-bound constants are `cp.Parameter`s), so
changing a parameter and solving again skips the compilation.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

OPTIMAL = "optimal"  # the only status accepted; "optimal_inaccurate" is a failure

SOLVER_OPTIONS: dict[str, dict] = {
    "CLARABEL": {},
    "SCS": {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 100_000},
}


@dataclass
class Timings:
    """Wall-clock seconds, split as the issue asks: build, compile, solve, verify."""

    build: float = 0.0  # restrictions, bounds and cvxpy expressions
    compile: float = 0.0  # cvxpy canonicalisation to the solver's format (once)
    solve: float = 0.0  # all solve() calls: parameter update, solver, unpacking
    solver: float = 0.0  # of which inside the solver, as it reports
    verify: float = 0.0  # independent numpy verification
    n_solves: int = 0

    def as_dict(self) -> dict[str, float]:
        return {"build_s": self.build, "compile_s": self.compile, "solve_s": self.solve,
                "solver_s": self.solver, "verify_s": self.verify, "n_solves": self.n_solves,
                "total_s": self.build + self.compile + self.solve + self.verify}


@dataclass
class Attempt:
    """One solve at a decay rate: status, and the variable values when optimal."""

    alpha: float
    status: str
    values: dict[str, np.ndarray] | None = None
    solve_time: float = 0.0
    solver_time: float = 0.0
    iterations: int = 0
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.status == OPTIMAL and self.values is not None


def compile_problem(problem: cp.Problem, solver: str, timings: Timings) -> None:
    start = time.perf_counter()
    problem.get_problem_data(solver)
    timings.compile += time.perf_counter() - start


def solve_problem(problem: cp.Problem, solver: str, timings: Timings) -> tuple[str, float, int]:
    """Solve; returns (status, solver seconds, iterations). A solver error is a status."""
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():  # the status says it; cvxpy would also warn
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, **SOLVER_OPTIONS[solver])
        status = str(problem.status)
    except cp.error.SolverError as exc:
        status = f"solver_error: {exc}"
    timings.solve += time.perf_counter() - start
    timings.n_solves += 1
    stats = problem.solver_stats
    solver_time = float(stats.solve_time or 0.0) if stats is not None else 0.0
    iterations = int(stats.num_iters or 0) if stats is not None else 0
    timings.solver += solver_time
    return status, solver_time, iterations


def solve_at(problem: cp.Problem, alpha_parameter: cp.Parameter, alpha: float, solver: str,
             timings: Timings, values: Callable[[], dict[str, np.ndarray]]) -> Attempt:
    """Solve a compiled problem at decay rate alpha; `values()` reads an optimal solution."""
    alpha_parameter.value = alpha
    status, solver_time, iters = solve_problem(problem, solver, timings)
    found = values() if status == OPTIMAL else None
    return Attempt(alpha, status, found, solver_time=solver_time, iterations=iters)


def bisect_decay(attempt_at: Callable[[float], Attempt], hi: float = 1.0,
                 rel_tol: float = 1e-3, limit: float = 1e3) -> tuple[Attempt | None, float]:
    """Largest alpha in [0, limit] with a feasible attempt, to relative tolerance rel_tol.

    Returns (best feasible attempt or None if alpha = 0 is infeasible, smallest alpha found
    infeasible, inf if none up to `limit`). Feasibility is assumed monotone in alpha, which
    holds for V' <= -2 alpha V (a certificate for alpha is one for every smaller alpha).
    """
    best = attempt_at(0.0)
    if not best.feasible:
        return None, 0.0
    lo = 0.0
    while True:  # bracket: grow hi until infeasible
        trial = attempt_at(hi)
        if not trial.feasible:
            break
        best, lo = trial, hi
        if hi >= limit:
            return best, math.inf
        hi = min(2.0 * hi, limit)
    while hi - lo > rel_tol * max(lo, 1e-2):
        mid = 0.5 * (lo + hi)
        trial = attempt_at(mid)
        if trial.feasible:
            best, lo = trial, mid
        else:
            hi = mid
    return best, hi


def floor_significant(x: float, digits: int = 6) -> float:
    """x rounded down to `digits` significant digits: a value that prints exactly with
    '{:.6g}' and does not exceed x (a suggested decay rate must not be above the proven)."""
    if x <= 0.0 or not math.isfinite(x):
        return x
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(x)))
    return math.floor(x * scale) / scale


def ceil_significant(x: float, digits: int = 6) -> float:
    """x rounded up to `digits` significant digits (a suggested bound must not be below)."""
    if x <= 0.0 or not math.isfinite(x):
        return x
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(x)))
    return math.ceil(x * scale) / scale
