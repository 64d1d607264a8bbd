"""FiveBarPlant: the five-bar DAE as an FMI 2.0 co-simulation slave (pythonfmu).

Only FMI glue lives here; the mechanics are in model/ (simulation.py, running the dynamics
generated from fmu_src/robots/fivebar.xml and kinematics.py's closed forms).
"""

from __future__ import annotations

import importlib
from typing import Any

from pythonfmu import DefaultExperiment

# The build replaces "fmu_src" by this FMU's own bundled package (see fmi_glue.own_module).
MODEL_PACKAGE = "fmu_src"

glue = importlib.import_module(f"{MODEL_PACKAGE}.fmi_glue")
parameters = glue.own_module(MODEL_PACKAGE, "model.parameters", __file__)
simulation = glue.own_module(MODEL_PACKAGE, "model.simulation", __file__)
errors = glue.own_module(MODEL_PACKAGE, "model.errors", __file__)

OUTPUTS = {
    "theta11": ("rad", "Angle of actuated joint 11 from the x axis"),
    "theta21": ("rad", "Angle of actuated joint 21 from the x axis"),
    "theta12": ("rad", "Absolute angle of passive link 12 from the x axis"),
    "theta22": ("rad", "Absolute angle of passive link 22 from the x axis"),
    "omega11": ("rad/s", "Rate of joint 11"),
    "omega21": ("rad/s", "Rate of joint 21"),
    "omega12": ("rad/s", "Rate of passive link 12"),
    "omega22": ("rad/s", "Rate of passive link 22"),
    "x_E": ("m", "End-effector position, x"),
    "y_E": ("m", "End-effector position, y"),
    "constraint_x": ("m", "Closure residual Phi_x = E1x - E2x (paper eq. 20)"),
    "constraint_y": ("m", "Closure residual Phi_y = E1y - E2y (paper eq. 20)"),
    "constraint_vx": ("m/s", "Velocity constraint residual (Phi_q q')_x"),
    "constraint_vy": ("m/s", "Velocity constraint residual (Phi_q q')_y"),
    "lambda_x": ("N", "Constraint force at E on chain 1 (x), with the torque held over the "
                      "last step"),
    "lambda_y": ("N", "Constraint force at E on chain 1 (y), with the torque held over the "
                      "last step"),
    "kinetic_energy": ("J", "Kinetic energy of the mechanism"),
    "singularity_measure": ("1", "|sin(theta12 - theta22)|: 0 at the parallel singularity"),
}

START_PARAMETERS = {
    "theta11_start": (2.3, "rad", "Start angle of joint 11"),
    "theta21_start": (1.1, "rad", "Start angle of joint 21"),
    "omega11_start": (0.0, "rad/s", "Start rate of joint 11"),
    "omega21_start": (0.0, "rad/s", "Start rate of joint 21"),
    "theta12_start": (0.7, "rad", "Guess for the start angle of link 12 (made consistent by "
                                  "Newton on the closure)"),
    "theta22_start": (1.9, "rad", "Guess for the start angle of link 22 (made consistent by "
                                  "Newton on the closure)"),
    "tolerance": (1e-10, "1", "Integrator error tolerance per internal step (relative to "
                              "1 + |state|)"),
    "singularity_threshold": (1e-3, "1", "Fail a step when |sin(theta12 - theta22)| drops "
                                         "below this"),
}


class FiveBarPlant(glue.DaeSlave):
    """Planar five-bar parallel manipulator (paper eqs. 19-20), closure held to round-off."""

    author = "fivebar-cosim"
    description = (
        "Planar 2-DOF five-bar parallel manipulator as a DAE (two 2-link chains closed at the "
        "end effector); torques on joints 11 and 21 held over each communication step"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)
    STEP_ERRORS = (errors.ModelError,)  # a refused step: the model's own errors only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values.update({"tau1": 0.0, "tau2": 0.0})
        self.values.update(parameters.FiveBarParameters().as_dict())
        self.values.update({k: v[0] for k, v in START_PARAMETERS.items()})
        self.dae = None  # built from the parameters on first need (init mode or later)
        self.report = None
        for name in ("tau1", "tau2"):  # no output depends on them (no direct feedthrough)
            self.declare_input(name, "N.m",
                               f"Torque on actuated joint {name[-1]}1, held over the step")
        for name, (unit, text) in OUTPUTS.items():
            self.declare_output(name, unit, text)
        for name in parameters.PARAMETER_NAMES:
            self.declare_parameter(name, parameters.UNITS[name], parameters.DESCRIPTIONS[name])
        for name, (_, unit, text) in START_PARAMETERS.items():
            self.declare_parameter(name, unit, text)

    # --------------------------------------------------------------- lifecycle
    def _initialise(self) -> None:
        v = self.values
        try:
            params = parameters.FiveBarParameters(
                **{n: v[n] for n in parameters.PARAMETER_NAMES})
            dae = simulation.FiveBarDAE(params, tolerance=v["tolerance"],
                                        singularity_threshold=v["singularity_threshold"])
            self.report = dae.initialise(
                v["theta11_start"], v["theta21_start"], v["omega11_start"], v["omega21_start"],
                v["theta12_start"], v["theta22_start"], start_time=self._start_time,
            )
        except errors.ModelError as exc:
            self.log_error(f"{self.instance_name}: cannot initialise the plant: {exc}")
            raise
        self.dae = dae

    def _exit_initialization(self) -> None:
        self._initialise()
        self.log(f"{self.instance_name}: {self.report.message()}")

    def _advance(self, step_size: float) -> None:
        self.dae.step(self.values["tau1"], self.values["tau2"], step_size)

