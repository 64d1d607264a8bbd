"""FiveBarTrajectory: the five-bar's reference as its own FMI 2.0 co-simulation block.

It outputs the reference the controller would compute internally (a circle, task-space
waypoints or joint-space waypoints, model/reference.py), in both spaces and with both
derivatives, for hosts that want the trajectory as a block: connected to the controller's
external inputs (reference_kind = 'external') it drives the same run as the internal reference.
The outputs depend on time only (no inputs); `do_step` advances the time.
"""

from __future__ import annotations

import importlib
import math
from typing import Any

from pythonfmu import DefaultExperiment

# The build replaces "fmu_src" by this FMU's own bundled package (see fmi_glue.own_module).
MODEL_PACKAGE = "fmu_src"

glue = importlib.import_module(f"{MODEL_PACKAGE}.fmi_glue")
parameters = glue.own_module(MODEL_PACKAGE, "model.parameters", __file__)
reference = glue.own_module(MODEL_PACKAGE, "model.reference", __file__)
errors = glue.own_module(MODEL_PACKAGE, "model.errors", __file__)
paths = glue.own_module(MODEL_PACKAGE, "model.reference_parameters", __file__)

TASK_OUTPUTS = {
    "x_d": ("m", "Desired end-effector position, x"),
    "y_d": ("m", "Desired end-effector position, y"),
    "vx_d": ("m/s", "Desired end-effector velocity, x"),
    "vy_d": ("m/s", "Desired end-effector velocity, y"),
    "ax_d": ("m/s2", "Desired end-effector acceleration, x"),
    "ay_d": ("m/s2", "Desired end-effector acceleration, y"),
}
# the names of the controller's external inputs, so that connecting them is name to name
JOINT_OUTPUTS = {
    "theta11_d": ("rad", "Desired angle of joint 11"),
    "theta21_d": ("rad", "Desired angle of joint 21"),
    "omega11_d": ("rad/s", "Desired rate of joint 11"),
    "omega21_d": ("rad/s", "Desired rate of joint 21"),
    "alpha11_d": ("rad/s2", "Desired acceleration of joint 11"),
    "alpha21_d": ("rad/s2", "Desired acceleration of joint 21"),
}
REFERENCE_PARAMETERS = {  # the circle first: the value references follow this order
    **paths.CIRCLE_PARAMETERS,
    "singularity_threshold": (1e-3, "1", "Refuse a path on which |sin(theta12 - theta22)| "
                                         "falls below this"),
}
STRING_PARAMETERS = {
    "assembly_mode": ("up", "Assembly mode of the desired posture: 'up' "
                            "(sin(theta22 - theta12) > 0) or 'down'"),
    "working_mode1": ("left", "Working mode of chain 1 on the reference: elbow 'left' or "
                              "'right' of the vector base -> E"),
    "working_mode2": ("right", "Working mode of chain 2 on the reference: elbow 'left' or "
                               "'right' of the vector base -> E"),
    "reference_kind": paths.REFERENCE_KIND[:1] + (
        "Reference: 'circle' (center_x, ..., phase), 'waypoints' (end-effector waypoints, "
        "quintic rest to rest) or 'joint' (waypoints of the active angles)",),
}


class FiveBarTrajectory(glue.ConfiguredSlave):
    """The five-bar's reference and its derivatives, task and joint space."""

    author = "fivebar-cosim"
    description = (
        "Reference of the five-bar (circle, task-space or joint-space waypoints) with its "
        "first and second derivatives, as end-effector and as active-joint trajectories"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)
    OUTPUT_DEPENDENCIES: dict[str, tuple[str, ...]] = {}  # no inputs

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values.update(parameters.FiveBarParameters().as_dict())
        self.values.update({k: v[0] for k, v in REFERENCE_PARAMETERS.items()})
        self.values.update({k: v[0] for k, v in paths.waypoint_parameters().items()})
        self.values.update({k: v[0] for k, v in STRING_PARAMETERS.items()})
        self.values.update(paths.load_reference_resource(self.resources))
        for name, (unit, text) in {**TASK_OUTPUTS, **JOINT_OUTPUTS}.items():
            self.declare_output(name, unit, text)
        for name in parameters.PARAMETER_NAMES:
            self.declare_parameter(name, parameters.UNITS[name],
                                   f"Robot's model (for the inverse kinematics): "
                                   f"{parameters.DESCRIPTIONS[name]}")
        for name, (_, unit, text) in REFERENCE_PARAMETERS.items():
            self.declare_parameter(name, unit, text)
        for name, (_, unit, text) in paths.waypoint_parameters().items():
            self.declare_parameter(name, unit, text)
        for name, (_, text) in STRING_PARAMETERS.items():
            self.declare_string_parameter(name, text)

    def _configure(self):
        v = self.values
        try:
            params = parameters.FiveBarParameters(**{n: v[n] for n in parameters.PARAMETER_NAMES})
            circle = paths.circle_from_values(v)
            if v["reference_kind"] == "external":
                raise errors.InvalidParameter(
                    "reference_kind = 'external' is the controller's: this FMU generates the "
                    "reference; choose 'circle', 'waypoints' or 'joint'")
            kind, ref = paths.reference_from_values(v, circle)
            if v["assembly_mode"] not in ("up", "down"):
                raise errors.InvalidParameter(
                    f"assembly_mode = {v['assembly_mode']!r} must be 'up' or 'down'")
            threshold = v["singularity_threshold"]
            if not (math.isfinite(threshold) and 0.0 < threshold < 1.0):
                raise errors.InvalidParameter(
                    f"singularity_threshold = {threshold} must lie in (0, 1)")
            ref_mode = paths.check_reference(params, kind, ref, v)
            if ref_mode != v["assembly_mode"]:
                raise errors.InvalidParameter(
                    f"working modes ({v['working_mode1']}, {v['working_mode2']}) put the "
                    f"reference in assembly mode '{ref_mode}' but assembly_mode = "
                    f"'{v['assembly_mode']}': the robot cannot track it without crossing a "
                    "singularity; make them agree")
        except errors.ModelError as exc:
            self.log_error(f"{self.instance_name}: invalid trajectory set-up: {exc}")
            raise
        return params, ref

    def _compute(self) -> dict[str, float]:
        params, ref = self.configuration()
        v, t = self.values, self.time
        try:
            task, joint = reference.task_and_joint(params, ref, t, v["working_mode1"],
                                                   v["working_mode2"], v["assembly_mode"])
        except errors.ModelError as exc:
            self.log_error(f"{self.instance_name}: at t = {t:.6g} s: {exc}")
            raise
        return dict(zip((*TASK_OUTPUTS, *JOINT_OUTPUTS), (*task, *joint), strict=True))

    # set-up and initialisation: ConfiguredSlave's
    def _do_step(self, current_time: float, step_size: float) -> bool:
        if not self.check_communication_point(current_time, step_size, self.time, "trajectory"):
            return False
        self.time = current_time + step_size
        self._outputs = None
        return True
