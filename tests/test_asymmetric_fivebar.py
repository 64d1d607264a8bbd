"""Kinematics, dynamics and the plant on an asymmetric five-bar (unequal proximal and distal
links, unequal inertia, bases apart, friction on every joint), checked against the numpy
restatement of docs/method.md in independent_model.py; the constraint force against an
independent index-1 (KKT) solve with the torque that was applied."""

from __future__ import annotations

import math
from pathlib import Path

import handwritten_dynamics as d
import handwritten_kinematics as hand_kin
import numpy as np
import pytest
from fmu_helpers import Instance
from independent_model import (
    P_ASYM,
    PLANT_PARAMETERS_ASYM,
    REF_ASYM,
    REFERENCE_PARAMETERS_ASYM,
    START_ASYM,
    jacobian,
    kinetic_energy,
    kkt_solve,
    mass_matrix,
    open_loop_torque,
    passive_angles,
    passive_rates,
    tips,
    velocity_and_friction,
)

from fmu_src.model import kinematics as k
from fmu_src.model.reference import check_reference_reachable, desired_active
from fmu_src.model.simulation import FiveBarDAE

RNG = np.random.default_rng(8)
STATE = ("theta11", "theta21", "theta12", "theta22", "omega11", "omega21", "omega12", "omega22")


def states(mode: str, n: int = 60):
    """Consistent (q, w) of P_ASYM in the assembly mode, clear of the singularity."""
    out = []
    while len(out) < n:
        th11, th21 = RNG.uniform(-math.pi, math.pi, 2)
        try:
            th12, th22 = k.passive_angles(P_ASYM, th11, th21, mode)
        except Exception:  # noqa: BLE001 - unreachable sample: draw again
            continue
        if abs(math.sin(th12 - th22)) < 0.1:
            continue
        q = (th11, th21, th12, th22)
        w11, w21 = RNG.normal(size=2)
        out.append((q, (w11, w21, *passive_rates(P_ASYM, q, w11, w21))))
    return out


def test_the_geometry_is_asymmetric_and_the_reference_reachable() -> None:
    p = P_ASYM
    assert p.l11 != p.l21 and p.l12 != p.l22 and p.l11 != p.l12 and p.base_distance > 0
    assert check_reference_reachable(p, REF_ASYM) == "up"


# ------------------------------------------------------------------ kinematics
@pytest.mark.parametrize("mode", hand_kin.ASSEMBLY_MODES)
def test_passive_angles_and_rates_match_the_independent_closure(mode) -> None:
    h = 1e-6
    for q, w in states(mode, 40):
        assert np.allclose(passive_angles(P_ASYM, q[0], q[1], mode == "up"), q[2:],
                           rtol=0, atol=1e-12)
        rates = k.passive_rates(P_ASYM, q, w[0], w[1])
        assert np.allclose(rates, w[2:], rtol=1e-12, atol=1e-12)
        assert max(map(abs, hand_kin.velocity_residual(P_ASYM, q, (*w[:2], *rates)))) < 1e-15
        # and they are the time derivative of the passive angles along th_a(t) = th_a + t w_a
        ahead = k.passive_angles(P_ASYM, q[0] + h * w[0], q[1] + h * w[1], mode)
        behind = k.passive_angles(P_ASYM, q[0] - h * w[0], q[1] - h * w[1], mode)
        for i in range(2):
            fd = math.remainder(ahead[i] - behind[i], 2 * math.pi) / (2 * h)
            assert rates[i] == pytest.approx(fd, rel=1e-6, abs=1e-8)


def test_jacobian_and_tips_match_the_independent_ones() -> None:
    for q, _ in states("up", 20):
        assert np.allclose(hand_kin.closure_jacobian(P_ASYM, q), jacobian(P_ASYM, q), atol=1e-15)
        e1x, e1y, e2x, e2y = hand_kin.chain_tips(P_ASYM, q)
        assert np.allclose((e1x, e1y, e2x, e2y), tips(P_ASYM, q), atol=1e-15)
        assert np.allclose(k.end_effector(P_ASYM, q), tips(P_ASYM, q)[2:], atol=1e-14)


# ------------------------------------------------------------------ dynamics
@pytest.mark.parametrize("mode", hand_kin.ASSEMBLY_MODES)
def test_model_dynamics_match_the_independent_kkt_solve(mode) -> None:
    for q, w in states(mode):
        tau = RNG.normal(scale=0.05, size=2)
        qdd, lam = kkt_solve(P_ASYM, q, w, tau)
        scale = max(1.0, float(np.max(np.abs(qdd))))
        assert np.allclose(d.chain_mass_matrices(P_ASYM, q), mass_matrix(P_ASYM, q),
                           rtol=1e-14, atol=1e-16)
        assert np.allclose(d.chain_velocity_terms(P_ASYM, q, w) + d.friction_forces(P_ASYM, w),
                           velocity_and_friction(P_ASYM, q, w), rtol=1e-13, atol=1e-16)
        model_qdd, model_lam = d.constrained_accelerations(P_ASYM, q, w, tau)
        assert np.max(np.abs(model_qdd - qdd)) < 1e-10 * scale
        red = d.reduced_model(P_ASYM, q, w[0], w[1])
        assert np.allclose(red.passive_rates, w[2:], rtol=1e-12, atol=1e-13)
        a = red.accelerations(*tau)
        assert np.max(np.abs(np.array(a) - qdd[:2])) < 1e-10 * scale
        assert np.max(np.abs(np.array(red.passive_accelerations(*a)) - qdd[2:])) < 1e-10 * scale
        lam_scale = max(1.0, float(np.max(np.abs(lam))))
        assert np.max(np.abs(model_lam - lam)) < 1e-9 * lam_scale
        lam_red = d.constraint_force_from_reduced(P_ASYM, q, w, red, *a)
        assert np.max(np.abs(np.array(lam_red) - lam)) < 1e-9 * lam_scale
        assert d.kinetic_energy(P_ASYM, q, w) == pytest.approx(kinetic_energy(P_ASYM, q, w),
                                                               rel=1e-13)


# ------------------------------------------------------------------ the plant, in process
def check_outputs(o: dict[str, float], tau: tuple[float, float]) -> None:
    """Outputs of the plant against the independent model, lambda with the held torque."""
    q = tuple(o[n] for n in STATE[:4])
    w = tuple(o[n] for n in STATE[4:])
    assert np.allclose(w[2:], passive_rates(P_ASYM, q, w[0], w[1]), rtol=1e-11, atol=1e-13)
    e = tips(P_ASYM, q)
    assert math.hypot(*(e[:2] - e[2:])) < 1e-15
    assert (o["x_E"], o["y_E"]) == pytest.approx(tuple(e[:2]), abs=1e-15)
    assert o["kinetic_energy"] == pytest.approx(kinetic_energy(P_ASYM, q, w), rel=1e-12)
    _, lam = kkt_solve(P_ASYM, q, w, tau)
    assert (o["lambda_x"], o["lambda_y"]) == pytest.approx(tuple(lam), rel=1e-9, abs=1e-12)


def test_plant_outputs_and_constraint_force_follow_the_independent_model() -> None:
    dae = FiveBarDAE(P_ASYM)
    report = dae.initialise(*START_ASYM)
    o = dae.outputs()
    # the start's passive rates, as reported, are the ones the plant runs with
    assert (report.omega12, report.omega22) == pytest.approx((o["omega12"], o["omega22"]),
                                                             rel=1e-12, abs=1e-15)
    check_outputs(o, (0.0, 0.0))  # no torque was held yet
    h = 1e-2
    for k_ in range(150):
        tau = open_loop_torque(k_ * h)
        dae.step(*tau, h)
        check_outputs(dae.outputs(), tau)
    # it moved: the check is not made at rest
    assert abs(dae.outputs()["theta11"] - START_ASYM[0]) > 0.05


def test_energy_balance_with_torque_and_friction_on_every_joint() -> None:
    """T(t) - T(0) = sum tau . dq (the torque is held over each step) - integral w^T F w."""
    p = P_ASYM
    dae = FiveBarDAE(p)
    dae.initialise(*START_ASYM)
    friction = np.array([p.friction11, p.friction21, p.friction12, p.friction22])

    def loss() -> float:
        o = dae.outputs()
        w11, w21, w12, w22 = (o[n] for n in STATE[4:])
        return float(friction @ np.array([w11, w21, w12 - w11, w22 - w21]) ** 2)

    h, work, dissipated = 1e-3, 0.0, 0.0
    t0 = dae.outputs()["kinetic_energy"]
    for k_ in range(2000):
        tau = open_loop_torque(k_ * h)
        before, q0 = loss(), dae.state[:2]
        dae.step(*tau, h)
        work += tau[0] * (dae.state[0] - q0[0]) + tau[1] * (dae.state[1] - q0[1])
        dissipated += 0.5 * h * (before + loss())
    delta = dae.outputs()["kinetic_energy"] - t0
    assert dissipated > 1e-5 and abs(work) > 1e-5
    assert abs(delta - (work - dissipated)) < 1e-6 * dissipated


# ------------------------------------------------------------------ the plant FMU
def test_plant_fmu_constraint_force_uses_the_torque_it_received(plant_fmu: Path) -> None:
    plant = Instance(plant_fmu, "asym")
    plant.initialise(**PLANT_PARAMETERS_ASYM)
    names = (*STATE, "x_E", "y_E", "lambda_x", "lambda_y", "kinetic_energy")
    check_outputs(dict(zip(names, plant.get(*names), strict=True)), (0.0, 0.0))
    h = 1e-2
    for k_ in range(100):
        tau = open_loop_torque(k_ * h)
        plant.set(tau1=tau[0], tau2=tau[1])
        plant.step(h)
        check_outputs(dict(zip(names, plant.get(*names), strict=True)), tau)
        # the next torque is set before the step that holds it: lambda still belongs to
        # the step that ended here (no output depends on the input)
        plant.set(tau1=-5.0 * tau[0], tau2=3.0 * tau[1])
        check_outputs(dict(zip(names, plant.get(*names), strict=True)), tau)
    plant.close()


# ------------------------------------------------------------------ the reference
def circle(t: float) -> tuple[float, float]:
    """E_d(t) = centre + radius (cos(rate t + phase), sin(rate t + phase))."""
    a = REF_ASYM.angular_rate * t + REF_ASYM.phase
    return (REF_ASYM.center_x + REF_ASYM.radius * math.cos(a),
            REF_ASYM.center_y + REF_ASYM.radius * math.sin(a))


def test_reference_at_a_non_unit_rate_and_a_phase_matches_finite_differences() -> None:
    """rate 1.7 rad/s, phase 0.4 rad: the chain rule's factors and the phase's sign show."""
    ref, h = REF_ASYM, 1e-5
    assert ref.angular_rate != 1.0 and ref.phase != 0.0
    for t in np.linspace(0.0, 2 * math.pi / ref.angular_rate, 29):
        x, y, xd, yd, xdd, ydd = ref.point(t)
        assert (x, y) == pytest.approx(circle(t), abs=1e-15)
        before, after = ref.point(t - h), ref.point(t + h)
        assert (after[0] - before[0]) / (2 * h) == pytest.approx(xd, abs=1e-9)
        assert (after[1] - before[1]) / (2 * h) == pytest.approx(yd, abs=1e-9)
        assert (after[2] - before[2]) / (2 * h) == pytest.approx(xdd, abs=1e-9)
        assert (after[3] - before[3]) / (2 * h) == pytest.approx(ydd, abs=1e-9)
        qd, qd_dot, qd_ddot = desired_active(P_ASYM, ref, t)
        # both chains put their tip on the circle at the phase-shifted angle
        th12 = k.chain_inverse_kinematics(P_ASYM, 1, x, y, "left")[1]
        th22 = k.chain_inverse_kinematics(P_ASYM, 2, x, y, "right")[1]
        e = tips(P_ASYM, (qd[0], qd[1], th12, th22))
        assert np.allclose(e, (*circle(t), *circle(t)), rtol=0, atol=1e-14)
        lo, hi = desired_active(P_ASYM, ref, t - h), desired_active(P_ASYM, ref, t + h)
        for i in range(2):
            fd_rate = math.remainder(hi[0][i] - lo[0][i], 2 * math.pi) / (2 * h)
            assert fd_rate == pytest.approx(qd_dot[i], abs=1e-8)
            assert (hi[1][i] - lo[1][i]) / (2 * h) == pytest.approx(qd_ddot[i], abs=1e-8)
    assert max(abs(v) for v in desired_active(P_ASYM, ref, 1.0)[2]) > 0.01  # not vacuous


def test_controller_fmu_reference_at_a_non_unit_rate_and_a_phase(controller_fmu: Path) -> None:
    ctrl = Instance(controller_fmu, "ref")
    ctrl.initialise(**P_ASYM.as_dict(), **REFERENCE_PARAMETERS_ASYM)
    names = ("x_ref", "y_ref", "theta11_ref", "theta21_ref", "omega11_ref", "omega21_ref")
    h, rows = 1e-4, []
    for _ in range(3):  # the first communication points, then a later stretch
        for _ in range(3):
            rows.append((ctrl.time, *ctrl.get(*names)))
            ctrl.step(h)
        ctrl.step(0.7)
    ctrl.close()
    for t, x, y, *_ in rows:
        assert (x, y) == pytest.approx(circle(t), abs=1e-15)
    for j in range(0, len(rows), 3):
        (t0, *a), _, (t2, *b) = rows[j:j + 3]
        qd, qd_dot, _ = desired_active(P_ASYM, REF_ASYM, 0.5 * (t0 + t2))
        for i in range(2):
            assert (b[2 + i] - a[2 + i]) / (t2 - t0) == pytest.approx(rows[j + 1][5 + i],
                                                                      abs=1e-6)
            assert rows[j + 1][5 + i] == pytest.approx(qd_dot[i], abs=1e-12)
            assert rows[j + 1][3 + i] == pytest.approx(qd[i], abs=1e-12)
