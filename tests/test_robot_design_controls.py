"""A robot design's controls along the reference against the motors' ctrlrange
(design/robot_torque.py), the five-bar's torque-limit rule for robot files: the nominal
closed loop's controls (e'' = u exactly, x(t) = expm(A_cl t) x0, the controller's own law)
are those of the simulated closed loop; a design whose controls clip on the settle window is
refused (exit 2, one line, nothing written); one whose transient clips is told so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from design.robot_closed_loop import simulate
from design.robot_design import design_robot
from design.robot_reference import JointReference
from design.robot_torque import control_history
from fmu_src.robot.model import load_model

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"


@pytest.mark.parametrize("robot", ["fivebar_vertical", "threerrr"])
def test_the_nominal_controls_are_the_closed_loops(robot) -> None:
    """control_history against the in-process closed loop (PlanarDAE under control_law, the
    1 ms hold) over the first second, where the start error decays: equal at t = 0, within
    0.5 % of the peak after (the hold's lag; seen 0.17 % / 0.09 %)."""
    path = ROBOTS / f"{robot}.xml"
    result = design_robot(path, "lyapunov")
    model = load_model(path)
    loop = simulate(model, result.Kp, result.Kv, 1.0, circle=result.circle)
    times = loop.times[:-1]
    mine = control_history(model, JointReference(model, result.circle), result.Kp, result.Kv,
                           None, result.start_error, times)
    peak = float(np.max(np.abs(loop.inputs)))
    assert np.max(np.abs(mine[0] - loop.inputs[0])) <= 1e-12 * peak
    assert np.max(np.abs(mine - loop.inputs)) <= 5e-3 * peak
    # the design reports the same peaks (its own sampling of [0, 20] s): those of the first
    # second, or later ones above them (the vertical five-bar's tau1: gravity at 8.5 s)
    for j, c in enumerate(result.controls):
        first = float(np.max(np.abs(mine[:, j])))
        if c.peak_time < 1.0:
            assert c.peak == pytest.approx(first, rel=5e-3)
        else:
            assert c.peak >= first


def _narrowed(tmp: Path, robot: str, old: str, new: str) -> Path:
    text = (ROBOTS / f"{robot}.xml").read_text()
    assert old in text
    path = tmp / f"{robot}.xml"
    path.write_text(text.replace(old, new))
    return path


def test_controls_clipping_on_the_settle_window_are_refused(tmp_path, capsys) -> None:
    """The vertical five-bar holds its payload against gravity with |tau1| up to 1.11 N m
    along the reference: a ctrlrange of +-1 clips it while tracking. --max-input skips the
    ctrlrange rule for U, so only the closed-loop check can refuse it."""
    robot = _narrowed(tmp_path, "fivebar_vertical",
                      '<motor name="tau1" joint="theta11" gear="1" ctrlrange="-3 3"/>',
                      '<motor name="tau1" joint="theta11" gear="1" ctrlrange="-1 1"/>')
    out = tmp_path / "design.json"
    for method in (["--method", "lyapunov", "--max-input", "50"], ["--method", "theorem1"]):
        code = main(["design", "--robot", str(robot), *method, "--out", str(out)])
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert code == 2, captured.err
        assert len(lines) == 1, captured.err
        assert "designed closed loop asks tau1" in lines[-1]
        assert "on [10, 20] s" in lines[-1] and "ctrlrange [-1, 1]" in lines[-1]
        assert not out.exists()


def test_a_transient_beyond_ctrlrange_is_reported(tmp_path) -> None:
    """The 3-RRR with ctrlrange +-0.1, robust (platform.mass +-10 %) at the input bound the
    file's +-5 gives (137 rad/s^2): tracking needs 4e-3, the start error's transient asks
    0.21, which the controller clips: the design is made, with a warning per clipped
    actuator and the peaks in the record."""
    from design.robot_design import RobotDesignOptions

    robot = tmp_path / "threerrr.xml"
    robot.write_text((ROBOTS / "threerrr.xml").read_text().replace('ctrlrange="-5 5"',
                                                                  'ctrlrange="-0.1 0.1"'))
    result = design_robot(robot, "robust", RobotDesignOptions(
        uncertainty=(("platform.mass", 0.1),), max_input=137.0))
    record = result.record()
    clipped = [c for c in record["nominal_controls"] if c["clipped_in_transient"]]
    assert clipped and not any(c["clipped_on_window"] for c in record["nominal_controls"])
    report = result.report()
    for c in clipped:
        assert c["peak"] > 0.1 and c["peak_time_s"] < 1.0
        assert max(abs(v) for v in c["window"]) < 0.01
        assert f"warning: the transient from the start error asks |{c['actuator']}|" in report
    assert len(record["warnings"]) == len(clipped)


def test_a_co_simulated_control_clipped_on_the_window_fails_the_verification() -> None:
    """check_run_controls on runs as the co-simulation reports them (design/vertex_runs.py
    VertexRun): a control at its ctrlrange on the settle window fails (the certificate
    assumes no saturation there), one clipped in the transient only passes and is shown."""
    from design.robot_runs import check_run_controls, runs_report
    from design.verify import Verification
    from design.vertex_runs import VertexRun

    model = load_model(ROBOTS / "threerrr.xml")  # ctrlrange +-5 on tau1 .. tau3

    def run(window_tau2: tuple[float, float]) -> VertexRun:
        return VertexRun((0.1,), {"platform.mass": 0.88}, 1e-4, 1e-4, 1e-4, 5.0, (10.0, 20.0),
                         input_range=((-0.2, 0.1), (-5.0, 5.0), (-0.03, 0.03)),
                         settle_input_range=((-4e-3, 4e-3), window_tau2, (-4e-3, 4e-3)))

    ok = Verification()
    check_run_controls(ok, model, [run((-4e-3, 4e-3))])
    assert ok.passed
    text = "\n".join(runs_report([run((-4e-3, 4e-3))], "one plant", "native", 1e-3, model))
    assert "|tau2| 5/5 clipped" in text and "on the window" not in text
    bad = Verification()
    check_run_controls(bad, model, [run((-4e-3, 5.0))])
    assert not bad.passed
    assert "tau2 reaches its ctrlrange [-5, 5]" in bad.explanation()
    assert "platform.mass=0.88" in bad.explanation()
