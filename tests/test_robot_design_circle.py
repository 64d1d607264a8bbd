"""`design_robot` writes the reference circle it designed on into the controller FMU: the
gains, the start error and the torque rule are those of that circle, so a controller carrying
the designed gains with another circle would run a design nobody made.

The five-bar file's native FMUs, a Lyapunov design on a circle that is not the file's
(another centre, radius, rate and phase): the controller's start values carry that circle
(what `fivebar run --robot`'s default scenario sets, cosim/scenario.py), and the closed loop
run with them (tests/robot_loop.py, as an importer applying the declared starts) tracks it."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from design.robot_design import RobotDesignOptions, design_robot
from design.robot_fmu_writer import CIRCLE_NAMES, read_robot_circle
from design.robot_reference import Circle, default_circle
from fmu_src.robot.model import load_model
from fmu_src.robot_build import build_robot_fmus

sys.path.insert(0, str(Path(__file__).parent))
from robot_loop import run_loop  # noqa: E402

ROBOT = Path(__file__).resolve().parent.parent / "fmu_src" / "robots" / "fivebar.xml"
CIRCLE = Circle(0.004, 0.186, 0.012, 1.5, 0.4)  # the file's: (0, 0.19, 0.01, 1, 0)


def test_the_designed_circle_is_written_and_tracked(tmp_path):
    model = load_model(ROBOT)
    assert default_circle(model) != CIRCLE
    plant, controller = build_robot_fmus(ROBOT, tmp_path, native=True)
    r = design_robot(ROBOT, "lyapunov", RobotDesignOptions(circle=CIRCLE), controller=controller)
    assert r.verification.passed and r.circle == CIRCLE
    written = (CIRCLE.center_x, CIRCLE.center_y, CIRCLE.radius, CIRCLE.rate, CIRCLE.phase)
    assert read_robot_circle(controller) == written
    starts = {v.name: float(v.start) for v in read_model_description(str(controller))
              .modelVariables if v.name in CIRCLE_NAMES}
    assert tuple(starts[n] for n in CIRCLE_NAMES) == written
    run = run_loop(plant, controller, tmp_path, 12.0, controller_start=starts)
    t = run["time"]
    angle = CIRCLE.rate * t + CIRCLE.phase
    np.testing.assert_allclose(run["x_ref"], CIRCLE.center_x + CIRCLE.radius * np.cos(angle),
                               atol=1e-12)
    np.testing.assert_allclose(run["y_ref"], CIRCLE.center_y + CIRCLE.radius * np.sin(angle),
                               atol=1e-12)
    late = t >= 8.0
    miss = np.hypot(run["x_E"] - run["x_ref"], run["y_E"] - run["y_ref"])[late]
    assert np.max(miss) <= 1e-5  # m: the end effector on the designed circle
    joints = [model.joints[k].name for k in model.actuated]
    err = np.column_stack([run[f"error_{j}"] for j in joints])[late]
    assert np.max(np.abs(err)) <= 1e-4
    assert math.isclose(np.ptp(run["x_E"][late]), 2 * CIRCLE.radius, rel_tol=0.05)
