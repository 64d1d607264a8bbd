"""Issue 20: the robust design's checks held to answers known independently of the code they
check (each test here failed under a mutation the rest of the suite let through).

- the re-check of the bound LMI (R11) against an S-procedure solved by hand;
- the vertex co-simulations against what the plant and controller instances report;
- the polytope's bounds (R7), (R8) against extremes found by an optimiser over the boxes,
  not by the grid that made them nor by random samples that never reach the corners.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from cosim.pipeline.robust_vertices import run_vertices
from design.api import design
from design.config import DesignConfig
from design.robust_verify import bound_lmi, check_vertex_runs, fivebar_sampler, verify_robust
from design.uncertainty import (
    BOUND_INFLATION,
    ERROR_BOX,
    ParameterBox,
    mismatch,
    mismatch_polytope,
    sample_configurations,
)
from design.verify import Verification, lam_max
from design.vertex_runs import VertexRun
from fmu_src.model.control import PAPER_KP, PAPER_KV
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference

NOMINAL = FiveBarParameters()
REF = CircleReference()
TWO = ParameterBox((("m12", 0.2), ("m22", 0.2)))


# ------------------------------------------------------------------ (R11), by hand
@pytest.mark.parametrize(("lam", "holds"), [(0.5, False), (1.0, True), (2.0, False),
                                            (3.0, False)])
def test_the_bound_lmi_recheck_matches_a_hand_solved_s_procedure(lam, holds):
    """x' = -x + w per coordinate (A_cl = -I), P = I, wbar = 1: (R11) on an e' coordinate
    is [[-2 + lam, 1], [1, -lam]] <= 0, whose determinant is -(lam - 1)^2: the condition
    holds for lam = 1 only (and then exactly on the boundary: |x| -> 1 = wbar is the true
    ultimate bound of x' = -x + w, |w| <= 1). On an e coordinate (no disturbance) it is
    -2 + lam <= 0. In closed form lam_max = max(lam - 2, -1 + sqrt(1 + (lam - 1)^2)) (the
    eigenvalues of [[lam - 2, 1], [1, -lam]] are -1 +- sqrt(1 + (lam - 1)^2)): 0 at lam = 1,
    positive at every other lam."""
    m = bound_lmi(np.eye(4), -np.eye(4), lam, 1.0)
    expected = max(lam - 2.0, -1.0 + np.sqrt(1.0 + (lam - 1.0) ** 2))
    assert lam_max(m) == pytest.approx(expected, abs=1e-12)
    assert (lam_max(m) <= 1e-12) is holds


def test_the_recheck_rejects_a_certificate_for_a_larger_disturbance():
    """A design certified for wbar is re-checked against 2 wbar: its (R11) cannot hold (the
    ellipsoid {V <= 1} would have to contain the ultimate set of a disturbance twice as
    large), so the verification must fail that check, and pass it at the design's wbar."""
    r = design(DesignConfig(method="robust", uncertainty=TWO.fractions, decay_rate=0.5,
                            max_input=10.0, cosimulate=False))
    poly = mismatch_polytope(NOMINAL, REF, TWO)

    def check(polytope):
        v = verify_robust(dict(r.values), polytope, 0.5, "optimal", 1e-6, r.initial_errors,
                          10.0, fivebar_sampler(NOMINAL, REF, polytope))
        return next(c for c in v.checks if c.name == "ultimate bound (R11) at every vertex")

    assert check(poly).passed
    failed = check(replace(poly, wbar=2.0 * poly.wbar))
    assert not failed.passed and failed.value < 0.0


# ------------------------------------------------------------------ the vertex runs
def test_the_vertex_cosimulations_perturb_the_plant_and_only_the_plant():
    """m12 at -20 %, 0 and +20 % through the master (native FMUs, the paper's gains): the
    plant instance reports the row's m12 (fmi2GetReal after initialisation), the controller
    the nominal one, and the measured error is the mismatch's: at the vertices many times
    the nominal plant's (which converges). A run whose plant kept the nominal value, or
    whose controller took the perturbed one, is refused and named."""
    box = ParameterBox((("m12", 0.2),))
    runs = run_vertices(np.array(PAPER_KP), np.array(PAPER_KV), box.names,
                        np.array([[-0.2], [0.0], [0.2]]), NOMINAL, workers=1)
    assert [r.failure for r in runs] == [None, None, None]
    for r, m12 in zip(runs, (0.8 * NOMINAL.m12, NOMINAL.m12, 1.2 * NOMINAL.m12),
                      strict=True):
        assert r.received["plant.m12"] == m12 == r.plant["m12"]
        assert r.received["controller.m12"] == NOMINAL.m12
    low, nominal, high = (r.max_error for r in runs)
    assert min(low, high) > 20.0 * nominal, (low, nominal, high)
    poly = mismatch_polytope(NOMINAL, REF, box)
    v = Verification()
    check_vertex_runs(v, runs, None, poly)
    assert v.passed, v.explanation()
    nominal_plant = replace(runs[2], received={"plant.m12": NOMINAL.m12,
                                               "controller.m12": NOMINAL.m12})
    v = Verification()
    check_vertex_runs(v, [runs[0], nominal_plant], None, poly)
    assert not v.passed and "did not co-simulate this vertex" in v.explanation()
    assert "plant.m12 = 1.2 (vertex 1.44)" in v.explanation()


def test_a_vertex_run_with_the_perturbation_in_the_controller_is_refused():
    """The controller given the vertex's values (and the plant the nominal ones) is named."""
    run = VertexRun((0.2,), {"m12": 1.44}, 1e-3, 1e-3, 1e-3, 0.05, (10.0, 20.0),
                    received={"plant.m12": 1.2, "controller.m12": 1.44})
    v = Verification()
    check_vertex_runs(v, [run], None, mismatch_polytope(NOMINAL, REF,
                                                        ParameterBox((("m12", 0.2),))))
    assert not v.passed
    assert "controller.m12 = 1.44 (nominal 1.2)" in v.explanation()


# ------------------------------------------------------------------ (R7), (R8) by optimiser
def _evaluate(box: ParameterBox, x: np.ndarray) -> np.ndarray:
    """Delta's four entries and |w| at one point x = (t, e1, e2, e1', e2', d...)."""
    s = sample_configurations(NOMINAL, REF, box, x[:1], x[None, 1:3])
    delta, w = mismatch(s, x[None, 5:], x[None, 3:5])
    return np.append(delta[0, 0].ravel(), w[0, 0])


def _extremes(box: ParameterBox, starts: int = 3) -> dict[tuple[int, float], float]:
    """Extremes of Delta_ij (min and max) and of |w| (max) over the parameter box, the error
    box and one period of the reference: a scan (96 reference times, the corners and centre
    of the angle and rate boxes, every parameter vertex), then L-BFGS-B from the best
    `starts` points of the scan for each function (multi-start: the functions are smooth
    but need not be concave)."""
    rho, rho_v = ERROR_BOX
    f = box.bounds
    lo = np.concatenate([[0.0], [-rho] * 2, [-rho_v] * 2, -f])
    hi = np.concatenate([[2.0 * np.pi], [rho] * 2, [rho_v] * 2, f])
    three = (-1.0, 0.0, 1.0)
    points = [np.concatenate([[t], rho * np.array(a), rho_v * np.array(b), d])
              for t in np.linspace(0.0, 2.0 * np.pi, 96, endpoint=False)
              for a in itertools.product(three, three) for b in itertools.product(three, three)
              for d in box.vertices()]
    values = np.array([_evaluate(box, x) for x in points])
    out = {}
    for k, sign in [(k, s) for k in range(4) for s in (-1.0, 1.0)] + [(4, 1.0)]:
        best = max(sign * values[:, k])
        for i in np.argsort(-sign * values[:, k])[:starts]:
            res = minimize(lambda x, k=k, sign=sign: -sign * _evaluate(box, x)[k], points[i],
                           method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)))
            best = max(best, -res.fun)
        out[(k, sign)] = sign * best
    return out


@pytest.mark.slow
def test_the_disturbance_bound_needs_its_inflation_and_the_inflation_suffices():
    """m12 +-20 %: the largest |w| over the boxes, found by an optimiser, exceeds the grid's
    maximum (the inflation is needed: the grid misses the reference time of the peak) and
    stays within wbar = the grid's maximum inflated by BOUND_INFLATION (it suffices)."""
    box = ParameterBox((("m12", 0.2),))
    poly = mismatch_polytope(NOMINAL, REF, box)
    peak = _extremes(box)[(4, 1.0)]
    assert peak > poly.grid_wbar * (1.0 + 1e-5), (peak, poly.grid_wbar)
    assert peak <= poly.wbar, (peak, poly.wbar)
    assert poly.wbar == pytest.approx(poly.grid_wbar * (1.0 + BOUND_INFLATION), rel=1e-15)


@pytest.mark.slow
def test_the_polytope_bounds_hold_against_an_optimiser_and_the_grid_resolves_them():
    """Iz12, Iz22 +-20 %: every extreme of Delta_ij and |w| found by the optimiser lies
    inside the polytope's (inflated) bounds, and the grid resolves the functions: what it
    misses of each extreme is at most 2 % of the inflation that covers it (so the 10 %
    inflation has a wide margin). A coarser grid (12 reference times, 3 x 3 error grids)
    misses the peak of |w| by 6 % of the inflation here."""
    box = ParameterBox((("Iz12", 0.2), ("Iz22", 0.2)))
    poly = mismatch_polytope(NOMINAL, REF, box)
    ex = _extremes(box)
    bounds, grid = poly.delta_bounds, poly.grid_delta_bounds
    for k in range(4):
        pad = bounds[k, 1] - grid[k, 1]
        assert bounds[k, 0] <= ex[(k, -1.0)] and ex[(k, 1.0)] <= bounds[k, 1]
        assert grid[k, 0] - ex[(k, -1.0)] <= 0.02 * pad, (k, grid[k], ex[(k, -1.0)])
        assert ex[(k, 1.0)] - grid[k, 1] <= 0.02 * pad, (k, grid[k], ex[(k, 1.0)])
    assert ex[(4, 1.0)] <= poly.wbar
    assert ex[(4, 1.0)] - poly.grid_wbar <= 0.02 * (poly.wbar - poly.grid_wbar)
