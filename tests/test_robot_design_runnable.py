"""`fivebar design --robot R.xml` refuses, before any solve, a robot file the generic FMUs
cannot run (fmu_src/robot/interface.py check_runnable: colliding variable names, no closure,
a degree-of-freedom count the controller's circle cannot drive), with the build's one line,
exit 2, nothing written: gains designed for a well-defined model are of no use in a
controller FMU the robot cannot have. The bad robots are tests/test_robot_cli_errors.py's."""

from __future__ import annotations

import pytest
from test_robot_cli_errors import CASES, FMU_ONLY, IDS, ROBOTS, where, write_case

from cosim.cli import main

METHODS = {"lyapunov": [], "robust": ["--uncertainty", "link12.mass=±10%"], "theorem1": []}


@pytest.mark.parametrize("case", list(FMU_ONLY))
@pytest.mark.parametrize("method", list(METHODS))
def test_design_refuses_a_robot_the_fmus_cannot_run(tmp_path, capsys, monkeypatch, case,
                                                    method) -> None:
    import design.command

    def no_solve(name):  # reaching the method's design function would be a solve
        raise AssertionError(f"--method {name} was about to solve for an unrunnable robot")

    monkeypatch.setattr(design.command, "robot_design_function", no_solve)
    _, content, marker, words = CASES[IDS.index(case)]
    path = write_case(tmp_path, content)
    out = tmp_path / "design.json"
    before = sorted(p.name for p in tmp_path.iterdir())
    capsys.readouterr()
    code = main(["design", "--robot", str(path), "--method", method, *METHODS[method],
                 "--out", str(out)])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, captured.err
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"fivebar design: {where(path, content, marker)}"), lines[0]
    assert all(w in lines[0] for w in words), lines[0]
    assert "Traceback" not in captured.err and captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no record, no partial file


def test_max_input_is_refused_for_the_robots_theorem1(capsys, tmp_path):
    """The robot's Theorem 1 certifies no input bound: --max-input is refused in one line
    (exit 2, nothing written), not silently ignored."""
    out = tmp_path / "design.json"
    code = main(["design", "--robot", str(ROBOTS / "fivebar.xml"), "--method", "theorem1",
                 "--max-input", "5", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--max-input is for --method lyapunov or robust" \
        in err[0]
    assert not out.exists()
