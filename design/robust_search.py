"""The outer loop's input bound chosen from the actuator's torque limit (docs/robust.md 7).

A larger input bound U lets (R14) admit larger gains: the certified bound falls (never rises:
a larger U only relaxes (R14), and each candidate also tries the best (lam, c0) of the
smaller ones), while the torque the design asks on its certified set {V <= c_box} along the
reference (design/robust_torque.py) grows. The search: U = DEFAULT_MAX_INPUT, doubled while
that torque stays within the limit (halved while it does not), then BISECT_STEPS geometric
bisections between the last candidate within the limit and the first beyond it. The choice
is the candidate within the limit with the smallest certified bound. Every candidate is one
solve of the compiled problem (its lam, c0 search) with a new U: no recompilation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference

from .robust import DEFAULT_MAX_INPUT, RobustProblem
from .robust_torque import certified_level, initial_torque, peak_torque_on_set
from .solving import Attempt

U_MIN, U_MAX = DEFAULT_MAX_INPUT / 2.0**4, DEFAULT_MAX_INPUT * 2.0**7  # 0.625 .. 1280 rad/s^2
BISECT_STEPS = 3  # the doubling's factor 2 refined to 2^(1/8), about 9 %


@dataclass
class Candidate:
    """One input bound tried: the certified bound and the torque it asks."""

    max_input: float
    attempt: Attempt
    trials: list[tuple[float, float, float]]
    bound: float = math.inf  # certified |e|_2 [rad]; inf: infeasible at this U
    peak_torque: float = math.inf  # max |tau_k| on {V <= c_box} along the reference [N.m]
    initial_torque: float = math.inf  # |tau_k| the law asks at t = 0 (clipped at tau_max)

    def within(self, limit: float) -> bool:
        return self.attempt.feasible and self.peak_torque <= limit

    def describe(self, limit: float | None) -> dict:
        return {"max_input": self.max_input,
                "certified_bound_rad": self.bound if self.attempt.feasible else None,
                "peak_torque_Nm": self.peak_torque if self.attempt.feasible else None,
                "initial_torque_Nm": self.initial_torque if self.attempt.feasible else None,
                "solver_status": self.attempt.status,
                **({} if limit is None else {"within_limit": self.within(limit)})}


def evaluate(problem: RobustProblem, alpha: float, u: float, nominal: FiveBarParameters,
             reference: CircleReference, initial_errors: np.ndarray, e_index: int,
             seeds: tuple[tuple[float, float], ...] = ()) -> Candidate:
    """Solve at input bound u (the problem keeps it: the caller sets the next) and measure
    the torque on the certified set."""
    problem.u_max = u
    problem.trials = []
    c = Candidate(u, problem.solve(alpha, seeds), problem.trials)
    measure_torque(c, nominal, reference, initial_errors, e_index, problem.polytope.error_box)
    return c


def measure_torque(c: Candidate, nominal: FiveBarParameters, reference: CircleReference,
                   initial_errors: np.ndarray, e_index: int,
                   error_box: tuple[float, float]) -> None:
    """Fill in the candidate's bound and torques (nothing if it is infeasible)."""
    if c.attempt.feasible:
        v = c.attempt.values
        c.bound = float(v["bound"])
        c.peak_torque = peak_torque_on_set(v, nominal, reference,
                                           certified_level(v["P"], error_box, e_index))
        c.initial_torque = initial_torque(v, nominal, reference, initial_errors)


def _seeds(done: dict[float, Candidate], u: float) -> tuple[tuple[float, float], ...]:
    """The best (lam, c0) of the largest feasible candidate below u (feasible at u too)."""
    below = [c for x, c in done.items() if x < u and c.attempt.feasible]
    if not below:
        return ()
    v = max(below, key=lambda c: c.max_input).attempt.values
    return ((float(v["lam"]), float(v["c0"])),)


def search_input_bound(problem: RobustProblem, alpha: float, limit: float,
                       nominal: FiveBarParameters, reference: CircleReference,
                       initial_errors: np.ndarray, e_index: int
                       ) -> tuple[Candidate | None, list[Candidate]]:
    """(the chosen candidate or None if no candidate is within the limit, every candidate
    tried sorted by U)."""
    done: dict[float, Candidate] = {}

    def at(u: float) -> Candidate:
        if u not in done:
            done[u] = evaluate(problem, alpha, u, nominal, reference, initial_errors,
                               e_index, _seeds(done, u))
        return done[u]

    u = DEFAULT_MAX_INPUT
    if at(u).within(limit):
        while u * 2.0 <= U_MAX and at(u * 2.0).within(limit):
            u *= 2.0
        good, bad = u, u * 2.0
    else:
        while u / 2.0 >= U_MIN and not at(u / 2.0).within(limit):
            u /= 2.0
        good, bad = u / 2.0, u
    if good in done and bad in done and done[good].within(limit):
        for _ in range(BISECT_STEPS):
            mid = math.sqrt(good * bad)
            if at(mid).within(limit):
                good = mid
            else:
                bad = mid
    _make_monotone(done, problem, alpha, nominal, reference, initial_errors, e_index)
    tried = [done[x] for x in sorted(done)]
    ok = [c for c in tried if c.within(limit)]
    return (min(ok, key=lambda c: c.bound) if ok else None), tried


def _make_monotone(done: dict[float, Candidate], problem: RobustProblem, alpha: float,
                   nominal: FiveBarParameters, reference: CircleReference,
                   initial_errors: np.ndarray, e_index: int) -> None:
    """A candidate solved before a smaller one may have missed the smaller one's (lam, c0):
    re-solve it with that seed, so that the bound never rises with U."""
    best: Candidate | None = None
    for u in sorted(done):
        c = done[u]
        if best is not None and c.bound > best.bound:
            v = best.attempt.values
            done[u] = evaluate(problem, alpha, u, nominal, reference, initial_errors, e_index,
                               ((float(v["lam"]), float(v["c0"])),))
            c = done[u]
        if c.attempt.feasible and (best is None or c.bound <= best.bound):
            best = c
