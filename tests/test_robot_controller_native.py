"""The native <Model>Controller of any robot file (issue 17): fmu_src/native/c/robot_controller.c
on the CasADi functions of fmu_src/robot/codegen_control.py, held to fmu_src/robot/control.py.

For each shipped robot: the FMU is fmpy-valid and declares interface.controller_variables; along
a 2 s closed loop (the robot's Python plant driven by control.py's law) the native outputs equal
control.py's to 1e-10; the native controller alone tracks the circle; the controller's model
parameters are runtime inputs of the generated code; a failed reconstruction or inverse
kinematics is one clear message.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fmu_helpers import Instance

from fmu_src.build import validate
from fmu_src.native.build import find_compiler
from fmu_src.native.robot_build import build_robot_native
from fmu_src.robot import RobotError, interface
from fmu_src.robot import control as C
from fmu_src.robot.model import load_model, with_parameters
from fmu_src.robot.reduction import split
from fmu_src.robot.simulation import PlanarDAE

ROBOTS_DIR = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
ROBOTS = ("fivebar", "threerrr", "fivebar_vertical")
# a circle inside every shipped robot's workspace: the default radius, 0.1 x the length
# scale, leaves it (0.074 m for the five-bar, whose keyframe's leg 1 stretches at 0.03 m;
# 0.21 m for the 3-RRR)
RADIUS = 0.02
H = 1e-3


def _build(tmp_path_factory: pytest.TempPathFactory, kind: str) -> dict[str, Path]:
    if find_compiler() is None:
        pytest.fail("a C compiler is required to build the native FMUs (apt-get install gcc)")
    out = tmp_path_factory.mktemp(f"robot_{kind}s")
    return {r: build_robot_native(ROBOTS_DIR / f"{r}.xml", kind, out) for r in ROBOTS}


@pytest.fixture(scope="module")
def controllers(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return _build(tmp_path_factory, "controller")


@pytest.fixture(scope="module")
def plants(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return _build(tmp_path_factory, "plant")


def gains(na: int, kp: float, kv: float, ki: float, coupling: float = 0.0) -> dict:
    """Kp, Kv, Ki as n_a x n_a lists: the diagonal given, `coupling` off the diagonal of Kp
    and Kv (so that the full matrices are exercised)."""
    def mat(d, off):
        return [[d if i == j else off for j in range(na)] for i in range(na)]
    return {"Kp": mat(kp, coupling), "Kv": mat(kv, coupling / 5.0), "Ki": mat(ki, 0.0)}


class PythonController:
    """control.py composed as the controller FMU uses it: the start posture and its labels,
    the reference state, the previous passive solution and the integral."""

    def __init__(self, model, g: dict, radius: float, built_from=None, limits=None) -> None:
        """`built_from`: the model whose FMU's start values (circle, passive starts) apply,
        when `model` is the controller's changed copy of it; `limits`: (ctrl_min, ctrl_max)
        other than the file's."""
        self.model, self.g = model, g
        start = {v.name: v.start for v in interface.controller_variables(built_from or model)}
        self.circle = C.Circle(start["center_x"], start["center_y"], radius, start["rate"],
                               start["phase"])
        guess = [start[f"{model.joints[k].name}_start"] for k in model.passive]
        q_start = C.start_posture(model, guess)
        self.state = C.reference_start(model, q_start)
        _, self.label = C.assembly_label(model, [model.qpos0[k] for k in model.actuated],
                                         guess)
        self.guess_p = [q_start[k] for k in model.passive]
        self.z = [0.0] * len(model.actuated)
        self.lo, self.hi = C.ctrl_limits(model) if limits is None else limits
        self.saturated = False

    def outputs(self, t: float, q_a, qd_a) -> dict[str, float]:
        m = self.model
        ref = C.reference_at(m, self.circle, t, self.state)
        self.state = ref.state
        ra, rr, racc = ref.actuated(m)
        law = C.control_law(m, self.g["Kp"], self.g["Kv"], self.g["Ki"], q_a, qd_a,
                            self.guess_p, self.label, ra, rr, racc, self.z, self.lo, self.hi)
        self.guess_p = [law.q[k] for k in m.passive]
        self.error, self.saturated = law.error, law.saturated
        act = [m.joints[k].name for k in m.actuated]
        out = dict(zip(interface.actuator_names(m), law.ctrl, strict=True))
        for j, e, ed, a, b, c in zip(act, law.error, law.error_rate, ra, rr, racc, strict=True):
            out |= {f"error_{j}": e, f"error_rate_{j}": ed, f"{j}_ref": a,
                    f"{j}_rate_ref": b, f"{j}_accel_ref": c}
        out |= {"x_ref": ref.x, "y_ref": ref.y}
        if interface.has_orientation(m):
            out["phi_ref"] = ref.phi
        return out

    def step(self, h: float) -> None:
        if not self.saturated:
            self.z = [z + h * e for z, e in zip(self.z, self.error, strict=True)]


def native_controller(fmu: Path, g: dict, radius: float, **parameters: float) -> Instance:
    inst = Instance(fmu, name="controller")
    inst.enter()
    values = {"radius": radius, **parameters}
    for name, mat in g.items():
        for i, row in enumerate(mat, start=1):
            for j, v in enumerate(row, start=1):
                values[f"{name}[{i},{j}]"] = v
    inst.fmu.setReal([inst.vr[n] for n in values], list(values.values()))
    inst.exit()
    return inst


def measured(model, plant: PlanarDAE) -> tuple[list[float], list[float]]:
    return split(model, list(plant.q))[0], split(model, list(plant.qd))[0]


def set_measurements(inst: Instance, model, q_a, qd_a) -> None:
    act = [model.joints[k].name for k in model.actuated]
    inst.fmu.setReal([inst.vr[j] for j in act] + [inst.vr[f"{j}_rate"] for j in act],
                     list(q_a) + list(qd_a))


@pytest.mark.parametrize("robot", ROBOTS)
def test_native_controller_is_valid_and_declares_the_interface(robot, controllers):
    fmu = controllers[robot]
    model = load_model(ROBOTS_DIR / f"{robot}.xml")
    assert fmu.name == interface.model_identifier(model, "controller") + ".fmu"
    assert validate(fmu) == []
    md = Instance(fmu).md
    declared = [(v.name, v.valueReference, v.causality, v.variability, v.unit,
                 None if v.start is None else float(v.start)) for v in md.modelVariables]
    expected = [(v.name, i, v.causality, v.variability, v.unit, v.start)
                for i, v in enumerate(interface.controller_variables(model))]
    assert declared == expected


def closed_loop_difference(fmu: Path, model, g: dict, seconds: float, limits=None,
                           **parameters: float) -> tuple[float, int]:
    """(largest |native - control.py| over every output, evaluations that saturated) along
    a closed loop of the Python plant driven by control.py's law, the native controller
    given the same measurements."""
    python = PythonController(model, g, RADIUS, limits=limits)
    native = native_controller(fmu, g, RADIUS, **parameters)
    plant = PlanarDAE(model)
    plant.initialise()
    names = list(PythonController(model, g, RADIUS).outputs(0.0, *measured(model, plant)))
    worst, t, saturated = 0.0, 0.0, 0
    for _ in range(round(seconds / H)):
        q_a, qd_a = measured(model, plant)
        expected = python.outputs(t, q_a, qd_a)
        saturated += python.saturated
        set_measurements(native, model, q_a, qd_a)
        got = dict(zip(names, native.get(*names), strict=True))
        worst = max(worst, *(abs(got[n] - expected[n]) for n in names))
        plant.step([expected[a] for a in interface.actuator_names(model)], H)
        python.step(H)
        native.step(H)
        t += H
    native.close()
    return worst, saturated


@pytest.mark.parametrize("robot", ROBOTS)
def test_native_controller_equals_control_py_along_a_closed_loop(robot, controllers):
    """2 s at 1 ms: the Python plant driven by control.py's law with full gains and an
    integral; the native controller, given the same measurements, gives every output to
    1e-10 (seen: a few 1e-15)."""
    model = load_model(ROBOTS_DIR / f"{robot}.xml")
    g = gains(len(model.actuated), 100.0, 20.0, 10.0, coupling=5.0)
    worst, _ = closed_loop_difference(controllers[robot], model, g, 2.0)
    assert worst <= 1e-10, worst


def test_integral_held_under_saturation_equals_control_py(controllers):
    """The hanging five-bar with its controls limited to +-1.1 (below what the transient
    asks): the clipped controls and the integral held while clipped, as control.py's."""
    model = load_model(ROBOTS_DIR / "fivebar_vertical.xml")
    g = gains(2, 100.0, 20.0, 30.0)
    limits = ([-0.95, -0.95], [0.95, 0.95])
    worst, saturated = closed_loop_difference(
        controllers["fivebar_vertical"], model, g, 1.0, limits=limits,
        tau1_ctrl_min=-0.95, tau2_ctrl_min=-0.95, tau1_ctrl_max=0.95, tau2_ctrl_max=0.95)
    assert 10 <= saturated <= 990, saturated  # clipped for a while (seen 482), not throughout
    assert worst <= 1e-10, worst


def test_error_is_the_shortest_angle(controllers):
    """A hinge measured a turn further is the same posture: the same error and controls."""
    model = load_model(ROBOTS_DIR / "threerrr.xml")
    native = native_controller(controllers["threerrr"], gains(3, 100.0, 20.0, 0.0), RADIUS)
    q_a = [model.qpos0[k] for k in model.actuated]
    zero = [0.0, 0.0, 0.0]
    names = ["tau1", "tau2", "tau3", "error_a1", "error_a2", "error_a3"]
    set_measurements(native, model, q_a, zero)
    at_start = native.get(*names)
    set_measurements(native, model, [q_a[0] + 2.0 * math.pi, q_a[1], q_a[2]], zero)
    turned = native.get(*names)
    assert max(abs(a - b) for a, b in zip(turned, at_start, strict=True)) <= 1e-9
    assert abs(at_start[3]) < 1.0
    native.close()


# max |error| over the last second of a 3 s closed loop with Kp = 100 I, Kv = 20 I, from a
# start error of about 0.1 rad (seen: fivebar 2.0e-6, threerrr 7.0e-7, fivebar_vertical
# 7.0e-5 rad). The law cancels the model exactly; what is left is the torque held over each
# 1 ms step while gravity and the reference move on (largest for the hanging five-bar)
TRACKING_BOUND = 2e-4


@pytest.mark.parametrize("robot", ROBOTS)
def test_native_controller_and_native_plant_track_the_circle(robot, controllers, plants):
    """Both native FMUs connected by name (actuated positions and rates plant -> controller,
    actuator inputs controller -> plant), 3 s at 1 ms."""
    model = load_model(ROBOTS_DIR / f"{robot}.xml")
    native = native_controller(controllers[robot], gains(len(model.actuated), 100.0, 20.0, 0.0),
                               RADIUS)
    plant = Instance(plants[robot], name="plant")
    plant.initialise()
    act = [model.joints[k].name for k in model.actuated]
    measured_names = act + [f"{j}_rate" for j in act]
    errors = [f"error_{j}" for j in act]
    controls = interface.actuator_names(model)
    worst, first, closure = 0.0, None, 0.0
    residuals = [f"closure_residual[{k}]" for k in range(1, model.nc + 1)]
    for k in range(round(3.0 / H)):
        native.fmu.setReal([native.vr[n] for n in measured_names],
                           plant.get(*measured_names))
        values = native.get(*controls, *errors)
        if first is None:
            first = max(abs(v) for v in values[len(controls):])
        if k * H >= 2.0:
            worst = max(worst, *(abs(v) for v in values[len(controls):]))
        plant.fmu.setReal([plant.vr[n] for n in controls], values[:len(controls)])
        plant.step(H)
        native.step(H)
        closure = max(closure, *(abs(v) for v in plant.get(*residuals)))
    assert first > 1e-3  # the reference starts away from the robot: a real transient
    assert worst <= TRACKING_BOUND, worst
    assert closure <= 1e-12
    native.close()
    plant.close()


def test_controllers_model_parameters_are_runtime_inputs(controllers):
    """The controller's own copy of the model: a changed mass, link and gravity give
    control.py's law for the changed model (the generated code takes them as inputs)."""
    model = load_model(ROBOTS_DIR / "fivebar_vertical.xml")
    changes = {"link11.mass": 1.7, "gravity_y": -5.0, "link12.pos_x": 0.125}
    assert set(changes) <= {p.name for p in interface.model_parameter_variables(model)}
    g = gains(2, 100.0, 20.0, 0.0)
    native = native_controller(controllers["fivebar_vertical"], g, RADIUS, **changes)
    python = PythonController(with_parameters(model, changes), g, RADIUS, built_from=model)
    plant = PlanarDAE(model)
    plant.initialise()
    q_a, qd_a = measured(model, plant)
    expected = python.outputs(0.0, q_a, qd_a)
    unchanged = PythonController(model, g, RADIUS).outputs(0.0, q_a, qd_a)
    set_measurements(native, model, q_a, qd_a)
    got = native.get(*expected)
    assert max(abs(a - b) for a, b in zip(got, expected.values(), strict=True)) <= 1e-10
    assert abs(got[0] - unchanged["tau1"]) > 1e-3  # the change mattered
    native.close()


@pytest.mark.parametrize(("robot", "jump", "says"), [
    # leg 1 turned half a revolution: it cannot reach the platform
    ("threerrr", (math.pi, 0.0, 0.0), "the passive coordinates cannot be reconstructed from "
                                      "the measured ones: robot ThreeRRR: no assembly found "
                                      "near the passive guess (e1 = "),
    # far in one step: Newton lands in the other assembly mode
    ("fivebar", (2.5, -2.5), "robot FiveBar: the passive reconstruction at the measured "
                             "(theta11 = 4.8, theta21 = -1.4) left the assembly mode fixed "
                             "at initialisation"),
])
def test_failing_reconstruction_is_control_pys_message(controllers, robot, jump, says):
    """After a good first evaluation, measurements the closure cannot take from the previous
    solution: the evaluation fails with control.reconstruct's words (exactly), in one line
    behind the instance and the time, and leaves the previous solution as it was."""
    model = load_model(ROBOTS_DIR / f"{robot}.xml")
    g = gains(len(model.actuated), 1.5, 2.5, 0.0)
    native = native_controller(controllers[robot], g, RADIUS)
    python = PythonController(model, g, RADIUS)
    q_a = [model.qpos0[k] for k in model.actuated]
    zero = [0.0] * len(q_a)
    set_measurements(native, model, q_a, zero)
    first = native.get(*interface.actuator_names(model))
    python.outputs(0.0, q_a, zero)
    moved = [a + d for a, d in zip(q_a, jump, strict=True)]
    with pytest.raises(RobotError) as raised:
        C.reconstruct(model, moved, zero, python.guess_p, python.label)
    assert says in str(raised.value)
    set_measurements(native, model, moved, zero)
    with pytest.raises(Exception, match="fmi2GetReal failed"):
        native.get("tau1")
    text = native.messages()
    assert text.endswith(": at t = 0 s: " + str(raised.value)), text
    assert text.count("\n") == 0
    set_measurements(native, model, q_a, zero)
    assert native.get(*interface.actuator_names(model)) == first
    native.close()


def test_reference_outside_the_workspace_is_control_pys_message(controllers):
    model = load_model(ROBOTS_DIR / "threerrr.xml")
    g = gains(3, 1.5, 2.5, 0.0)
    q_a, zero = [model.qpos0[k] for k in model.actuated], [0.0, 0.0, 0.0]
    with pytest.raises(RobotError) as raised:
        PythonController(model, g, 0.5).outputs(0.0, q_a, zero)
    assert "robot ThreeRRR: the inverse kinematics found no posture" in str(raised.value)
    native = native_controller(controllers["threerrr"], g, 0.5)
    with pytest.raises(Exception, match="fmi2GetReal failed"):
        native.get("tau1")
    assert native.messages().endswith(": at t = 0 s: " + str(raised.value)), native.messages()
    native.close()


def _python_setup_error(model, name: str, value: float) -> str:
    """What the Python side says of one bad parameter (the pythonfmu slave's checks)."""
    if name.startswith(("Kp", "Kv", "Ki")):
        g = gains(len(model.actuated), 1.5, 2.5, 0.0)
        i, j = (int(x) for x in name[3:-1].split(","))
        g[name[:2]][i - 1][j - 1] = value
        with pytest.raises(RobotError) as raised:
            C.check_gains(name[:2], g[name[:2]], len(model.actuated))
        return str(raised.value)
    if name == "radius":
        with pytest.raises(RobotError) as raised:
            C.Circle(0.0, 0.0, value, 1.0, 0.0)
        return str(raised.value)
    with pytest.raises(ValueError) as raised:
        with_parameters(model, {name: value})
    return str(raised.value)


@pytest.mark.parametrize(("name", "value"), [
    ("link11.mass", -1.0), ("link12.Izz", -0.001), ("theta11.damping", -0.5),
    ("Kv[2,1]", math.inf), ("radius", -0.1),
])
def test_bad_setup_is_the_python_sides_message(controllers, name, value):
    """fmi2ExitInitializationMode refuses the set-up in one line, in the words of the
    Python checks (with_parameters, check_gains, Circle) behind the slave's prefix."""
    model = load_model(ROBOTS_DIR / "fivebar_vertical.xml")
    native = Instance(controllers["fivebar_vertical"], name="controller")
    native.enter()
    native.fmu.setReal([native.vr[name]], [value])
    with pytest.raises(Exception, match="fmi2ExitInitializationMode failed"):
        native.exit()
    expected = _python_setup_error(model, name, value)
    assert native.messages().endswith(": invalid controller set-up: " + expected), \
        native.messages()
    assert native.messages().count("\n") == 0


def test_ctrl_limits_must_be_ordered(controllers):
    native = Instance(controllers["fivebar_vertical"], name="controller")
    native.enter()
    native.set(tau2_ctrl_min=3.0)
    with pytest.raises(Exception, match="fmi2ExitInitializationMode failed"):
        native.exit()
    assert native.messages().endswith(": invalid controller set-up: tau2_ctrl_min = 3.0 must "
                                      "be below tau2_ctrl_max = 3.0"), native.messages()


@pytest.mark.parametrize("robot", ["threerrr", "fivebar_vertical"])
def test_native_and_pythonfmu_controllers_agree(robot, controllers, tmp_path):
    """The two back-ends' <Model>Controller FMUs through fmpy, given the same measurements
    along a 1 s closed loop (the Python plant driven by the pythonfmu controller) with full
    gains and an integral: every output equal to 1e-10 at every communication point."""
    from fmu_src.robot_build import build_python_robot_fmu

    model = load_model(ROBOTS_DIR / f"{robot}.xml")
    python_fmu = build_python_robot_fmu(ROBOTS_DIR / f"{robot}.xml", "controller", tmp_path)
    g = gains(len(model.actuated), 100.0, 20.0, 10.0, coupling=5.0)
    pair = [native_controller(fmu, g, RADIUS) for fmu in (python_fmu, controllers[robot])]
    names = [v.name for v in interface.controller_variables(model) if v.causality == "output"]
    controls = interface.actuator_names(model)
    plant = PlanarDAE(model)
    plant.initialise()
    worst = 0.0
    for _ in range(round(1.0 / H)):
        q_a, qd_a = measured(model, plant)
        for inst in pair:
            set_measurements(inst, model, q_a, qd_a)
        theirs, ours = (inst.get(*names) for inst in pair)
        worst = max(worst, *(abs(a - b) for a, b in zip(theirs, ours, strict=True)))
        plant.step(theirs[:len(controls)], H)
        for inst in pair:
            inst.step(H)
    assert worst <= 1e-10, worst
    for inst in pair:
        inst.close()


def test_a_step_whose_integral_needs_a_failing_error_is_discarded(controllers):
    """With Ki != 0 doStep needs the error at the step's start: when that evaluation fails
    the step is discarded (the master may retry) with the pythonfmu slave's two lines."""
    model = load_model(ROBOTS_DIR / "threerrr.xml")
    native = native_controller(controllers["threerrr"], gains(3, 1.5, 2.5, 1.0), RADIUS)
    q_a, zero = [model.qpos0[k] for k in model.actuated], [0.0, 0.0, 0.0]
    set_measurements(native, model, q_a, zero)
    native.step(H)
    set_measurements(native, model, [q_a[0] + math.pi, q_a[1], q_a[2]], zero)
    with pytest.raises(Exception, match=r"fmi2DoStep failed with status 2 \(discard\)"):
        native.fmu.doStep(currentCommunicationPoint=H, communicationStepSize=H)
    first, second = native.messages().split("\n")
    cause = first.split(": at t = 0.001 s: ", 1)[1]
    assert cause.startswith("the passive coordinates cannot be reconstructed")
    assert second.endswith(": doStep at t = 0.001 s: the integral needs the error: " + cause)
    set_measurements(native, model, q_a, zero)  # the state stayed at the step's start
    native.step(H)
    native.close()


def test_fmu_state_holds_the_solutions_and_the_integral(controllers):
    """fmi2GetFMUstate/SetFMUstate (and their serialisation) carry the previous Newton
    solutions, the fixed modes and the integral: a replay from a saved state gives the same
    outputs bit for bit."""
    model = load_model(ROBOTS_DIR / "threerrr.xml")
    native = native_controller(controllers["threerrr"], gains(3, 100.0, 20.0, 10.0), RADIUS)
    plant = PlanarDAE(model)
    plant.initialise()
    names = [v.name for v in interface.controller_variables(model) if v.causality == "output"]
    inputs = []
    for _ in range(20):  # a closed loop to record the measurements
        inputs.append(measured(model, plant))
        set_measurements(native, model, *inputs[-1])
        plant.step(native.get(*names)[:3], H)
        native.step(H)
    saved = native.fmu.getFMUstate()
    blob = native.fmu.serializeFMUstate(saved)
    t_saved, later = native.time, []
    for q_a, qd_a in inputs[:10]:  # measurements the saved solutions have not seen
        set_measurements(native, model, q_a, qd_a)
        later.append(native.get(*names))
        native.step(H)
    for state in (saved, native.fmu.deSerializeFMUstate(blob)):
        native.fmu.setFMUstate(state)
        native.time = t_saved
        for (q_a, qd_a), expected in zip(inputs[:10], later, strict=True):
            set_measurements(native, model, q_a, qd_a)
            assert native.get(*names) == expected
            native.step(H)
    native.close()
