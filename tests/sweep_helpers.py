"""For the sweep tests: `fivebar sweep` in a subprocess, a Dask scheduler and workers on
localhost, and a check that nothing they started is left running."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pyarrow.parquet as pq

PROJECT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MARK = "FIVEBAR_SWEEP_TEST_MARK"  # an environment variable every started process inherits


def new_mark() -> str:
    return uuid.uuid4().hex


def environment(mark: str, cache: Path | None = None) -> dict[str, str]:
    env = {**os.environ, MARK: mark, "PYTHONPATH": str(PROJECT)}
    if cache is not None:
        env["FIVEBAR_CACHE_DIR"] = str(cache)
    return env


def sweep_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "cosim.cli", "sweep", *map(str, args)]


def run_sweep(*args: str, mark: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(sweep_command(*args), capture_output=True, text=True,
                          env=environment(mark), cwd=PROJECT, timeout=timeout)


def processes_marked(mark: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose environment holds the mark."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            env = (entry / "environ").read_bytes()
            if f"{MARK}={mark}".encode() not in env.split(b"\0"):
                continue
            stat = (entry / "stat").read_text()
            if stat.rsplit(")", 1)[1].split()[0] == "Z":  # a zombie: exited, not reaped
                continue
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError):
            continue
        found.append((int(entry.name), cmd))
    return found


def wait_until_gone(mark: str, timeout: float = 30.0) -> list[tuple[int, str]]:
    """The marked processes still alive after waiting up to `timeout` s for them to end."""
    deadline = time.monotonic() + timeout
    while True:
        left = processes_marked(mark)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.2)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class DaskCluster:
    """`dask scheduler` and `dask worker`s (no nanny: a killed worker stays dead) on
    127.0.0.1, each worker with its own FMU cache (so the FMUs must be sent to it)."""

    def __init__(self, root: Path, workers: int, mark: str) -> None:
        self.root = root
        self.mark = mark
        self.address = f"tcp://127.0.0.1:{free_port()}"
        self.processes: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        host, port = self.address.removeprefix("tcp://").split(":")
        self.scheduler = self._start([str(BIN / "dask"), "scheduler", "--host", host, "--port",
                                      port, "--no-dashboard"], root / "scheduler.log")
        for i in range(workers):
            self.workers.append(self._start(
                [str(BIN / "dask"), "worker", self.address, "--nthreads", "1", "--no-nanny",
                 "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}"],
                root / f"worker{i}.log", cache=root / f"worker{i}-cache"))
        self.wait_for_workers(workers)

    def _start(self, command: list[str], log: Path, cache: Path | None = None):
        process = subprocess.Popen(command, stdout=log.open("w"), stderr=subprocess.STDOUT,
                                   env=environment(self.mark, cache), cwd=self.root)
        self.processes.append(process)
        return process

    def wait_for_workers(self, n: int, timeout: float = 90.0) -> None:
        from distributed import Client

        deadline = time.monotonic() + timeout
        with Client(self.address, timeout="30s") as client:
            while len(client.scheduler_info()["workers"]) < n:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{n} Dask workers did not join {self.address} in "
                                       f"{timeout} s; see {self.root}/*.log")
                for p in self.processes:
                    if p.poll() is not None:
                        raise RuntimeError(f"{p.args[:2]} exited with {p.returncode}; see "
                                           f"{self.root}/*.log")
                time.sleep(0.2)

    def close(self) -> None:
        for p in reversed(self.processes):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.processes:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def read_rows(path: Path) -> list[dict]:
    return pq.read_table(path).to_pylist()


def same(a: float, b: float, tol: float = 1e-12) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def wait_for_rows(path: Path, n: int, proc: subprocess.Popen, timeout: float = 300) -> int:
    """Wait until the results file at `path` holds `n` rows (the sweep still running);
    returns the count seen."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if path.exists():
            try:
                rows = len(read_rows(path))
            except OSError:
                rows = 0
            if rows >= n:
                return rows
        time.sleep(0.1)
    raise TimeoutError(f"{path} did not reach {n} rows in {timeout} s")
