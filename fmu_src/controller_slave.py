"""FiveBarController: computed torque with full 2x2 gains as an FMI 2.0 co-simulation slave.

Only FMI glue lives here; the control law and the reference are in model/ (control.py,
reference.py), built on the same closed forms and generated dynamics as the plant.

The torque is a direct-feedthrough output: getters compute it from the current inputs and the
controller's current time, so a master can evaluate controller then plant within one
communication point (a sample-and-hold controller with no added delay); `do_step` only
advances the controller's time.
"""

from __future__ import annotations

import importlib
import json
import math
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

# The build replaces "fmu_src" by this FMU's own bundled package (see fmi_glue.own_module).
MODEL_PACKAGE = "fmu_src"

glue = importlib.import_module(f"{MODEL_PACKAGE}.fmi_glue")
parameters = glue.own_module(MODEL_PACKAGE, "model.parameters", __file__)
reference = glue.own_module(MODEL_PACKAGE, "model.reference", __file__)
control = glue.own_module(MODEL_PACKAGE, "model.control", __file__)
errors = glue.own_module(MODEL_PACKAGE, "model.errors", __file__)
paths = glue.own_module(MODEL_PACKAGE, "model.reference_parameters", __file__)

GAINS_FILE = "gains.json"  # resources/gains.json: the internal default gains (design writes it)

INPUTS = {
    "theta11": (2.3, "rad", "Measured angle of actuated joint 11"),
    "theta21": (1.1, "rad", "Measured angle of actuated joint 21"),
    "omega11": (0.0, "rad/s", "Measured rate of actuated joint 11"),
    "omega21": (0.0, "rad/s", "Measured rate of actuated joint 21"),
}
_ALL_INPUTS = tuple(INPUTS)
OUTPUTS = {
    "tau1": ("N.m", "Torque on joint 11: M~(q~d'' - u) + V~", _ALL_INPUTS),
    "tau2": ("N.m", "Torque on joint 21: M~(q~d'' - u) + V~", _ALL_INPUTS),
    "theta11_ref": ("rad", "Desired angle of joint 11", ()),
    "theta21_ref": ("rad", "Desired angle of joint 21", ()),
    "omega11_ref": ("rad/s", "Desired rate of joint 11", ()),
    "omega21_ref": ("rad/s", "Desired rate of joint 21", ()),
    "error1": ("rad", "Tracking error e1 = theta11_ref - theta11", ("theta11",)),
    "error2": ("rad", "Tracking error e2 = theta21_ref - theta21", ("theta21",)),
    "error_rate1": ("rad/s", "Error rate e1' = omega11_ref - omega11", ("omega11",)),
    "error_rate2": ("rad/s", "Error rate e2' = omega21_ref - omega21", ("omega21",)),
    "u1": ("rad/s2", "Outer-loop command u1 = -(Kp e + Kv e' + Ki z)_1", _ALL_INPUTS),
    "u2": ("rad/s2", "Outer-loop command u2 = -(Kp e + Kv e' + Ki z)_2", _ALL_INPUTS),
    "x_ref": ("m", "Desired end-effector position, x", ()),
    "y_ref": ("m", "Desired end-effector position, y", ()),
}
# reference_kind = "external": the desired active angles and their derivatives are inputs
# (declared after every existing variable, so no value reference moves)
EXTERNAL_INPUTS = {
    "theta11_d": (2.77, "rad", "External reference (reference_kind = 'external'): desired angle "
                               "of joint 11"),
    "theta21_d": (0.37, "rad", "External reference: desired angle of joint 21"),
    "omega11_d": (0.0, "rad/s", "External reference: desired rate of joint 11"),
    "omega21_d": (0.0, "rad/s", "External reference: desired rate of joint 21"),
    "alpha11_d": (0.0, "rad/s2", "External reference: desired acceleration of joint 11"),
    "alpha21_d": (0.0, "rad/s2", "External reference: desired acceleration of joint 21"),
}
# which outputs the external inputs reach (added to OUTPUTS' own dependencies)
EXTERNAL_DEPENDENCIES = {
    "tau1": tuple(EXTERNAL_INPUTS), "tau2": tuple(EXTERNAL_INPUTS),
    "u1": tuple(EXTERNAL_INPUTS), "u2": tuple(EXTERNAL_INPUTS),
    "theta11_ref": ("theta11_d",), "theta21_ref": ("theta21_d",),
    "omega11_ref": ("omega11_d",), "omega21_ref": ("omega21_d",),
    "error1": ("theta11_d",), "error2": ("theta21_d",),
    "error_rate1": ("omega11_d",), "error_rate2": ("omega21_d",),
    "x_ref": ("theta11_d", "theta21_d"), "y_ref": ("theta11_d", "theta21_d"),
}
REFERENCE_PARAMETERS = {  # the circle first: the value references follow this order
    **paths.CIRCLE_PARAMETERS,
    "tau_max": (0.0, "N.m", "Torque saturation |tau_k| <= tau_max; 0 means no saturation"),
    "singularity_threshold": (1e-3, "1", "Refuse to reconstruct the passive angles when "
                                         "|sin(theta12 - theta22)| is below this"),
    "fault_time": (-1.0, "s", "Fault injection for tests: from this time on the torque "
                              "outputs are NaN; negative means off"),
}
STRING_PARAMETERS = {
    "assembly_mode": ("up", "Assembly mode used to reconstruct the passive angles: 'up' "
                            "(sin(theta22 - theta12) > 0) or 'down'"),
    "working_mode1": ("left", "Working mode of chain 1 on the reference: elbow 'left' or "
                              "'right' of the vector base -> E"),
    "working_mode2": ("right", "Working mode of chain 2 on the reference: elbow 'left' or "
                               "'right' of the vector base -> E"),
}

GAIN_NAMES = [(m, i, j) for m in ("Kp", "Kv") for i in (1, 2) for j in (1, 2)]
INTEGRAL_NAMES = [("Ki", i, j) for i in (1, 2) for j in (1, 2)]  # default 0: no integral


def load_default_gains(resources: str | None) -> dict[str, list[list[float]]]:
    """The gains the FMU runs when the master sets none: resources/gains.json, else baseline."""
    path = Path(resources) / GAINS_FILE if resources else None
    if path is not None and path.is_file():
        data = json.loads(path.read_text())
        gains = {m: [list(map(float, r)) for r in data[m]] for m in ("Kp", "Kv")}
        gains["Ki"] = [list(map(float, r)) for r in data.get("Ki", control.ZERO_KI)]
        return gains
    return {"Kp": [list(r) for r in control.BASELINE_KP],
            "Kv": [list(r) for r in control.BASELINE_KV],
            "Ki": [list(r) for r in control.ZERO_KI]}


class FiveBarController(glue.ConfiguredSlave):
    """Computed-torque tracking controller for the five-bar (paper eqs. 2-3, 7-8)."""

    author = "fivebar-cosim"
    description = (
        "Computed torque on the reduced Lagrange-Euler model of the five-bar with full 2x2 "
        "outer-loop gains, tracking a circle of the end effector, waypoints in task or joint "
        "space, or an external reference; measures the active joints"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)
    OUTPUT_DEPENDENCIES = {name: deps + EXTERNAL_DEPENDENCIES.get(name, ())
                           for name, (_, _, deps) in OUTPUTS.items()
                           if deps + EXTERNAL_DEPENDENCIES.get(name, ())}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values.update({k: v[0] for k, v in INPUTS.items()})
        self.values.update(parameters.FiveBarParameters().as_dict())
        self.values.update({k: v[0] for k, v in REFERENCE_PARAMETERS.items()})
        self.values.update({k: v[0] for k, v in STRING_PARAMETERS.items()})
        self.values["reference_kind"] = paths.REFERENCE_KIND[0]
        self.values.update({k: v[0] for k, v in EXTERNAL_INPUTS.items()})
        self.values.update({k: v[0] for k, v in paths.waypoint_parameters().items()})
        self.values.update(paths.load_reference_resource(self.resources))
        gains = load_default_gains(self.resources)
        for m, i, j in GAIN_NAMES:
            self.values[f"{m}[{i},{j}]"] = gains[m][i - 1][j - 1]
        for m, i, j in INTEGRAL_NAMES:
            self.values[f"{m}[{i},{j}]"] = gains[m][i - 1][j - 1]
        self.integral = [0.0, 0.0]  # z = int(e) dt, advanced by do_step while Ki != 0
        self._saturated = False
        self._checked_reference = None  # what check_reference_reachable last accepted
        self._fault_logged = False
        for name, (_, unit, text) in INPUTS.items():
            self.declare_input(name, unit, text)
        for name, (unit, text, _) in OUTPUTS.items():
            self.declare_output(name, unit, text)
        for m, i, j in GAIN_NAMES:
            name = f"{m}[{i},{j}]"
            self.declare_parameter(name, "1/s2" if m == "Kp" else "1/s",
                                   f"Outer-loop gain {name} in u = -Kp e - Kv e'", tunable=True)
        for m, i, j in INTEGRAL_NAMES:
            name = f"{m}[{i},{j}]"
            self.declare_parameter(name, "1/s3", f"Integral gain {name} in u = -Kp e - Kv e' "
                                   "- Ki int(e); 0 (default) means no integral action; the "
                                   "integral is held while tau_max saturates", tunable=True)
        for name in parameters.PARAMETER_NAMES:
            self.declare_parameter(name, parameters.UNITS[name],
                                   f"Controller's model: {parameters.DESCRIPTIONS[name]}")
        for name, (_, unit, text) in REFERENCE_PARAMETERS.items():
            self.declare_parameter(name, unit, text)
        for name, (_, text) in STRING_PARAMETERS.items():
            self.declare_string_parameter(name, text)
        # new variables after all of the above: the existing value references stay
        self.declare_string_parameter("reference_kind", paths.REFERENCE_KIND[1])
        for name, (_, unit, text) in EXTERNAL_INPUTS.items():
            self.declare_input(name, unit, text)
        for name, (_, unit, text) in paths.waypoint_parameters().items():
            self.declare_parameter(name, unit, text)

    # --------------------------------------------------------------- the control law
    def _configure(self):
        """(params, reference, gains) from the parameters."""
        v = self.values
        try:
            params = parameters.FiveBarParameters(**{n: v[n] for n in parameters.PARAMETER_NAMES})
            kind, ref = paths.reference_from_values(v, paths.circle_from_values(v))
            gains = control.Gains(
                Kp=tuple(tuple(float(v[f"Kp[{i},{j}]"]) for j in (1, 2)) for i in (1, 2)),
                Kv=tuple(tuple(float(v[f"Kv[{i},{j}]"]) for j in (1, 2)) for i in (1, 2)),
                Ki=tuple(tuple(float(v[f"Ki[{i},{j}]"]) for j in (1, 2)) for i in (1, 2)))
            if v["assembly_mode"] not in ("up", "down"):
                raise errors.InvalidParameter(
                    f"assembly_mode = {v['assembly_mode']!r} must be 'up' or 'down'")
            for name in ("tau_max", "singularity_threshold", "fault_time"):
                if not math.isfinite(v[name]):
                    raise errors.InvalidParameter(f"parameter {name} = {v[name]} is not finite")
            if v["tau_max"] < 0.0:
                raise errors.InvalidParameter(
                    f"tau_max = {v['tau_max']} N.m must not be negative (0 = no saturation)")
            if not 0.0 < v["singularity_threshold"] < 1.0:
                raise errors.InvalidParameter(
                    f"singularity_threshold = {v['singularity_threshold']} must lie in (0, 1)")
            # the reachability check samples a whole revolution: only redo it when the
            # geometry or the reference changed (not when a tunable gain did)
            key = (params, ref, v["working_mode1"], v["working_mode2"],
                   v["singularity_threshold"], v["assembly_mode"])
            if key != self._checked_reference and ref is not None:
                ref_mode = paths.check_reference(params, kind, ref, v)
                if ref_mode != v["assembly_mode"]:
                    raise errors.InvalidParameter(
                        f"working modes ({v['working_mode1']}, {v['working_mode2']}) put the "
                        f"reference in assembly mode '{ref_mode}' but assembly_mode = "
                        f"'{v['assembly_mode']}': the robot cannot track it without crossing a "
                        "singularity; make them agree")
                self._checked_reference = key
        except errors.ModelError as exc:
            self.log_error(f"{self.instance_name}: invalid controller set-up: {exc}")
            raise
        return params, ref, gains

    def _compute(self) -> dict[str, float]:
        params, ref, gains = self.configuration()
        v, t = self.values, self.time
        try:
            if ref is None:
                qd, qd_dot, qd_ddot = self._external_reference()
            else:
                qd, qd_dot, qd_ddot = reference.desired_active(
                    params, ref, t, v["working_mode1"], v["working_mode2"])
            out = control.computed_torque(
                params, gains, (v["theta11"], v["theta21"]), (v["omega11"], v["omega21"]),
                qd, qd_dot, qd_ddot, v["assembly_mode"], v["tau_max"],
                v["singularity_threshold"], tuple(self.integral))
        except errors.ModelError as exc:
            self.log_error(f"{self.instance_name}: at t = {t:.6g} s: {exc}")
            raise
        tau = out.tau
        self._saturated = out.saturated
        if 0.0 <= v["fault_time"] <= t + 1e-12:
            if not self._fault_logged:
                self.log(f"{self.instance_name}: injected fault at t = {t:.6g} s "
                         f"(fault_time = {v['fault_time']} s): torques are NaN",
                         Fmi2Status.warning)
                self._fault_logged = True
            tau = (math.nan, math.nan)
        try:
            if ref is None:
                x, y = reference.point_of_active(params, qd, v["assembly_mode"])
            else:
                x, y = reference.desired_point(params, ref, t, v["assembly_mode"])
        except errors.ModelError as exc:
            self.log_error(f"{self.instance_name}: at t = {t:.6g} s: {exc}")
            raise
        return {
            "tau1": tau[0], "tau2": tau[1],
            "theta11_ref": qd[0], "theta21_ref": qd[1],
            "omega11_ref": qd_dot[0], "omega21_ref": qd_dot[1],
            "error1": out.error[0], "error2": out.error[1],
            "error_rate1": out.error_rate[0], "error_rate2": out.error_rate[1],
            "u1": out.u[0], "u2": out.u[1], "x_ref": x, "y_ref": y,
        }

    def _external_reference(self):
        """(q~d, q~d', q~d'') from the *_d inputs (reference_kind = 'external')."""
        v = self.values
        for name in EXTERNAL_INPUTS:
            if not math.isfinite(v[name]):
                raise errors.ModelError(
                    f"external reference input {name} = {v[name]} is not finite; connect it "
                    "to a trajectory (e.g. FiveBarTrajectory's outputs)")
        return ((v["theta11_d"], v["theta21_d"]), (v["omega11_d"], v["omega21_d"]),
                (v["alpha11_d"], v["alpha21_d"]))

    # --------------------------------------------------------------- lifecycle
    def _setup_experiment(self, start_time: float) -> None:
        super()._setup_experiment(start_time)
        self.integral = [0.0, 0.0]

    def _do_step(self, current_time: float, step_size: float) -> bool:
        if not self.check_communication_point(current_time, step_size, self.time, "controller"):
            return False
        if self.configuration()[2].integral:
            # z += h e(t_k) (the error at the step's start, from the inputs the torque used),
            # held while a torque is clipped at tau_max (conditional-integration anti-windup)
            try:
                out = self.real_values()[0]
            except errors.ModelError as exc:
                return self.fail_step(f"{self.instance_name}: doStep at t = {self.time:.6g} "
                                      f"s: the integral needs the error: {exc}")
            if not self._saturated:
                self.integral = [self.integral[0] + step_size * out["error1"],
                                 self.integral[1] + step_size * out["error2"]]
        self.time = current_time + step_size
        self._outputs = None
        return True
