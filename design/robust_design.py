"""`--method robust` (and `--check-gains ... --uncertainty ...`) as one run: the boxes and
the polytope, the LMIs and their search, the numpy verification, then the co-simulation at
every vertex of the parameter box. Without --max-input the input bound is chosen from the
torque limit (robust_search.py). Returns a DesignResult like the other methods."""

from __future__ import annotations

import time

import numpy as np

from .config import DEFAULT_MAX_TORQUE, DesignConfig, default_initial_errors
from .errors import DesignRejected, InfeasibleSpecification, NotCertified, SpecificationError
from .robust import (
    DEFAULT_MAX_INPUT,
    RobustOptions,
    build_robust,
    build_robust_check,
    error_system,
)
from .robust_search import U_MIN, Candidate, measure_torque, search_input_bound
from .robust_verify import check_vertex_runs, closed_loops, fivebar_sampler, verify_robust
from .solving import Timings
from .uncertainty import ParameterBox, mismatch_polytope
from .vertex_runs import RunVertices, VertexRunner


def robust_design(config: DesignConfig, vertex_runner: VertexRunner | None = None):
    """vertex_runner: the co-simulation at the vertices (design/vertex_runs.py), given by the
    layer above (the design stage does not import the master); needed if config.cosimulate."""
    from .api import DesignResult

    timings = Timings()
    initial_errors = default_initial_errors(config)
    # the native FMUs first: without a compiler the run says so before minutes of solving
    run_vertices = _open_runner(vertex_runner) if config.cosimulate else None
    start = time.perf_counter()
    box = ParameterBox(config.uncertainty)
    polytope = mismatch_polytope(config.params, config.reference, box)
    timings.build += time.perf_counter() - start
    options = RobustOptions(diagonal=config.diagonal, margin=config.margin)
    checking = config.check_gains is not None
    limit, limit_source = _torque_limit(config, box)
    searching = limit is not None and config.max_input is None
    u_max = None if checking or (box.is_zero and config.max_input is None) else (
        config.max_input if config.max_input is not None else DEFAULT_MAX_INPUT)
    integral = config.integral or (checking and len(config.check_gains) == 3)
    e_index = error_system(integral)[2]
    if checking:
        fixed = [np.asarray(g, dtype=float) for g in config.check_gains]
        kp, kv, ki = fixed[0], fixed[1], (fixed[2] if len(fixed) == 3 else None)
        problem = build_robust_check(kp, kv, polytope, options, ki)
    else:
        problem = build_robust(polytope, options, initial_errors, u_max, config.integral)
    timings.build += problem.timings.build
    problem.timings = timings
    problem.compile(config.solver)
    alpha = 0.0 if checking else config.decay_rate
    tried: list[Candidate] = []
    if searching:  # the input bound chosen from the torque limit (robust_search.py)
        chosen, tried = search_input_bound(problem, alpha, limit, config.params,
                                           config.reference, initial_errors, e_index)
        if chosen is None:
            raise _no_input_bound(tried, limit, limit_source, box, config.decay_rate)
        attempt, u_max, problem.trials = chosen.attempt, chosen.max_input, chosen.trials
    else:
        attempt = problem.solve(alpha)
    if not attempt.feasible:
        if checking:
            worst = max(float(np.max(np.linalg.eigvals(a).real))
                        for a in closed_loops(kp, kv, polytope.vertex_gains(), ki))
            raise NotCertified(
                f"the given gains have no certified error bound over the box "
                f"{_box_text(box)} ((R11), (R12) infeasible at every lam tried, solver status "
                f"{attempt.status}); their worst closed-loop max Re eigenvalue over the "
                f"{polytope.n_vertices} vertices is {worst:.6g}")
        raise InfeasibleSpecification(
            "--decay-rate" + (f" (with --max-input {u_max:g})" if u_max else ""),
            config.decay_rate, None,
            f"robust over {_box_text(box)}: solver status {attempt.status} at every lam"
            + (" and c0" if u_max else "") + " tried; lower the decay rate, raise the input "
            "bound or shrink the uncertainty")
    values = attempt.values
    if not checking and not searching and not box.is_zero:  # the one point of the trade-off
        tried = [Candidate(u_max, attempt, problem.trials)]
        measure_torque(tried[0], config.params, config.reference, initial_errors, e_index,
                       polytope.error_box)
        if limit is not None and not tried[0].within(limit):
            raise SpecificationError(
                f"--max-input {u_max:g} and {_limit_text(limit, limit_source)} are "
                f"inconsistent: with that input bound the design asks up to "
                f"{tried[0].peak_torque:.4g} N.m on its certified set along the reference; "
                "raise the torque limit, or drop --max-input to let the design choose the "
                "input bound for the limit")
    start = time.perf_counter()
    verification = verify_robust(values, polytope, alpha, attempt.status, config.margin,
                                 initial_errors, u_max,
                                 fivebar_sampler(config.params, config.reference, polytope))
    bound = None if box.is_zero else float(values["bound"])
    saturate = () if limit is None else (f"controller.tau_max={limit!r}",)
    runs = []
    if verification.passed and config.cosimulate:
        runs = run_vertices(values["Kp"], values["Kv"], box.names,
                            box.vertices() if not box.is_zero else np.zeros((1, 0)),
                            config.params, ki=values.get("Ki"), extra=saturate)
        check_vertex_runs(verification, runs, bound, polytope, limit)
    timings.verify += time.perf_counter() - start
    worst = max(runs, key=lambda r: r.max_error) if runs else None
    robust = {
        "uncertainty": box.describe(),
        "integral": integral,
        "polytope": polytope.describe(),
        "certified_bound_rad": bound,
        "lam": float(values["lam"]),
        "c0": float(values["c0"]),
        "max_input_used": u_max,
        "max_input_source": ("--max-input" if config.max_input is not None else
                             "chosen from the torque limit" if searching else None),
        "torque_limit": None if limit is None else {
            "max_torque_Nm": limit, "source": limit_source,
            "applied_as": "controller.tau_max in every vertex co-simulation"},
        "input_search": None if not tried else {
            "torque_measured_on": "the largest level set {V <= c_box} inside the error box, "
                                  "along one period of the reference (every plant of the box "
                                  "stays in it once there)",
            "candidates": [c.describe(limit) for c in tried],
            # False: every candidate up to the search's largest U kept the limit
            **({"limit_binds": any(not c.within(limit) for c in tried)}
               if searching else {})},
        "searched": [list(t) for t in problem.trials],
        "measured": None if worst is None else {
            "worst_max_error_rad": worst.max_error, "worst_vertex": worst.plant,
            "window_s": list(worst.window),
            "peak_torque_Nm": max(r.peak_torque for r in runs),
            "settle_peak_torque_Nm": max(r.settle_peak_torque for r in runs),
            "controller_tau_max_Nm": limit,
            "vertices": [{"plant": r.plant, "plant_received": r.received,
                          "max_error_rad": r.max_error,
                          "max_error_component_rad": r.max_error_component,
                          "max_error_rate_rad_s": r.max_error_rate,
                          "peak_torque_Nm": r.peak_torque,
                          "settle_peak_torque_Nm": r.settle_peak_torque, "failure": r.failure}
                         for r in runs]},
    }
    input_bound = (float(values["certified_input"]) if "certified_input" in values
                   and not checking else None)
    result = DesignResult(config, "check" if checking else "design", values["Kp"],
                          values["Kv"], alpha, None, attempt, verification, timings, None,
                          polytope.n_vertices, problem.n_lmis, initial_errors, input_bound,
                          robust=robust)
    if not verification.passed:
        raise DesignRejected(
            f"design rejected by the independent verification (robust, alpha = {alpha:.6g}): "
            f"{verification.explanation()}", result)
    return result


def _open_runner(vertex_runner: VertexRunner | None) -> RunVertices:
    if vertex_runner is None:
        raise SpecificationError(
            "the robust design ends with a co-simulation at every vertex of the box: pass "
            "vertex_runner=cosim.pipeline.robust_vertices.vertex_runner to design(), or "
            "DesignConfig(cosimulate=False) to skip it")
    return vertex_runner()


def _torque_limit(config: DesignConfig, box: ParameterBox) -> tuple[float | None, str]:
    """The actuators' limit the design keeps: --max-torque (or the controller FMU's
    tau_max), else DEFAULT_MAX_TORQUE when the input bound is to be chosen; None when there
    is nothing to choose (a gain check, no uncertainty) or --max-input alone is given."""
    if config.check_gains is not None:
        return None, ""
    if box.is_zero:
        if config.max_torque is not None and config.max_torque_source == "--max-torque":
            raise SpecificationError(
                "--max-torque chooses the input bound that minimises the certified error "
                "bound; with no uncertainty there is no bound to minimise (the error "
                "converges): give --max-input, or an uncertainty")
        return None, ""
    if config.max_torque is not None:
        return config.max_torque, config.max_torque_source
    if config.max_input is None:
        return DEFAULT_MAX_TORQUE, "default"
    return None, ""


def _limit_text(limit: float, source: str) -> str:
    if source == "default":
        return f"the default torque limit {limit:g} N.m"
    if source == "--max-torque":
        return f"--max-torque {limit:g}"
    return f"{source} {limit:g} N.m"


def _no_input_bound(tried: list[Candidate], limit: float, source: str, box: ParameterBox,
                    decay_rate: float):
    feasible = [c for c in tried if c.attempt.feasible]
    if not feasible:
        return InfeasibleSpecification(
            "--decay-rate", decay_rate, None,
            f"robust over {_box_text(box)}: infeasible at every input bound tried "
            f"({U_MIN:g} to {max(c.max_input for c in tried):g} rad/s^2); lower the decay "
            "rate or shrink the uncertainty")
    low = min(feasible, key=lambda c: c.peak_torque)
    return SpecificationError(
        f"{_limit_text(limit, source)} is below the torque every input bound tried asks on "
        f"its certified set (the least: {low.peak_torque:.4g} N.m at --max-input "
        f"{low.max_input:g}); raise the torque limit, or shrink the uncertainty")


def _box_text(box: ParameterBox) -> str:
    if box.is_zero:
        return "(no uncertainty)"
    return ", ".join(f"plant.{n}=±{100 * f:g}%" for n, f in box.fractions if f > 0)
