"""Dynamics: the reduced model and the index-1 solve agree; M is the Hessian of T."""

import math

import handwritten_dynamics as d
import handwritten_kinematics as hand_kin
import numpy as np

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
            jac = hand_kin.closure_jacobian(p, q)
            gamma = np.array(hand_kin.closure_acceleration_term(p, q, w))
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


# ------------------------------------------------------------------ against fivebar.xml
def _file_model(p: FiveBarParameters):
    """fivebar.xml with p's values through the table (file_parameters)."""
    from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
    from fmu_src.robot import load_model
    from fmu_src.robot.model import with_parameters

    return with_parameters(load_model(FIVEBAR_FILE), file_parameters(p))


# d q_abs / d q_file: the file's passive hinges are relative (theta12 = th12 - th11), its
# order (theta11, theta12, theta21, theta22); the model's (th11, th21, th12, th22) absolute
TO_ABSOLUTE = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [1, 1, 0, 0], [0, 0, 1, 1]], dtype=float)
# asymmetric chains, bases apart and viscous friction on all four joints
P_ASYM_FRICTION = FiveBarParameters(
    l11=0.11, l21=0.095, l12=0.19, l22=0.17, base_distance=0.03, m11=0.8, m21=0.7, m12=1.2,
    m22=1.05, Iz11=0.0027, Iz21=0.0022, Iz12=0.0013, Iz22=0.0011, r11=0.05, r21=0.045,
    r12=0.09, r22=0.08, friction11=0.004, friction21=0.003, friction12=0.006, friction22=0.005)


def test_friction_acts_on_each_joints_own_rate_as_in_the_file() -> None:
    """At asymmetric parameters with all four frictions nonzero, the hand-written model's
    constrained accelerations, constraint force and 13 reduced terms equal those of the
    generic derivation of fivebar.xml (fmu_src/robot, MJCF damping on the relative hinge
    rates) to 1e-12: friction12 acts on w12 - w11, friction22 on w22 - w21."""
    from fmu_src.robot import dynamics as rd
    from fmu_src.robot.reduction import reduced_dynamics

    p = P_ASYM_FRICTION
    model = _file_model(p)
    for q, w, tau in random_states(p, 60):
        q_file = np.linalg.solve(TO_ABSOLUTE, q)
        w_file = np.linalg.solve(TO_ABSOLUTE, w)
        qdd, lam = d.constrained_accelerations(p, q, w, tau)
        qdd_file, lam_file = rd.constrained_accelerations(model, q_file, w_file, tau)
        scale = max(1.0, float(np.max(np.abs(qdd))))
        assert np.max(np.abs(TO_ABSOLUTE @ qdd_file - qdd)) < 1e-12 * scale
        assert np.max(np.abs(lam_file - lam)) < 1e-12 * max(1.0, float(np.max(np.abs(lam))))
        red = reduced_dynamics(model, q_file, w[:2])
        terms = np.array(d.reduced_terms(p, q, w[0], w[1]))
        s_abs = TO_ABSOLUTE @ red.S  # S in the absolute angles: [I; G]
        c_abs = TO_ABSOLUTE @ red.c
        qd_abs = TO_ABSOLUTE @ red.qd
        theirs = np.concatenate([
            [red.M[0, 0], red.M[0, 1], red.M[1, 1]], red.V + red.G + red.F @ red.qd_a,
            s_abs[2:].ravel(), c_abs[2:], qd_abs[2:]])
        assert np.allclose(terms, theirs, rtol=1e-12, atol=1e-15)
