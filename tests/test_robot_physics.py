"""Physics of the generic robot layer on every shipped robot: the closure held at every
communication point, energy conserved without inputs and friction (kinetic plus potential
under gravity), the power balance with friction, derivatives against finite differences,
the reduced model against the KKT solve, the singularity measures, and parameters."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fmu_src.robot import kinematics as kin
from fmu_src.robot import load_model, parameters, with_parameters
from fmu_src.robot.dynamics import (
    constrained_accelerations,
    kinetic_energy,
    mass_matrix,
    potential_energy,
)
from fmu_src.robot.reduction import (
    merge,
    parallel_singularity_measure,
    passive_rates,
    projection,
    reduced_dynamics,
    serial_singularity_measure,
    solve_passive,
    split,
)
from fmu_src.robot.simulation import PlanarDAE, consistent_start

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
SHIPPED = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
# held inputs that keep each robot clear of its singularities for 2 s (the hanging vertical
# five-bar falls into one within 0.3 s from its keyframe without a torque)
HELD = {"FiveBar": 0.001, "ThreeRRR": 0.001, "FiveBarVertical": (-0.2, 0.2)}


def held(model) -> np.ndarray:
    return np.broadcast_to(np.asarray(HELD[model.name], dtype=float),
                           (len(model.actuated),)).copy()


@pytest.fixture(scope="module", params=SHIPPED)
def model(request):
    return load_model(ROBOTS / request.param)


def nearby_states(model, count: int = 10, seed: int = 2):
    """Consistent (q, q_a') near the keyframe: actuated coordinates perturbed, passive ones
    from Newton (so the assembly mode is the keyframe's)."""
    rng = np.random.default_rng(seed)
    start = consistent_start(model)
    q_a0, q_p0 = split(model, start.q)
    out = []
    for _ in range(count):
        q_a = np.array(q_a0) + rng.uniform(-0.05, 0.05, len(q_a0))
        q_p, _ = solve_passive(model, q_a, q_p0)
        out.append((np.array(merge(model, q_a, q_p)), rng.normal(size=len(q_a0))))
    return out


def full_rates(model, q, qd_a) -> np.ndarray:
    qd = np.zeros(model.nq)
    qd[list(model.actuated)] = qd_a
    qd[list(model.passive)] = passive_rates(model, q, qd_a)
    return qd


# ---------------------------------------------------------------------- derivatives
def test_closure_jacobian_is_the_derivative_of_the_closure(model) -> None:
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, model.nq)
        jac = np.array(kin.closure_jacobian(model, q))
        for k in range(model.nq):
            e = np.zeros(model.nq)
            e[k] = h
            fd = (np.array(kin.closure(model, q + e)) - np.array(kin.closure(model, q - e))) / (
                2 * h)
            assert np.allclose(jac[:, k], fd, rtol=0, atol=1e-9)


def test_gamma_is_the_time_derivative_of_phi_q_times_the_rates(model) -> None:
    rng = np.random.default_rng(6)
    h = 1e-6
    for _ in range(10):
        q, qd = rng.uniform(-math.pi, math.pi, model.nq), rng.normal(size=model.nq)
        ahead = np.array(kin.closure_jacobian(model, q + h * qd)) @ qd
        behind = np.array(kin.closure_jacobian(model, q - h * qd)) @ qd
        assert np.allclose(kin.closure_bias(model, q, qd), (ahead - behind) / (2 * h),
                           rtol=0, atol=1e-8)


def test_s_prime_times_the_rates_is_the_derivative_of_s_along_the_motion(model) -> None:
    """c = S' q_a': finite differences of S along the consistent path q(t +- h)."""
    h = 1e-6
    for q, qd_a in nearby_states(model):
        red = reduced_dynamics(model, q, qd_a)
        q_a, q_p = split(model, q)
        path = []
        for sign in (1.0, -1.0):
            qa = np.array(q_a) + sign * h * qd_a
            path.append(projection(model, merge(model, qa, solve_passive(model, qa, q_p)[0])))
        fd = (path[0] - path[1]) / (2 * h) @ qd_a
        assert np.allclose(red.c, fd, rtol=1e-6, atol=1e-7)
        # and S maps actuated rates to rates that keep the closure
        assert np.max(np.abs(np.array(kin.closure_jacobian(model, q)) @ red.qd)) < 1e-14


def test_the_reduced_model_gives_the_kkt_accelerations(model) -> None:
    rng = np.random.default_rng(7)
    for q, qd_a in nearby_states(model):
        u = rng.normal(size=len(model.actuated))
        red = reduced_dynamics(model, q, qd_a)
        qdd, _ = constrained_accelerations(model, q, red.qd, u)
        assert np.allclose(red.accelerations(u), qdd[list(model.actuated)], rtol=1e-10,
                           atol=1e-10)
        assert np.allclose(red.S @ red.accelerations(u) + red.c, qdd, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------- simulation
def test_closure_holds_at_every_communication_point(model) -> None:
    dae = PlanarDAE(model)
    dae.initialise()
    u = held(model)
    for _ in range(100):
        dae.step(u, 0.01)
        out = dae.outputs()
        residuals = [v for k, v in out.items() if k.startswith("closure_")]
        assert len(residuals) == 2 * model.nc
        assert max(abs(v) for v in residuals) <= 1e-12


def _frictionless(model):
    return with_parameters(model, {f"{j.name}.damping": 0.0 for j in model.joints})


def test_energy_is_conserved_without_inputs_and_friction(model) -> None:
    """T + U - u . gear q_a over 2 s from the keyframe without friction: a held input is a
    conservative force with potential -u . gear q_a (zero input on the horizontal robots)."""
    free = _frictionless(model)
    qvel = [0.0] * free.nq
    if free.gravity == (0.0, 0.0):  # under gravity it starts from rest and falls
        for k in free.actuated:
            qvel[k] = 0.4 if k == free.actuated[0] else -0.25
    dae = PlanarDAE(free, tolerance=1e-11)
    dae.initialise(qvel=qvel)
    u = held(free) if free.gravity != (0.0, 0.0) else np.zeros(len(free.actuated))
    gear = np.array([a.gear for a in free.actuators])

    def kinetic() -> float:
        return kinetic_energy(free, dae.q, dae.qd)

    def potential() -> float:
        return potential_energy(free, dae.q) - float((u * gear) @ dae.q[list(free.actuated)])

    e0 = kinetic() + potential()
    worst, largest = 0.0, kinetic()
    for _ in range(40):
        dae.step(u, 0.05)
        t = kinetic()
        worst, largest = max(worst, abs(t + potential() - e0)), max(largest, t)
    assert largest > 1e-3
    assert worst <= 1e-9 * largest


def test_power_balance_with_friction_and_inputs() -> None:
    """dE/dt = u . gear q_a' - sum_k d_k q_k'^2 on the vertical five-bar (gravity, damping on
    every joint's own rate): central differences of E along the integrated motion."""
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    u = held(model)
    dae = PlanarDAE(model, tolerance=1e-12)
    dae.initialise()
    damping = np.array([j.damping for j in model.joints])
    gear = np.array([a.gear for a in model.actuators])
    h = 2e-5

    def energy() -> float:
        return kinetic_energy(model, dae.q, dae.qd) + potential_energy(model, dae.q)

    for _ in range(4):
        dae.step(u, 0.1)
        before = energy()
        dae.step(u, h)
        qd = dae.qd
        power = float((u * gear) @ qd[list(model.actuated)] - damping @ (qd * qd))
        dae.step(u, h)
        rate = (energy() - before) / (2 * h)
        assert abs(power) > 1e-3
        assert rate == pytest.approx(power, rel=1e-6)


# ---------------------------------------------------------------------- measures
def test_the_parallel_measure_of_the_five_bar_is_the_distal_links_angle() -> None:
    """Unit columns +-u12, -+u22: singular values sqrt(1 +- |cos a|), a the angle between the
    distal links; zero exactly when they align."""
    model = load_model(ROBOTS / "fivebar.xml")
    for q, _ in nearby_states(model):
        a = (q[0] + q[1]) - (q[2] + q[3])
        expected = math.sqrt(1.0 - abs(math.cos(a)))
        assert parallel_singularity_measure(model, q) == pytest.approx(expected, abs=1e-12)
    aligned = [0.4, -0.9, 1.0, 0.0]
    aligned[3] = aligned[0] + aligned[1] - aligned[2]  # th12_abs = th22_abs
    assert parallel_singularity_measure(model, aligned) < 1e-12


def test_the_serial_measure_vanishes_when_a_leg_is_stretched() -> None:
    model = load_model(ROBOTS / "fivebar.xml")
    stretched = (2.0, 0.0, 0.5, 1.4)  # theta12 = 0: chain 1 straight
    assert serial_singularity_measure(model, stretched) < 1e-12
    start = consistent_start(model)
    assert serial_singularity_measure(model, start.q) > 0.05


def test_the_start_is_consistent_and_not_singular(model) -> None:
    start = consistent_start(model)
    assert max(map(abs, kin.closure(model, start.q))) <= 1e-14 * model.length_scale
    assert start.singularity > 0.1
    assert serial_singularity_measure(model, start.q) > 0.01


# ---------------------------------------------------------------------- parameters
def test_mass_matrix_is_linear_in_the_inertial_parameters(model) -> None:
    names = parameters(model)
    doubled = with_parameters(model, {n: 2 * v for n, v in names.items()
                                      if n.endswith(".mass") or n.endswith(".Izz")})
    q = np.array(consistent_start(model).q)
    assert np.allclose(mass_matrix(doubled, q), 2 * np.array(mass_matrix(model, q)),
                       rtol=1e-14, atol=0)
    assert parameters(model) == names  # the original model is untouched


def test_link_lengths_are_parameters() -> None:
    model = load_model(ROBOTS / "fivebar.xml")
    longer = with_parameters(model, {"link12.pos_x": 0.15, "tip1.pos_x": 0.2,
                                     "end_effector.pos_x": 0.2})
    q = (0.3, 0.4, 0.0, 0.0)
    x, y, _ = kin.end_effector_pose(longer, q)
    assert (x, y) == pytest.approx((0.15 * math.cos(0.3) + 0.2 * math.cos(0.7),
                                    0.15 * math.sin(0.3) + 0.2 * math.sin(0.7)), abs=1e-15)
    with pytest.raises(ValueError, match="no parameter 'link12.length'"):
        with_parameters(model, {"link12.length": 0.1})
    with pytest.raises(ValueError, match="must be positive"):
        with_parameters(model, {"link11.mass": 0.0})
