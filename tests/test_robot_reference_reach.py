"""A robot file's reference circle: reachable by default, an unreachable one refused before any
run (issue 17's acceptance audit).

The default circle (no `<custom><numeric name="reference_circle">`) is centred on the end
effector's keyframe position and shrunk until the controller's own inverse kinematics follows
it for a whole revolution clear of singularities (fmu_src/robot/interface.py); a circle the
controller cannot follow is refused by check_runnable, which every `--robot` command and the
build call, in one line with exit 2, before any FMU is built."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from design.robot_reference import default_circle
from fmu_src.robot.interface import (
    CIRCLE_NAMES,
    DEFAULT_RADIUS_FRACTION,
    ReferenceCircle,
    circle_unreachable,
    default_reference_circle,
)
from fmu_src.robot.kinematics import end_effector_pose
from fmu_src.robot.model import load_model
from fmu_src.robot.simulation import consistent_start
from fmu_src.robot_build import build_robot_fmus

sys.path.insert(0, str(Path(__file__).parent))
from robot_loop import run_loop  # noqa: E402

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
FIVEBAR = ROBOTS / "fivebar.xml"
SHIPPED = sorted(ROBOTS.glob("*.xml"))
STUDY = ROBOTS.parent.parent / "cosim" / "studies" / "mass_mismatch.toml"


def bare_fivebar(tmp_path: Path) -> Path:
    """fivebar.xml without its <custom> block: the default circle applies."""
    path = tmp_path / "bare.xml"
    path.write_text(re.sub(r"<custom>.*?</custom>", "", FIVEBAR.read_text(), flags=re.S))
    return path


def fivebar_with_circle(tmp_path: Path, data: str) -> Path:
    path = tmp_path / "far.xml"
    path.write_text(FIVEBAR.read_text().replace('data="0 0.19 0.01 1 0"', f'data="{data}"'))
    return path


def test_the_default_circle_is_the_largest_reachable_one_about_the_keyframe(tmp_path) -> None:
    model = load_model(bare_fivebar(tmp_path))
    circle = default_reference_circle(model)
    x, y, _ = end_effector_pose(model, consistent_start(model).q)
    assert (circle.center_x, circle.center_y, circle.rate, circle.phase) == (x, y, 1.0, 0.0)
    # 0.1 x the length scale halved k times; the five-bar's 7.4 cm leaves the workspace
    k = math.log2(DEFAULT_RADIUS_FRACTION * model.length_scale / circle.radius)
    assert k == round(k) and k >= 1
    assert circle_unreachable(model, circle, serial=True) is None
    twice = ReferenceCircle(x, y, 2.0 * circle.radius, 1.0, 0.0)
    assert circle_unreachable(model, twice, serial=True) is not None
    # one default for the FMUs' starts and the design
    assert tuple(vars(default_circle(model)).values()) == tuple(vars(circle).values())


def test_the_file_without_a_circle_runs_and_tracks_its_default(tmp_path) -> None:
    """Native FMUs with their own start values (the baseline gains Kp = 1.5, Kv = 2.5): the
    run that failed at t = 0.372 s now completes 20 s and tracks to 1e-4 rad from 10 s."""
    path = bare_fivebar(tmp_path)
    model = load_model(path)
    plant, controller = build_robot_fmus(path, tmp_path / "fmus", native=True)
    starts = {v.name: float(v.start) for v in read_model_description(str(controller))
              .modelVariables if v.name in CIRCLE_NAMES}
    assert tuple(starts[n] for n in CIRCLE_NAMES) == tuple(
        vars(default_reference_circle(model)).values())
    run = run_loop(plant, controller, tmp_path, 20.0)
    late = run["time"] >= 10.0
    for joint in ("theta11", "theta21"):
        assert np.all(np.isfinite(run[f"error_{joint}"]))
        assert np.max(np.abs(run[f"error_{joint}"][late])) <= 1e-4
    # and the reference is the circle: x_ref, y_ref on it
    c = default_reference_circle(model)
    radius = np.hypot(run["x_ref"] - c.center_x, run["y_ref"] - c.center_y)
    assert np.allclose(radius, c.radius, rtol=0, atol=1e-12)


def test_the_whole_revolution_is_checked_not_only_the_start(tmp_path) -> None:
    # the paper's centre with a 10 cm radius: reachable at t = 0, lost at about 62 degrees
    model = load_model(FIVEBAR)
    where = circle_unreachable(model, ReferenceCircle(0.0, 0.19, 0.1, 1.0, 0.0))
    assert where is not None and 0.5 < where.time < 2.0
    assert where.angle == pytest.approx(where.time)
    assert circle_unreachable(model, ReferenceCircle(0.0, 0.19, 0.05, 1.0, 0.0)) is None


def commands(path: Path, tmp: Path) -> dict[str, list[str]]:
    return {"build": ["build", "--robot", str(path), "--out", str(tmp / "out")],
            "info": ["info", "--robot", str(path)],
            "run": ["run", "--robot", str(path), "--out", str(tmp / "run.mcap")],
            "run --native": ["run", "--robot", str(path), "--native",
                             "--out", str(tmp / "run.mcap")],
            "design": ["design", "--robot", str(path), "--out", str(tmp / "design.json")],
            "sweep": ["sweep", str(STUDY), "--robot", str(path),
                      "--out", str(tmp / "results.parquet")]}


def refusal(argv: list[str], tmp: Path) -> str:
    """The one stderr line of `python -m cosim.cli argv` (a user's shell), exit 2."""
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", *argv], cwd=tmp,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "FIVEBAR_CACHE_DIR": str(tmp / "cache")})
    assert proc.returncode == 2, (argv, proc.stderr)
    assert "Traceback" not in proc.stderr and proc.stdout == "", argv
    (line,) = proc.stderr.strip().splitlines()
    return re.sub(r"^(fivebar design: )?error: ", "", line)


def test_an_unreachable_circle_is_refused_by_every_robot_command(tmp_path) -> None:
    path = fivebar_with_circle(tmp_path, "0 5 0.01 1 0")
    before = sorted(p.name for p in tmp_path.iterdir())
    for name, argv in commands(path, tmp_path).items():
        line = refusal(argv, tmp_path)
        assert line.startswith(f"{path}: the reference circle (centre (0, 5) m, radius 0.01 m"), (
            name, line)
        for word in ("not reachable at t = 0 s", "inverse kinematics", "reference_circle",
                     "in the file"):
            assert word in line, (name, word, line)
        # nothing built, logged or cached
        assert sorted(p.name for p in tmp_path.iterdir()) == before, name


def test_a_circle_moved_by_set_is_checked_before_any_fmu_is_built(tmp_path) -> None:
    line = refusal(["run", "--robot", str(FIVEBAR), "--set", "controller.radius=0.1",
                    "--out", str(tmp_path / "run.mcap")], tmp_path)
    assert line.startswith(f"{FIVEBAR}: the reference circle (centre (0, 0.19) m, radius 0.1 m")
    assert re.search(r"not reachable at t = 1\.\d+ s", line) and "--set controller.radius" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_the_shipped_robots_keep_their_circles(path) -> None:
    data = re.search(r'<numeric name="reference_circle" data="([^"]*)"', path.read_text())
    written = tuple(float(v) for v in data.group(1).split())
    model = load_model(path)
    assert tuple(vars(default_reference_circle(model)).values()) == written
    assert circle_unreachable(model, default_reference_circle(model)) is None


@pytest.mark.parametrize("damping, refused", [("1e300", True), ("2e12", True), ("1e12", False),
                                              ("0.02", False)])
def test_absurd_damping_is_refused_by_the_file_check(tmp_path, damping, refused) -> None:
    """damping="1e300" overflowed the plant's forces, which then reported a singular mass
    matrix ("a body without inertia?"): the file check names the damping instead."""
    from fmu_src.robot.errors import RobotFileError

    path = tmp_path / "damped.xml"
    path.write_text(FIVEBAR.read_text().replace(
        '<joint name="theta12" type="hinge" axis="0 0 1"/>',
        f'<joint name="theta12" type="hinge" axis="0 0 1" damping="{damping}"/>'))
    if not refused:
        assert load_model(path).joints[1].damping == float(damping)
        return
    with pytest.raises(RobotFileError, match=rf'damped\.xml:\d+: .*damping="{damping}" is '
                                             r"above 1e\+12 \(N m s/rad\)"):
        load_model(path)
    line = refusal(["info", "--robot", str(path)], tmp_path)
    assert "damping" in line and "inertia" in line
