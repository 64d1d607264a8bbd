"""`<Model>Plant`: any planar parallel robot's DAE as an FMI 2.0 co-simulation slave (pythonfmu).

The robot is the file `resources/robot.xml` the build bundles (fmu_src/robot_build.py); the
variables are fmu_src/robot/interface.py's plant table, registered in its order, so value
reference = index in that table (the native back-end declares the same). The mechanics are
fmu_src/robot (PlanarDAE: coordinate partitioning, Kutta-Merson, closure by Newton); this
module is FMI glue only. Every parameter is read at initialisation: the model's parameters
through with_parameters, the `<joint>_start`/`<joint>_rate_start` into the consistent start.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment

# The build replaces "fmu_src" by this FMU's own bundled package (see fmi_glue.own_module).
MODEL_PACKAGE = "fmu_src"
ROBOT_FILE = "robot.xml"  # in the FMU's resources (the build copies the robot file there)

glue = importlib.import_module(f"{MODEL_PACKAGE}.fmi_glue")
robot = glue.own_module(MODEL_PACKAGE, "robot.model", __file__)
interface = glue.own_module(MODEL_PACKAGE, "robot.interface", __file__)
simulation = glue.own_module(MODEL_PACKAGE, "robot.simulation", __file__)
kernel = glue.own_module(MODEL_PACKAGE, "robot.kernel", __file__)
# the model's generated Python (fmu_src/robot/codegen_python.py), which the build writes into
# the bundle; absent when the slave runs from the source tree (then the scalar core runs)
GENERATED = "robot.generated_kernel"


def generated_module():
    """The bundled generated module, or None (the source tree has none)."""
    try:
        return glue.own_module(MODEL_PACKAGE, GENERATED, __file__)
    except ModuleNotFoundError:
        return None


def robot_file(resources: str | None) -> Path:
    """The bundled robot file; from the source tree (no resources) the build's choice is
    unknown, so the slave cannot be instantiated there without one."""
    if not resources:
        raise FileNotFoundError("the robot plant needs its resources folder (robot.xml); "
                                "build it with fmu_src.robot_build.build_robot_fmus")
    return Path(resources) / ROBOT_FILE


class RobotPlant(glue.DaeSlave):
    """A planar parallel robot read from MJCF; closure held to round-off."""

    author = "fivebar-cosim"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)
    STEP_ERRORS = (ValueError,)  # RobotError: the state stays at the start of the step

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # the instance's own resources: pythonfmu may run this module's code for another FMU
        # of the same sources, so nothing here may depend on __file__
        self.base_model = robot.load_model(robot_file(self.resources))
        model = self.base_model
        self.modelName = interface.model_identifier(model, "plant")
        self.description = (
            f"Planar parallel robot {model.name} ({model.nq} joint coordinates, {model.nc} "
            f"closure restrictions, {model.dof} actuated) as a DAE; actuator inputs held over "
            "each communication step")
        table = interface.plant_variables(model)
        self.input_names = [v.name for v in table if v.causality == interface.INPUT]
        self.parameter_names = list(robot.parameters(model))
        self.joint_names = list(model.joint_names)
        self.dae = None  # built from the parameters on first need (init mode or later)
        self.report = None
        for v in table:  # no output depends on an input directly (no feedthrough)
            if v.causality == interface.INPUT:
                self.values[v.name] = v.start
                self.declare_input(v.name, v.unit, v.description)
            elif v.causality == interface.OUTPUT:
                self.declare_output(v.name, v.unit, v.description)
            else:
                self.values[v.name] = v.start
                self.declare_parameter(v.name, v.unit, v.description,
                                       tunable=v.variability == interface.TUNABLE)
        # the contract: value reference = index in the table
        if [var.name for var in self.vars.values()] != [v.name for v in table] or list(
                self.vars) != list(range(len(table))):
            raise RuntimeError("the plant's registration order is not the interface table's")

    # --------------------------------------------------------------- lifecycle
    def _initialise(self) -> None:
        v = self.values
        model = self.base_model
        try:
            model = robot.with_parameters(model, {n: v[n] for n in self.parameter_names})
            qpos = [v[f"{n}_start"] for n in self.joint_names]
            qvel = [0.0] * model.nq  # the passive rates follow from the closure
            for k in model.actuated:
                qvel[k] = v[f"{self.joint_names[k]}_rate_start"]
            module = generated_module()
            dae = simulation.PlanarDAE(model, tolerance=v["tolerance"],
                                       singularity_threshold=v["singularity_threshold"],
                                       refuse_serial=True,
                                       kernel=None if module is None
                                       else kernel.Kernel(module, model))
            self.report = dae.initialise(qpos, qvel, start_time=self._start_time)
        except ValueError as exc:  # RobotError, and with_parameters' bad values
            self.log_error(f"{self.instance_name}: cannot initialise the plant: {exc}")
            raise
        self.dae = dae

    def _exit_initialization(self) -> None:
        self._initialise()
        moved = max(self.report.moved, default=0.0)
        self.log(f"{self.instance_name}: consistent start: passive coordinates moved by at "
                 f"most {moved:.3g} onto the closure in {self.report.iterations} Newton "
                 f"iterations; parallel singularity measure {self.report.singularity:.3g}")

    def _advance(self, step_size: float) -> None:
        self.dae.step([self.values[n] for n in self.input_names], step_size)
