"""--integral for robot files (issue 17): design/robust.py's (R15) on the robot's mismatch,
u = -Kp e - Kv e' - Ki z, z = int(e), for n actuated joints, in both forms of Delta.

- The five-bar file with link12/link22.mass ±20 % and integral action gives the hand-written
  five-bar path's certified bound (the same LMIs on the same polytope).
- The 3-RRR (norm-bounded Delta) through the command line: `fivebar design --robot
  threerrr.xml --method robust --uncertainty platform.mass=±10% --integral --controller FMU`
  writes a non-zero Ki into the native controller FMU, and the co-simulation with the
  platform's mass at the box's vertices stays within the certified bound."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from design.robot_design import RobotDesignOptions, design_robot
from design.robot_fmu_writer import read_robot_gains
from design.robot_reference import Circle, default_circle
from fmu_src.robot.model import load_model, parameters
from fmu_src.robot_build import build_robot_fmus

sys.path.insert(0, str(Path(__file__).parent))
from robot_loop import run_loop  # noqa: E402

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
PAPER_CIRCLE = Circle(0.0, 0.19, 0.01, 1.0, 0.0)


def test_fivebar_file_integral_design_is_the_hand_written_one():
    from design.config import DesignConfig, default_initial_errors
    from design.robust import RobustOptions, build_robust
    from design.uncertainty import ParameterBox, mismatch_polytope

    mine = design_robot(ROBOTS / "fivebar.xml", "robust", RobotDesignOptions(
        decay_rate=0.5, max_input=10.0, circle=PAPER_CIRCLE, integral=True,
        uncertainty=(("link12.mass", 0.2), ("link22.mass", 0.2))))
    assert mine.verification.passed and np.all(np.diag(mine.Ki) > 0.0)
    assert mine.record()["Ki"] == mine.Ki.tolist()
    config = DesignConfig()
    poly = mismatch_polytope(config.params, config.reference,
                             ParameterBox((("m12", 0.2), ("m22", 0.2))))
    problem = build_robust(poly, RobustOptions(), default_initial_errors(config), 10.0,
                           integral=True)
    problem.compile("CLARABEL")
    theirs = problem.solve(0.5)
    assert mine.bound == pytest.approx(float(theirs.values["bound"]), rel=1e-3)


def test_integral_needs_the_robust_method():
    from design.errors import SpecificationError

    with pytest.raises(SpecificationError, match="integral action needs method robust"):
        design_robot(ROBOTS / "fivebar.xml", "lyapunov", RobotDesignOptions(
            circle=PAPER_CIRCLE, integral=True))


def test_three_rrr_integral_design_from_the_command_line_holds_on_perturbed_plants(
        tmp_path, capsys):
    robot = ROBOTS / "threerrr.xml"
    model = load_model(robot)
    plant, controller = build_robot_fmus(robot, tmp_path, native=True)
    record = tmp_path / "design.json"
    code = main(["design", "--robot", str(robot), "--method", "robust", "--integral",
                 "--uncertainty", "platform.mass=±10%", "--decay-rate", "0.5",
                 "--controller", str(controller), "--out", str(record)])
    out = capsys.readouterr().out
    assert code == 0, out
    r = json.loads(record.read_text())
    assert r["mismatch"]["form"] == "norm-bounded" and r["certified_bound"] > 0.0
    ki = np.array(r["Ki"])
    assert np.all(np.diag(ki) > 0.0) and "Ki = " in out
    np.testing.assert_array_equal(read_robot_gains(controller)["Ki"], ki)
    # the file's circle (no --circle on the command line), as the FMU's starts say
    c = default_circle(model)
    assert r["reference_circle"] == [c.center_x, c.center_y, c.radius, c.rate, c.phase]
    circle = dict(zip(("center_x", "center_y", "radius", "rate", "phase"),
                      r["reference_circle"], strict=True))
    mass = parameters(model)["platform.mass"]
    joints = [model.joints[k].name for k in model.actuated]
    for f in (-0.1, 0.1):
        run = run_loop(plant, controller, tmp_path, 10.0, controller_start=circle,
                       plant_start={"platform.mass": mass * (1 + f)})
        e = np.column_stack([run[f"error_{j}"] for j in joints])[run["time"] >= 5.0]
        assert np.max(np.linalg.norm(e, axis=1)) <= r["certified_bound"]


def test_integral_is_refused_for_another_method_on_the_command_line(capsys):
    code = main(["design", "--robot", str(ROBOTS / "fivebar.xml"), "--method", "lyapunov",
                 "--integral"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--integral is for --method robust" in err[0]
