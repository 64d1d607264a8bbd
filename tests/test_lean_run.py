"""The lean start (issue 19, cosim/lean_run.py): `fivebar run --native --no-log` without fmpy
and numpy gives today's run, bit for bit.

Today's path is the same command with FIVEBAR_LEAN=off. Both use the native FMUs in the
per-user cache (built on first use, as `fivebar run --native` does)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import core
from cosim.cli import SHIPPED_SCENARIO, main
from cosim.lean_run import run_lean
from cosim.pipeline.designed_fmus import ensure_fmus
from cosim.runner import run
from cosim.scenario import load_scenario, with_overrides
from cosim.summary import _late

FIVEBAR = str(Path(sys.executable).with_name("fivebar"))
WALL = ("wall time", "faster than real time")  # the only lines that differ between runs

SCENARIOS = {
    "paper": [],
    "rate, phase, stop time": ["--set", "controller.angular_rate=2.5", "controller.phase=0.7",
                               "--stop-time", "7.3"],
    "another step": ["--step", "2e-3", "--stop-time", "13"],
    "a refused step": ["--verbose", "--stop-time", "1", "--set", "controller.fault_time=0.3"],
    "refused in set-up": ["--stop-time", "1", "--set", "controller.singularity_threshold=0.8"],
}


def fivebar(*args: str, lean: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if not lean:
        env["FIVEBAR_LEAN"] = "off"
    return subprocess.run([FIVEBAR, "run", "--native", "--no-log", *args], capture_output=True,
                          text=True, env=env)


def without_wall(stdout: str) -> str:
    return "\n".join(line for line in stdout.splitlines() if not line.startswith(WALL))


@pytest.fixture(scope="module")
def fmu_dir() -> Path:
    return ensure_fmus(lambda _: None, native=True)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_the_lean_run_prints_what_todays_run_prints(fmu_dir, name) -> None:
    """Same summary, same stderr (the FMU's warning, the refusal and its message), same
    exit status."""
    today = fivebar(*SCENARIOS[name], lean=False)
    lean = fivebar(*SCENARIOS[name])
    assert (lean.returncode, without_wall(lean.stdout), lean.stderr) == (
        today.returncode, without_wall(today.stdout), today.stderr)
    assert "Traceback" not in lean.stderr
    if name == "a refused step":
        assert lean.returncode == 1
        assert ("plant: fmi2DoStep(t = 0.3 s, h = 0.001 s) returned fmi2Discard"
                in lean.stderr), lean.stderr
        assert "injected fault" in lean.stderr  # the controller's warning, as it logged it
        assert "RMS error1" in lean.stdout  # the summary of the points up to the refusal
    elif name == "refused in set-up":
        assert lean.returncode == 1 and "fmi2GetReal returned fmi2Error" in lean.stderr
        assert lean.stdout == ""  # no point: no summary
    else:
        assert lean.returncode == 0 and "largest closure residual" in lean.stdout


def todays_figures(outcome) -> dict[str, tuple[float | None, str]]:
    """cosim.summary.summarize's figures, unrounded, from today's summary observer."""
    observer = outcome.execution.observers[0]
    spec, column = observer.spec, observer._columns()
    out = {}
    for name in spec.tracking_error:
        t, e, unit = column(name)
        short = name.split(".", 1)[1]
        out[f"final |{short}|"] = float(abs(e[-1])), unit
        out[f"RMS {short}"] = float(np.sqrt(np.nanmean(e * e))), unit
        late = np.abs(_late(t, e, spec.settle_time))
        out[f"max |{short}| from {spec.settle_time:g} s"] = (
            float(np.nanmax(late)) if len(late) else None, unit)
    for name in spec.torque:
        _, tau, unit = column(name)
        out[f"peak |{name.split('.', 1)[1]}|"] = float(np.nanmax(np.abs(tau))), unit
    parts = [column(n) for n in spec.closure]
    out["largest closure residual"] = (
        float(np.nanmax(np.sqrt(sum(p[1] ** 2 for p in parts)))), parts[0][2])
    return out


@pytest.mark.parametrize("overrides", [
    ([], None, None),
    (["controller.angular_rate=2.5", "controller.phase=0.7"], "7.3", None),
    ([], "13", "2e-3"),
    ([], "10.004", None),  # five points from the settle time on
    ([], "9.5", None),  # ends before the settle time: no late point
])
def test_the_lean_figures_are_todays_bit_for_bit(fmu_dir, overrides) -> None:
    """Every figure before rounding: the RMS is numpy's pairwise sum, to the last bit."""
    sets, stop, step = overrides
    scenario = with_overrides(load_scenario(SHIPPED_SCENARIO, fmu_dir=fmu_dir), sets, stop,
                              step)
    today = run(scenario, None, progress=False)
    lean = run_lean(scenario, progress=False)
    assert lean is not None, "the lean path declined the run"
    assert today.result.error is None and lean.result.error is None
    assert (lean.result.steps, lean.result.t_end) == (today.result.steps, today.result.t_end)
    figures = lean.execution.figures()
    assert figures == todays_figures(today)
    assert {k: v for k, v in lean.summary.items() if k not in WALL} == {
        k: v for k, v in today.summary.items() if k not in WALL}


def test_the_pairwise_sum_is_numpys() -> None:
    """fb_sum_squares against np.sum(x * x) for every block structure (n < 8, one block of
    up to 128, the recursive halves) and at the paper's 20 001 points."""
    lib = core.library()
    rng = np.random.default_rng(19)
    for n in [*range(1, 300), 1023, 8193, 20001, 100003]:
        x = np.ascontiguousarray(rng.standard_normal(n) * 10.0 ** rng.integers(-6, 6))
        assert lib.fb_sum_squares(x.ctypes.data, n) == float(np.sum(x * x)), n


LEAN_PROBE = """
import sys
from cosim.cli import main
code = main(["run", "--native", "--no-log", "--stop-time", "2"])
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("numpy", "fmpy", "lxml"))
print("HEAVY", heavy, code)
"""


def test_the_lean_run_imports_neither_numpy_nor_fmpy(fmu_dir) -> None:
    warm = fivebar("--stop-time", "2", lean=False)  # validates the FMUs, records the verdict
    assert warm.returncode == 0, warm.stderr
    probe = subprocess.run([sys.executable, "-c", LEAN_PROBE], capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr
    assert "HEAVY [] 0" in probe.stdout, probe.stdout
    assert "largest closure residual" in probe.stdout  # it ran, and summarised


@pytest.mark.parametrize("args", [
    ["--set", "controller.radius=0.5"],  # an infeasible reference: refused, nothing runs
    ["--set", "controller.radius=0.5", "controller.center_y=0.2"],  # again: not cached
    ["--set", "controller.no_such=1"],
    ["--set", "controller.radius=abc"],
    ["--stop-time", "1e9"],  # too large to start unasked
])
def test_bad_input_is_refused_as_today(fmu_dir, args) -> None:
    today = fivebar(*args, lean=False)
    lean = fivebar(*args)
    assert lean.returncode == 2, lean.stderr
    assert (lean.stdout, lean.stderr) == (today.stdout, today.stderr)
    error_lines = [line for line in lean.stderr.splitlines() if line.startswith("error:")]
    assert len(error_lines) == 1 and "Traceback" not in lean.stderr


def test_an_infeasible_reference_is_refused_after_a_feasible_one_was_cached(fmu_dir) -> None:
    """The verdict cache records feasible paths only: the radius that leaves the workspace is
    refused on every run, also right after the same scenario with a feasible radius."""
    assert fivebar("--stop-time", "0.1", "--set", "controller.radius=0.02").returncode == 0
    for _ in range(2):
        refused = fivebar("--stop-time", "0.1", "--set", "controller.radius=0.3")
        assert refused.returncode == 2
        assert "the reference is not feasible, nothing was run" in refused.stderr


def test_without_the_core_the_run_takes_todays_path_and_says_so_once(
        fmu_dir, monkeypatch, capsys) -> None:
    """The core cannot be built (its compiler fails): the lean path steps aside, today's
    runs its Python loop, says why once, and prints the same summary."""
    reference = capsys.readouterr()
    assert main(["run", "--native", "--no-log", "--stop-time", "1"]) == 0
    reference = capsys.readouterr()
    monkeypatch.setattr(core, "_loaded", None)
    monkeypatch.setattr(core, "_failed", False)
    monkeypatch.setattr(core, "find_compiler", lambda: "/bin/false")
    outs = []
    for _ in range(2):
        assert main(["run", "--native", "--no-log", "--stop-time", "1"]) == 0
        outs.append(capsys.readouterr())
    err = "".join(o.err for o in outs)
    assert err.count("the master uses its Python loop") == 1, err
    for out in outs:
        assert without_wall(out.out) == without_wall(reference.out)


ATTRIBUTES = ("name", "valueReference", "type", "causality", "variability", "initial",
              "start", "unit", "description")


def test_the_model_description_is_read_as_fmpy_reads_it(fmu_dir) -> None:
    """Every attribute the master reads, of every variable and output, of the cached native
    FMUs (the trajectory's too)."""
    import zipfile

    from fmpy import read_model_description as fmpy_read

    from cosim.fmi2_ctypes import read_model_description

    for fmu in sorted(fmu_dir.glob("*.fmu")):
        theirs = fmpy_read(str(fmu))
        with zipfile.ZipFile(fmu) as zf:
            ours = read_model_description(zf.read("modelDescription.xml"))
        assert ours is not None, fmu
        assert (ours.fmiVersion, ours.guid, ours.coSimulation.modelIdentifier) == (
            theirs.fmiVersion, theirs.guid, theirs.coSimulation.modelIdentifier)
        assert [[getattr(v, a) for a in ATTRIBUTES] for v in ours.modelVariables] == [
            [getattr(v, a) for a in ATTRIBUTES] for v in theirs.modelVariables]
        assert [(v.declaredType and v.declaredType.unit) for v in ours.modelVariables] == [
            (v.declaredType and v.declaredType.unit) for v in theirs.modelVariables]
        assert [(u.variable.name, None if u.dependencies is None else
                 [d.name for d in u.dependencies]) for u in ours.outputs] == [
            (u.variable.name, None if u.dependencies is None else
             [d.name for d in u.dependencies]) for u in theirs.outputs]
