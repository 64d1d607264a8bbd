"""Every shipped robot file against an independent engine: Pinocchio reads the same file
(pinocchio_reference.py) and gives M, bias forces, site positions, Jacobians and classical
accelerations; its DAE, integrated through a KKT solve by scipy, must match ours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from pinocchio_reference import PinocchioRobot  # noqa: E402

from fmu_src.robot import dynamics as dyn  # noqa: E402
from fmu_src.robot import kinematics as kin  # noqa: E402
from fmu_src.robot import load_model  # noqa: E402
from fmu_src.robot.simulation import PlanarDAE  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
SHIPPED = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
# held inputs for the 2 s runs and the start rates: chosen to move every joint well clear of
# the singularities (checked by the runs themselves, which refuse a singular step)
RUNS = {
    "fivebar.xml": ((0.002, -0.003), {0: 0.3, 2: -0.2}),
    "threerrr.xml": ((0.003, -0.002, 0.001), {0: 0.1}),
    "fivebar_vertical.xml": ((-0.2, 0.2), {}),  # swings under gravity from rest
}


@pytest.fixture(scope="module", params=SHIPPED)
def robot(request, tmp_path_factory):
    path = ROBOTS / request.param
    return request.param, load_model(path), PinocchioRobot(path, tmp_path_factory.mktemp("pin"))


def configurations(model, count: int = 12, seed: int = 3):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-np.pi, np.pi, model.nq), rng.normal(size=model.nq))
            for _ in range(count)]


def test_both_readers_see_the_same_joints(robot) -> None:
    _, model, ref = robot
    assert list(model.joint_names) == ref.joint_names
    assert np.array_equal([j.damping for j in model.joints], ref.damping)


def test_mass_matrix_bias_and_gravity_match_pinocchio(robot) -> None:
    _, model, ref = robot
    for q, v in configurations(model):
        m = np.array(dyn.mass_matrix(model, q))
        assert np.max(np.abs(m - ref.mass_matrix(q))) < 1e-12 * np.max(np.abs(m))
        ours = np.array(dyn.velocity_terms(model, q, v)) + np.array(dyn.gravity_terms(model, q))
        theirs = ref.bias(q, v)
        assert np.max(np.abs(ours - theirs)) < 1e-12 * max(1.0, np.max(np.abs(theirs)))
        assert np.max(np.abs(np.array(dyn.gravity_terms(model, q)) - ref.gravity(q))) < 1e-12


def test_sites_and_their_jacobians_match_pinocchio(robot) -> None:
    _, model, ref = robot
    for q, v in configurations(model):
        for site, pos in zip(model.sites, kin.site_positions(model, q), strict=True):
            if site.body < 0:  # Pinocchio fuses the fixed root body away with its sites
                continue
            fid = ref.model.getFrameId(site.name)
            assert np.max(np.abs(np.array(pos) - ref.frame_position(q, fid)[:2])) < 1e-14
        assert np.max(np.abs(np.array(kin.closure(model, q)) - ref.closure(q))) < 1e-14
        assert np.max(np.abs(np.array(kin.closure_jacobian(model, q))
                             - ref.closure_jacobian(q))) < 1e-13
        assert np.max(np.abs(np.array(kin.closure_bias(model, q, v))
                             - ref.closure_bias(q, v))) < 1e-12
        jac = ref.frame_jacobian(q, ref.ee)
        ours = np.array(kin.end_effector_jacobian(model, q))
        assert np.max(np.abs(ours[:2] - jac[:2])) < 1e-13
        assert np.max(np.abs(ours[2] - jac[5])) < 1e-13  # the body's angular rate about z


def test_constrained_accelerations_and_forces_match_pinocchio(robot) -> None:
    """The KKT solve (q'' and the closure forces lambda) at consistent states with inputs."""
    _, model, ref = robot
    rng = np.random.default_rng(8)
    dae = PlanarDAE(model)
    dae.initialise()
    for _ in range(5):
        u = rng.normal(scale=0.01, size=len(model.actuated))
        dae.step(u, 0.02)
        q, qd = dae.q, dae.qd
        qdd, lam = dyn.constrained_accelerations(model, q, qd, u)
        pqdd, plam = ref.accelerations_and_forces(q, qd, u)
        assert np.allclose(qdd, pqdd, rtol=1e-10, atol=1e-10)
        assert np.allclose(lam, plam, rtol=1e-10, atol=1e-12)
        out = dae.outputs()
        assert [out[f"constraint_force[{i + 1}]"] for i in range(model.nc)] == (
            pytest.approx(list(plam), rel=1e-9, abs=1e-12))
        assert out["kinetic_energy"] == pytest.approx(0.5 * qd @ ref.mass_matrix(q) @ qd,
                                                      rel=1e-12)


def _inputs(name: str, model):
    u, rates = RUNS[name]
    qvel = [0.0] * model.nq
    for k, w in rates.items():
        qvel[k] = w
    return np.asarray(u, dtype=float), qvel


def test_trajectories_match_pinocchio_over_two_seconds(robot) -> None:
    """2 s of held inputs from the keyframe: joint positions to 1e-8 rad at every 0.05 s,
    closure residual <= 1e-12 m at every communication point."""
    name, model, ref = robot
    u, qvel = _inputs(name, model)
    dae = PlanarDAE(model, tolerance=1e-11)
    start = dae.initialise(qvel=qvel)
    h, n = 0.05, 40
    ours = [dae.q.copy()]
    worst_closure = 0.0
    for _ in range(n):
        dae.step(u, h)
        ours.append(dae.q.copy())
        worst_closure = max(worst_closure, float(np.max(np.abs(kin.closure(model, dae.q)))))
    times = np.arange(n + 1) * h
    theirs = ref.integrate(np.array(start.q), np.array(start.qd), u, times)
    assert worst_closure <= 1e-12
    gap = np.max(np.abs(np.array(ours) - theirs))
    moved = np.max(np.abs(np.array(ours)[-1] - np.array(ours)[0]))
    assert moved > 0.2, f"{name}: the run hardly moves ({moved:.3g} rad): a weak test"
    assert gap < 1e-8, f"{name}: joint positions differ from Pinocchio's by {gap:.3g} rad"
