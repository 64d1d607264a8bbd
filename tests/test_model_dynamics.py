"""Dynamics: the reduced model and the index-1 solve agree; M is the Hessian of T."""

import math

import numpy as np

from fmu_src.model import dynamics as d
from fmu_src.model import kinematics as k
from fmu_src.model.parameters import FiveBarParameters

RNG = np.random.default_rng(7)
P_FRICTION = FiveBarParameters(base_distance=0.05, friction11=0.01, friction21=0.02,
                               friction12=0.003, friction22=0.004, m22=1.5)


def random_states(p: FiveBarParameters, n: int = 200):
    out = []
    while len(out) < n:
        th11, th21 = RNG.uniform(-math.pi, math.pi, 2)
        mode = "up" if RNG.random() < 0.5 else "down"
        try:
            th12, th22 = k.passive_angles(p, th11, th21, mode)
        except Exception:
            continue
        if abs(math.sin(th12 - th22)) < 0.1:
            continue
        q = (th11, th21, th12, th22)
        w11, w21 = RNG.normal(size=2)
        w = (w11, w21, *k.passive_rates(p, q, w11, w21))
        out.append((q, w, RNG.normal(scale=0.05, size=2)))
    return out


def test_reduced_and_full_dynamics_give_the_same_accelerations() -> None:
    for p in (FiveBarParameters(), P_FRICTION):
        for q, w, tau in random_states(p):
            qdd, lam = d.constrained_accelerations(p, q, w, tau)
            red = d.reduced_model(p, q, w[0], w[1])
            a = red.accelerations(*tau)
            scale = max(1.0, np.max(np.abs(qdd)))
            assert np.max(np.abs(np.array(a) - qdd[:2])) < 1e-10 * scale
            assert np.max(np.abs(np.array(red.passive_accelerations(*a)) - qdd[2:])) \
                < 1e-10 * scale
            lam_red = d.constraint_force_from_reduced(p, q, w, red, *a)
            assert np.max(np.abs(np.array(lam_red) - lam)) < 1e-9 * max(1.0, np.max(abs(lam)))
            # the constrained accelerations keep the closure at acceleration level
            jac = k.closure_jacobian(p, q)
            gamma = np.array(k.closure_acceleration_term(p, q, w))
            assert np.max(np.abs(jac @ qdd + gamma)) < 1e-12 * scale


def test_reduced_mass_matrix_is_the_projected_one_and_positive_definite() -> None:
    p = P_FRICTION
    for q, w, _ in random_states(p, 50):
        red = d.reduced_model(p, q, w[0], w[1])
        s = np.vstack([np.eye(2), np.array(red.g).reshape(2, 2)])
        m_proj = s.T @ d.chain_mass_matrices(p, q) @ s
        assert np.allclose(red.mass, m_proj, rtol=1e-12, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(red.mass) > 0)
        assert np.allclose(s @ np.array(w[:2]), w, atol=1e-14)


def test_mass_matrix_is_the_hessian_of_the_kinetic_energy() -> None:
    p = P_FRICTION
    h = 1e-4
    for q, w, _ in random_states(p, 20):
        hess = np.zeros((4, 4))
        for i, ei in enumerate(np.eye(4)):
            for j, ej in enumerate(np.eye(4)):
                def t(dw, q=q, w=w):
                    return d.kinetic_energy(p, q, np.array(w) + dw)
                hess[i, j] = (t(h * ei + h * ej) - t(h * ei - h * ej)
                              - t(-h * ei + h * ej) + t(-h * ei - h * ej)) / (4 * h * h)
        assert np.allclose(hess, d.chain_mass_matrices(p, q), atol=1e-8)


def test_velocity_terms_follow_from_lagrange() -> None:
    """V = d/dt(M) q' - dT/dq for each cut-open chain, by finite differences."""
    p = FiveBarParameters()
    h = 1e-6
    for q, w, _ in random_states(p, 20):
        q, w = np.array(q), np.array(w)
        mdot = (d.chain_mass_matrices(p, q + h * w) - d.chain_mass_matrices(p, q - h * w)) / (2 * h)
        dtdq = np.array([(d.kinetic_energy(p, q + h * e, w) - d.kinetic_energy(p, q - h * e, w))
                         / (2 * h) for e in np.eye(4)])
        assert np.allclose(mdot @ w - dtdq, d.chain_velocity_terms(p, q, w), atol=1e-8)
