"""The sound alternative: state-feedback synthesis with a full Lyapunov matrix."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from design.api import design
from design.check_gains import NAMED_GAINS, check_gains
from design.config import DesignConfig
from design.errors import InfeasibleSpecification, SpecificationError

# vertices of an initial-error set (e1, e2, e1', e2') [rad, rad/s]; the first is the
# paper scenario's e(0) = q~d(0) - (2.3, 1.1), e'(0) = q~d'(0)
VERTICES = ((0.4144, -0.7779, -0.0818, 0.0873), (0.3, 0.5, 0.2, -0.1), (-0.2, 0.3, 0.3, 0.3))


def simulate_peak_input(kp: np.ndarray, kv: np.ndarray, x0) -> tuple[float, float]:
    """max |u_k| and the final |x| of e'' = -Kp e - Kv e' from x0, integrated with RK45."""

    def rhs(_t, x):
        return np.concatenate([x[2:], -kp @ x[:2] - kv @ x[2:]])

    sol = solve_ivp(rhs, (0.0, 10.0), np.asarray(x0, float), max_step=1e-3, rtol=1e-10,
                    atol=1e-12)
    u = -(kp @ sol.y[:2] + kv @ sol.y[2:])
    return float(np.max(np.abs(u))), float(np.linalg.norm(sol.y[:, -1]))


@pytest.mark.parametrize("alpha", [1.5, 3.0])
def test_lyapunov_reaches_decay_rates_above_one(alpha):
    r = design(DesignConfig(method="lyapunov", decay_rate=alpha))
    assert r.verification.passed, r.verification.explanation()
    assert r.decay_rate == alpha
    worst = max(np.linalg.eigvals(np.block([[np.zeros((2, 2)), np.eye(2)],
                                            [-r.Kp, -r.Kv]])).real)
    assert worst <= -alpha + 1e-9
    assert r.n_lmis == 5  # Q > 0, decay, one ellipsoid, two input LMIs


@pytest.mark.parametrize(("alpha", "u_max"), [(1.5, 6.0), (3.0, 25.0)])
def test_lyapunov_honours_the_input_bound_in_simulation(alpha, u_max):
    r = design(DesignConfig(method="lyapunov", decay_rate=alpha, max_input=u_max,
                            initial_errors=VERTICES))
    assert r.verification.passed, r.verification.explanation()
    assert r.input_bound <= u_max
    for x0 in VERTICES:
        peak, final = simulate_peak_input(r.Kp, r.Kv, x0)
        assert peak <= u_max
        assert final < 1e-4 * np.linalg.norm(x0)


def test_an_input_bound_too_small_for_the_decay_rate_names_the_best_rate():
    with pytest.raises(InfeasibleSpecification) as info:
        design(DesignConfig(method="lyapunov", decay_rate=3.0, max_input=5.0))
    assert info.value.specification.startswith("--decay-rate (with --max-input 5)")
    assert 1.0 < info.value.best < 3.0
    best = design(DesignConfig(method="lyapunov", max_decay=True, max_input=5.0))
    assert best.decay_rate == pytest.approx(info.value.best, rel=2e-3)
    assert best.verification.passed and best.input_bound <= 5.0
    assert simulate_peak_input(best.Kp, best.Kv, VERTICES[0])[0] <= 5.0


def test_max_decay_without_an_input_bound_is_a_clear_error():
    with pytest.raises(SpecificationError, match="needs --max-input"):
        design(DesignConfig(method="lyapunov", max_decay=True))


def test_lyapunov_check_of_the_papers_gains():
    kp, kv = (np.array(g) for g in NAMED_GAINS["paper"])
    r = check_gains(kp, kv, DesignConfig(method="lyapunov"))
    assert r.verification.passed
    assert 0.99 < r.decay_rate < 1.0  # slowest eigenvalue -1 (semisimple)


def test_lyapunov_diagonal_gains():
    r = design(DesignConfig(method="lyapunov", decay_rate=1.5, diagonal=True))
    assert r.Kp[0, 1] == r.Kp[1, 0] == r.Kv[0, 1] == r.Kv[1, 0] == 0.0
    assert r.verification.passed
