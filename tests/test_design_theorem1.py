"""Theorem 1 (paper eqs. 14-15), Remarks 1-2, and the soundness guard of issue 4."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eigh

from design.api import design
from design.check_gains import NAMED_GAINS, check_gains
from design.config import Box, DesignConfig, default_initial_errors
from design.errors import DesignRejected, InfeasibleSpecification, NotCertified
from design.restrictions import five_bar_restrictions
from design.solving import bisect_decay
from design.theorem1 import Theorem1Options, build_theorem1
from design.verify import closed_loop, verify_theorem1
from fmu_src.model.parameters import FiveBarParameters

P = FiveBarParameters()
TIGHT = Box((2.3, 3.0), (0.2, 1.2))  # around the paper's trajectory and initial state
PAPER_KP, PAPER_KV = (np.array(g) for g in NAMED_GAINS["paper"])
BASE_KP, BASE_KV = (np.array(g) for g in NAMED_GAINS["baseline"])

# The paper's published solution (section IV; its P1 is printed slightly unsymmetric)
PUB_P1 = np.array([[256.4, -0.007], [-0.004, 256.4]])
PUB_P2 = 47.48 * np.eye(2)
PUB_M1 = np.array([[-84.48, 168.96], [-168.96, -84.48]])
PUB_M2 = np.array([[-131.9, 168.9], [-168.9, -131.9]])


def max_real(kp, kv) -> float:
    return float(np.max(np.linalg.eigvals(closed_loop(kp, kv)).real))


@pytest.fixture(scope="module")
def paper_design():
    return design(DesignConfig())  # theorem1, paper's box and Taylor R1, alpha = 0.5


# ------------------------------------------------------------------ the paper's claims
def test_remark1_baseline_diagonal_gains_are_certified_with_n_zero():
    r = check_gains(BASE_KP, BASE_KV, DesignConfig(finsler=False, diagonal=True))
    assert r.verification.passed
    assert r.record["certificate"]["N"]["all_zero"]
    # eigenvalues -1, -1.5 (double); P12 = P22 caps the provable rate below 1
    assert 0.99 < r.decay_rate < 1.0
    assert max_real(BASE_KP, BASE_KV) == pytest.approx(-1.0)


def test_published_p_and_m_satisfy_14_and_15_with_n_zero():
    p1 = 0.5 * (PUB_P1 + PUB_P1.T)
    kp, kv = -np.linalg.solve(PUB_P2, PUB_M1), -np.linalg.solve(PUB_P2, PUB_M2)
    np.testing.assert_allclose(kp, PAPER_KP, atol=2e-3)  # Kp = -P2^-1 M1 as published
    np.testing.assert_allclose(kv, PAPER_KV, atol=3e-3)
    r = five_bar_restrictions("paper", P, Box())
    values = {"P1": p1, "P2": PUB_P2, "Kp": kp, "Kv": kv, "N": np.zeros((16, 4, 2))}
    x0 = default_initial_errors(DesignConfig())
    ok = verify_theorem1(values, r, 0.0, "optimal", 1e-6, False, x0)
    assert ok.passed, ok.explanation()
    assert ok.margins["grouped LMIs (15) at every vertex"] > 60.0
    # the decay rate this very P proves: largest alpha with He(P A_cl) + 2 alpha P < 0
    p = np.block([[p1, PUB_P2], [PUB_P2, PUB_P2]])
    q = p @ closed_loop(kp, kv)
    alpha = eigh(-(q + q.T), 2 * p, eigvals_only=True)[0]
    assert 0.27 < alpha < 0.271
    assert verify_theorem1(values, r, 0.27, "optimal", 1e-6, False, x0).passed
    assert not verify_theorem1(values, r, 0.272, "optimal", 1e-6, False, x0).passed


def test_published_gains_are_certified_and_their_decay_rate_reported():
    r = check_gains(PAPER_KP, PAPER_KV, DesignConfig(finsler=False))
    assert r.verification.passed
    assert r.mode == "check"
    # eigenvalues -1, -1, -1.78 +- 3.56 i: a better P than the published one proves ~1
    assert 0.99 < r.decay_rate < 1.0
    assert r.record["decay_rate"]["certified"] == r.decay_rate
    np.testing.assert_array_equal(r.Kp, PAPER_KP)


def test_theorem1_on_the_papers_box_is_feasible_hurwitz_and_verified(paper_design):
    r = paper_design
    assert (r.n_vertices, r.n_lmis) == (16, 81)
    assert r.attempt.status == "optimal"
    assert r.verification.passed
    assert max_real(r.Kp, r.Kv) <= -0.5
    assert r.verification.min_margin > 0.0


def test_on_the_papers_box_the_finsler_relaxation_is_vacuous(paper_design):
    """Every bounded term's interval contains 0, so R = 0 is in the polytope: (18) at that
    point is the restriction-free condition, and Finsler cannot certify more than N = 0."""
    r = five_bar_restrictions("paper", P, Box())
    assert np.all((r.bounds[:, 0] <= 0.0) & (r.bounds[:, 1] >= 0.0))
    assert not paper_design.verification.relies_on_restriction
    plain = design(DesignConfig(finsler=False))
    np.testing.assert_allclose(paper_design.Kp, plain.Kp, atol=1e-4)
    np.testing.assert_allclose(paper_design.Kv, plain.Kv, atol=1e-4)


def test_structured_lyapunov_matrix_caps_the_decay_rate_below_one():
    with pytest.raises(InfeasibleSpecification) as info:
        design(DesignConfig(decay_rate=1.5))
    assert info.value.specification == "--decay-rate"
    assert 0.99 < info.value.best < 1.0
    assert "value found that passes the independent verification is 0.99" in str(info.value)
    best = design(DesignConfig(max_decay=True))
    assert 0.99 < best.decay_rate < 1.0 and best.verification.passed


def test_diagonal_restriction_gives_diagonal_gains():
    r = design(DesignConfig(diagonal=True))
    assert r.Kp[0, 1] == r.Kp[1, 0] == r.Kv[0, 1] == r.Kv[1, 0] == 0.0
    assert r.verification.passed


def test_exact_restrictions_design_is_verified():
    r = design(DesignConfig(restrictions="exact"))
    assert r.verification.passed and (r.n_vertices, r.n_lmis) == (16, 81)


def test_remark2_input_bound_is_certified_and_holds_in_simulation():
    r = design(DesignConfig(decay_rate=0.5, max_input=3.0))
    assert r.verification.passed
    assert r.input_bound <= 3.0
    assert r.verification.simulated_input_peak <= r.input_bound
    with pytest.raises(InfeasibleSpecification, match="--max-input") as info:
        design(DesignConfig(decay_rate=0.5, max_input=0.5))
    assert 0.5 < info.value.best < 3.0


def test_bisection_resolves_without_recompiling():
    r = five_bar_restrictions("paper", P, Box())
    tp = build_theorem1(r, Theorem1Options())
    assert tp.problem.is_dcp(dpp=True)  # parameters enter affinely: compiled once
    tp.compile("CLARABEL")
    compiled = tp.problem._cache.param_prog
    best, hi = bisect_decay(tp.solve)
    assert tp.timings.n_solves >= 10
    assert tp.problem._cache.param_prog is compiled  # same parametrised program throughout
    assert best.alpha < hi <= 1.0


# ------------------------------------------------------------------ the soundness guard
def test_finsler_on_a_tight_box_certifies_unstable_gains_and_is_rejected():
    """On th11 in [2.3, 3], th21 in [0.2, 1.2] no term interval contains 0 and R1 stays
    invertible, so R1 e = 0 forces e = 0 and Finsler frees Kp entirely: the LMIs accept
    Kp = -I, which is unstable. The stage must reject it, saying why."""
    r = five_bar_restrictions("paper", P, TIGHT)
    assert np.all((r.bounds[:, 0] > 0.0) | (r.bounds[:, 1] < 0.0))
    kp, kv = -np.eye(2), 2.5 * np.eye(2)
    assert max_real(kp, kv) > 0.3
    with pytest.raises(DesignRejected) as info:
        check_gains(kp, kv, DesignConfig(box=TIGHT))
    message = str(info.value)
    assert "closed-loop eigenvalues" in message and "not Hurwitz" in message
    assert "restriction" in message and "may not hold for this error" in message
    ver = info.value.result.verification
    # the LMI certificate itself is valid: the failure is the restriction, not numerics
    for name in ("solver status", "grouped LMIs (15) at every vertex",
                 "unreduced condition (17) at interior points"):
        assert next(c for c in ver.checks if c.name == name).passed
    assert ver.relies_on_restriction
    # the same gains with N = 0 have no certificate at all
    with pytest.raises(NotCertified, match="no theorem1 .*N = 0.* certificate.*0.350781"):
        check_gains(kp, kv, DesignConfig(box=TIGHT, finsler=False))


def test_a_tight_box_finsler_design_is_rejected_not_returned():
    with pytest.raises(DesignRejected, match="decay at 0.1[0-9]* 1/s, not at the certified 0.5"):
        design(DesignConfig(box=TIGHT))
