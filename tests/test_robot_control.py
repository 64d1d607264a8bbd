"""The generic computed-torque numerics (fmu_src/robot/control.py) on the shipped robots: the
circle reference on the closure, its rates and accelerations against central differences,
the mode labels, the passive reconstruction, and on fivebar.xml the hand-written five-bar's
reference (fmu_src/model/reference.py) and law (fmu_src/model/control.py) to 1e-10.

MJCF passive hinges are relative (theta12 = th12_abs - theta11); the actuated ones are
relative to the world, i.e. the hand-written absolute angles.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from fmu_src.model import control as five_control
from fmu_src.model import kinematics as five_kin
from fmu_src.model import reference as five_ref
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.robot import AssemblyError, RobotError, SingularConfiguration, load_model
from fmu_src.robot import control as C
from fmu_src.robot.kinematics import closure, end_effector_pose

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
# a circle inside each robot's workspace: (file, radius) centred on the keyframe's end effector
CIRCLES = {"fivebar.xml": 0.02, "threerrr.xml": 0.02, "fivebar_vertical.xml": 0.02}
PAPER_CIRCLE = C.Circle(0.0, 0.19, 0.01, 1.0, 0.0)  # paper section IV (reference.py defaults)


def robot(name: str):
    model = load_model(ROBOTS / name)
    q_start = C.start_posture(model)
    x, y, _ = end_effector_pose(model, q_start)
    circle = C.Circle(x, y, CIRCLES[name], 1.0, 0.3)
    return model, q_start, circle


def sweep(model, circle, state, times):
    """The references at the given (increasing) times, each solve from the previous one."""
    out = []
    for t in times:
        ref = C.reference_at(model, circle, t, state)
        state = ref.state
        out.append(ref)
    return out


@pytest.mark.parametrize("name", sorted(CIRCLES))
def test_reference_is_on_the_closure_and_the_circle(name):
    model, q_start, circle = robot(name)
    state = C.reference_start(model, q_start)
    refs = sweep(model, circle, state, [0.01 * k for k in range(700)])  # > one revolution
    phi0 = end_effector_pose(model, q_start)[2]
    for t, ref in zip([0.01 * k for k in range(700)], refs, strict=True):
        assert max(abs(v) for v in closure(model, ref.q)) <= 1e-12
        x, y, phi = end_effector_pose(model, ref.q)
        xd, yd = circle.point(t)[:2]
        assert abs(x - xd) <= 1e-12 and abs(y - yd) <= 1e-12
        if model.dof == 3:  # the platform angle held at its keyframe value
            assert abs(phi - phi0) <= 1e-12 and ref.phi == phi0
        assert C.mode_labels(model, ref.q) == state.labels  # one working mode throughout


@pytest.mark.parametrize("name", sorted(CIRCLES))
def test_reference_rates_and_accelerations_match_central_differences(name):
    """q' against (q(t+h) - q(t-h)) / 2h and q'' against the same of q'; h = 1e-4 s, so the
    truncation (h^2/6 |q'''| ~ 1e-9) and the Newton round-off (~1e-13 / 2h ~ 1e-9) stay far
    below the stated 1e-6."""
    model, q_start, circle = robot(name)
    state = sweep(model, circle, C.reference_start(model, q_start), [0.0])[0].state
    h = 1e-4
    for t in (0.5, 1.7, 3.1, 4.6):
        before, here, after = sweep(model, circle, state, [t - h, t, t + h])
        for k in range(model.nq):
            rate = (after.q[k] - before.q[k]) / (2 * h)
            accel = (after.qd[k] - before.qd[k]) / (2 * h)
            assert abs(rate - here.qd[k]) <= 1e-6, (k, rate, here.qd[k])
            assert abs(accel - here.qdd[k]) <= 1e-6, (k, accel, here.qdd[k])
        state = after.state


def test_fivebar_reference_equals_the_hand_written_one():
    """fivebar.xml's reference from the keyframe's working mode is today's controller's
    (working modes left/right) on the paper's circle, joint by joint, over 20 s. At
    asymmetric robots, other circles, rates and phases and every working mode (where a
    base or length mix-up shows, which the paper's symmetric robot hides):
    tests/test_fivebar_fast_paths.py."""
    model = load_model(ROBOTS / "fivebar.xml")
    p = FiveBarParameters()
    state = C.reference_start(model, C.start_posture(model))
    names = model.joint_names
    worst = 0.0
    for k in range(0, 20001, 50):
        t = k * 1e-3
        ref = C.reference_at(model, PAPER_CIRCLE, t, state)
        state = ref.state
        qd, qd_dot, qd_ddot = five_ref.desired_active(p, five_ref.CircleReference(), t)
        x, y = PAPER_CIRCLE.point(t)[:2]
        th12 = five_kin.chain_inverse_kinematics(p, 1, x, y, "left")[1]
        th22 = five_kin.chain_inverse_kinematics(p, 2, x, y, "right")[1]
        want = {"theta11": qd[0], "theta21": qd[1],
                "theta12": math.remainder(th12 - qd[0], 2 * math.pi),
                "theta22": math.remainder(th22 - qd[1], 2 * math.pi)}
        for j, name in enumerate(names):
            worst = max(worst, abs(ref.q[j] - want[name]))
        a, ad, add = ref.actuated(model)
        worst = max(worst, *(abs(u - v) for u, v in zip(a + ad + add,
                                                        list(qd + qd_dot + qd_ddot),
                                                        strict=True)))
    assert worst <= 1e-10


@pytest.mark.parametrize("tau_max", [0.0, 0.05])
def test_fivebar_law_equals_the_hand_written_one(tau_max):
    """The same measurements, reference, integral state and gains (the paper's LMI gains and
    a full Ki) give today's torques, errors and u to 1e-10; tau_max as ctrlrange +-tau_max,
    with the same saturation flag (the integral's hold)."""
    model = load_model(ROBOTS / "fivebar.xml")
    p = FiveBarParameters()
    guess, label = C.assembly_label(model, [2.3, 1.1], [-0.93, 0.93])
    lo, hi = ([-tau_max] * 2, [tau_max] * 2) if tau_max else C.ctrl_limits(model)
    kp, kv, ki = five_control.PAPER_KP, five_control.PAPER_KV, ((0.3, 0.1), (-0.2, 0.5))
    gains = five_control.Gains(kp, kv, ki)
    rng = random.Random(17)
    saturated = 0
    for _ in range(200):
        qa = [2.3 + rng.uniform(-0.3, 0.3), 1.1 + rng.uniform(-0.3, 0.3)]
        w = [rng.uniform(-2, 2) for _ in range(2)]
        qd = [qa[0] + rng.uniform(-0.2, 0.2), qa[1] + rng.uniform(-0.2, 0.2)]
        qd_dot = [rng.uniform(-1, 1) for _ in range(2)]
        qd_ddot = [rng.uniform(-1, 1) for _ in range(2)]
        z = [rng.uniform(-1, 1) for _ in range(2)]
        old = five_control.computed_torque(p, gains, tuple(qa), tuple(w), tuple(qd),
                                           tuple(qd_dot), tuple(qd_ddot), "up", tau_max,
                                           1e-3, tuple(z))
        new = C.control_law(model, kp, kv, ki, qa, w, guess, label, qd, qd_dot, qd_ddot, z,
                            lo, hi)
        for a, b in zip(old.tau + old.error + old.error_rate + old.u,
                        new.ctrl + new.error + new.error_rate + new.u, strict=True):
            assert abs(a - b) <= 1e-10
        assert new.saturated == old.saturated
        saturated += new.saturated
        guess = [new.q[k] for k in model.passive]
    if tau_max:
        assert 0 < saturated < 200  # both branches of the clip were exercised


def test_error_is_the_shortest_angle_for_hinges():
    """A measured hinge angle 2 pi away from the reference is no error (today's rule)."""
    model = load_model(ROBOTS / "fivebar.xml")
    guess, label = C.assembly_label(model, [2.3, 1.1], [-0.93, 0.93])
    lo, hi = C.ctrl_limits(model)
    eye = ((1.0, 0.0), (0.0, 1.0))
    out = C.control_law(model, eye, eye, eye, [2.3, 1.1], [0.0, 0.0], guess, label,
                        [2.3 + 2 * math.pi + 0.01, 1.1], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
                        lo, hi)
    assert abs(out.error[0] - 0.01) <= 1e-12 and out.error[1] == 0.0


def test_reference_refuses_a_changed_working_mode():
    """A state whose labels are not those of the posture the solve reaches is refused, naming
    which mode changed (what a reference crossing a singularity would trigger)."""
    model, q_start, circle = robot("threerrr.xml")
    state = C.reference_start(model, q_start)
    flipped = C.ReferenceState(state.q, (-state.labels[0], state.labels[1]), state.phi)
    with pytest.raises(SingularConfiguration, match="changes working mode"):
        C.reference_at(model, circle, 0.0, flipped)
    flipped = C.ReferenceState(state.q, (state.labels[0], -state.labels[1]), state.phi)
    with pytest.raises(SingularConfiguration, match="changes assembly mode"):
        C.reference_at(model, circle, 0.0, flipped)


def test_reference_outside_the_workspace_is_one_clear_error():
    model, q_start, _ = robot("fivebar.xml")
    state = C.reference_start(model, q_start)
    with pytest.raises(AssemblyError, match="no posture for the reference"):
        C.reference_at(model, C.Circle(0.0, 0.19, 0.3, 1.0, 0.0), 0.0, state)


def test_reconstruction_keeps_the_assembly_mode_and_fails_clearly():
    model = load_model(ROBOTS / "fivebar.xml")
    guess, label = C.assembly_label(model, [2.3, 1.1], [-0.93, 0.93])
    q, _ = C.reconstruct(model, [2.3, 1.1], [0.0, 0.0], guess, label)
    assert max(abs(v) for v in closure(model, q)) <= 1e-12
    with pytest.raises(AssemblyError, match="left the assembly mode"):
        C.reconstruct(model, [2.3, 1.1], [0.0, 0.0], guess, -label)
    three, q3, _ = robot("threerrr.xml")
    a3 = [q3[k] for k in three.actuated]
    p3, label3 = C.assembly_label(three, a3, [q3[k] for k in three.passive])
    with pytest.raises(AssemblyError, match="cannot be reconstructed"):  # leg 1 turned away
        C.reconstruct(three, [a3[0] + math.pi, a3[1], a3[2]], [0.0] * 3, p3, label3)
    with pytest.raises(RobotError, match="measurement theta21_rate"):
        C.control_law(model, ((1, 0), (0, 1)), ((1, 0), (0, 1)), ((0, 0), (0, 0)),
                      [2.3, 1.1], [0.0, math.nan], guess, label, [2.3, 1.1], [0, 0], [0, 0],
                      [0, 0], *C.ctrl_limits(model))


def test_the_control_is_the_joint_force_over_the_gear(tmp_path):
    """A motor with gear 2.5 puts out tau / 2.5 for the same joint force (the shipped robots
    all have gear 1), and its limits apply to the control, not to the force."""
    text = (ROBOTS / "fivebar.xml").read_text()
    geared = tmp_path / "geared.xml"
    geared.write_text(text.replace('joint="theta11" gear="1"',
                                   'joint="theta11" gear="2.5" ctrlrange="-0.0005 0.0005"'))
    args = dict(q_a=[2.3, 1.1], qd_a=[0.3, -0.2], ref_a=[2.4, 1.0], ref_rate_a=[0.1, 0.0],
                ref_acc_a=[0.5, -0.5], z=[0.0, 0.0])
    eye = ((3.0, 0.0), (0.0, 3.0))
    out = {}
    for name, path in (("plain", ROBOTS / "fivebar.xml"), ("geared", geared)):
        model = load_model(path)
        guess, label = C.assembly_label(model, [2.3, 1.1], [-0.93, 0.93])
        out[name] = C.control_law(model, eye, eye, eye, guess_p=guess, label=label,
                                  ctrl_min=C.ctrl_limits(model)[0],
                                  ctrl_max=C.ctrl_limits(model)[1], **args)
    plain, geared_out = out["plain"], out["geared"]
    assert geared_out.tau == plain.tau
    assert abs(plain.tau[0] / 2.5) > 0.0005 and geared_out.ctrl[0] == math.copysign(
        0.0005, plain.tau[0]) and geared_out.saturated
    assert geared_out.ctrl[1] == plain.ctrl[1]
    unclipped = C.control_law(load_model(geared), eye, eye, eye, guess_p=guess, label=label,
                              ctrl_min=[-1.0, -1.0], ctrl_max=[1.0, 1.0], **args)
    assert abs(unclipped.ctrl[0] - plain.tau[0] / 2.5) <= 1e-15
