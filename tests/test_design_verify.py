"""The independent verification rejects what it should, naming the failed check."""

from __future__ import annotations

import dataclasses

import pytest

from design.api import design
from design.config import DesignConfig, default_initial_errors
from design.verify import verify_lyapunov, verify_theorem1

X0 = default_initial_errors(DesignConfig())


@pytest.fixture(scope="module")
def theorem1_result():
    return design(DesignConfig())


@pytest.fixture(scope="module")
def lyapunov_result():
    return design(DesignConfig(method="lyapunov", decay_rate=1.5, max_input=6.0))


def failed(verification) -> set[str]:
    return {c.name for c in verification.failures()}


def rerun(result, values=None, status="optimal", alpha=None, restrictions=None):
    return verify_theorem1(values or result.values, restrictions or result.restrictions,
                           result.decay_rate if alpha is None else alpha, status,
                           result.config.margin, True, X0)


def test_a_verified_design_passes_every_check(theorem1_result):
    v = rerun(theorem1_result)
    assert v.passed and not v.failures()
    assert {c.name for c in v.checks} >= {
        "solver status", "closed-loop eigenvalues", "positivity (14)",
        "grouped LMIs (15) at every vertex", "unreduced condition (17) at interior points",
        "simulated decay"}


def test_inaccurate_status_is_a_failure(theorem1_result):
    v = rerun(theorem1_result, status="optimal_inaccurate")
    assert failed(v) == {"solver status"}
    assert "optimal_inaccurate" in v.explanation()


def test_tampered_gains_fail_the_eigenvalue_and_lmi_checks(theorem1_result):
    values = dict(theorem1_result.values, Kp=-theorem1_result.Kp)
    v = rerun(theorem1_result, values)
    assert {"closed-loop eigenvalues", "grouped LMIs (15) at every vertex",
            "unreduced condition (17) at interior points", "simulated decay"} <= failed(v)
    assert "not Hurwitz" in v.explanation()


def test_a_claimed_decay_rate_above_the_true_one_fails(theorem1_result):
    true_rate = -max(theorem1_result.verification.eigenvalues.real)
    v = rerun(theorem1_result, alpha=true_rate + 0.05)
    assert "closed-loop eigenvalues" in failed(v)


def test_bounds_that_miss_a_term_are_caught_at_interior_points(theorem1_result):
    r = theorem1_result.restrictions
    narrow = r.bounds.copy()
    narrow[2] = [0.5 * narrow[2, 0], narrow[2, 1]]  # z3's lower bound cut in half
    v = rerun(theorem1_result, restrictions=dataclasses.replace(r, bounds=narrow))
    assert "unreduced condition (17) at interior points" in failed(v)
    assert "leave their bounds" in v.explanation()


def test_lyapunov_checks_reevaluate_every_lmi(lyapunov_result):
    r = lyapunov_result
    ok = verify_lyapunov(r.values, r.decay_rate, "optimal", r.config.margin, X0, 6.0)
    assert ok.passed
    assert {"decay LMI He(A Q + B Y) + 2 alpha Q < 0", "ellipsoid LMIs", "input LMIs",
            "input bound on the ellipsoid", "simulated input bound"} <= {c.name for c in ok.checks}
    tighter = verify_lyapunov(r.values, r.decay_rate, "optimal", r.config.margin, X0,
                              0.5 * r.input_bound)
    assert {"gamma <= u_max^2", "input bound on the ellipsoid"} <= failed(tighter)
    shrunk = dict(r.values, Q=0.5 * r.values["Q"])  # the ellipsoid no longer holds x0
    assert "ellipsoid LMIs" in failed(
        verify_lyapunov(shrunk, r.decay_rate, "optimal", r.config.margin, X0, 6.0))
