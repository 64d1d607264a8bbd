"""Acceptance of issue 17 for each shipped robot: the Lyapunov design and the closed loop.

For fivebar.xml, threerrr.xml and fivebar_vertical.xml (each with its default reference
circle): the native FMUs are built, `design_robot(R.xml, "lyapunov", controller=FMU)` writes
the designed gains into the controller, and the loop runs 20 s at 1 ms with no gain set by
the importer (the FMU's own start values, as any FMI importer runs it). Held: max
|error_<joint>| from 10 s <= 1e-4 rad for every actuated joint, the largest
|closure_residual[k]| <= 1e-12 m at every communication point, and gains that are not the
baseline (so the figure is the design's). `fivebar run --robot R.xml --native` on the same
designed FMU prints the same summary (one robot: the 3-RRR; the CLI's design-then-run path
itself is tests/test_robot_controller_gains.py's). Then the pythonfmu pair with the same
designed gains is held to the native pair over 2 s, every output of both FMUs to 1e-10.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from robot_loop import run_loop

from cosim.pipeline.designed_fmus import ensure_robot_fmus
from design.robot_design import design_robot
from design.robot_fmu_writer import read_robot_gains, write_robot_gains
from fmu_src.robot import interface
from fmu_src.robot.model import load_model
from fmu_src.robot_build import build_robot_fmus

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
NAMES = ("fivebar", "threerrr", "fivebar_vertical")
STEP = 1e-3
SETTLE = 10.0  # the summary's "from 10 s"
MAX_ERROR = 1e-4  # rad, issue 17
MAX_CLOSURE = 1e-12  # m
SAME = 1e-10  # pythonfmu vs native


def _fmus(directory: Path, model) -> tuple[Path, Path]:
    return (directory / f"{interface.model_identifier(model, 'plant')}.fmu",
            directory / f"{interface.model_identifier(model, 'controller')}.fmu")


@pytest.fixture(scope="module")
def native(tmp_path_factory) -> dict:
    """Per robot: its native FMUs built into a private cache (the one `fivebar run --robot`
    uses, so the CLI check runs these very FMUs), the design written into the controller, and
    the 20 s loop of the designed FMUs."""
    cache = tmp_path_factory.mktemp("robot_cache")
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FIVEBAR_CACHE_DIR", str(cache))
        for name in NAMES:
            robot = ROBOTS / f"{name}.xml"
            model = load_model(robot)
            fmu_dir = ensure_robot_fmus(robot, lambda _: None, native=True)
            plant, controller = _fmus(fmu_dir, model)
            baseline = read_robot_gains(controller)
            design = design_robot(robot, "lyapunov", controller=controller)
            run = run_loop(plant, controller, tmp_path_factory.mktemp(f"loop_{name}"), 20.0, STEP)
            out[name] = {"model": model, "design": design, "baseline": baseline,
                         "designed": read_robot_gains(controller), "run": run}
    out["cache"] = cache
    return out


@pytest.mark.parametrize("name", NAMES)
def test_designed_gains_are_in_the_controller_and_are_not_the_baseline(native, name):
    r = native[name]
    n = len(r["model"].actuated)
    np.testing.assert_array_equal(r["designed"]["Kp"], r["design"].Kp)
    np.testing.assert_array_equal(r["designed"]["Kv"], r["design"].Kv)
    assert r["design"].Kp.shape == (n, n) and r["design"].verification.passed
    # the built controller carried the paper's baseline; the design is something else
    np.testing.assert_array_equal(r["baseline"]["Kp"], 1.5 * np.eye(n))
    np.testing.assert_array_equal(r["baseline"]["Kv"], 2.5 * np.eye(n))
    assert np.max(np.abs(r["designed"]["Kp"] - r["baseline"]["Kp"])) > 0.1
    assert np.max(np.abs(r["designed"]["Kv"] - r["baseline"]["Kv"])) > 0.1


@pytest.mark.parametrize("name", NAMES)
def test_native_closed_loop_with_the_designed_defaults_meets_the_acceptance(native, name):
    r = native[name]
    model, run = r["model"], r["run"]
    late = run["time"] >= SETTLE - 1e-9
    assert run["time"][-1] == pytest.approx(20.0) and late.sum() == 10001
    for k in model.actuated:
        joint = model.joints[k].name
        e = run[f"error_{joint}"]
        assert np.max(np.abs(e[late])) <= MAX_ERROR, (joint, np.max(np.abs(e[late])))
        assert np.max(np.abs(e)) > 10 * MAX_ERROR  # a transient was there to decay
    residuals = [run[f"closure_residual[{k}]"] for k in range(1, model.nc + 1)]
    assert residuals  # every shipped robot is closed-chain
    assert np.max(np.abs(residuals)) <= MAX_CLOSURE


def _summary(text: str) -> dict[str, str]:
    rows = {}
    for line in text.splitlines():
        if "error_" in line or "closure_residual" in line:
            label, _, value = line.strip().rpartition("  ")
            rows[label.strip()] = value.strip()
    return rows


def test_fivebar_run_prints_the_loops_figures_for_the_designed_fmu(native, tmp_path):
    """`fivebar run --robot threerrr.xml --native` runs the cached controller the design was
    written into (the master sets no gain): its summary is the loop's figures."""
    name = "threerrr"
    r = native[name]
    model, run = r["model"], r["run"]
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", "--robot", str(ROBOTS / f"{name}.xml"),
         "--native", "--no-log"], cwd=tmp_path, capture_output=True, text=True, timeout=900,
        env={**os.environ, "FIVEBAR_CACHE_DIR": str(native["cache"])})
    assert proc.returncode == 0, proc.stderr
    assert "building" not in proc.stdout + proc.stderr  # the designed cache entry, not a new one
    got = _summary(proc.stdout)
    late = run["time"] >= SETTLE - 1e-9
    want = {}
    for k in model.actuated:
        joint = model.joints[k].name
        e = run[f"error_{joint}"]
        want[f"max |error_{joint}| from 10 s"] = f"{np.max(np.abs(e[late])):.3g} rad"
        want[f"final |error_{joint}|"] = f"{abs(e[-1]):.3g} rad"
        want[f"RMS error_{joint}"] = f"{np.sqrt(np.mean(e * e)):.3g} rad"
    closure = max(np.max(np.abs(run[f"closure_residual[{k}]"]))
                  for k in range(1, model.nc + 1))
    want["largest |closure_residual[k]|"] = f"{closure:.3g} m"
    assert {k: got.get(k) for k in want} == want, proc.stdout


# ---------------------------------------------------------------------- pythonfmu = native
@pytest.fixture(scope="module")
def pythonfmu(native, tmp_path_factory) -> dict:
    """Per robot: the pythonfmu FMUs with the same designed gains written in."""
    out = {}
    for name in NAMES:
        r = native[name]
        directory = tmp_path_factory.mktemp(f"py_{name}")
        build_robot_fmus(ROBOTS / f"{name}.xml", directory, native=False)
        plant, controller = _fmus(directory, r["model"])
        d = r["design"]
        write_robot_gains(controller, d.Kp, d.Kv, d.Ki, d.record())
        out[name] = (plant, controller)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_pythonfmu_and_native_closed_loops_agree(native, pythonfmu, name, tmp_path):
    plant, controller = pythonfmu[name]
    py = run_loop(plant, controller, tmp_path, 2.0, STEP)
    nat = {k: v[:2001] for k, v in native[name]["run"].items()}
    assert set(py) == set(nat)
    worst = {k: float(np.max(np.abs(py[k] - nat[k]))) for k in py}
    assert max(worst.values()) <= SAME, {k: v for k, v in worst.items() if v > SAME}
    model = native[name]["model"]
    assert np.max(np.abs(py[f"error_{model.joints[model.actuated[0]].name}"])) > 1e-3

