"""A successful run exits 0 every time: teardown of pythonfmu FMUs is a known crash hazard
("corrupted double-linked list" after the log was written), so run it 20 times."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.runlog import read_run

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
RUNS = 20


@pytest.mark.slow
def test_twenty_runs_in_fresh_processes_all_exit_zero(tmp_path, fmu_dir, controller_fmu) -> None:
    failures = []
    for i in range(RUNS):
        out = tmp_path / f"run{i}.mcap"
        proc = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "run", str(SHIPPED), "--fmu-dir", str(fmu_dir),
             "--stop-time", "1", "--out", str(out), "--quiet"],
            cwd=tmp_path, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0 or proc.stderr.strip():
            failures.append(f"run {i}: exit {proc.returncode}: {proc.stderr.strip()[-500:]}")
            continue
        log = read_run(out)
        if not (log.complete and log.topics["/plant"].count == 1001):
            failures.append(f"run {i}: MCAP incomplete ({log.problem})")
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_several_runs_in_one_process(fmu_dir, controller_fmu) -> None:
    """The demo and the tests run more than one system per process."""
    code = (
        "from pathlib import Path\n"
        "from cosim.scenario import load_scenario, with_overrides\n"
        "from cosim.runner import run\n"
        f"s = with_overrides(load_scenario(Path({str(SHIPPED)!r}), fmu_dir=Path("
        f"{str(fmu_dir)!r})), stop_time=0.5)\n"
        "for i in range(4):\n"
        "    outcome = run(s, None, progress=False)\n"
        "    assert outcome.result.error is None, outcome.result.error\n"
        "print('ok')\n")
    for _ in range(3):
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-1000:]
