"""`<Model>Plant.fmu` (pythonfmu) for every shipped robot, through fmpy: the interface table,
the physics against an independent engine (Pinocchio reading the same file), the parameters,
the singularity refusals, and the build's one-line errors (fmu_src/robot_build.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_helpers import Instance

from fmu_src import robot_build
from fmu_src.robot import RobotFileError, load_model, parameters, with_parameters
from fmu_src.robot.codegen_python import load_python_module
from fmu_src.robot.interface import model_identifier, plant_variables
from fmu_src.robot.kernel import Kernel
from fmu_src.robot.reduction import reduced_dynamics
from fmu_src.robot.simulation import PlanarDAE
from fmu_src.robot_build import RobotBuildError, build_robot_fmus

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
SHIPPED = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
H = 1e-3  # the contract's communication step


@pytest.fixture(scope="module")
def plants(tmp_path_factory) -> dict[str, Path]:
    """The three plants, built once for the module."""
    out = tmp_path_factory.mktemp("robot_plants")
    built = {}
    for name in SHIPPED:
        (path,) = build_robot_fmus(ROBOTS / name, out, kinds=("plant",))
        built[name] = path
    return built


@pytest.fixture(params=SHIPPED)
def robot(request, plants):
    return request.param, load_model(ROBOTS / request.param), plants[request.param]


def held_run(name: str, model):
    """Held inputs and start rates (full qvel) that keep each robot clear of both
    singularities for 2 s: the Pinocchio tests' runs (tests/test_robot_pinocchio.py), except
    that the hanging vertical five-bar holds its gravity torques at the keyframe plus 0.2 N m
    on the second motor (the Pinocchio test's swing passes a serial singularity within
    0.3 s, which the FMU refuses)."""
    from test_robot_pinocchio import _inputs

    u, qvel = _inputs(name, model)
    if name == "fivebar_vertical.xml":
        start = PlanarDAE(model)
        start.initialise()
        gravity = reduced_dynamics(model, start.q, np.zeros(len(model.actuated))).G
        u = gravity / np.array([a.gear for a in model.actuators]) + np.array([0.0, 0.2])
    return np.asarray(u, dtype=float), qvel


def start_values(model, qvel) -> dict[str, float]:
    return {f"{model.joint_names[k]}_rate_start": float(qvel[k]) for k in model.actuated}


def open_plant(fmu: Path, model, name: str, **parameters: float) -> Instance:
    plant = Instance(fmu, name)
    plant.enter()
    if parameters:
        plant.fmu.setReal([plant.vr[n] for n in parameters], list(parameters.values()))
    plant.exit()
    return plant


def set_inputs(plant: Instance, model, u) -> None:
    plant.fmu.setReal([plant.vr[a.name] for a in model.actuators], [float(v) for v in u])


# ---------------------------------------------------------------------- the description
def test_the_model_description_is_the_interface_table(robot) -> None:
    _, model, fmu = robot
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation.modelIdentifier == model_identifier(model, "plant") == fmu.stem
    table = plant_variables(model)
    assert [(v.name, v.valueReference, v.causality, v.variability, v.unit)
            for v in md.modelVariables] == [
        (v.name, i, v.causality, v.variability, v.unit) for i, v in enumerate(table)]
    for declared, v in zip(md.modelVariables, table, strict=True):
        assert (declared.start is None) == (v.start is None), v.name
        if v.start is not None:
            assert float(declared.start) == v.start, v.name
    assert all(u.dependencies == [] for u in md.outputs)  # no direct feedthrough


# ---------------------------------------------------------------------- physics
def test_held_torques_match_pinocchio_and_the_closure_holds(robot, tmp_path) -> None:
    """2 s of held inputs at 1 ms through fmpy: joint positions to 1e-8 rad of Pinocchio's
    integration of the same file; closure residual <= 1e-12 m at every communication point."""
    from pinocchio_reference import PinocchioRobot

    name, model, fmu = robot
    u, qvel = held_run(name, model)
    plant = open_plant(fmu, model, "pin", **start_values(model, qvel))
    set_inputs(plant, model, u)
    joints = list(model.joint_names)
    residuals = [f"closure_residual[{k}]" for k in range(1, model.nc + 1)]
    steps = 2000
    ours, worst = [plant.get(*joints)], 0.0
    q0, qd0 = ours[0], plant.get(*[f"{j}_rate" for j in joints])
    for _ in range(steps):
        plant.step(H)
        out = plant.get(*joints, *residuals)
        ours.append(out[:model.nq])
        worst = max(worst, max(abs(v) for v in out[model.nq:]))
    plant.close()
    ref = PinocchioRobot(ROBOTS / name, tmp_path)
    every = 20  # compare at every 20 ms (Pinocchio's dense output)
    times = np.arange(0, steps + 1, every) * H
    theirs = ref.integrate(np.array(q0), np.array(qd0), u, times)
    ours = np.array(ours)[::every]
    assert worst <= 1e-12
    moved = np.max(np.abs(ours[-1] - ours[0]))
    assert moved > 0.2, f"{name}: the run hardly moves ({moved:.3g} rad): a weak test"
    gap = np.max(np.abs(ours - theirs))
    assert gap < 1e-8, f"{name}: joint positions differ from Pinocchio's by {gap:.3g} rad"


def test_energy_is_conserved_without_torque_and_damping(robot) -> None:
    """Zero inputs, every damping parameter set to 0 in the FMU, the held runs' start rates
    (the hanging five-bar from rest: gravity moves it): kinetic plus potential energy
    constant. The free swing of the hanging five-bar reaches a parallel singularity at about
    0.3 s, so its run is 0.25 s; the others run 1 s."""
    name, model, fmu = robot
    qvel = held_run(name, model)[1]
    frictionless = {f"{j.name}.damping": 0.0 for j in model.joints}
    plant = open_plant(fmu, model, "energy", **frictionless, **start_values(model, qvel))
    steps = 250 if name == "fivebar_vertical.xml" else 1000
    energy, kinetic = [], []
    for i in range(steps + 1):
        if i:
            plant.step(H)
        t, v = plant.get("kinetic_energy", "potential_energy")
        energy.append(t + v)
        kinetic.append(t)
    plant.close()
    drift = max(energy) - min(energy)
    scale = max(kinetic)  # the energy in motion (the vertical one's: what gravity gave)
    assert scale > 1e-4, f"{name}: hardly any motion ({scale:.3g} J): a weak test"
    print(f"{name}: energy drift {drift:.3g} J of {scale:.3g} J")
    assert drift <= 1e-9 * scale, f"{name}: energy drifts by {drift:.3g} J of {scale:.3g} J"


def test_every_parameter_changes_the_model_as_with_parameters(plants) -> None:
    """Every model parameter, start and integrator setting of the hanging five-bar (damping
    and gravity included) perturbed before initialisation: the FMU's trajectory is exactly
    PlanarDAE's on with_parameters(model, ...) with the same starts, and differs from the
    unperturbed one."""
    name = "fivebar_vertical.xml"
    model = load_model(ROBOTS / name)
    rng = np.random.default_rng(17)
    changes = {n: v * (1.0 + 0.01 * rng.uniform(-1.0, 1.0)) + (0.002 if v == 0.0 else 0.0)
               for n, v in parameters(model).items()}
    qpos = [v + 0.003 for v in model.qpos0]
    qvel = [0.0] * model.nq
    for k in model.actuated:
        qvel[k] = 0.05 * (k + 1)
    starts = {f"{j}_start": v for j, v in zip(model.joint_names, qpos, strict=True)}
    settings = {"tolerance": 1e-11, "singularity_threshold": 2e-3}
    u = held_run(name, model)[0]
    plant = open_plant(plants[name], model, "params", **changes, **starts,
                       **start_values(model, qvel), **settings)
    plain = open_plant(plants[name], model, "plain")
    changed = with_parameters(model, changes)
    # the FMU runs the robot's generated Python (fmu_src/robot/codegen_python.py): so does this
    kernel = Kernel(load_python_module(model), changed)
    dae = PlanarDAE(changed, tolerance=1e-11, singularity_threshold=2e-3, refuse_serial=True,
                    kernel=kernel)
    dae.initialise(qpos, qvel)
    outputs = [v.name for v in plant_variables(model) if v.causality == "output"]
    for p in (plant, plain):
        set_inputs(p, model, u)
    for _ in range(100):
        for p in (plant, plain):
            p.step(H)
        dae.step(u, H)
    ours, theirs = plant.get(*outputs), [dae.outputs()[n] for n in outputs]
    unchanged = plain.get(*outputs)
    plant.close()
    plain.close()
    assert ours == theirs  # the same code on the same model: bit for bit
    assert max(abs(a - b) for a, b in zip(ours, unchanged, strict=True)) > 1e-3


# ---------------------------------------------------------------------- singularities
def first_state_below(model, u, qvel, measure: str) -> tuple[float, list[float]]:
    """(t, q) of the first 1 ms communication point where the in-process model's `measure`
    output falls below the default threshold 1e-3 (stepped with a tiny threshold)."""
    dae = PlanarDAE(model, singularity_threshold=1e-9)
    dae.initialise(qvel=qvel)
    u = np.asarray(u, dtype=float)
    for _ in range(2000):
        dae.step(u, H)
        if dae.outputs()[measure] < 1e-3:
            return dae.time, list(dae.q)
    raise AssertionError(f"{measure} stays above 1e-3 for 2 s")


SINGULAR_RUNS = {  # from the keyframe, held inputs that meet that kind first
    "parallel": ("threerrr.xml", (0.0, 0.05, 0.0), "singularity_parallel",
                 "parallel singularity"),
    "serial": ("fivebar_vertical.xml", (0.0, 0.0), "singularity_serial",
               "serial singularity"),  # the hanging five-bar falls and stretches a leg
}


@pytest.mark.parametrize("kind", SINGULAR_RUNS)
def test_a_step_into_a_singularity_is_refused_and_keeps_the_state(plants, kind) -> None:
    """The FMU refuses the step whose end falls below the threshold (fmi2Discard) with a
    message naming the kind, at the time the in-process model says, the state left at the
    start of the step; and a start at that configuration is refused at initialisation with
    the same words."""
    name, u, measure, words = SINGULAR_RUNS[kind]
    model = load_model(ROBOTS / name)
    t_singular, q_singular = first_state_below(model, u, None, measure)
    other = "singularity_serial" if kind == "parallel" else "singularity_parallel"
    plant = open_plant(plants[name], model, f"into_{kind}")
    set_inputs(plant, model, u)
    joints = list(model.joint_names)
    refused = None
    while plant.time < 2.0 and refused is None:
        before = plant.get(*joints, measure, other)
        try:
            plant.step(H)
        except FMICallException as exc:
            refused = exc
    assert refused is not None and "discard" in str(refused)
    assert plant.time == pytest.approx(t_singular - H, abs=1e-9)
    assert words in plant.messages()
    assert plant.get(*joints, measure, other) == before and min(before[-2:]) >= 1e-3
    plant.close()
    # a start at that configuration is refused at initialisation
    start = Instance(plants[name], f"start_{kind}")
    start.enter()
    values = {f"{j}_start": v for j, v in zip(joints, q_singular, strict=True)}
    start.fmu.setReal([start.vr[n] for n in values], list(values.values()))
    with pytest.raises(FMICallException):
        start.exit()
    assert words in start.messages() and "cannot initialise the plant" in start.messages()
    start.close()


# ---------------------------------------------------------------------- the build
def test_a_bad_robot_file_is_its_one_line_error_and_writes_nothing(tmp_path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text((ROBOTS / "fivebar.xml").read_text().replace(
        '<joint name="theta12" type="hinge" axis="0 0 1"/>',
        '<joint name="theta12" type="hinge" axis="0 1 0"/>'))
    out = tmp_path / "out"
    with pytest.raises(RobotFileError) as refused:
        build_robot_fmus(bad, out)
    message = str(refused.value)
    assert "\n" not in message and "bad.xml:" in message and "axis" in message
    assert not out.exists() or list(out.iterdir()) == []


def test_a_missing_part_is_named_before_anything_is_built(tmp_path, monkeypatch) -> None:
    """The controller slave (helper robot-ctrl-py) and the native back-end (helper
    robot-plant-native) plug into the registry; while one is missing the build says which,
    and writes no FMU (not even the plant that could be built)."""
    monkeypatch.setitem(robot_build.PYTHON_SLAVES, "controller",
                        ("robot_fmus/absent_controller.py", "RobotController",
                         "helper robot-ctrl-py"))
    with pytest.raises(RobotBuildError, match="robot-ctrl-py"):
        build_robot_fmus(ROBOTS / "fivebar.xml", tmp_path / "py")
    assert not (tmp_path / "py").exists()
    monkeypatch.setattr(robot_build, "NATIVE_MODULE", "fmu_src.native.absent_robot_build")
    with pytest.raises(RobotBuildError, match="robot-plant-native"):
        build_robot_fmus(ROBOTS / "fivebar.xml", tmp_path / "native", native=True)
    assert not (tmp_path / "native").exists()
    with pytest.raises(RobotBuildError, match="kind 'trajectory'"):
        build_robot_fmus(ROBOTS / "fivebar.xml", tmp_path / "x", kinds=("trajectory",))
