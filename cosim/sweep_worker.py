"""What runs on a Dask worker for `fivebar sweep`: one task = one co-simulation run, or a
batch of several short ones (`run_batch`).

The FMUs travel as bytes inside a Dask worker plugin (`FmuDelivery`), which the scheduler keeps
and hands to every worker that joins, also to one that replaces a lost worker; each worker
writes them into its cache, `<cache root>/sweep-fmus/<sha256>.fmu` (FIVEBAR_CACHE_DIR or
~/.cache/fivebar-cosim), checked by their SHA-256. So a worker needs no file system shared
with the client, only this package installed.

The run itself happens in a child process of the worker (`python -m cosim.sweep_worker`), one
per set of FMUs, kept for the worker's life: pythonfmu FMUs of different sources must not
share a process (their binaries have the same name and STB_GNU_UNIQUE symbols, docs/running.md "How
the master steps"), and an FMU that crashes its process then costs one failed row, not the
worker. The child reads requests on stdin and answers on a private copy of its stdout (the
FMUs' own prints go to stderr); it exits when the worker closes the pipe, even when the
worker is killed.
"""

from __future__ import annotations

import hashlib
import math
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, BinaryIO

from .scenario import Scenario

HEADER = struct.Struct("<Q")
MAX_CHILDREN = 3  # distinct FMU sets kept per worker (each child holds its FMUs loaded)


@dataclass(frozen=True)
class RunTask:
    """One run: the base scenario (FMU paths as the client knows them), the --set assignments
    that make it this sample, and which FMU (by SHA-256) each instance runs."""

    sample: int
    gains: str
    key: str
    values: dict[str, float]
    assignments: tuple[str, ...]
    scenario: Scenario
    fmus: dict[str, str]  # instance: sha256
    log: str | None = None  # an MCAP file to write, on the worker's file system
    allow_large: bool = False  # --allow-large-run: no size limit for the run (runner.py)


# ---------------------------------------------------------------------------- the FMU cache
def fmu_cache() -> Path:
    from .cache import cache_root

    return cache_root() / "sweep-fmus"


def cached_fmu(sha256: str, data: bytes) -> Path:
    """The FMU's file in this worker's cache, written (atomically) on first use."""
    path = fmu_cache() / f"{sha256}.fmu"
    if hashlib.sha256(data).hexdigest() != sha256:
        raise RuntimeError(f"the FMU received for {sha256[:16]}... does not have that SHA-256")
    if path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == sha256:
        os.utime(path)  # delivered again: in use (cache.trim_sweep_fmus keeps it)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".fmu-")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    from .cache import trim_sweep_fmus

    trim_sweep_fmus(path.parent)
    return path


def delivered_fmu(sha256: str) -> Path:
    path = fmu_cache() / f"{sha256}.fmu"
    if not path.is_file():
        raise RuntimeError(f"the FMU {sha256[:16]}... was not delivered to this worker ({path} "
                           "is missing)")
    return path


try:
    from distributed.diagnostics.plugin import WorkerPlugin
except ImportError:  # the child process never needs it
    WorkerPlugin = object


class FmuDelivery(WorkerPlugin):
    """Writes the study's FMUs into the worker's cache when the worker starts or joins."""

    def __init__(self, fmus: dict[str, bytes]) -> None:
        self.fmus = fmus  # sha256: bytes

    def setup(self, worker: Any = None) -> None:
        for sha, data in self.fmus.items():
            cached_fmu(sha, data)


# ---------------------------------------------------------------------------- the task
def run_task(task: RunTask) -> dict[str, Any]:
    """The Dask task: the run's row (status "failed" with the message for any failure of the
    run itself; only a lost worker escapes, and is retried by Dask)."""
    try:
        paths = {inst: delivered_fmu(sha) for inst, sha in task.fmus.items()}
        scenario = replace(task.scenario, instances=tuple(
            replace(spec, fmu=paths[spec.name]) for spec in task.scenario.instances))
        key = tuple(sorted(task.fmus.values()))
        answer = _child(key).request((scenario, task.assignments, task.log, task.allow_large))
    except Exception as exc:  # noqa: BLE001 - whatever it is, it is this run's failure
        answer = {"status": "failed", "message": f"{type(exc).__name__}: {exc}", "metrics": {}}
    row = {"sample": task.sample, "gains": task.gains, **task.values,
           "status": answer["status"], "message": answer["message"]}
    row.update(answer["metrics"])
    # the run's own time, measured around it in the child (README "Results"); not this task's,
    # which also holds the pipe, a child's start and the FMUs' check: NaN when not known
    row["wall_time"] = answer.get("wall_time", math.nan)
    row["run_key"] = task.key
    return row


def run_batch(tasks: list[RunTask]) -> list[dict[str, Any]]:
    """A Dask task of several runs (short native runs: a Dask task costs about 4 ms, a 20 s
    native run 33 ms): each run as run_task does it, so each one's failure, even a crash of
    its process, is its own row."""
    return [run_task(task) for task in tasks]


class ChildDied(Exception):
    pass


class Child:
    """A child process that runs requests one at a time (pythonfmu: one thread)."""

    def __init__(self) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cosim.sweep_worker"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True)  # a Ctrl-C at the terminal is the client's, not the run's
        self.lock = threading.Lock()

    def request(self, payload: Any) -> dict[str, Any]:
        with self.lock:
            try:
                write_message(self.process.stdin, payload)
                return read_message(self.process.stdout)
            except (OSError, EOFError, pickle.UnpicklingError):
                code = self.process.wait()
                how = f"signal {-code}" if code < 0 else f"exit code {code}"
                raise ChildDied(f"the run's process died ({how}) during the run; the FMU "
                                "crashed it (its stderr is in the worker's log)") from None

    def close(self) -> None:
        try:
            self.process.stdin.close()
        except OSError:
            pass
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


_children: dict[tuple[str, ...], Child] = {}
_children_lock = threading.Lock()


def _child(key: tuple[str, ...]) -> Child:
    with _children_lock:
        child = _children.get(key)
        if child is not None and child.process.poll() is not None:
            del _children[key]
            child = None
        if child is None:
            while len(_children) >= MAX_CHILDREN:
                _children.pop(next(iter(_children))).close()
            child = _children[key] = Child()
        return child


def close_children() -> None:
    """Close this process's children (the tests, and a worker that is told to)."""
    with _children_lock:
        while _children:
            _children.popitem()[1].close()


# ---------------------------------------------------------------------------- the child
def write_message(stream: BinaryIO, payload: Any) -> None:
    data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(HEADER.pack(len(data)) + data)
    stream.flush()


def read_message(stream: BinaryIO) -> Any:
    head = stream.read(HEADER.size)
    if len(head) < HEADER.size:
        raise EOFError
    size, = HEADER.unpack(head)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return pickle.loads(data)


def execute(scenario: Scenario, assignments: tuple[str, ...], log: str | None,
            allow_large: bool = False) -> dict:
    """One run, as `fivebar run --set ... [--no-log]` does it: status, message, metrics."""
    from .errors import CosimError
    from .runner import run
    from .scenario import with_overrides

    started = time.perf_counter()
    try:
        outcome = run(with_overrides(scenario, list(assignments)),
                      Path(log) if log else None, background_log=False, progress=False,
                      allow_large=allow_large)
    except CosimError as exc:  # refused at set-up (a bad value for this sample)
        return {"status": "failed", "message": str(exc), "metrics": {},
                "wall_time": time.perf_counter() - started}
    error = outcome.result.error
    return {"status": "ok" if error is None else "failed",
            "message": "" if error is None else str(error),
            "metrics": outcome.metrics if error is None else {},
            "wall_time": time.perf_counter() - started}


def child_main() -> None:
    import signal

    requests = sys.stdin.buffer
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # an FMU's print must not land in the answers
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the client's to handle
    while True:
        try:
            scenario, assignments, log, allow_large = read_message(requests)
        except EOFError:  # the worker closed the pipe, or died
            return
        try:
            answer = execute(scenario, assignments, log, allow_large)
        except Exception as exc:  # noqa: BLE001 - a bug: this run's row says what it was
            answer = {"status": "failed", "message": f"internal error: {type(exc).__name__}: "
                                                      f"{exc}", "metrics": {}}
        write_message(answers, answer)


if __name__ == "__main__":
    child_main()
