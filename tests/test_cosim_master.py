"""The master on the paper's system: call order, trajectory against the model's own loop,
tracking and closure with the paper's gains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmu_helpers import run_shipped_scenario

from cosim.observers.memory import MemoryRecorder
from cosim.reference_loop import closed_loop
from cosim.scenario import load_scenario
from cosim.system import Get, Set, build_system, open_archives
from fmu_src.model.control import PAPER_KP, PAPER_KV, Gains

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
PAPER_GAINS = [f"controller.{m}[{i},{j}]={g[i - 1][j - 1]!r}"
               for m, g in (("Kp", PAPER_KP), ("Kv", PAPER_KV)) for i in (1, 2) for j in (1, 2)]
RECORDED = ["plant.theta11", "plant.theta21", "controller.error1", "controller.error2",
            "controller.tau1", "controller.tau2", "plant.constraint_x", "plant.constraint_y",
            "plant.tau1", "plant.tau2", "controller.theta11"]


def run_master(fmu_dir: Path, stop_time: float, overrides: list[str]) -> MemoryRecorder:
    return run_shipped_scenario(fmu_dir, stop_time, overrides, RECORDED)


@pytest.fixture(scope="module")
def paper_runs(fmu_dir: Path, controller_fmu: Path):
    """The 20 s paper scenario with the paper's LMI gains: master and in-process loop."""
    master = run_master(fmu_dir, 20.0, PAPER_GAINS)
    loop = closed_loop(20.0, 1e-3, Gains(Kp=PAPER_KP, Kv=PAPER_KV))
    return master, loop


def test_call_order_follows_feedthrough(fmu_dir: Path, controller_fmu: Path) -> None:
    """Plant outputs (no feedthrough) first, then the controller's inputs, its torque (direct
    feedthrough), then the plant's inputs: a sample-and-hold loop with no added delay."""
    scenario = load_scenario(SCENARIO, fmu_dir=fmu_dir)
    plan = build_system(scenario, open_archives(scenario), observe_all=False)
    kinds = [(type(op).__name__, op.instance) for op in plan.operations]
    assert kinds == [("Get", "plant"), ("Set", "controller"), ("Get", "controller"),
                     ("Set", "plant")]
    assert set(plan.operations[0].names) == {"theta11", "theta21", "omega11", "omega21"}
    assert set(plan.operations[2].names) == {"tau1", "tau2"}
    full = build_system(scenario, open_archives(scenario), observe_all=True)
    gets = [op for op in full.operations if isinstance(op, Get)]
    # logging reads every output in the same two calls, no extra round trip
    assert len(gets) == 2 and len(gets[0].names) == 18 and len(gets[1].names) == 14
    assert isinstance(full.operations[-1], Set)


def test_trajectory_equals_in_process_loop(paper_runs) -> None:
    master, loop = paper_runs
    assert master.t.shape == loop.t.shape
    np.testing.assert_allclose(master.t, loop.t, rtol=0, atol=1e-12)
    for j, name in enumerate(("plant.theta11", "plant.theta21")):
        assert np.max(np.abs(master[name] - loop.theta[:, j])) < 1e-9
    for j, name in enumerate(("controller.tau1", "controller.tau2")):
        assert np.max(np.abs(master[name] - loop.tau[:, j])) < 1e-9


def test_inputs_are_held_and_transferred(paper_runs) -> None:
    master, _ = paper_runs
    # what the plant received at t_k is what the controller computed at t_k
    np.testing.assert_array_equal(master["plant.tau1"], master["controller.tau1"])
    np.testing.assert_array_equal(master["plant.tau2"], master["controller.tau2"])
    np.testing.assert_array_equal(master["controller.theta11"], master["plant.theta11"])


def test_paper_gains_track_and_keep_the_closure(paper_runs) -> None:
    master, _ = paper_runs
    late = master.t >= 10.0 - 1e-9
    e = np.hypot(master["controller.error1"], master["controller.error2"])
    assert e[0] > 0.1  # the start is far from the reference: the test is not vacuous
    assert np.max(np.abs(master["controller.error1"][late])) < 2e-4
    assert np.max(np.abs(master["controller.error2"][late])) < 2e-4
    closure = np.hypot(master["plant.constraint_x"], master["plant.constraint_y"])
    assert np.max(closure) < 1e-12


def test_baseline_gains_also_converge_but_differently(fmu_dir: Path, controller_fmu: Path,
                                                      paper_runs) -> None:
    """--set overrides reach the FMU: the baseline gains give another trajectory."""
    baseline = run_master(fmu_dir, 2.0, [
        "controller.Kp[1,1]=1.5", "controller.Kp[1,2]=0", "controller.Kp[2,1]=0",
        "controller.Kp[2,2]=1.5", "controller.Kv[1,1]=2.5", "controller.Kv[1,2]=0",
        "controller.Kv[2,1]=0", "controller.Kv[2,2]=2.5"])
    loop = closed_loop(2.0, 1e-3, Gains())
    assert np.max(np.abs(baseline["plant.theta11"] - loop.theta[:, 0])) < 1e-9
    master, _ = paper_runs
    assert np.max(np.abs(baseline["plant.theta11"] - master["plant.theta11"][:2001])) > 1e-3



SECOND_RUN = """
import json, sys, tempfile
from pathlib import Path
sys.path.insert(0, sys.argv[3])
from test_cosim_master import PAPER_GAINS, RECORDED, run_master
tempfile.tempdir = sys.argv[2]
runs = []
for _ in range(2):
    recorder = run_master(Path(sys.argv[1]), 0.05, PAPER_GAINS)
    runs.append({name: recorder[name].tolist() for name in RECORDED})
    runs[-1]["left"] = [p.name for p in Path(sys.argv[2]).iterdir()]
print(json.dumps(runs))
"""


def test_a_second_run_in_the_process_repeats_the_first_and_leaves_no_files(
        fmu_dir: Path, controller_fmu: Path, tmp_path: Path) -> None:
    """The master terminates and frees the instances and removes their extractions after a
    run; instantiating the same FMUs again (pythonfmu re-executes the slave source in the
    namespace of its first import) gives the same trajectory. In a subprocess: a regression
    is a segmentation fault."""
    import json
    import subprocess
    import sys

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", SECOND_RUN, str(fmu_dir), str(scratch), str(Path(__file__).parent)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"
    first, second = json.loads(proc.stdout.splitlines()[-1])
    assert first.pop("left") == [] and second.pop("left") == []
    assert first == second
    assert max(first["controller.tau1"]) > min(first["controller.tau1"])
