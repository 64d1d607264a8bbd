"""Failures end cleanly: an FMU fault, a signal, a killed process; the MCAP file stays
readable, and `fivebar info` reads a truncated one."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim.runlog import read_run

pytestmark = pytest.mark.slow  # subprocess runs of the master, several seconds each

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STEP = 1e-3


def command(*args: str) -> list[str]:
    return [sys.executable, "-m", "cosim.cli", *args]


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(command(*args), cwd=cwd, capture_output=True, text=True, timeout=300)


def read_complete(path: Path):
    """Read with the mcap package's seeking reader: needs the footer and summary."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "the file has no summary section: it was not finished"
        messages = [(c.topic, m) for _, c, m in reader.iter_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return summary, messages, metadata


def test_fault_stops_the_run_and_keeps_the_log(tmp_path, fmu_dir, controller_fmu) -> None:
    proc = run("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", "3",
               "--set", "controller.fault_time=1.0", "--out", "fault.mcap", "--quiet",
               cwd=tmp_path)
    assert proc.returncode == 1
    err = proc.stderr
    assert "Traceback" not in err
    # the FMU's own explanation first, then the master's account of the call
    assert "error: plant: step from t = 1 s failed: input tau1 = nan N.m is not finite" in err
    assert "(plant: fmi2DoStep(t = 1 s, h = 0.001 s) returned fmi2Discard at t = 1 s" in err
    assert "injected fault" in err  # the controller's warning was shown
    summary, messages, metadata = read_complete(tmp_path / "fault.mcap")
    for topic in ("/plant", "/controller"):
        times = [m.log_time for t, m in messages if t == topic]
        assert times == [round(k * STEP * 1e9) for k in range(1001)]  # t = 0 .. 1 s, all
    assert metadata["fivebar.summary"]["status"] == "failed"
    assert "not finite" in metadata["fivebar.summary"]["error"]
    logs = [m for t, m in messages if t == "/log"]
    assert any(b"not finite" in m.data for m in logs)


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_truncated_file_yields_complete_chunks(tmp_path, fmu_dir, controller_fmu,
                                               encoding) -> None:
    proc = run("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", "3",
               "--out", "full.mcap", "--quiet", "--log-encoding", encoding, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = (tmp_path / "full.mcap").read_bytes()
    full = read_run(tmp_path / "full.mcap")
    assert full.complete and full.chunks >= 12  # chunks close every 0.25 s of simulation
    previous = -1
    for fraction in (0.15, 0.5, 0.77, 0.999):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        proc = run("info", str(cut), cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert "TRUNCATED" in proc.stdout
        log = read_run(cut)
        assert not log.complete and log.problem
        plant, controller = log.topics["/plant"], log.topics["/controller"]
        assert plant.count == controller.count > previous
        assert plant.log_times == [round(k * STEP * 1e9) for k in range(plant.count)]
        assert plant.rows[-1] == full.topics["/plant"].rows[plant.count - 1]
        assert re.search(rf"/plant\s+{plant.count} messages", proc.stdout)
        previous = plant.count
    assert previous > 2000


def start_long_run(tmp_path: Path, fmu_dir: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(command("run", str(SHIPPED), "--fmu-dir", str(fmu_dir),
                                    "--stop-time", "600", "--out", "long.mcap", "--quiet",
                                    *extra),
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def wait_for_chunks(path: Path, proc: subprocess.Popen, min_bytes: int = 400_000) -> None:
    deadline = time.monotonic() + 120
    while not (path.exists() and path.stat().st_size > min_bytes):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run wrote nothing"
        time.sleep(0.05)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_finishes_the_file(tmp_path, fmu_dir, controller_fmu, signum) -> None:
    proc = start_long_run(tmp_path, fmu_dir)
    wait_for_chunks(tmp_path / f"long.{proc.pid}.partial.mcap", proc)  # renamed once finished
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert f"stopped by {signal.Signals(signum).name}" in err or "interrupted" in err
    assert "Traceback" not in err
    summary, messages, metadata = read_complete(tmp_path / "long.mcap")
    assert metadata["fivebar.summary"]["status"] == "interrupted"
    plant = [m.log_time for t, m in messages if t == "/plant"]
    assert plant == [round(k * STEP * 1e9) for k in range(len(plant))] and len(plant) > 500


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_killed_master_still_gets_its_file_finished(tmp_path, fmu_dir, controller_fmu,
                                                    encoding) -> None:
    """SIGKILL on the master: the writer process reads the end of the pipe and finishes."""
    proc = start_long_run(tmp_path, fmu_dir, "--log-encoding", encoding)
    wait_for_chunks(tmp_path / f"long.{proc.pid}.partial.mcap", proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 30
    # the writer finishes the file and renames it to the name asked for
    while not (tmp_path / "long.mcap").exists():
        assert time.monotonic() < deadline, "the writer did not finish the file"
        time.sleep(0.1)
    assert not (tmp_path / f"long.{proc.pid}.partial.mcap").exists()
    summary, messages, metadata = read_complete(tmp_path / "long.mcap")
    assert metadata["fivebar.summary"]["status"] == "incomplete"
    assert len([m for t, m in messages if t == "/plant"]) > 500
    assert {c.message_encoding for c in summary.channels.values()} == {encoding}
    log = read_run(tmp_path / "long.mcap")  # decoded: every row of every t_k up to the kill
    plant = log.topics["/plant"]
    assert plant.log_times == [round(k * STEP * 1e9) for k in range(plant.count)]
    assert np.isfinite(plant.column("theta11")).all()


def test_killed_inline_writer_leaves_complete_chunks(tmp_path, fmu_dir, controller_fmu) -> None:
    """SIGKILL with the log written in-process: a truncated file, read up to its last chunk,
    under the name that says it was never finished; the earlier long.mcap is untouched."""
    (tmp_path / "long.mcap").write_bytes(b"an earlier run's log")
    proc = start_long_run(tmp_path, fmu_dir, "--inline-log")
    wait_for_chunks(tmp_path / f"long.{proc.pid}.partial.mcap", proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert (tmp_path / "long.mcap").read_bytes() == b"an earlier run's log"
    info = run("info", f"long.{proc.pid}.partial.mcap", cwd=tmp_path)
    assert info.returncode == 0 and "TRUNCATED" in info.stdout
    log = read_run(tmp_path / f"long.{proc.pid}.partial.mcap")
    assert log.chunks >= 1 and log.topics["/plant"].count >= 500
    assert log.topics["/plant"].count == log.topics["/controller"].count


@pytest.mark.parametrize("setting, cause", [
    ("plant.l11=-1", "parameter l11 = -1.0 m must be positive"),
    # a reference out of the workspace is refused before the run (the feasibility check,
    # tests/test_trajectories.py); the controller FMU's own refusal is tested there too
    ("controller.radius=0.5", "leaves the workspace"),
])
def test_bad_parameter_value_fails_at_initialisation(tmp_path, fmu_dir, controller_fmu,
                                                     setting, cause) -> None:
    proc = run("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", "1",
               "--set", setting, "--out", "bad.mcap", "--quiet", cwd=tmp_path)
    before_the_run = setting.startswith("controller.")
    assert proc.returncode == (2 if before_the_run else 1)
    assert "Traceback" not in proc.stderr
    instance = setting.split(".")[0]
    where = "the reference is not feasible, nothing was run" if before_the_run else "at t = 0 s"
    assert f"error: {instance}: " in proc.stderr and where in proc.stderr
    assert cause in proc.stderr  # the FMU's own explanation
