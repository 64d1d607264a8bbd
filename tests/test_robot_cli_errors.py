"""Hostile input on every `--robot` command (issue 17, as a new user meets it): a path that is
no robot file, a file outside the planar MJCF subset, a robot whose names break its FMUs, and
`--robot` with the five-bar's own options. Each is one line on stderr naming the quantity and
the fix, exit 2, nothing on stdout, no traceback, no file or cache entry left behind, from
build, info, run, export-ssp, plot, sweep and design alike."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main
from fmu_src.robot import load_model

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "fmu_src" / "robots"
FIVEBAR = (ROBOTS / "fivebar.xml").read_text()
THREERRR = ROBOTS / "threerrr.xml"
STUDY = ROOT / "cosim" / "studies" / "mass_mismatch.toml"
PAPER = ROOT / "cosim" / "scenarios" / "paper.toml"
WAYPOINTS = ROOT / "cosim" / "scenarios" / "pick_and_place.csv"


def edited(old: str, new: str) -> str:
    assert old in FIVEBAR, old
    return FIVEBAR.replace(old, new, 1)


MOTOR2 = '<motor name="tau2" joint="theta21" gear="1"/>'
HINGE12 = '<joint name="theta12" type="hinge" axis="0 0 1"/>'
KEY = '<key qpos="2.3 -0.93 1.1 0.93"/>'
MASS = '<inertial mass="0.8" pos="0.05 0 0"'

# (case, the file (text, bytes, "DIR" for a directory, None for no file), text on the line
# the message must name (None: the message names the file only), words of the message)
CASES = [
    ("missing file", None, None, ["cannot read the robot file", "No such file"]),
    ("a directory", "DIR", None, ["cannot read the robot file", "Is a directory"]),
    ("empty file", "", None, [":1: not well-formed XML", "must be MJCF"]),
    ("not XML", "this is a robot, trust me\n", None, [":1: not well-formed XML"]),
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00", None, [":1: not well-formed XML"]),
    ("another XML root", '<robot name="r"/>', '<robot', ["root element must be <mujoco>"]),
    ("no worldbody", "<mujoco/>", None, ["needs exactly one <worldbody>"]),
    ("an XML entity", '<!DOCTYPE m [<!ENTITY a "b">]>\n<mujoco model="x"><worldbody/></mujoco>',
     "<!DOCTYPE", ["declares an XML entity", "remove the <!DOCTYPE>"]),
    ("free joint", edited(HINGE12, '<freejoint name="theta12"/>'), "<freejoint",
     ["free joint, not planar", "hinge"]),
    ("3-D hinge axis", edited(HINGE12, '<joint name="theta12" type="hinge" axis="0 1 1"/>'),
     'name="theta12"', ['axis="0 1 1" is not along z', 'axis="0 0 1"']),
    ("a bad attribute of a tag written over two lines",  # the line where the tag opens
     edited(HINGE12, '<joint name="theta12"\n               type="hinge" axis="1 0 0"/>'),
     '<joint name="theta12"', ['axis="1 0 0" is not along z']),
    ("connect in the body/anchor form",
     edited('<connect site1="tip1" site2="tip2"/>',
            '<connect body1="link12" body2="link22" anchor="0.18 0 0"/>'),
     "<connect", ["body1/body2/anchor", 'site1=".."']),
    ("two motors on one joint",
     edited(MOTOR2, '<motor name="tau2" joint="theta11" gear="1"/>'), 'name="tau2"',
     ['joint "theta11" a second time', "one motor per joint"]),
    ("motor on a missing joint",
     edited(MOTOR2, '<motor name="tau2" joint="elbow" gear="1"/>'), 'name="tau2"',
     ['joint="elbow" names no joint', "theta11, theta12, theta21, theta22"]),
    ("two motors of one name",
     edited(MOTOR2, '<motor name="tau1" joint="theta21" gear="1"/>'), 'joint="theta21"',
     ["repeats an actuator name", "its own name"]),
    ("a motor named as a joint",
     edited(MOTOR2, '<motor name="theta21" joint="theta21" gear="1"/>'), None,
     ["two variables named 'theta21'", "rename"]),
    ("gear 0", edited(MOTOR2, '<motor name="tau2" joint="theta21" gear="0"/>'), 'name="tau2"',
     ['gear="0" transmits no torque']),
    ("ctrlrange reversed",
     edited(MOTOR2, '<motor name="tau2" joint="theta21" gear="1" ctrlrange="1 -1"/>'),
     'name="tau2"', ['ctrlrange="1 -1" needs lower < upper']),
    ("joint range reversed",
     edited('<joint name="theta11" type="hinge" axis="0 0 1"/>',
            '<joint name="theta11" type="hinge" axis="0 0 1" range="1 -1"/>'),
     'name="theta11"', ['range="1 -1" needs lower < upper']),
    ("keyframe qpos too long", edited(KEY, '<key qpos="2.3 -0.93 1.1 0.93 0"/>'), "<key ",
     ["qpos has 5 numbers for 4 joint coordinates", "one per joint"]),
    ("keyframe qvel too short", edited(KEY, '<key qpos="2.3 -0.93 1.1 0.93" qvel="0"/>'),
     "<key ", ["qvel has 1 numbers for 4 joint coordinates"]),
    ("NaN in the keyframe", edited(KEY, '<key qpos="2.3 nan 1.1 0.93"/>'), "<key ",
     ["is not finite"]),
    ("NaN mass", edited(MASS, '<inertial mass="nan" pos="0.05 0 0"'), '<inertial mass="nan"',
     ['mass="nan" is not finite']),
    ("infinite mass", edited(MASS, '<inertial mass="inf" pos="0.05 0 0"'), '<inertial mass="inf"',
     ['mass="inf" is not finite']),
    ("zero mass", edited(MASS, '<inertial mass="0" pos="0.05 0 0"'), '<inertial mass="0"',
     ["must be positive"]),
    ("NaN gravity", edited('<option gravity="0 0 -9.81"/>', '<option gravity="nan 0 0"/>'),
     "<option", ['gravity="nan 0 0" is not finite']),
    ("overflowing damping",
     edited('<joint name="theta11" type="hinge" axis="0 0 1"/>',
            '<joint name="theta11" type="hinge" axis="0 0 1" damping="1e400"/>'),
     'name="theta11"', ["is not finite"]),
    ("no end effector", FIVEBAR.replace('name="end_effector"', 'name="tool"'), None,
     ['no <site name="end_effector"/>']),
    ("an include", edited("<worldbody>", '<include file="arm.xml"/>\n  <worldbody>'),
     "<include", ["outside the supported MJCF subset"]),
    ("a joint name with a space",
     edited('<joint name="theta11"', '<joint name="theta 11"'), 'name="theta 11"',
     ["FMU variable names that FMI does not allow", 'e.g. "theta_11"']),
    ("a joint name starting with a digit",
     edited('<joint name="theta11"', '<joint name="1theta"'), 'name="1theta"',
     ["FMU variable names that FMI does not allow", 'e.g. "_1theta"']),
    ("a non-ASCII body name", edited('<body name="link12"', '<body name="glied\u00e912"'),
     'name="glied', ["FMU variable names that FMI does not allow", 'e.g. "glied_12"']),
    ("a motor name with brackets", edited('<motor name="tau2"', '<motor name="tau[2]"'),
     'name="tau[2]"', ["FMU variable names that FMI does not allow", 'e.g. "tau_2_"']),
    ("a model name that makes no identifier",
     FIVEBAR.replace('model="FiveBar"', 'model="../../etc robot"'), "<mujoco model",
     ["must start with a letter or digit", "<Model>Plant"]),
]
SERIAL_ARM = """<mujoco model="Arm">
  <worldbody>
    <body name="l1"><joint name="q1" type="hinge" axis="0 0 1"/>
      <inertial mass="1" pos="0.1 0 0" diaginertia="1e-3 1e-3 1e-3"/>
      <site name="end_effector" pos="0.2 0 0"/></body>
  </worldbody>
  <actuator><motor name="u1" joint="q1" gear="1"/></actuator>
</mujoco>"""
# the five-bar with its second distal link welded at the paper's start angle: a four-bar
# (3 coordinates, 2 restrictions, 1 degree of freedom), which the plant integrates but the
# controller's end-effector circle (2 or 3 task rows) cannot drive
FOUR_BAR = edited('<body name="link22" pos="0.102 0 0">\n        ' + HINGE12.replace("12", "22"),
                  '<body name="link22" pos="0.102 0 0" euler="0 0 0.9257">').replace(
    "\n    " + MOTOR2, "").replace(KEY, '<key qpos="2.3 -0.93 1.1"/>')
CASES += [
    ("a serial arm (no closure)", SERIAL_ARM, None,
     ["no <equality><connect", "parallel robots (closed chains)"]),
    ("no joints", SERIAL_ARM.replace('<joint name="q1" type="hinge" axis="0 0 1"/>', "")
     .replace('<motor name="u1" joint="q1" gear="1"/>', ""), None,
     ["0 joint coordinates - 0 closure restrictions leave 0 degrees of freedom"]),
    ("a rigid closed chain (no degree of freedom)",
     edited('<connect site1="tip1" site2="tip2"/>',
            '<connect site1="tip1" site2="tip2"/>\n    '
            '<connect site1="tip1" site2="end_effector"/>'),
     'site2="end_effector"', ["leave 0 degrees of freedom", "remove a connect"]),
    ("a keyframe at a parallel singularity",
     edited(KEY, '<key qpos="1.5707963 0 1.5707963 0"/>'), "<key ",
     ["parallel singularity", "move its actuated coordinates away"]),
    ("a one-degree-of-freedom four-bar", FOUR_BAR, None,
     ["1 degrees of freedom", "needs 2 (x, y) or 3"]),
]
DEEP = ('<mujoco model="Deep">\n<worldbody>\n' + "".join(
    f'<body name="b{i}"><inertial mass="1" pos="0 0 0" diaginertia="1 1 1"/>\n'
    for i in range(1200)) + "</body>" * 1200 + "\n</worldbody>\n</mujoco>\n")
CASES.append(("bodies nested deeper than the reader recurses", DEEP, 'name="b100"',
              ["nested 101 bodies deep", "flatten the tree"]))  # 1200: a RecursionError once
IDS = [c[0] for c in CASES]
# what only the FMUs' variable tables refuse (fmu_src/robot/interface.py check_runnable):
# every command refuses it, the design too (tests/test_robot_design_runnable.py: before any
# solve); the values are the commands that would not
FMU_ONLY: dict[str, tuple[str, ...]] = {"a motor named as a joint": (),
                                         "a serial arm (no closure)": (),
                                         "a one-degree-of-freedom four-bar": ()}


def write_case(tmp: Path, content) -> Path:
    path = tmp / "robot.xml"
    if content == "DIR":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    return path


def where(path: Path, content, marker: str | None) -> str:
    """The message's start: `error: FILE:LINE:` (the line holding `marker`) or `error: FILE`."""
    if marker is None:
        return f"error: {path}"
    text = content if isinstance(content, str) else content.decode()
    line = next(i for i, s in enumerate(text.splitlines(), start=1) if marker in s)
    return f"error: {path}:{line}:"


def commands(path: Path, tmp: Path) -> dict[str, list[str]]:
    return {
        "build": ["build", "--robot", str(path), "--out", str(tmp / "fmus")],
        "info": ["info", "--robot", str(path)],
        "run": ["run", "--robot", str(path), "--out", str(tmp / "run.mcap")],
        "export-ssp": ["export-ssp", "--robot", str(path), "--out", str(tmp / "s.ssp")],
        "plot": ["plot", str(tmp / "run.mcap"), "--robot", str(path), "--out",
                 str(tmp / "figures")],
        "sweep": ["sweep", str(STUDY), "--robot", str(path), "--out", str(tmp / "r.parquet")],
        "design": ["design", "--robot", str(path), "--method", "lyapunov", "--out",
                   str(tmp / "design.json")],
    }


# what the master says it is about to do (the scenario and its FMUs) before a check that
# needs the FMUs refuses the command; everything else on stderr must be the one error line
PROGRESS = re.compile(r"^fivebar: (running|exporting|the study runs) ")


def one_line_refusal(capsys, argv: list[str], start: str, words: list[str], tmp: Path,
                     progress: bool = False) -> str:
    """main(argv) is exit 2 with one stderr line from `start`, naming `words` (after the
    master's progress lines if `progress`); nothing new in tmp (no partial file, no output
    folder, no cache entry)."""
    before = sorted(p.name for p in tmp.iterdir())
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    lines = [x for x in err.strip().splitlines() if not (progress and PROGRESS.match(x))]
    assert code == 2, (argv, err)
    assert len(lines) == 1, (argv, err)
    line = re.sub(r"^fivebar design: ", "", lines[0])
    assert line.startswith(start), (argv, line)
    for word in words:
        assert word in line, (argv, word, line)
    assert out == "", argv
    assert sorted(p.name for p in tmp.iterdir()) == before, argv
    return line


@pytest.mark.parametrize("case, content, marker, words", CASES, ids=IDS)
def test_every_robot_command_refuses_the_file_in_one_line(tmp_path, capsys, monkeypatch, case,
                                                          content, marker, words) -> None:
    path = write_case(tmp_path, content)
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    start = where(path, content, marker)
    for name, argv in commands(path, tmp_path).items():
        if name in FMU_ONLY.get(case, ()):
            continue
        one_line_refusal(capsys, argv, start, words, tmp_path)
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("case", ["missing file", "a directory", "empty file", "not XML",
                                  "two motors of one name", "a motor named as a joint"])
def test_the_installed_command_prints_no_traceback(tmp_path, case) -> None:
    """The same through `python -m cosim.cli` in a subprocess (what a user's shell sees)."""
    _, content, marker, words = CASES[IDS.index(case)]
    path = write_case(tmp_path, content)
    for argv in (["build", "--robot", str(path), "--out", "out"], ["info", "--robot", str(path)]):
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", *argv], cwd=tmp_path,
                              capture_output=True, text=True, timeout=300,
                              env={**os.environ, "FIVEBAR_CACHE_DIR": str(tmp_path / "c")})
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and proc.stdout == ""
        (line,) = proc.stderr.strip().splitlines()
        assert line.startswith(where(path, content, marker)) and all(w in line for w in words)
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_an_empty_model_name_is_the_file_name(tmp_path) -> None:
    """model="" names nothing (as MuJoCo's default would): the FMUs take the file's name,
    not an empty one."""
    path = tmp_path / "Arm5.xml"
    path.write_text(FIVEBAR.replace('model="FiveBar"', 'model=""'))
    assert load_model(path).name == "Arm5"


def test_a_model_name_with_a_path_stays_inside_the_cache(tmp_path, monkeypatch) -> None:
    """model="a/../../b" names the cache folder by the FMUs' identifier, never a path."""
    from cosim.pipeline.designed_fmus import ensure_robot_fmus

    cache = tmp_path / "deep" / "cache"
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(cache))
    path = tmp_path / "robot.xml"
    path.write_text(FIVEBAR.replace('model="FiveBar"', 'model="a/../../b"'))
    target = ensure_robot_fmus(path, say=lambda _: None)
    assert target.parent == cache and target.name.startswith("robot-a_______b-")
    assert sorted(p.name for p in target.iterdir())[:2] == ["a_______bController.fmu",
                                                           "a_______bPlant.fmu"]
    assert sorted(p.name for p in (tmp_path / "deep").iterdir()) == ["cache"]


# ------------------------------------------------------------ --robot with the five-bar's options
@pytest.fixture(scope="module")
def threerrr_run(tmp_path_factory) -> tuple[Path, Path]:
    """A short run of the 3-RRR's default scenario: (its MCAP, its FMU cache folder)."""
    work = tmp_path_factory.mktemp("threerrr_run")
    env = {**os.environ, "FIVEBAR_CACHE_DIR": str(work / "cache")}
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--robot", str(THREERRR),
                           "--stop-time", "0.02", "--quiet", "--out", "run.mcap"], cwd=work,
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr
    (entry,) = (work / "cache").glob("robot-ThreeRRR-*")
    return work / "run.mcap", entry


def option_cases(run: Path, fmus: Path, tmp: Path) -> list[tuple[list[str], str, list[str]]]:
    """(argv, start of the line, words): --robot with what only the five-bar (or a scenario
    of one's own) takes."""
    fb = str(ROBOTS / "fivebar.xml")
    rrr = str(THREERRR)
    copy = tmp / "copy.xml"
    return [
        (["build", "--robot", rrr, "--reference", str(WAYPOINTS), "--out", str(tmp / "o")],
         "error: --reference", ["drop --reference"]),
        (["run", str(PAPER), "--robot", rrr, "--out", str(tmp / "r.mcap")], "error: --robot",
         ["give no scenario file"]),
        (["run", "--robot", rrr, "--fmu-dir", str(fmus), "--out", str(tmp / "r.mcap")],
         "error: --robot", ["no --fmu-dir"]),
        (["run", "--robot", rrr, "--set", "plant.m11=1", "--out", str(tmp / "r.mcap")],
         "error: plant.m11", ["ThreeRRRPlant.fmu has no variable 'm11'"]),
        (["run", "--robot", str(copy), "--out", str(copy)], "error: --out", ["input file"]),
        (["export-ssp", str(PAPER), "--robot", rrr, "--out", str(tmp / "s.ssp")],
         "error: --robot", ["give no scenario file"]),
        (["export-ssp", "--robot", rrr, "--fmu-dir", str(fmus), "--out", str(tmp / "s.ssp")],
         "error: --robot", ["no --fmu-dir"]),
        (["sweep", str(tmp / "own.toml"), "--robot", rrr, "--fmu-dir", str(fmus), "--out",
          str(tmp / "r.parquet")], "error: --robot", ["no --fmu-dir"]),
        (["sweep", str(tmp / "study.toml"), "--robot", rrr, "--out", str(tmp / "r.parquet")],
         f"error: {tmp / 'study.toml'}: [gains] paper = 'paper'",
         ["five-bar's 2 x 2 Kp, Kv", "3 actuators", "table of the controller's parameters"]),
        (["info", str(run), "--robot", rrr], "error: fivebar info", ["one of the two"]),
        (["plot", str(run), "--robot", fb, "--out", str(tmp / "figures")], f"error: {run}",
         ["ThreeRRRPlant", "not of robot FiveBar", "the file the run was made from"]),
        (["design", "--robot", rrr, "--reference", str(WAYPOINTS)], "error: --reference",
         ["the five-bar's option"]),
        (["design", "--robot", rrr, "--mass-uncertainty", "0.2"], "error: --mass-uncertainty",
         ["the five-bar's option"]),
        (["design", "--robot", fb, "--controller", str(fmus / "ThreeRRRController.fmu")],
         "error: ", ["ThreeRRRController", "not of robot FiveBar"]),
    ]


def test_robot_with_the_five_bars_options_is_one_line(tmp_path, capsys, monkeypatch,
                                                      threerrr_run) -> None:
    run, fmus = threerrr_run
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(fmus.parent))
    (tmp_path / "copy.xml").write_bytes(THREERRR.read_bytes())
    # the five-bar's named gains on three actuators: a 2 x 2 corner of Kp, Kv (ran, as "paper")
    (tmp_path / "study.toml").write_text('scenario = "paper"\nsamples = 2\nseed = 1\n'
                                         '[vary]\n"plant.platform.mass" = "±20%"\n'
                                         '[gains]\npaper = "paper"\n')
    (tmp_path / "own.toml").write_text('scenario = "paper"\nsamples = 2\nseed = 1\n'
                                       '[vary]\n"plant.platform.mass" = "±20%"\n')
    controller = (fmus / "ThreeRRRController.fmu").read_bytes()
    for argv, start, words in option_cases(run, fmus, tmp_path):
        one_line_refusal(capsys, argv, start, words, tmp_path, progress=True)
    assert (fmus / "ThreeRRRController.fmu").read_bytes() == controller  # not rewritten


def test_plot_of_the_runs_own_robot_draws_it(tmp_path, capsys, threerrr_run) -> None:
    """The check of the run's robot refuses only another robot's run: the 3-RRR's own file
    draws its three actuators."""
    run, _ = threerrr_run
    assert main(["plot", str(run), "--robot", str(THREERRR), "--out", str(tmp_path / "f")]) == 0
    written = {p.name for p in (tmp_path / "f").iterdir()}
    assert {"torques.png", "closure_residual.png"} <= written


def test_plot_of_a_robots_run_without_robot_says_to_give_it(tmp_path, capsys,
                                                            threerrr_run) -> None:
    """Without --robot a robot's run drew its end-effector path and said the other figures
    were "skipped: needs theta11, theta21 and their references", the five-bar's variables:
    the note now names the run's joint errors and the option that draws them."""
    run, _ = threerrr_run
    capsys.readouterr()
    assert main(["plot", str(run), "--out", str(tmp_path / "f")]) == 0
    _, err = capsys.readouterr()
    assert [p.name for p in (tmp_path / "f").iterdir()] == ["end_effector.png"]
    (line,) = err.strip().splitlines()
    assert "error_a1, error_a2, error_a3" in line and "give --robot R.xml" in line, line
    assert "theta11" not in err


def test_plot_robot_of_the_five_bars_own_run_says_to_drop_it(tmp_path, capsys,
                                                             fmu_dir) -> None:
    """`plot RUN --robot fivebar.xml` of the shipped five-bar scenario's run (the same FMU
    identifiers, FiveBarPlant / FiveBarController) drew two of four figures and skipped the
    rest for error_theta11, closure_residual[1], which that run never had."""
    from cosim.runner import run
    from cosim.scenario import load_scenario, with_overrides

    scenario = with_overrides(load_scenario(PAPER, fmu_dir=fmu_dir), [], stop_time=0.02)
    log = tmp_path / "paper.mcap"
    assert run(scenario, log, background_log=False, progress=False).result.error is None
    one_line_refusal(capsys, ["plot", str(log), "--robot", str(ROBOTS / "fivebar.xml"),
                              "--out", str(tmp_path / "figures")], f"error: {log}",
                     ["five-bar's own FMUs", "plot it without --robot"], tmp_path)
    assert main(["plot", str(log), "--out", str(tmp_path / "figures")]) == 0


def test_a_compiler_that_fails_is_one_line_and_leaves_nothing(tmp_path, capsys,
                                                              monkeypatch) -> None:
    """CC set to a program that runs but compiles nothing passed the check for a compiler and
    failed inside the robot's native build: a traceback (exit 1) from build and run, and
    build's --out folder left behind, empty."""
    cache = tmp_path / "cache"
    cache.mkdir()  # the cache's root (its key stamps) may be made; no entry in it
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(cache))
    monkeypatch.setenv("CC", "/bin/false")
    for argv in (["build", "--robot", str(THREERRR), "--native", "--out", str(tmp_path / "o")],
                 ["run", "--robot", str(THREERRR), "--native", "--out",
                  str(tmp_path / "r.mcap")]):
        before = sorted(p.name for p in tmp_path.iterdir())
        capsys.readouterr()
        code = main(argv)
        _, err = capsys.readouterr()
        lines = [x for x in err.strip().splitlines() if not x.startswith("fivebar: building")]
        assert code == 2 and len(lines) == 1, (argv, err)
        assert lines[0].startswith("error: compiling ThreeRRR"), lines
        assert "/bin/false failed" in lines[0] and "working C compiler" in lines[0]
        assert sorted(p.name for p in tmp_path.iterdir()) == before, argv  # no --out left
        assert not list(cache.glob("*robot-*")), list(cache.iterdir())


@pytest.mark.parametrize("native", [False, True], ids=["pythonfmu", "native"])
def test_a_directory_where_the_fmu_goes_is_one_line_and_no_partial(tmp_path, capsys,
                                                                   native) -> None:
    """A folder named ThreeRRRPlant.fmu in --out: the build ran to its last rename and
    failed there, a traceback with .ThreeRRRPlant[.native].partial.fmu left in --out. Now
    refused before anything is built; the library build, which the command line no longer
    reaches there, leaves no partial file either."""
    from fmu_src.robot_build import build_robot_fmus

    out = tmp_path / "fmus"
    (out / "ThreeRRRPlant.fmu").mkdir(parents=True)
    argv = ["build", "--robot", str(THREERRR), "--out", str(out)] + (["--native"] * native)
    one_line_refusal(capsys, argv, f"error: --out {out}: {out / 'ThreeRRRPlant.fmu'} is a "
                     "directory", ["remove it or give another --out"], tmp_path)
    assert sorted(p.name for p in out.iterdir()) == ["ThreeRRRPlant.fmu"]
    with pytest.raises(OSError):
        build_robot_fmus(THREERRR, out, native=native)
    assert [p.name for p in out.iterdir()] == ["ThreeRRRPlant.fmu"]  # the plant is first


def test_the_five_bars_build_refuses_a_directory_where_an_fmu_goes(tmp_path, capsys) -> None:
    """The same for `fivebar build` without --robot (its three FMUs), before any build."""
    out = tmp_path / "fmus"
    (out / "FiveBarTrajectory.fmu").mkdir(parents=True)
    one_line_refusal(capsys, ["build", "--out", str(out)], f"error: --out {out}: "
                     f"{out / 'FiveBarTrajectory.fmu'} is a directory", ["give another --out"],
                     tmp_path)
    assert [p.name for p in out.iterdir()] == ["FiveBarTrajectory.fmu"]


def test_an_empty_robot_path_is_refused_not_read_as_no_robot(tmp_path, capsys,
                                                             monkeypatch) -> None:
    """`--robot ""` (an unset shell variable) was taken as no --robot: the five-bar's FMUs
    built, its paper scenario exported, its figures drawn; `info` was a traceback."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    (tmp_path / "run.mcap").write_bytes(b"")  # plot refuses the option before the file
    for name, argv in commands(Path(""), tmp_path).items():
        if name == "design":  # design's own parser: Path("") is "." (a directory, refused)
            continue
        argv = [a if a != "." else "" for a in argv]
        one_line_refusal(capsys, argv, "error: --robot needs the path of a robot file",
                         ["it was empty"], tmp_path)
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("case", list(FMU_ONLY))
def test_the_library_build_refuses_what_the_fmus_cannot_run(tmp_path, case) -> None:
    """build_robot_fmus called as a library (no command line) refuses the same robots the
    `--robot` commands refuse, before any FMU is written: the check lives in the FMUs'
    interface (fmu_src/robot/interface.py check_runnable), not in the command line."""
    from fmu_src.robot import RobotError
    from fmu_src.robot_build import build_robot_fmus

    _, content, marker, words = CASES[IDS.index(case)]
    path = write_case(tmp_path, content)
    with pytest.raises(RobotError) as caught:
        build_robot_fmus(path, tmp_path / "out")
    assert all(w in str(caught.value) for w in words), str(caught.value)
    assert not (tmp_path / "out").exists()
