"""The five-bar as data (fmu_src/robots/fivebar.xml through fmu_src/robot) against the
hand-written five-bar model (fmu_src/model): closure, reduced dynamics in the actuated
coordinates, passive angles and integrated trajectories; then an asymmetric five-bar (bases
apart, unequal links and inertias, friction) written as MJCF from independent_model.P_ASYM.

Coordinates: the file's passive hinges are relative (theta12 = th12_abs - th11), the hand-
written model's absolute, so th12_abs = theta11 + theta12 and th22_abs = theta21 + theta22.
"""

from __future__ import annotations

import math
from pathlib import Path

import handwritten_dynamics as hd
import handwritten_kinematics as hand_kin
import numpy as np
import pytest
from independent_model import P_ASYM

from fmu_src.model import kinematics as hk
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE
from fmu_src.robot import kinematics as kin
from fmu_src.robot import load_model
from fmu_src.robot.reduction import reduced_dynamics, solve_passive
from fmu_src.robot.simulation import PlanarDAE, consistent_start

FIVEBAR = Path(__file__).resolve().parents[1] / "fmu_src" / "robots" / "fivebar.xml"
# the hand-written model's friction acts on each joint's own rate, as MJCF damping does
# (the passive hinges' on w12 - w11, w22 - w21): P_ASYM has friction on all four joints


def fivebar_mjcf(p: FiveBarParameters) -> str:
    """The five-bar with parameters p as MJCF (bases at (-d/2, 0) and (d/2, 0))."""
    def chain(i: int, x: float) -> str:
        l1, l2 = getattr(p, f"l{i}1"), getattr(p, f"l{i}2")
        ee = f'<site name="end_effector" pos="{l2!r} 0 0"/>' if i == 1 else ""
        return f"""
    <body name="link{i}1" pos="{x!r} 0 0">
      <joint name="theta{i}1" damping="{getattr(p, f'friction{i}1')!r}"/>
      <inertial mass="{getattr(p, f'm{i}1')!r}" pos="{getattr(p, f'r{i}1')!r} 0 0"
                diaginertia="1e-6 {getattr(p, f'Iz{i}1')!r} {getattr(p, f'Iz{i}1')!r}"/>
      <body name="link{i}2" pos="{l1!r} 0 0">
        <joint name="theta{i}2" damping="{getattr(p, f'friction{i}2')!r}"/>
        <inertial mass="{getattr(p, f'm{i}2')!r}" pos="{getattr(p, f'r{i}2')!r} 0 0"
                  diaginertia="1e-6 {getattr(p, f'Iz{i}2')!r} {getattr(p, f'Iz{i}2')!r}"/>
        <site name="tip{i}" pos="{l2!r} 0 0"/>
        {ee}
      </body>
    </body>"""
    half = 0.5 * p.base_distance
    return f"""<mujoco model="FiveBarAsym">
  <compiler angle="radian"/>
  <worldbody>{chain(1, -half)}{chain(2, half)}
  </worldbody>
  <equality><connect site1="tip1" site2="tip2"/></equality>
  <actuator>
    <motor name="tau1" joint="theta11"/>
    <motor name="tau2" joint="theta21"/>
  </actuator>
  <keyframe><key qpos="2.3 -1.25 1.1 0.78"/></keyframe>
</mujoco>"""


@pytest.fixture(scope="module", params=["paper", "asymmetric"])
def pair(request, tmp_path_factory):
    """(robot model from a file, the hand-written parameters it stands for)."""
    if request.param == "paper":
        return load_model(FIVEBAR), FiveBarParameters()
    path = tmp_path_factory.mktemp("asym") / "fivebar_asym.xml"
    path.write_text(fivebar_mjcf(P_ASYM))
    return load_model(path), P_ASYM


def to_absolute(q) -> tuple[float, float, float, float]:
    """File order (theta11, theta12_rel, theta21, theta22_rel) -> (th11, th21, th12, th22)."""
    return q[0], q[2], q[0] + q[1], q[2] + q[3]


def assembled_states(p: FiveBarParameters, count: int = 30, seed: int = 5):
    """Consistent states in assembly mode 'up' from the hand-written closed form, as
    (file-order q, actuated rates)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        th11, th21 = rng.uniform(-math.pi, math.pi, 2)
        try:
            th12, th22 = hk.passive_angles(p, th11, th21, "up")
        except Exception:  # noqa: BLE001 - unreachable: draw again
            continue
        if abs(math.sin(th12 - th22)) < 0.1:
            continue
        out.append(((th11, th12 - th11, th21, th22 - th21), tuple(rng.normal(size=2))))
    return out


def test_the_file_is_the_papers_five_bar() -> None:
    model = load_model(FIVEBAR)
    assert model.name == "FiveBar"
    assert model.joint_names == ("theta11", "theta12", "theta21", "theta22")
    assert [a.name for a in model.actuators] == ["tau1", "tau2"]
    assert model.gravity == (0.0, 0.0)
    p = FiveBarParameters()
    masses = {b.name: (b.mass, b.izz, b.com[0]) for b in model.bodies}
    assert masses == {"link11": (p.m11, p.Iz11, p.r11), "link12": (p.m12, p.Iz12, p.r12),
                      "link21": (p.m21, p.Iz21, p.r21), "link22": (p.m22, p.Iz22, p.r22)}


def test_closure_and_its_jacobian_match_the_hand_written_model(pair) -> None:
    model, p = pair
    rng = np.random.default_rng(1)
    # d q_abs / d q_file
    t = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [1, 1, 0, 0], [0, 0, 1, 1]], dtype=float)
    for _ in range(30):
        q = rng.uniform(-math.pi, math.pi, 4)
        qa = to_absolute(q)
        assert np.allclose(kin.closure(model, q), hand_kin.closure_residual(p, qa), rtol=0,
                           atol=1e-15)
        assert np.allclose(kin.closure_jacobian(model, q), hand_kin.closure_jacobian(p, qa) @ t,
                           rtol=0, atol=1e-15)


def test_reduced_dynamics_match_the_hand_written_model(pair) -> None:
    """M~ and V~ (including friction) in the actuated coordinates, to 1e-12 relative."""
    model, p = pair
    for q, w in assembled_states(p):
        ours = reduced_dynamics(model, q, w)
        theirs = hd.reduced_model(p, to_absolute(q), *w)
        assert np.allclose(ours.M, theirs.mass, rtol=1e-12, atol=0)
        v = ours.V + ours.G + ours.F @ np.array(w)
        assert np.allclose(v, theirs.velocity, rtol=1e-12, atol=1e-14)


def test_passive_angles_from_newton_are_the_closed_form_ones(pair) -> None:
    model, p = pair
    for q, _ in assembled_states(p, seed=9):
        guess = (q[1] + 0.05, q[3] - 0.05)
        q_p, _ = solve_passive(model, (q[0], q[2]), guess)
        th12, th22 = hk.passive_angles(p, q[0], q[2], "up")
        assert math.remainder(q[0] + q_p[0] - th12, 2 * math.pi) == pytest.approx(0, abs=1e-13)
        assert math.remainder(q[2] + q_p[1] - th22, 2 * math.pi) == pytest.approx(0, abs=1e-13)


def test_the_keyframe_start_is_todays_plant_start() -> None:
    """fivebar.xml's keyframe lands on the assembly today's plant picks from the paper's
    start (2.3, 1.1, guesses 0.7, 1.9): mode 'up'."""
    start = consistent_start(load_model(FIVEBAR))
    today = FiveBarDAE(FiveBarParameters()).initialise(2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
    assert today.mode == "up"
    th = to_absolute(start.q)
    assert th[2] == pytest.approx(today.theta12, abs=1e-14)
    assert th[3] == pytest.approx(today.theta22, abs=1e-14)


@pytest.mark.parametrize("torque", [(0.002, -0.003), (-0.004, 0.001)])
def test_trajectories_match_the_hand_written_plant(pair, torque) -> None:
    """2 s of held torques from the keyframe with start rates: every joint angle to 1e-10."""
    model, p = pair
    ours = PlanarDAE(model)
    start = ours.initialise(qvel=(0.3, 0.0, -0.2, 0.0))
    th = to_absolute(start.q)
    today = FiveBarDAE(p)
    today.initialise(th[0], th[1], 0.3, -0.2, th[2], th[3])
    worst = 0.0
    for _ in range(200):
        ours.step(torque, 0.01)
        today.step(*torque, 0.01)
        out = today.outputs()
        mine = to_absolute(ours.q)
        worst = max(worst, *(abs(a - out[n]) for a, n in
                             zip(mine, ("theta11", "theta21", "theta12", "theta22"),
                                 strict=True)))
    assert np.max(np.abs(ours.q - np.array(start.q))) > 0.1  # it moved (friction slows it)
    assert worst < 1e-10
