"""`--method robust` (and `--check-gains ... --uncertainty ...`) as one run: the boxes and
the polytope, the LMIs and their search, the numpy verification, then the co-simulation at
every vertex of the parameter box. Returns a DesignResult like the other methods."""

from __future__ import annotations

import time

import numpy as np

from .config import DesignConfig, default_initial_errors
from .errors import DesignRejected, InfeasibleSpecification, NotCertified
from .robust import DEFAULT_MAX_INPUT, RobustOptions, build_robust, build_robust_check
from .robust_cosim import run_vertices
from .robust_verify import check_vertex_runs, closed_loops, verify_robust
from .solving import Timings
from .uncertainty import ParameterBox, mismatch_polytope


def robust_design(config: DesignConfig):
    from .api import DesignResult

    timings = Timings()
    initial_errors = default_initial_errors(config)
    start = time.perf_counter()
    box = ParameterBox(config.uncertainty)
    polytope = mismatch_polytope(config.params, config.reference, box)
    timings.build += time.perf_counter() - start
    options = RobustOptions(diagonal=config.diagonal, margin=config.margin)
    checking = config.check_gains is not None
    u_max = None if checking else (config.max_input if config.max_input is not None
                                   else (None if box.is_zero else DEFAULT_MAX_INPUT))
    if checking:
        kp, kv = (np.asarray(g, dtype=float) for g in config.check_gains)
        problem = build_robust_check(kp, kv, polytope, options)
    else:
        problem = build_robust(polytope, options, initial_errors, u_max, config.integral)
    timings.build += problem.timings.build
    problem.timings = timings
    problem.compile(config.solver)
    alpha = 0.0 if checking else config.decay_rate
    attempt = problem.solve(alpha)
    if not attempt.feasible:
        if checking:
            worst = max(float(np.max(np.linalg.eigvals(a).real))
                        for a in closed_loops(kp, kv, polytope.vertex_gains()))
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
    start = time.perf_counter()
    verification = verify_robust(values, polytope, alpha, attempt.status, config.margin,
                                 initial_errors, u_max, config.params, config.reference)
    bound = None if box.is_zero else float(values["bound"])
    runs = []
    if verification.passed and config.cosimulate:
        runs = run_vertices(values["Kp"], values["Kv"], box.names,
                            box.vertices() if not box.is_zero else np.zeros((1, 0)),
                            config.params, ki=values.get("Ki"))
        check_vertex_runs(verification, runs, bound, polytope)
    timings.verify += time.perf_counter() - start
    worst = max(runs, key=lambda r: r.max_error) if runs else None
    robust = {
        "uncertainty": box.describe(),
        "integral": config.integral,
        "polytope": polytope.describe(),
        "certified_bound_rad": bound,
        "lam": float(values["lam"]),
        "c0": float(values["c0"]),
        "max_input_used": u_max,
        "max_input_default": config.max_input is None and u_max is not None,
        "searched": [list(t) for t in problem.trials],
        "measured": None if worst is None else {
            "worst_max_error_rad": worst.max_error, "worst_vertex": worst.plant,
            "window_s": list(worst.window),
            "peak_torque_Nm": max(r.peak_torque for r in runs),
            "vertices": [{"plant": r.plant, "max_error_rad": r.max_error,
                          "max_error_component_rad": r.max_error_component,
                          "max_error_rate_rad_s": r.max_error_rate,
                          "peak_torque_Nm": r.peak_torque, "failure": r.failure}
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


def _box_text(box: ParameterBox) -> str:
    if box.is_zero:
        return "(no uncertainty)"
    return ", ".join(f"plant.{n}=±{100 * f:g}%" for n, f in box.fractions if f > 0)
