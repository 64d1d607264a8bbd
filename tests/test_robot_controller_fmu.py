"""The generic pythonfmu controller (fmu_src/robot_fmus/controller_slave.py, RobotController):
its variables are the contract's (fmu_src/robot/interface.py); in closed loop with the
robot's plant it tracks the circle on every shipped robot; on fivebar.xml it reproduces
today's five-bar closed loop (cosim/reference_loop.py) and today's controller slave
(fmu_src/controller_slave.py) with integral action and torque limits.

The slave is driven through its FMI entry points (setup, initialisation, set_real/get_real,
do_step) in this process, the plant being PlanarDAE (fmu_src/robot/simulation.py) on the same
file: the master's order, controller evaluated at t_k on the plant's state, plant stepped
with the control held.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from fmu_helpers import Instance
from pythonfmu.enums import Fmi2Status

from cosim.reference_loop import closed_loop
from fmu_src.controller_slave import FiveBarController
from fmu_src.robot import interface, load_model
from fmu_src.robot.control import start_posture
from fmu_src.robot.kinematics import end_effector_pose
from fmu_src.robot.simulation import PlanarDAE
from fmu_src.robot_build import build_robot_fmus
from fmu_src.robot_fmus.controller_slave import ROBOT_FILE, RobotController

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
SHIPPED = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
PAPER_CIRCLE = {"center_x": 0.0, "center_y": 0.19, "radius": 0.01, "rate": 1.0, "phase": 0.0}


def make_controller(tmp_path: Path, name: str) -> RobotController:
    resources = tmp_path / f"resources_{name}"
    resources.mkdir(exist_ok=True)
    shutil.copy(ROBOTS / name, resources / ROBOT_FILE)
    return RobotController(instance_name="controller", resources=str(resources))


class Loop:
    """A controller instance and a PlanarDAE on the same robot, in the master's order."""

    def __init__(self, tmp_path: Path, name: str, settings: dict[str, float]) -> None:
        self.model = load_model(ROBOTS / name)
        self.c = make_controller(tmp_path, name)
        self.vr = {v.name: k for k, v in self.c.vars.items()}
        self.c.setup_experiment(0.0)
        self.c.enter_initialization_mode()
        self.set(settings)
        self.c.exit_initialization_mode()
        assert self.errors() == []
        self.dae = PlanarDAE(self.model)
        self.dae.initialise()
        m = self.model
        self.q_names = [m.joints[k].name for k in m.actuated]
        self.inputs = [self.vr[n] for n in self.q_names + [f"{n}_rate" for n in self.q_names]]
        self.controls = [self.vr[n] for n in interface.actuator_names(m)]
        self.time = 0.0

    def set(self, values: dict[str, float]) -> None:
        self.c.set_real([self.vr[k] for k in values], list(values.values()))

    def get(self, names: list[str]) -> list[float]:
        return self.c.get_real([self.vr[n] for n in names])

    def errors(self) -> list[str]:
        return [m.msg for m in self.c.log_queue if m.status == Fmi2Status.error]

    def measure(self) -> None:
        na = len(self.model.actuated)
        q = self.dae.q
        self.c.set_real(self.inputs, [q[k] for k in self.model.actuated]
                        + [float(v) for v in self.dae._y[na:]])

    def step(self, h: float) -> list[float]:
        """Controls at the current point, then one step of both."""
        self.measure()
        u = self.c.get_real(self.controls)
        self.dae.step(u, h)
        assert self.c.do_step(self.time, h)
        self.time += h
        return u


def diagonal_gains(na: int, kp: float, kv: float) -> dict[str, float]:
    out = {}
    for i in range(1, na + 1):
        for j in range(1, na + 1):
            out[f"Kp[{i},{j}]"] = kp if i == j else 0.0
            out[f"Kv[{i},{j}]"] = kv if i == j else 0.0
    return out


# ---------------------------------------------------------------------- the contract
@pytest.mark.parametrize("name", SHIPPED)
def test_variables_are_the_contract(tmp_path, name):
    """Exactly interface.controller_variables, in value-reference order, with their
    causality, variability, unit and start; the model identifier is <Model>Controller."""
    model = load_model(ROBOTS / name)
    c = make_controller(tmp_path, name)
    want = interface.controller_variables(model)
    got = [c.vars[vr] for vr in sorted(c.vars)]
    assert [v.name for v in got] == [v.name for v in want]
    assert sorted(c.vars) == list(range(len(want)))
    for g, w in zip(got, want, strict=True):
        assert g.causality.name == w.causality and g.variability.name == w.variability
        assert c._units[g.name] == w.unit
        if w.start is not None:
            assert c.values[g.name] == w.start
    assert c.modelName == interface.model_identifier(model, "controller")


# ---------------------------------------------------------------------- the built FMUs
@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """(plant, controller) FMUs of every shipped robot, built once for the module (the build
    validates each with fmpy before publishing it)."""
    out = tmp_path_factory.mktemp("robot_controllers")
    return {name: tuple(build_robot_fmus(ROBOTS / name, out)) for name in SHIPPED}


@pytest.mark.parametrize("name", SHIPPED)
def test_built_controller_is_valid_and_its_description_is_the_table(built, name):
    model = load_model(ROBOTS / name)
    fmu = built[name][1]
    assert fmu.name == f"{interface.model_identifier(model, 'controller')}.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation.modelIdentifier == interface.model_identifier(model, "controller")
    got = [(v.name, v.valueReference, v.causality, v.variability, v.unit,
            None if v.start is None else float(v.start)) for v in md.modelVariables]
    want = [(v.name, i, v.causality, v.variability, v.unit, v.start)
            for i, v in enumerate(interface.controller_variables(model))]
    assert got == want


class FmuLoop:
    """The robot's plant and controller FMUs through fmpy, connected by name (the default
    scenario's wiring): measured positions and rates plant -> controller, controls back."""

    def __init__(self, fmus: tuple[Path, Path], model, settings: dict[str, float]) -> None:
        self.plant = Instance(fmus[0], "plant")
        self.plant.initialise()
        self.ctrl = Instance(fmus[1], "controller")
        self.ctrl.enter()
        self.ctrl.fmu.setReal([self.ctrl.vr[k] for k in settings], list(settings.values()))
        self.ctrl.exit()
        q = [model.joints[k].name for k in model.actuated]
        measured = q + [f"{n}_rate" for n in q]
        self.from_plant = [self.plant.vr[n] for n in measured]
        self.to_ctrl = [self.ctrl.vr[n] for n in measured]
        names = interface.actuator_names(model)
        self.controls = [self.ctrl.vr[n] for n in names]
        self.inputs = [self.plant.vr[n] for n in names]
        self.q_names = q

    def evaluate(self, *names: str) -> list[float]:
        """Controller outputs at the current point, after passing it the measurements."""
        self.ctrl.fmu.setReal(self.to_ctrl, self.plant.fmu.getReal(self.from_plant))
        return self.ctrl.get(*names)

    def step(self, h: float) -> None:
        self.plant.fmu.setReal(self.inputs, self.ctrl.fmu.getReal(self.controls))
        self.plant.step(h)
        self.ctrl.step(h)

    def close(self) -> str:
        text = self.plant.messages() + "\n" + self.ctrl.messages()
        self.plant.close()
        self.ctrl.close()
        return text


# (robot, error bound [rad] at 5 s with Kp = 100 I, Kv = 20 I on a 0.02 m circle around the
# keyframe's end effector); measured 1e-6 (fivebar), 7e-7 (3-RRR), 5e-5 (vertical five-bar:
# gravity and the 1 ms hold of a larger torque)
TRACKING = {"fivebar.xml": 1e-5, "threerrr.xml": 1e-5, "fivebar_vertical.xml": 2e-4}


@pytest.mark.parametrize("name", SHIPPED)
def test_closed_loop_of_the_fmus_tracks_the_circle(built, name):
    model = load_model(ROBOTS / name)
    x, y, _ = end_effector_pose(model, start_posture(model))
    settings = {"center_x": x, "center_y": y, "radius": 0.02, "rate": 1.0, "phase": 0.0,
                **diagonal_gains(len(model.actuated), 100.0, 20.0)}
    loop = FmuLoop(built[name], model, settings)
    errors = [f"error_{n}" for n in loop.q_names]
    first = max(abs(e) for e in loop.evaluate(*errors))
    h = 1e-3
    for _ in range(5000):
        loop.evaluate()
        loop.step(h)
    last = max(abs(e) for e in loop.evaluate(*errors))
    xr, yr = loop.ctrl.get("x_ref", "y_ref")
    xe, ye = loop.plant.get("x_E", "y_E")
    residual = max(abs(v) for v in loop.plant.get(
        *(f"closure_residual[{k}]" for k in range(1, model.nc + 1))))
    log = loop.close()
    assert first > 1e-3  # the start is off the reference: the loop has work to do
    assert last <= TRACKING[name], log
    # the plant's end effector is on the reference circle: the reference's working and
    # assembly modes are the plant's
    assert math.hypot(xe - xr, ye - yr) <= 100 * TRACKING[name] * model.length_scale
    assert residual <= 1e-12


def test_fmus_of_fivebar_reproduce_todays_closed_loop(built):
    """FiveBarController.fmu and FiveBarPlant.fmu built from fivebar.xml, with the paper's
    circle and baseline gains (the controller's defaults), give today's five-bar closed loop
    (cosim/reference_loop.py) at every point of 2 s to 1e-10 rad."""
    stop, h = 2.0, 1e-3
    old = closed_loop(stop, h, outputs=False)
    loop = FmuLoop(built["fivebar.xml"], load_model(ROBOTS / "fivebar.xml"), PAPER_CIRCLE)
    rows = []
    for k in range(round(stop / h) + 1):
        e = loop.evaluate("error_theta11", "error_theta21", "tau1", "tau2")
        rows.append(loop.plant.get("theta11", "theta21") + e)
        if k < round(stop / h):
            loop.step(h)
    loop.close()
    a = np.array(rows)
    assert np.max(np.abs(a[:, :2] - old.theta)) <= 1e-10
    assert np.max(np.abs(a[:, 2:4] - old.error)) <= 1e-10
    assert np.max(np.abs(a[:, 4:6] - old.tau)) <= 1e-10


# ---------------------------------------------------------------------- in-process loops
def test_integral_and_torque_limits_as_todays_controller(tmp_path):
    """With a full Ki, the paper's gains and torque limits +-0.05 N m (ctrlrange against
    today's tau_max), the generic controller's torques and errors equal today's controller
    slave's at every point of 1 s on the same measurements (the integral held while a
    torque is clipped), and the limit is active part of the time."""
    gains = {"Kp[1,1]": 1.78, "Kp[1,2]": -3.56, "Kp[2,1]": 3.56, "Kp[2,2]": 1.78,
             "Kv[1,1]": 2.78, "Kv[1,2]": -3.56, "Kv[2,1]": 3.56, "Kv[2,2]": 2.78,
             "Ki[1,1]": 0.8, "Ki[1,2]": 0.2, "Ki[2,1]": -0.3, "Ki[2,2]": 0.5}
    limits = {"tau1_ctrl_min": -0.05, "tau2_ctrl_min": -0.05, "tau1_ctrl_max": 0.05,
              "tau2_ctrl_max": 0.05}
    loop = Loop(tmp_path, "fivebar.xml", {**PAPER_CIRCLE, **gains, **limits})
    old = FiveBarController(instance_name="today", resources=None)
    old_vr = {v.name: k for k, v in old.vars.items()}
    old.setup_experiment(0.0)
    old.enter_initialization_mode()
    old.set_real([old_vr[k] for k in gains] + [old_vr["tau_max"]],
                 list(gains.values()) + [0.05])
    old.exit_initialization_mode()
    h, clipped = 1e-3, 0
    for k in range(1000):
        loop.measure()
        q, na = loop.dae.q, 2
        old.set_real([old_vr[n] for n in ("theta11", "theta21", "omega11", "omega21")],
                     [q[0], q[2], float(loop.dae._y[na]), float(loop.dae._y[na + 1])])
        want = old.get_real([old_vr[n] for n in ("tau1", "tau2", "error1", "error2")])
        got = loop.get(["tau1", "tau2", "error_theta11", "error_theta21"])
        assert max(abs(a - b) for a, b in zip(want, got, strict=True)) <= 1e-10, k
        clipped += max(abs(got[0]), abs(got[1])) >= 0.05
        loop.dae.step(got[:2], h)
        assert loop.c.do_step(loop.time, h) and old.do_step(loop.time, h)
        loop.time += h
    assert 0 < clipped < 1000
    assert loop.c.integral != [0.0, 0.0]


# ---------------------------------------------------------------------- the lifecycle
def test_gains_are_tunable_and_the_model_fixed_after_initialisation(tmp_path):
    loop = Loop(tmp_path, "fivebar.xml", PAPER_CIRCLE)
    loop.measure()
    before = loop.get(["tau1"])[0]
    loop.set({"Kp[1,1]": 30.0})  # tunable: accepted, takes effect at once
    assert loop.errors() == [] and loop.get(["tau1"])[0] != before
    loop.set({"link12.mass": 2.0})  # fixed: refused once initialised
    assert any("link12.mass is fixed" in m for m in loop.errors())


@pytest.mark.parametrize(("values", "words"), [
    ({"radius": -0.01}, "reference radius = -0.01 m must not be negative"),
    ({"Kv[2,1]": math.nan}, "gain Kv[2,1] = nan is not finite"),
    ({"tau1_ctrl_min": 1.0, "tau1_ctrl_max": -1.0}, "tau1_ctrl_min = 1.0 must be below"),
    ({"link11.mass": -1.0}, "link11.mass = -1.0 kg must be positive"),
])
def test_a_bad_set_up_is_refused_at_initialisation(tmp_path, values, words):
    c = make_controller(tmp_path, "fivebar.xml")
    vr = {v.name: k for k, v in c.vars.items()}
    c.setup_experiment(0.0)
    c.enter_initialization_mode()
    c.set_real([vr[k] for k in values], list(values.values()))
    c.exit_initialization_mode()
    msgs = [m.msg for m in c.log_queue if m.status == Fmi2Status.error]
    assert len(msgs) == 1 and "invalid controller set-up" in msgs[0] and words in msgs[0]
    assert not c.initialised


def test_an_unreachable_circle_fails_the_evaluation_clearly(tmp_path):
    loop = Loop(tmp_path, "fivebar.xml", {**PAPER_CIRCLE, "radius": 0.3})
    loop.measure()
    assert all(math.isnan(v) for v in loop.get(["tau1", "tau2"]))
    (msg,) = loop.errors()
    assert "at t = 0 s" in msg and "no posture for the reference" in msg


def test_a_step_out_of_turn_is_refused(tmp_path):
    loop = Loop(tmp_path, "threerrr.xml", {})
    loop.measure()
    assert loop.c.do_step(0.5, 1e-3) is False
    assert "communication points must follow each other" in loop.errors()[-1]
