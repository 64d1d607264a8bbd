"""Plain Python entry point of the design stage: `design(config) -> DesignResult`.

One run: restrictions and bounds (Theorem 1), the LMI problem (built and compiled once),
one solve or a bisection on the decay rate (re-solves with new parameter values), then the
independent verification. A certificate that fails verification raises `DesignRejected`; an
infeasible specification raises `InfeasibleSpecification` with the best value that a fresh
run verifies.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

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
from .solving import Attempt, Timings, bisect_decay, ceil_significant, floor_significant
from .theorem1 import Theorem1Options, build_theorem1
from .verify import (
    Verification,
    closed_loop,
    ellipsoid_peak_input,
    lyapunov_matrix,
    verify_lyapunov,
    verify_theorem1,
)
from .vertex_runs import VertexRunner

DECAY_LIMIT = 1e3  # bisection stops here: "at least this" (only unsound certificates get there)
U_SEARCH_LIMIT = 1e6  # largest input bound tried when diagnosing an infeasible u_max


@dataclass
class DesignResult:
    """A verified design (or gain check) and everything the record reports."""

    config: DesignConfig
    mode: str  # "design", "check" (given gains) or "certificate" (a given certificate)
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
    robust: dict | None = None  # --method robust: box, polytope, bound, measured worst case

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


def _largest_verified(config: DesignConfig, problem, restrictions: Restrictions | None,
                      initial_errors: np.ndarray, hi: float
                      ) -> tuple[Attempt | None, Verification | None, float]:
    """Largest decay rate whose certificate passes the independent verification.

    Bisects on the solver's feasibility first (the common case: its largest rate verifies);
    if that rate's certificate is rejected, bisects again below it on "solves and verifies",
    so a rate the solver accepts but the verification refuses (an unsound Finsler
    certificate, a rate beyond the solver's accuracy) is never the answer. Returns (attempt,
    its verification, smallest rate found to fail); (None, None, 0) if none verifies, the
    verification being then that of the solver's largest rate, if it had one."""
    checked: dict[float, Verification] = {}

    def verified_at(alpha: float) -> Attempt:
        attempt = problem.solve(alpha)
        if attempt.feasible:
            checked[alpha] = _verify(config, attempt, restrictions, initial_errors,
                                     problem.timings)
            if not checked[alpha].passed:
                return Attempt(alpha, "optimal, but rejected by the verification")
        return attempt

    best, failed = bisect_decay(problem.solve, hi=hi, limit=DECAY_LIMIT)
    if best is None:
        return None, None, 0.0
    verification = _verify(config, best, restrictions, initial_errors, problem.timings)
    if verification.passed:
        return best, verification, failed
    lower, failed = bisect_decay(verified_at, hi=best.alpha, limit=best.alpha)
    if lower is None:
        return None, verification, 0.0
    return lower, checked[lower.alpha], failed


def _confirmed(config: DesignConfig, candidates) -> float | None:
    """The first candidate specification for which a fresh `fivebar design` run (exactly
    what the user runs next) passes the verification; candidates: (value, config) pairs."""
    for value, trial in candidates:
        try:
            _design(trial, diagnose=False)
        except DesignError:
            continue
        return value
    return None


def _suggested_decay_rate(config: DesignConfig, best: float) -> float | None:
    """A decay rate to suggest: best rounded down to 6 digits (it prints exactly), then
    lower ones, each confirmed by a fresh run."""
    values = dict.fromkeys(floor_significant(best * f) for f in (1.0, 0.999, 0.99, 0.9))
    return _confirmed(config, ((a, replace(config, decay_rate=a)) for a in values if a > 0))


def _best_input_bound(config: DesignConfig, problem, alpha: float,
                      initial_errors: np.ndarray) -> float | None:
    """Smallest input bound at decay rate alpha that a fresh run certifies and verifies
    (for the infeasibility message), to 1 %."""
    if config.method == "lyapunov":
        free = build_lyapunov(LyapunovOptions(config.diagonal, config.margin), initial_errors)
        free.compile(config.solver)
        attempt = free.solve(alpha)
        if not attempt.feasible:
            return None
        found = float(attempt.values["input_bound"])
    else:
        saved, u, found = problem.u_max, config.max_input, None
        try:  # theorem1: the input bound enters through rho = u_max^2 / sigma, no recompile
            while u < U_SEARCH_LIMIT:
                u *= 2.0
                problem.u_max = u
                if problem.solve(alpha).feasible:
                    found = u
                    break
            if found is None:
                return None
            lo = found / 2.0
            while found - lo > 1e-2 * found:  # a diagnosis: 1 % is enough
                mid = 0.5 * (lo + found)
                problem.u_max = mid
                if problem.solve(alpha).feasible:
                    found = mid
                else:
                    lo = mid
        finally:
            problem.u_max = saved
    values = dict.fromkeys(ceil_significant(found * f) for f in (1.0, 1.001, 1.01, 1.1))
    return _confirmed(config, ((u, replace(config, max_input=u)) for u in values))


def _infeasible(config: DesignConfig, problem, attempt: Attempt, restrictions,
                initial_errors: np.ndarray) -> InfeasibleSpecification:
    """Name the failed specification and its best value that passes the verification."""
    alpha = config.decay_rate
    method = _method_text(config)
    best, _, _ = _largest_verified(config, problem, restrictions, initial_errors,
                                   hi=max(alpha, 1e-3))
    suggestion = None if best is None else _suggested_decay_rate(config, best.alpha)
    if suggestion is not None:
        spec = "--decay-rate" + (f" (with --max-input {config.max_input:g})"
                                 if config.max_input is not None else "")
        return InfeasibleSpecification(
            spec, alpha, suggestion,
            f"{method}; solver status at the request: {attempt.status}")
    if config.max_input is not None:
        best_u = _best_input_bound(config, problem, alpha, initial_errors)
        return InfeasibleSpecification(
            f"--max-input (at --decay-rate {alpha:g})", config.max_input, best_u,
            f"{method}; no decay rate is certifiable within this input bound",
            best_is="smallest")
    return InfeasibleSpecification(
        "--decay-rate", alpha, None,
        f"{method}: " + ("no decay rate, not even 0, has a certificate that passes the "
                         "verification" if best is None else
                         f"the largest verified rate {best.alpha:.6g} and the values below "
                         "it tried failed a fresh run's verification"))


# ------------------------------------------------------------------------ the entry point
def design(config: DesignConfig, vertex_runner: VertexRunner | None = None) -> DesignResult:
    """Design (or check) gains as `config` asks; the result has passed verification.
    vertex_runner: the co-simulation at the vertices that --method robust ends with
    (cosim.pipeline.robust_vertices.vertex_runner; the command line passes it); needed only
    when config.cosimulate asks for it."""
    return _design(config, diagnose=True, vertex_runner=vertex_runner)


def _design(config: DesignConfig, diagnose: bool,
            vertex_runner: VertexRunner | None = None) -> DesignResult:
    if config.method == "robust":
        from .robust_design import robust_design

        return robust_design(config, vertex_runner)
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
        # the largest rate that passes the verification, not the solver's largest
        attempt, verification, failed = _largest_verified(config, problem, restrictions,
                                                          initial_errors, hi=1.0)
        if attempt is None and verification is None:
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
        if attempt is None:  # no rate verifies: report the solver's largest one's failure
            attempt = problem.solve(0.0)
            if attempt.feasible:
                verification = _verify(config, attempt, restrictions, initial_errors, timings)
        else:
            bracket = (attempt.alpha, failed)
    else:
        attempt = problem.solve(config.decay_rate)
        if not attempt.feasible:
            if not diagnose:
                raise InfeasibleSpecification("--decay-rate", config.decay_rate, None,
                                              "not diagnosed")
            raise _infeasible(config, problem, attempt, restrictions, initial_errors)
        verification = _verify(config, attempt, restrictions, initial_errors, timings)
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
        searched = checking or config.max_decay  # the bisection found no verified rate
        raise DesignRejected(
            "design rejected by the independent verification"
            + (" at every decay rate tried, down to 0" if searched else "")
            + f" ({config.method}, alpha = {attempt.alpha:.6g}): {verification.explanation()}",
            result)
    return result


def _lyapunov_matrix(values: dict[str, np.ndarray]) -> np.ndarray:
    if "P" in values:
        return values["P"]
    if "Q" in values:
        return np.linalg.inv(values["Q"])
    return lyapunov_matrix(values)


def _verify(config: DesignConfig, attempt: Attempt, restrictions: Restrictions | None,
            initial_errors: np.ndarray, timings: Timings) -> Verification:
    start = time.perf_counter()
    try:
        return _verify_once(config, attempt, restrictions, initial_errors)
    finally:
        timings.verify += time.perf_counter() - start


def _verify_once(config: DesignConfig, attempt: Attempt, restrictions: Restrictions | None,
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
