"""Plain Python entry point of the design stage: `design(config) -> DesignResult`.

One run: restrictions and bounds (Theorem 1), the LMI problem (built and compiled once),
one solve or a bisection on the decay rate (re-solves with new parameter values), then the
independent verification. A certificate that fails verification raises `DesignRejected`; an
infeasible specification raises `InfeasibleSpecification` with the best feasible value.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .config import DesignConfig, default_initial_errors
from .errors import (
    DesignError,
    DesignRejected,
    InfeasibleSpecification,
    NotCertified,
    SpecificationError,
)
from .lyapunov import LyapunovOptions, build_lyapunov, build_lyapunov_check
from .restrictions import Restrictions, check_box_covers, five_bar_restrictions
from .solving import Attempt, Timings, bisect_decay
from .theorem1 import Theorem1Options, build_theorem1
from .verify import (
    Verification,
    closed_loop,
    ellipsoid_peak_input,
    verify_lyapunov,
    verify_theorem1,
)

DECAY_LIMIT = 1e3  # bisection stops here: "at least this" (only unsound certificates get there)
U_SEARCH_LIMIT = 1e6  # largest input bound tried when diagnosing an infeasible u_max


@dataclass
class DesignResult:
    """A verified design (or gain check) and everything the record reports."""

    config: DesignConfig
    mode: str  # "design" or "check"
    Kp: np.ndarray
    Kv: np.ndarray
    decay_rate: float  # certified alpha
    decay_bracket: tuple[float, float] | None  # (feasible, infeasible) alpha after bisection
    attempt: Attempt
    verification: Verification
    timings: Timings
    restrictions: Restrictions | None
    n_vertices: int
    n_lmis: int
    initial_errors: np.ndarray
    input_bound: float | None  # certified max |u_k| on the invariant ellipsoid, if asked

    @property
    def values(self) -> dict[str, np.ndarray]:
        return self.attempt.values or {}

    @property
    def record(self) -> dict:
        from .record import design_record

        return design_record(self)


# ------------------------------------------------------------------------ problem set-up
def _build(config: DesignConfig, initial_errors: np.ndarray, timings: Timings):
    """The method's problem object (exposes compile, solve(alpha), timings) and restrictions."""
    gains = None
    if config.check_gains is not None:
        gains = tuple(np.asarray(g, dtype=float) for g in config.check_gains)
    if config.method == "lyapunov":
        options = LyapunovOptions(diagonal=config.diagonal, margin=config.margin)
        if gains is not None:
            return build_lyapunov_check(*gains, options), None
        return build_lyapunov(options, initial_errors, config.max_input), None
    start = time.perf_counter()
    check_box_covers(config.box, config.params, config.reference, config.initial_active)
    restrictions = five_bar_restrictions(config.restrictions, config.params, config.box,
                                         config.term_bounds)
    timings.build += time.perf_counter() - start
    options = Theorem1Options(finsler=config.finsler, diagonal=config.diagonal,
                              margin=config.margin)
    problem = build_theorem1(restrictions, options, fixed_gains=gains,
                             u_max=None if gains is not None else config.max_input,
                             initial_errors=initial_errors)
    return problem, restrictions


def _counts(problem, restrictions: Restrictions | None) -> tuple[int, int]:
    if restrictions is None:
        return 1, problem.n_lmis
    return restrictions.n_vertices, problem.n_groups


# ------------------------------------------------------------------------ diagnosis
def _method_text(config: DesignConfig) -> str:
    if config.method != "theorem1":
        return config.method
    return (f"theorem1 (restrictions '{config.restrictions}', "
            f"{'Finsler' if config.finsler else 'N = 0'})")


def _best_input_bound(config: DesignConfig, problem, alpha: float,
                      initial_errors: np.ndarray) -> float | None:
    """Smallest certifiable u_max at decay rate alpha (for the infeasibility message)."""
    if config.method == "lyapunov":
        free = build_lyapunov(LyapunovOptions(config.diagonal, config.margin), initial_errors)
        free.compile(config.solver)
        attempt = free.solve(alpha)
        return float(attempt.values["input_bound"]) if attempt.feasible else None
    saved, u, feasible_u = problem.u_max, config.max_input, None
    try:  # theorem1: the input bound enters through rho = u_max^2 / sigma, no recompile
        while u < U_SEARCH_LIMIT:
            u *= 2.0
            problem.u_max = u
            if problem.solve(alpha).feasible:
                feasible_u = u
                break
        if feasible_u is None:
            return None
        lo = feasible_u / 2.0
        while feasible_u - lo > 1e-2 * feasible_u:  # a diagnosis: 1 % is enough
            mid = 0.5 * (lo + feasible_u)
            problem.u_max = mid
            if problem.solve(alpha).feasible:
                feasible_u = mid
            else:
                lo = mid
        return feasible_u
    finally:
        problem.u_max = saved


def _infeasible(config: DesignConfig, problem, attempt: Attempt,
                initial_errors: np.ndarray) -> InfeasibleSpecification:
    """Name the failed specification and its best feasible value."""
    alpha = config.decay_rate
    method = _method_text(config)
    best, _ = bisect_decay(problem.solve, hi=max(alpha, 1e-3), limit=DECAY_LIMIT)
    if best is not None:
        spec = "--decay-rate" + (f" (with --max-input {config.max_input:g})"
                                 if config.max_input is not None else "")
        return InfeasibleSpecification(
            spec, alpha, best.alpha,
            f"{method}; solver status at the request: {attempt.status}")
    if config.max_input is not None:
        best_u = _best_input_bound(config, problem, alpha, initial_errors)
        return InfeasibleSpecification(
            f"--max-input (at --decay-rate {alpha:g})", config.max_input, best_u,
            f"{method}; no decay rate is certifiable within this input bound")
    return InfeasibleSpecification("--decay-rate", alpha, None,
                                   f"{method}: the LMIs are infeasible even at alpha = 0")


# ------------------------------------------------------------------------ the entry point
def design(config: DesignConfig) -> DesignResult:
    """Design (or check) gains as `config` asks; the result has passed verification."""
    timings = Timings()
    initial_errors = default_initial_errors(config)
    checking = config.check_gains is not None
    if (config.method == "lyapunov" and config.max_decay and not checking
            and config.max_input is None):
        raise SpecificationError(
            "lyapunov --max-decay needs --max-input: without an input bound every decay rate "
            "is certifiable (the gains grow without limit)")
    problem, restrictions = _build(config, initial_errors, timings)
    timings.build += problem.timings.build  # one Timings for the whole run
    problem.timings = timings
    problem.compile(config.solver)

    bracket = None
    if checking or config.max_decay:
        best, infeasible_alpha = bisect_decay(problem.solve, hi=1.0, limit=DECAY_LIMIT)
        if best is None:
            status = problem.solve(0.0).status
            if checking:
                kp, kv = (np.asarray(g, dtype=float) for g in config.check_gains)
                worst = float(np.max(np.linalg.eigvals(closed_loop(kp, kv)).real))
                raise NotCertified(
                    f"the given gains have no {_method_text(config)} certificate, even at "
                    f"decay rate 0 (solver status {status}); their closed-loop max Re "
                    f"eigenvalue is {worst:.6g}")
            raise InfeasibleSpecification(
                "--max-decay", 0.0, None,
                f"{_method_text(config)}: infeasible even at alpha = 0 (status {status})")
        attempt, bracket = best, (best.alpha, infeasible_alpha)
    else:
        attempt = problem.solve(config.decay_rate)
        if not attempt.feasible:
            raise _infeasible(config, problem, attempt, initial_errors)

    start = time.perf_counter()
    verification = _verify(config, attempt, restrictions, initial_errors)
    timings.verify += time.perf_counter() - start
    values = attempt.values
    input_bound = None
    if config.max_input is not None and not checking:
        p = _lyapunov_matrix(values)
        input_bound = ellipsoid_peak_input(values["Kp"], values["Kv"], p, initial_errors)
    n_vertices, n_lmis = _counts(problem, restrictions)
    result = DesignResult(config, "check" if checking else "design", values["Kp"],
                          values["Kv"], attempt.alpha, bracket, attempt, verification,
                          timings, restrictions, n_vertices, n_lmis, initial_errors,
                          input_bound)
    if not verification.passed:
        raise DesignRejected(
            f"design rejected by the independent verification ({config.method}, alpha = "
            f"{attempt.alpha:.6g}): {verification.explanation()}", result)
    return result


def _lyapunov_matrix(values: dict[str, np.ndarray]) -> np.ndarray:
    if "P" in values:
        return values["P"]
    if "Q" in values:
        return np.linalg.inv(values["Q"])
    p1, p2 = values["P1"], values["P2"]
    return np.block([[p1, p2], [p2, p2]])


def _verify(config: DesignConfig, attempt: Attempt, restrictions: Restrictions | None,
            initial_errors: np.ndarray) -> Verification:
    alpha = attempt.alpha
    u_max = None if config.check_gains is not None else config.max_input
    if config.method == "theorem1":
        return verify_theorem1(attempt.values, restrictions, alpha, attempt.status,
                               config.margin, config.finsler and restrictions.m > 0,
                               initial_errors, u_max)
    return verify_lyapunov(attempt.values, alpha, attempt.status, config.margin,
                           initial_errors, u_max)


def proven_decay_text(result: DesignResult) -> str:
    """'alpha = 0.97' or 'alpha >= 1000 (search limit)'."""
    if result.decay_bracket and math.isinf(result.decay_bracket[1]):
        return f"alpha >= {result.decay_rate:g} (search limit)"
    return f"alpha = {result.decay_rate:.6g}"


__all__ = ["DesignConfig", "DesignError", "DesignResult", "design"]
