"""The MJCF contract: files outside the planar subset are refused with one line naming the file,
the element, its line and the fix; the subset's features mean what MuJoCo says they mean."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from fmu_src.robot import RobotFileError, load_model
from fmu_src.robot import dynamics as dyn
from fmu_src.robot import kinematics as kin

FIVEBAR = (Path(__file__).resolve().parents[1] / "fmu_src" / "robots" / "fivebar.xml").read_text()


def edited(old: str, new: str) -> str:
    assert old in FIVEBAR, old
    return FIVEBAR.replace(old, new, 1)


# (what, file text, text on the offending line, words the message must contain)
BAD = [
    ("non-planar hinge axis",
     edited('<joint name="theta12" type="hinge" axis="0 0 1"/>',
            '<joint name="theta12" type="hinge" axis="1 0 0"/>'),
     'name="theta12"', ["not along z", 'axis="0 0 1"']),
    ("slide axis out of the plane",
     edited('<joint name="theta12" type="hinge" axis="0 0 1"/>',
            '<joint name="theta12" type="slide" axis="0 0.5 1"/>'),
     'name="theta12"', ["leaves the xy plane"]),
    ("free joint",
     edited('<joint name="theta12" type="hinge" axis="0 0 1"/>', '<freejoint name="theta12"/>'),
     'freejoint', ["not planar"]),
    ("ball joint",
     edited('<joint name="theta12" type="hinge" axis="0 0 1"/>',
            '<joint name="theta12" type="ball"/>'),
     'name="theta12"', ["not planar"]),
    ("body tilted out of the plane",
     edited('<body name="link12" pos="0.102 0 0">',
            '<body name="link12" pos="0.102 0 0" quat="0.9 0.1 0 0">'),
     'name="link12"', ["rotates out of the xy plane"]),
    ("connect to a missing site",
     edited('<connect site1="tip1" site2="tip2"/>', '<connect site1="tip1" site2="tip9"/>'),
     "<connect", ['site2="tip9" names no site', '<site name="tip9"/>']),
    ("connect in the body/anchor form",
     edited('<connect site1="tip1" site2="tip2"/>',
            '<connect body1="link12" body2="link22" anchor="0.18 0 0"/>'),
     "<connect", ["body1/body2/anchor", "site1"]),
    ("more actuators than degrees of freedom",
     edited('<motor name="tau2" joint="theta21" gear="1"/>',
            '<motor name="tau2" joint="theta21" gear="1"/>\n    '
            '<motor name="tau3" joint="theta12" gear="1"/>'),
     'name="tau3"', ["3 motors", "more than the 2 degrees of freedom"]),
    ("body without an inertial",
     edited('<inertial mass="1.2" pos="0.09 0 0" diaginertia="1e-5 0.0013 0.0013"/>\n'
            '        <geom type="capsule" fromto="0 0 0 0.18 0 0" size="0.005" contype="0" '
            'conaffinity="0"/>\n        <site name="tip1"',
            '<site name="tip1"'),
     'name="link12"', ["no <inertial>", "positive mass"]),
    ("body with zero mass",
     edited('<inertial mass="0.8" pos="0.05 0 0"', '<inertial mass="0" pos="0.05 0 0"'),
     '<inertial mass="0"', ["must be positive"]),
    ("keyframe that cannot be assembled",
     edited('<body name="link21">', '<body name="link21" pos="1.0 0 0">'),
     "<key ", ["cannot be assembled", "no assembly found"]),
    ("keyframe of the wrong length",
     edited('<key qpos="2.3 -0.93 1.1 0.93"/>', '<key qpos="2.3 -0.93 1.1"/>'),
     "<key ", ["3 numbers for 4 joint coordinates"]),
    ("joint stiffness (a spring the model does not have)",
     edited('<joint name="theta11" type="hinge" axis="0 0 1"/>',
            '<joint name="theta11" type="hinge" axis="0 0 1" stiffness="2"/>'),
     'name="theta11"', ['stiffness="2"']),
    ("a tendon",
     edited("  <equality>", '  <tendon><fixed name="t"><joint joint="theta11" coef="1"/>'
                            "</fixed></tendon>\n  <equality>"),
     "<tendon>", ["outside the supported MJCF subset"]),
    ("a weld closure",
     edited('<connect site1="tip1" site2="tip2"/>', '<weld body1="link12" body2="link22"/>'),
     "<weld", ["<connect site1"]),
    # MJCF's namespaces are separate, but <body>.pos_x and <site>.pos_x are one parameter:
    # with_parameters gave the body link22 the site's position (0.18 for 0.102 m)
    ("a site named as a body",
     edited('<site name="tip2"', '<site name="link22"').replace('site2="tip2"',
                                                                 'site2="link22"'),
     '<site name="link22"', ["has the name of a body", "link22.pos_x", "rename the site"]),
    # an unknown class gave no defaults: the class's attributes silently dropped (MuJoCo
    # refuses it)
    ("a class that is not defined",
     edited('<joint name="theta11" type="hinge"', '<joint name="theta11" class="arm" '
                                                  'type="hinge"'),
     'name="theta11"', ['class="arm" names no <default class="arm">']),
    ("a childclass that is not defined",
     edited('<body name="link11">', '<body name="link11" childclass="arm">'),
     'name="link11"', ['childclass="arm" names no <default class="arm">']),
    ("ctrllimited without a ctrlrange",
     edited('<motor name="tau2" joint="theta21" gear="1"/>',
            '<motor name="tau2" joint="theta21" gear="1" ctrllimited="true"/>'),
     'name="tau2"', ['ctrllimited="true" needs ctrlrange']),
    # an end effector that cannot move: the plant started at a "serial singularity"
    ("an end effector on the world",
     edited('<site name="end_effector" pos="0.18 0 0"/>', '').replace(
         "<worldbody>", '<worldbody>\n    <site name="end_effector" pos="0 0.19 0"/>'),
     '<site name="end_effector"', ["cannot move", "on the world"]),
    ("an end effector on a body welded to the world",
     edited('<site name="end_effector" pos="0.18 0 0"/>', '').replace(
         "</worldbody>", '  <body name="stand" pos="0 0.2 0">\n      <inertial mass="1" '
         'pos="0 0 0" diaginertia="1 1 1"/>\n      <site name="end_effector"/>\n    </body>'
         "\n  </worldbody>"),
     '<site name="end_effector"', ["cannot move", "body stand, welded to the world"]),
    ("a position actuator",
     edited('<motor name="tau2" joint="theta21" gear="1"/>',
            '<position name="tau2" joint="theta21" kp="10"/>'),
     "<position", ["<motor joint="]),
]


@pytest.mark.parametrize("what, text, marker, words", BAD, ids=[b[0] for b in BAD])
def test_a_file_outside_the_subset_is_refused_in_one_line(tmp_path, what, text, marker,
                                                          words) -> None:
    path = tmp_path / "robot.xml"
    path.write_text(text)
    with pytest.raises(RobotFileError) as info:
        load_model(path)
    message = str(info.value)
    assert "\n" not in message
    line = next(i for i, s in enumerate(text.splitlines(), start=1) if marker in s)
    assert message.startswith(f"{path}:{line}:"), message
    for word in words:
        assert word in message, message


def test_unreadable_and_malformed_files_are_refused_in_one_line(tmp_path) -> None:
    with pytest.raises(RobotFileError, match="cannot read the robot file"):
        load_model(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody></mujoco>")
    with pytest.raises(RobotFileError, match=r"bad.xml:1: not well-formed XML"):
        load_model(bad)


# ---------------------------------------------------------------------- semantics vs MuJoCo
FEATURES = """<mujoco model="Features">
  <compiler angle="degree" eulerseq="zyx"/>
  <option gravity="1.5 -9.81 3"/>
  <default>
    <joint damping="0.01"/>
    <default class="slider"><joint type="slide" axis="1 1 0"/></default>
  </default>
  <worldbody>
    <site name="anchor" pos="0.4 -0.1 0"/>
    <body name="cart" pos="0.1 0.2 0.05" euler="30 0 0">
      <joint name="s1" class="slider" ref="0.05"/>
      <joint name="h1" pos="0.02 -0.01 0" axis="0 0 -1" ref="10"/>
      <inertial mass="1.1" pos="0.03 0.01 0" diaginertia="0.001 0.002 0.0025"
                quat="0.9238795 0.3826834 0 0"/>
      <body name="arm" pos="0.2 0 0.01" quat="0.9659258 0 0 0.2588190">
        <joint name="h2"/>
        <inertial mass="0.7" pos="0.1 0.02 0" fullinertia="0.001 0.001 0.0015 0 0 0"/>
        <body name="hand" pos="0.15 0.01 0" axisangle="0 0 1 -20">
          <joint name="s2" type="slide" axis="0 1 0"/>
          <inertial mass="0.3" pos="0 0 0" diaginertia="1e-4 1e-4 2e-4"/>
          <site name="end_effector" pos="0.05 0 0"/>
        </body>
      </body>
    </body>
    <body name="other" pos="-0.3 0 0" xyaxes="0 1 0 -1 0 0">
      <joint name="h3" pos="0.05 0 0"/>
      <inertial mass="0.5" pos="0.1 0 0" diaginertia="1e-4 3e-4 3e-4"/>
      <site name="tip" pos="0.2 0.03 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="m1" joint="s1"/><motor name="m2" joint="h1"/><motor name="m3" joint="h2"/>
    <motor name="m4" joint="s2" gear="2"/><motor name="m5" joint="h3"/>
  </actuator>
</mujoco>
"""


def test_features_mean_what_mujoco_says(tmp_path) -> None:
    """Degrees and Euler sequences, quat/axisangle/xyaxes, default classes, ref, anchors off
    the origin, -z hinges, slides, two joints in one body, tilted principal axes: poses,
    sites, M and bias forces against MuJoCo's kinematics and smooth dynamics (exact; only its
    constraints are soft, and there are none here)."""
    mujoco = pytest.importorskip("mujoco")
    path = tmp_path / "features.xml"
    path.write_text(FEATURES)
    model = load_model(path)
    mj = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(mj)
    assert model.joint_names == tuple(mj.joint(i).name for i in range(mj.njnt))
    assert [j.damping for j in model.joints] == pytest.approx(list(mj.dof_damping))
    rng = np.random.default_rng(11)
    for _ in range(10):
        q, v = rng.uniform(-1, 1, model.nq), rng.normal(size=model.nq)
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_forward(mj, data)
        for b, pose in enumerate(kin.body_poses(model, q)):
            mb = mj.body(model.bodies[b].name).id
            assert np.allclose(pose[:2], data.xpos[mb][:2], rtol=0, atol=1e-12)
            w, z = data.xquat[mb][0], data.xquat[mb][3]
            assert math.remainder(pose[2] - 2 * math.atan2(z, w), 2 * math.pi) == (
                pytest.approx(0.0, abs=1e-9))
        for site, pos in zip(model.sites, kin.site_positions(model, q), strict=True):
            assert np.allclose(pos, data.site(site.name).xpos[:2], rtol=0, atol=1e-12)
        full = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, data, full)
        assert np.allclose(dyn.mass_matrix(model, q), full, rtol=1e-9, atol=1e-12)
        bias = np.array(dyn.velocity_terms(model, q, v)) + np.array(dyn.gravity_terms(model, q))
        assert np.allclose(bias, data.qfrc_bias, rtol=1e-9, atol=1e-11)
    assert model.actuators[3].gear == 2.0
    assert re.fullmatch(r"Features", model.name)
