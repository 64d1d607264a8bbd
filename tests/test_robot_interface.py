"""The generic robot FMUs' variable table (fmu_src/robot/interface.py): the contract both
back-ends declare, so a scenario connects plant and controller by name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fmu_src.robot import RobotFileError, load_model, parameters
from fmu_src.robot.interface import (
    controller_variables,
    default_reference_circle,
    model_identifier,
    plant_variables,
)
from fmu_src.robot.kinematics import end_effector_pose
from fmu_src.robot.simulation import consistent_start

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
SHIPPED = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")


@pytest.fixture(scope="module", params=SHIPPED)
def model(request):
    return load_model(ROBOTS / request.param)


def names(variables) -> list[str]:
    return [v.name for v in variables]


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_names_are_unique_and_every_variable_is_described(model, kind) -> None:
    table = plant_variables(model) if kind == "plant" else controller_variables(model)
    assert len(set(names(table))) == len(table)
    for v in table:
        assert v.description and v.unit
        assert (v.start is None) == (v.causality == "output"), v
        assert v.variability in (("tunable", "fixed") if v.causality == "parameter"
                                 else ("continuous",)), v


def test_plant_order_is_the_contracts(model) -> None:
    """vr = index: inputs, joints, rates, end effector, closure blocks, energies, measures,
    the model's parameters in parameters() order, starts, tolerance, threshold."""
    j = list(model.joint_names)
    m = model.nc
    pose = ["x_E", "y_E"] + (["phi_E"] if model.dof >= 3 else [])
    expected = (
        [a.name for a in model.actuators] + j + [f"{n}_rate" for n in j] + pose
        + [f"closure_residual[{k}]" for k in range(1, m + 1)]
        + [f"closure_rate_residual[{k}]" for k in range(1, m + 1)]
        + [f"constraint_force[{k}]" for k in range(1, m + 1)]
        + ["kinetic_energy", "potential_energy", "singularity_parallel", "singularity_serial"]
        + list(parameters(model)) + [f"{n}_start" for n in j]
        + [f"{j[k]}_rate_start" for k in model.actuated] + ["tolerance", "singularity_threshold"])
    table = plant_variables(model)
    assert names(table) == expected
    by = {v.name: v for v in table}
    assert by["tolerance"].start == 1e-10 and by["singularity_threshold"].start == 1e-3
    for name, value in parameters(model).items():
        assert by[name].start == value and by[name].variability == "fixed"
    for k, n in enumerate(j):
        assert by[f"{n}_start"].start == model.qpos0[k]
    assert [v.causality for v in table[:len(model.actuators)]] == ["input"] * len(
        model.actuators)
    assert all(v.start == 0.0 for v in table[:len(model.actuators)])


def test_controller_order_is_the_contracts(model) -> None:
    act = [model.joint_names[k] for k in model.actuated]
    na = len(act)
    acts = [a.name for a in model.actuators]
    grid = [(i, k) for i in range(1, na + 1) for k in range(1, na + 1)]
    expected = (
        act + [f"{n}_rate" for n in act] + acts
        + [f"error_{n}" for n in act] + [f"error_rate_{n}" for n in act]
        + [f"{n}_ref" for n in act] + [f"{n}_rate_ref" for n in act]
        + [f"{n}_accel_ref" for n in act] + ["x_ref", "y_ref"]
        + (["phi_ref"] if model.dof >= 3 else [])
        + [f"{g}[{i},{k}]" for g in ("Kp", "Kv", "Ki") for i, k in grid]
        + ["center_x", "center_y", "radius", "rate", "phase"] + list(parameters(model))
        + [f"{model.joint_names[k]}_start" for k in model.passive]
        + [f"{a}_ctrl_min" for a in acts] + [f"{a}_ctrl_max" for a in acts])
    table = controller_variables(model)
    assert names(table) == expected
    by = {v.name: v for v in table}
    for i, k in grid:  # the paper's baseline, tunable
        assert by[f"Kp[{i},{k}]"].start == (1.5 if i == k else 0.0)
        assert by[f"Kv[{i},{k}]"].start == (2.5 if i == k else 0.0)
        assert by[f"Ki[{i},{k}]"].start == 0.0
        assert by[f"Kp[{i},{k}]"].variability == "tunable"
    for a in model.actuators:
        lo, hi = a.ctrlrange if a.ctrlrange else (-1e300, 1e300)
        assert (by[f"{a.name}_ctrl_min"].start, by[f"{a.name}_ctrl_max"].start) == (lo, hi)
    for name in parameters(model):
        assert by[name].description.startswith("Controller's model: ")
    # the controller's inputs are the plant's outputs of the same name and unit
    plant = {v.name: v for v in plant_variables(model)}
    for v in table:
        if v.causality == "input":
            assert plant[v.name].causality == "output" and plant[v.name].unit == v.unit
    for a in model.actuators:  # and its outputs the plant's inputs
        assert plant[a.name].causality == "input" and plant[a.name].unit == by[a.name].unit


def test_units() -> None:
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    p = {v.name: v.unit for v in plant_variables(model)}
    assert p["tau1"] == "N.m" and p["theta11"] == "rad" and p["theta12_rate"] == "rad/s"
    assert p["closure_residual[1]"] == "m" and p["closure_rate_residual[2]"] == "m/s"
    assert p["constraint_force[1]"] == "N" and p["kinetic_energy"] == "J"
    assert p["singularity_parallel"] == "1" and p["gravity_y"] == "m/s2"
    assert p["theta11.damping"] == "N.m.s/rad"
    body = model.bodies[0].name
    assert (p[f"{body}.mass"], p[f"{body}.Izz"], p[f"{body}.com_x"]) == ("kg", "kg.m2", "m")
    c = {v.name: v.unit for v in controller_variables(model)}
    assert (c["Kp[1,2]"], c["Kv[1,1]"], c["Ki[2,2]"]) == ("1/s2", "1/s", "1/s3")
    assert c["theta11_accel_ref"] == "rad/s2" and c["tau1_ctrl_max"] == "N.m"


def test_slide_units(tmp_path) -> None:
    """A slide's coordinate is in m, its rate m/s, its force N, its damping N.s/m."""
    src = (ROBOTS / "fivebar.xml").read_text()
    src = src.replace('<joint name="theta11" type="hinge" axis="0 0 1"/>',
                      '<joint name="theta11" type="slide" axis="1 0 0" damping="0.1"/>')
    path = tmp_path / "slider.xml"
    path.write_text(src.replace('qpos="2.3 -0.93 1.1 0.93"', 'qpos="0 -0.93 1.1 0.93"'))
    from fmu_src.robot.mjcf import read_mjcf
    from fmu_src.robot.model import compile_model

    model = compile_model(read_mjcf(path))  # the start need not assemble for the table
    p = {v.name: v.unit for v in plant_variables(model)}
    assert (p["theta11"], p["theta11_rate"], p["tau1"], p["theta11.damping"]) == (
        "m", "m/s", "N", "N.s/m")


def test_phi_E_only_for_the_three_dof_robot() -> None:
    for name in SHIPPED:
        model = load_model(ROBOTS / name)
        plant, ctrl = names(plant_variables(model)), names(controller_variables(model))
        platform = name == "threerrr.xml"
        assert ("phi_E" in plant) is platform and ("phi_ref" in ctrl) is platform
    assert sum(1 for n in names(plant_variables(load_model(ROBOTS / "threerrr.xml")))
               if n.startswith("closure_residual[")) == 4


def test_model_identifier() -> None:
    model = load_model(ROBOTS / "fivebar.xml")
    assert model_identifier(model, "plant") == "FiveBarPlant"
    assert model_identifier(load_model(ROBOTS / "threerrr.xml"),
                            "controller") == "ThreeRRRController"
    from dataclasses import replace

    assert model_identifier(replace(model, name="3-rrr arm"), "plant") == "R3_rrr_armPlant"
    with pytest.raises(ValueError, match="kind"):
        model_identifier(model, "trajectory")


def test_default_reference_circle_without_and_with_custom(tmp_path) -> None:
    # the shipped file carries the paper's circle; without <custom> the fallback applies
    shipped = (ROBOTS / "fivebar.xml").read_text()
    paper = default_reference_circle(load_model(ROBOTS / "fivebar.xml"))
    assert (paper.center_x, paper.center_y, paper.radius, paper.rate, paper.phase) == (
        0.0, 0.19, 0.01, 1.0, 0.0)
    bare = tmp_path / "bare.xml"
    bare.write_text(re.sub(r"<custom>.*?</custom>", "", shipped, flags=re.S))
    model = load_model(bare)
    circle = default_reference_circle(model)
    x, y, _ = end_effector_pose(model, consistent_start(model).q)
    assert (circle.center_x, circle.center_y) == (x, y)
    # 0.1 x the length scale, halved until reachable (tests/test_robot_reference_reach.py)
    assert 0.0 < circle.radius <= 0.1 * model.length_scale
    assert (circle.rate, circle.phase) == (1.0, 0.0)
    src = bare.read_text().replace(
        "<keyframe>", '<custom><numeric name="other" data="1 2"/><text name="t" data="x"/>'
        '<numeric name="reference_circle" data="0.01 0.3 0.05 2 0.5"/></custom>\n  <keyframe>')
    path = tmp_path / "circle.xml"
    path.write_text(src)
    circle = default_reference_circle(load_model(path))
    assert (circle.center_x, circle.center_y, circle.radius, circle.rate, circle.phase) == (
        0.01, 0.3, 0.05, 2.0, 0.5)
    by = {v.name: v.start for v in controller_variables(load_model(path))}
    assert (by["center_x"], by["radius"], by["rate"]) == (0.01, 0.05, 2.0)
    path.write_text(src.replace('data="0.01 0.3 0.05 2 0.5"', 'data="0.01 0.3 0.05"'))
    with pytest.raises(RobotFileError, match="reference_circle.*needs 5 numbers"):
        load_model(path)


def test_a_nameless_motor_is_named_after_its_joint(tmp_path) -> None:
    src = (ROBOTS / "fivebar.xml").read_text().replace('<motor name="tau2" joint="theta21"',
                                                        '<motor joint="theta21"')
    path = tmp_path / "nameless.xml"
    path.write_text(src)
    assert "theta21_motor" in names(plant_variables(load_model(path)))


def test_colliding_names_are_refused(tmp_path) -> None:
    src = (ROBOTS / "fivebar.xml").read_text().replace('<motor name="tau2"',
                                                        '<motor name="x_E"')
    path = tmp_path / "collide.xml"
    path.write_text(src)
    with pytest.raises(RobotFileError, match="two variables named 'x_E'"):
        plant_variables(load_model(path))
