"""<Model>Controller: computed torque for any robot file as an FMI 2.0 co-simulation slave.

Only FMI glue lives here: the variables are fmu_src/robot/interface.py's (the contract shared
with the native back-end), the numerics fmu_src/robot/control.py's. The robot file travels
in the FMU's resources as ROBOT_FILE; its model (with the controller's own copy of the
parameters) is rebuilt whenever a parameter changes.

As today's five-bar controller (fmu_src/controller_slave.py): the controls are direct-
feedthrough outputs computed by the getters from the current inputs at the controller's
current time (sample and hold with no added delay); `do_step` advances the time and the
integral z (z += h e from the error at the step's start, held while a control saturates at
its ctrlrange). Between calls the slave keeps the last reference posture and the last
passive solution, from which the next Newton solves start, and the mode labels fixed at the
start: the working mode of the reference and the assembly mode of the reconstruction are the
keyframe's (its actuated coordinates with the `<joint>_start` passive guesses polished onto
the closure).
"""

from __future__ import annotations

import importlib
import json
import math
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment

# The build replaces "fmu_src" by this FMU's own bundled package (see fmi_glue.own_module).
MODEL_PACKAGE = "fmu_src"

glue = importlib.import_module(f"{MODEL_PACKAGE}.fmi_glue")
robot_model = glue.own_module(MODEL_PACKAGE, "robot.model", __file__)
interface = glue.own_module(MODEL_PACKAGE, "robot.interface", __file__)
control = glue.own_module(MODEL_PACKAGE, "robot.control", __file__)
errors = glue.own_module(MODEL_PACKAGE, "robot.errors", __file__)
kernel = glue.own_module(MODEL_PACKAGE, "robot.kernel", __file__)
GENERATED = "robot.generated_kernel"  # the build's generated Python (plant_slave.py's)


def generated_module():
    """The bundled generated module, or None (the source tree has none: the scalar core)."""
    try:
        return glue.own_module(MODEL_PACKAGE, GENERATED, __file__)
    except ModuleNotFoundError:
        return None

ROBOT_FILE = "robot.xml"  # resources/robot.xml: the MJCF file the FMU was built from
GAINS_FILE = "gains.json"  # resources/gains.json: the internal default gains (design writes it)
CIRCLE = ("center_x", "center_y", "radius", "rate", "phase")
GAIN_MATRICES = ("Kp", "Kv", "Ki")  # Ki may be absent from gains.json: 0 (no integral)


def load_robot(resources: str | None):
    """The robot model of resources/robot.xml (a one-line RobotFileError when it is bad)."""
    path = Path(resources) / ROBOT_FILE if resources else None
    if path is None or not path.is_file():
        raise errors.RobotFileError(
            f"the controller FMU carries no {ROBOT_FILE} in its resources ({resources}); "
            "build it with `fivebar build --robot R.xml`")
    return robot_model.load_model(path)


def _gain_matrix(data: dict, name: str, n: int) -> list[list[float]]:
    """gains.json's `name` as n x n finite floats; ValueError with the reason otherwise (the
    same wording as the native controller's, c/robot_controller.c read_gain_matrix)."""
    rows = data[name]
    if not (isinstance(rows, list) and len(rows) == n and all(
            isinstance(r, list) and len(r) == n
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in r)
            for r in rows)):
        raise ValueError(f'"{name}" must be a {n} x {n} list of numbers (actuator order)')
    for i, r in enumerate(rows, start=1):
        for j, x in enumerate(r, start=1):
            if not math.isfinite(x):
                raise ValueError(f"{name}[{i},{j}] = {float(x)!r} is not finite")
    return [[float(x) for x in r] for r in rows]


CIRCLE_KEY = "circle"  # gains.json's [center_x, center_y, radius, rate, phase] (optional)


def load_defaults(resources: str | None, n: int
                  ) -> tuple[dict[str, list[list[float]]] | None, tuple[float, ...] | None]:
    """resources/gains.json's {"Kp", "Kv"[, "Ki"]} as n x n lists and its "circle" (the
    reference circle the gains were designed on: the design writes it beside the gains so that
    the instance starts on the modelDescription's start values even when the importer sets
    none), each None when absent (then the interface's start values stand: the baseline gains,
    the robot file's circle). ValueError with the reason if the file is bad (the native
    controller's read_default_gains says the same)."""
    path = Path(resources) / GAINS_FILE if resources else None
    if path is None or not path.is_file():
        return None, None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read it ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ValueError('expected {"Kp": [[...]], "Kv": [[...]], "Ki": [[...]]}')
    for name in ("Kp", "Kv"):
        if name not in data:
            raise ValueError(f'no "{name}" (expected {n} x {n} lists "Kp", "Kv" and '
                             'optionally "Ki")')
    gains = {name: _gain_matrix(data, name, n) for name in GAIN_MATRICES if name in data}
    gains.setdefault("Ki", [[0.0] * n for _ in range(n)])
    return gains, _circle(data) if CIRCLE_KEY in data else None


def _circle(data: dict) -> tuple[float, ...]:
    c = data[CIRCLE_KEY]
    if not (isinstance(c, list) and len(c) == len(CIRCLE)
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in c)):
        raise ValueError('"circle" must be a list of 5 numbers (center_x, center_y, radius, '
                         'rate, phase)')
    for i, x in enumerate(c, start=1):
        if not math.isfinite(x):
            raise ValueError(f"circle[{i}] = {float(x)!r} is not finite")
    return tuple(float(x) for x in c)


class RobotController(glue.ConfiguredSlave):
    """Computed torque on the reduced model of any planar parallel robot (paper eq. 8)."""

    author = "fivebar-cosim"
    description = (
        "Computed torque on the reduced Lagrange-Euler model of a planar parallel robot read "
        "from MJCF, with full n x n outer-loop gains, tracking a circle of the end effector; "
        "measures the actuated joints and reconstructs the passive ones"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.model = load_robot(self.resources)
        self.modelName = interface.model_identifier(self.model, "controller")
        self.variables = interface.controller_variables(self.model)
        m, joints = self.model, self.model.joints
        na = len(m.actuated)
        self.q_names = [joints[k].name for k in m.actuated]
        self.rate_names = [f"{n}_rate" for n in self.q_names]
        self.ctrl_names = interface.actuator_names(m)
        self.param_names = list(robot_model.parameters(m))
        self.passive_start_names = [f"{joints[k].name}_start" for k in m.passive]
        self.gain_names = {g: [[f"{g}[{i},{j}]" for j in range(1, na + 1)]
                               for i in range(1, na + 1)] for g in ("Kp", "Kv", "Ki")}
        # direct feedthrough: a control needs every measurement (the reconstruction), an
        # error only its own joint's
        deps = {n: tuple(self.q_names + self.rate_names) for n in self.ctrl_names}
        for q, r in zip(self.q_names, self.rate_names, strict=True):
            deps[f"error_{q}"] = (q,)
            deps[f"error_rate_{q}"] = (r,)
        self.OUTPUT_DEPENDENCIES = deps
        for v in self.variables:
            if v.causality == interface.INPUT:
                self.values[v.name] = v.start
                self.declare_input(v.name, v.unit, v.description)
            elif v.causality == interface.OUTPUT:
                self.declare_output(v.name, v.unit, v.description)
            else:
                self.values[v.name] = v.start
                self.declare_parameter(v.name, v.unit, v.description,
                                       tunable=v.variability == interface.TUNABLE)
        try:
            designed, circle = load_defaults(self.resources, na)
        except ValueError as exc:
            message = (f"{self.instance_name}: cannot read the default gains from "
                       f"{Path(self.resources) / GAINS_FILE}: {exc}")
            self.log_error(message)
            raise errors.RobotError(message) from None
        if designed is not None:
            for g, names in self.gain_names.items():
                for row, values in zip(names, designed[g], strict=True):
                    self.values.update(zip(row, values, strict=True))
        if circle is not None:
            self.values.update(zip(CIRCLE, circle, strict=True))
        self.integral = [0.0] * na  # z = int(e) dt, advanced by do_step while Ki != 0
        self._saturated = False
        self._reset_state()

    def _reset_state(self) -> None:
        """Forget the last solutions: the next evaluation starts from the keyframe."""
        self._ref_state = None  # control.ReferenceState of the last reference solve
        self._passive = None  # last reconstructed passive coordinates

    # --------------------------------------------------------------- configuration
    def _configure(self):
        """The controller's model, circle, gains, limits and start labels, from the
        parameters."""
        v = self.values
        try:
            for name in (self.param_names + list(CIRCLE) + self.passive_start_names):
                if not math.isfinite(v[name]):
                    raise errors.RobotError(f"parameter {name} = {v[name]} is not finite")
            try:
                model = robot_model.with_parameters(
                    self.model, {n: v[n] for n in self.param_names})
            except ValueError as exc:
                raise errors.RobotError(str(exc)) from None
            circle = control.Circle(*(float(v[n]) for n in CIRCLE))
            gains = {g: [[float(v[n]) for n in row] for row in names]
                     for g, names in self.gain_names.items()}
            for g, k in gains.items():
                control.check_gains(g, k, len(model.actuated))
            lo = [float(v[f"{n}_ctrl_min"]) for n in self.ctrl_names]
            hi = [float(v[f"{n}_ctrl_max"]) for n in self.ctrl_names]
            for n, a, b in zip(self.ctrl_names, lo, hi, strict=True):
                if not (a < b):  # also refuses NaN
                    raise errors.RobotError(
                        f"{n}_ctrl_min = {a} must be below {n}_ctrl_max = {b}")
            q_start = control.start_posture(model, [v[n] for n in self.passive_start_names])
            ref_start = control.reference_start(model, q_start)
            passive_start = [q_start[k] for k in model.passive]
            assembly = ref_start.labels[1]
        except errors.RobotError as exc:
            self.log_error(f"{self.instance_name}: invalid controller set-up: {exc}")
            raise
        module = generated_module()
        return {"model": model, "circle": circle, "gains": gains, "lo": lo, "hi": hi,
                "kernel": None if module is None else kernel.Kernel(module, model),
                "ref_start": ref_start, "passive_start": passive_start,
                "assembly": assembly,
                "integral": any(x != 0.0 for row in gains["Ki"] for x in row)}

    def _parameter_changed(self) -> None:
        super()._parameter_changed()
        if not self.initialised:  # fixed parameters move the start; tunable gains do not
            self._reset_state()

    # --------------------------------------------------------------- the control law
    def _compute(self) -> dict[str, float]:
        c = self.configuration()
        model, v, t = c["model"], self.values, self.time
        try:
            state = self._ref_state or c["ref_start"]
            ref = control.reference_at(model, c["circle"], t, state, c["kernel"])
            q_ref, rate_ref, accel_ref = ref.actuated(model)
            guess = self._passive if self._passive is not None else c["passive_start"]
            g = c["gains"]
            out = control.control_law(
                model, g["Kp"], g["Kv"], g["Ki"], [v[n] for n in self.q_names],
                [v[n] for n in self.rate_names], guess, c["assembly"], q_ref, rate_ref,
                accel_ref, self.integral, c["lo"], c["hi"], c["kernel"])
        except errors.RobotError as exc:
            self.log_error(f"{self.instance_name}: at t = {t:.6g} s: {exc}")
            raise
        self._ref_state = ref.state
        self._passive = [out.q[k] for k in model.passive]
        self._saturated = out.saturated
        values = dict(zip(self.ctrl_names, out.ctrl, strict=True))
        for i, name in enumerate(self.q_names):
            values[f"error_{name}"] = out.error[i]
            values[f"error_rate_{name}"] = out.error_rate[i]
            values[f"{name}_ref"] = q_ref[i]
            values[f"{name}_rate_ref"] = rate_ref[i]
            values[f"{name}_accel_ref"] = accel_ref[i]
        values["x_ref"], values["y_ref"] = ref.x, ref.y
        if interface.has_orientation(model):
            values["phi_ref"] = ref.phi
        return values

    # --------------------------------------------------------------- lifecycle
    def _setup_experiment(self, start_time: float) -> None:
        super()._setup_experiment(start_time)
        self.integral = [0.0] * len(self.q_names)
        self._reset_state()

    def _do_step(self, current_time: float, step_size: float) -> bool:
        if not self.check_communication_point(current_time, step_size, self.time, "controller"):
            return False
        if self.configuration()["integral"]:
            # z += h e(t_k) (the error at the step's start, from the inputs the control
            # used), held while a control is clipped (conditional-integration anti-windup)
            try:
                out = self.real_values()[0]
            except errors.RobotError as exc:
                return self.fail_step(f"{self.instance_name}: doStep at t = {self.time:.6g} "
                                      f"s: the integral needs the error: {exc}")
            if not self._saturated:
                self.integral = [z + step_size * out[f"error_{n}"]
                                 for z, n in zip(self.integral, self.q_names, strict=True)]
        self.time = current_time + step_size
        self._outputs = None
        return True
