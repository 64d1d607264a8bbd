"""`fivebar design --robot R.xml --method theorem1` offers the ways out its count guard names
(issue 17): --joint-box JOINT:LO:HI (a box that fixes joints: fewer terms) and --lmi-limit N.
The count is said before anything is built; above the limit the refusal is one line naming
the command line's flags (the library's names its keywords); bad values are one line each,
exit 2, nothing written (no record, the controller FMU's bytes unchanged), no solve."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from test_robot_cli import assert_gains_are_start_values

from cosim.cli import main
from design.robot_restrictions import (
    LMI_LIMIT,
    TooManyLmis,
    lmi_count,
    load_robot,
    robot_restrictions,
)
from fmu_src.robot.simulation import consistent_start

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
FIVEBAR = ROBOTS / "fivebar.xml"


@pytest.fixture(scope="module")
def controller_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fivebar.xml's FMUs from `fivebar build --robot` (the controller the gains go into)."""
    pytest.importorskip("fmu_src.robot_build")
    out = tmp_path_factory.mktemp("fivebar_fmus")
    assert main(["build", "--robot", str(FIVEBAR), "--out", str(out)]) == 0
    return out


@pytest.fixture
def no_solve(monkeypatch):
    """Building the LMIs (theorem1) or designing (lyapunov, robust) is a solve: a refusal
    must come before it."""
    import design.robot_design
    import design.robot_theorem1

    def solve(*args, **kwargs):
        raise AssertionError("a solve was about to start")

    monkeypatch.setattr(design.robot_theorem1, "build_theorem1", solve)
    monkeypatch.setattr(design.robot_design, "design_robot", solve)


def start(joint: str) -> float:
    model = load_robot(FIVEBAR)
    return float(consistent_start(model).q[model.joint_names.index(joint)])


def refused(capsys, argv: list[str], controller: Path, out: Path) -> str:
    """Run argv; assert exit 2, one line on stderr, no traceback, nothing written."""
    before = controller.read_bytes()
    capsys.readouterr()
    code = main(["design", *argv, "--controller", str(controller), "--out", str(out)])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, captured
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert lines[0].startswith("fivebar design: error: "), lines[0]
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))
    assert controller.read_bytes() == before
    return lines[0]


def test_a_small_lmi_limit_is_refused_before_any_solve_naming_the_flags(
        capsys, tmp_path, controller_dir, no_solve) -> None:
    """fivebar.xml's reduced restriction: 4 terms, 3^4 = 81 grouped LMIs; --lmi-limit 80
    refuses them with the count and the command line's ways out, before building."""
    controller = controller_dir / "FiveBarController.fmu"
    line = refused(capsys, ["--robot", str(FIVEBAR), "--method", "theorem1",
                            "--lmi-limit", "80"], controller, tmp_path / "design.json")
    assert "4 bounded terms give 3^4 = 81 grouped LMIs, above the limit 80" in line
    assert all(flag in line for flag in ("--joint-box JOINT:LO:LO", "--no-finsler",
                                         "--lmi-limit N")), line
    assert "limit=" not in line and "finsler=False" not in line  # the library's keywords
    # the library keeps its own spelling for its callers
    from design.robot_theorem1 import theorem1_robot

    with pytest.raises(TooManyLmis) as info:
        theorem1_robot(FIVEBAR, choice="reduced", limit=80, say=None)
    assert "limit=" in str(info.value) and "--lmi-limit" not in str(info.value)


def test_the_said_count_comes_before_the_refusal(capsys, tmp_path, controller_dir,
                                                 no_solve) -> None:
    controller = controller_dir / "FiveBarController.fmu"
    capsys.readouterr()
    assert main(["design", "--robot", str(FIVEBAR), "--method", "theorem1", "--lmi-limit",
                 "80", "--controller", str(controller)]) == 2
    said = capsys.readouterr().out
    full = robot_restrictions(load_robot(FIVEBAR), "reduced")
    assert lmi_count(full.p) == 81 and f"{lmi_count(full.p)} grouped LMIs of size 4" in said


def test_a_joint_box_fixing_a_joint_reduces_the_said_count_and_the_design_verifies(
        capsys, tmp_path, controller_dir) -> None:
    """theta11 fixed at the start (lo = hi): link11's two terms become constants, 2 terms,
    3^2 = 9 grouped LMIs, the library's count for that box; under --lmi-limit 9 (which the
    file's box, 81, exceeds) it designs, verifies and writes the gains."""
    controller = tmp_path / "FiveBarController.fmu"
    shutil.copy(controller_dir / "FiveBarController.fmu", controller)
    out = tmp_path / "design.json"
    q11 = start("theta11")
    library = robot_restrictions(load_robot(FIVEBAR), "reduced", {"theta11": (q11, q11)})
    count = lmi_count(library.p)
    assert count == 9 < 81  # the figure: 2 terms instead of 4
    capsys.readouterr()
    code = main(["design", "--robot", str(FIVEBAR), "--method", "theorem1",
                 "--joint-box", f"theta11:{q11!r}:{q11!r}", "--lmi-limit", str(count),
                 "--controller", str(controller), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    said = [line for line in captured.out.splitlines() if "grouped LMIs of size" in line]
    assert len(said) == 1 and f"{library.p} bounded terms, {2 ** library.p} vertices, " \
        f"{count} grouped LMIs of size 4" in said[0], said
    record = json.loads(out.read_text())
    assert record["method"] == "theorem1" and record["choice"] == "reduced"
    assert record["verification"]["passed"] and record["lmis"] == count
    assert record["box"]["theta11"] == [q11, q11]
    assert record["coordinates"] == ["theta11", "theta21"]  # the actuated joints' gains
    assert_gains_are_start_values(controller, record)


ROBOT_T1 = ["--robot", str(FIVEBAR), "--method", "theorem1"]
# (case, argv, words of the one line)
REFUSALS = [
    ("--lmi-limit without --robot", ["--method", "theorem1", "--lmi-limit", "5"],
     ["--lmi-limit is for --robot R.xml --method theorem1", "drop it"]),
    ("both without --robot", ["--joint-box", "theta11:1:1", "--lmi-limit", "5"],
     ["--joint-box and --lmi-limit are for --robot R.xml --method theorem1", "drop them"]),
    ("--joint-box with lyapunov", ["--robot", str(FIVEBAR), "--method", "lyapunov",
                                   "--joint-box", "theta11:2.3:2.3"],
     ["--joint-box is for --method theorem1", "not --method lyapunov"]),
    ("--joint-box with the robot's default method", ["--robot", str(FIVEBAR),
                                                     "--joint-box", "theta11:2.3:2.3"],
     ["--joint-box is for --method theorem1", "not --method lyapunov"]),
    ("--lmi-limit with robust", ["--robot", str(FIVEBAR), "--method", "robust",
                                 "--uncertainty", "link12.mass=±10%", "--lmi-limit", "9"],
     ["--lmi-limit is for --method theorem1", "not --method robust"]),
    ("unknown joint", [*ROBOT_T1, "--joint-box", "elbow:0:1"],
     ["--joint-box 'elbow:0:1'", "no joint named 'elbow'",
      "joints are theta11, theta12, theta21, theta22"]),
    ("lo > hi", [*ROBOT_T1, "--joint-box", "theta21:3:2"],
     ["--joint-box 'theta21:3:2'", "LO 3 > HI 2", "LO <= HI"]),
    ("nan", [*ROBOT_T1, "--joint-box", "theta21:nan:2"],
     ["--joint-box 'theta21:nan:2'", "must be finite"]),
    ("inf", [*ROBOT_T1, "--joint-box", "theta21:0:inf"],
     ["--joint-box 'theta21:0:inf'", "must be finite"]),
    ("not JOINT:LO:HI", [*ROBOT_T1, "--joint-box", "theta21:1"],
     ["--joint-box 'theta21:1'", "give JOINT:LO:HI in rad"]),
    ("a number that is none", [*ROBOT_T1, "--joint-box", "theta21:one:2"],
     ["give JOINT:LO:HI in rad"]),
    ("a joint twice", [*ROBOT_T1, "--joint-box", "theta21:0:2", "theta21:1:2"],
     ["joint theta21 is given twice"]),
    ("a box without the start", [*ROBOT_T1, "--joint-box", "theta11:0:1"],
     ["does not contain the robot's start theta11", "widen the box"]),
    ("--lmi-limit 0", [*ROBOT_T1, "--lmi-limit", "0"],
     ["--lmi-limit 0: give at least 1", f"default {LMI_LIMIT}"]),
    ("--lmi-limit negative", [*ROBOT_T1, "--lmi-limit", "-3"], ["--lmi-limit -3"]),
]


@pytest.mark.parametrize("case, argv, words", REFUSALS, ids=[c[0] for c in REFUSALS])
def test_bad_joint_box_and_lmi_limit_are_one_line_exit_2_nothing_written(
        capsys, tmp_path, controller_dir, no_solve, case, argv, words) -> None:
    line = refused(capsys, argv, controller_dir / "FiveBarController.fmu",
                   tmp_path / "design.json")
    assert all(w in line for w in words), line
