"""`fivebar sweep STUDY.toml`: every run of a study as one Dask task, the rows into Parquet.

The plan (study.py: samples; this module: which FMUs, which gain sets, the runs' keys) is
made and checked completely before the cluster is even started: a bad study file costs no
task. Runs go to a `distributed.LocalCluster` (one process per worker, one thread each), or to
the scheduler named by --scheduler; their rows come back as they finish and the results file
is rewritten (atomically) at most once a second, so an interrupted study keeps what it did and
`--resume` runs only the rest. One sweep at a time writes a results file (OutputLock), and a
study too large to start unasked is refused before a sample is drawn (check_study_size).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from .errors import CosimError, Interrupted, ScenarioError
from .scenario import Scenario, with_overrides
from .study import (
    METRICS,
    Study,
    check_study,
    check_variables,
    draw,
    gain_sets,
    resolve,
    sample_assignments,
)
from .sweep_worker import FmuDelivery, RunTask, run_batch

SCHEDULER_ADDRESS = re.compile(r"^([a-z]+://)?(\[[0-9a-fA-F:]+\]|[^\s:/\[\]]+):\d{1,5}$")
# A task that raises (outside its run: a run's own failure is a row) is tried again this many
# times (distributed's `retries`); a lost worker's tasks are rescheduled by the scheduler
# itself, up to its `allowed-failures` (3 by default), then end as KilledWorker: a failed row.
RETRIES = 2
WRITE_EVERY = 1.0  # seconds between rewrites of the results file
PROBE_SECONDS = 5.0  # a --scheduler's port must answer within this
NO_WORKER_SECONDS = 60.0  # a scheduler without a worker for this long ends the study
# A study's size, estimated before its samples are drawn or a task is built, and refused
# beyond these limits unless --allow-large-run (as `fivebar run` refuses a huge horizon):
# 16 kB of memory per task in the client and a local scheduler (measured on 20 000 tasks of the
# paper scenario: 1.6 kB of plan, 13.9 kB more once submitted), and 0.1 s per run for its
# set-up and scheduling on top of its steps (README "Speed": a 2 s pythonfmu run takes 246 ms,
# its steps 160 ms by runner.estimate).
BYTES_PER_TASK = 16e3
SECONDS_PER_RUN = 0.1
MAX_TASK_BYTES = 2e9
MAX_STUDY_SECONDS = 24 * 3600.0


@dataclass
class Variant:
    """One gain set: the label, the --set assignments, and the scenario it runs (its
    controller FMU replaced under --compare)."""

    label: str
    assignments: tuple[str, ...]
    scenario: Scenario
    fmus: dict[str, str] = field(default_factory=dict)  # instance: sha256


@dataclass
class Plan:
    study: Study
    variants: list[Variant]
    samples: list[dict[str, float]]
    tasks: list[RunTask]
    fmu_files: dict[str, Path]  # sha256: file


def run_key(scenario: Scenario, assignments: tuple[str, ...], fmus: dict[str, str]) -> str:
    """What makes a run this run: every parameter value after the overrides, the time grid,
    the connections and the FMUs' SHA-256 (--resume skips a run whose key is in the file)."""
    s = with_overrides(scenario, list(assignments))
    data = {"parameters": {spec.name: {k: str(v) for k, v in spec.parameters.items()}
                           for spec in s.instances},
            "grid": [repr(s.start_time), repr(s.stop_time), repr(s.step)],
            "connections": [str(c) for c in s.connections], "fmus": fmus}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:32]


def _labels(paths: list[Path]) -> list[str]:
    stems = [p.stem for p in paths]
    return [p.stem if stems.count(p.stem) == 1 else str(p) for p in paths]


def count_runs(study: Study, compare: list[Path] | None = None) -> int:
    """The study's runs, counted without drawing a sample: samples (or grid points) x gain
    sets x controller FMUs."""
    if study.samples is not None:
        samples = study.samples
    else:
        samples = math.prod(len(v.values) if v.values is not None else v.num
                            for v in study.vary)
    return samples * len(gain_sets(study)) * max(1, len(compare or ()))


def check_study_size(study: Study, runs: int, workers: int | None, log: bool,
                     allow_large: bool) -> None:
    """Refuse, before anything is built, a study whose every run is too large for `fivebar
    run` (the same rule), or whose tasks would fill the memory or run for days."""
    from .runner import _duration, _size, estimate, prepare, run_size_problem

    where = f"{study.source}: " if study.source else ""
    plan, _ = prepare(study.scenario, log=log)
    problem = run_size_problem(study.scenario, plan, log)
    if problem is not None and not allow_large:
        figures, log_too_large = problem
        fixes = [f"Set a larger `step` or a shorter `stop_time` in {study.source or 'the study'}"]
        if log_too_large:
            fixes.append("drop --log-runs")
        raise ScenarioError(f"{where}every run of this study is too large to start unasked: "
                            f"{figures}. {'; '.join(fixes)}; or pass --allow-large-run to run "
                            "them anyway")
    if allow_large:
        return
    per_run = estimate(study.scenario, plan, log)[1] + SECONDS_PER_RUN
    memory = runs * BYTES_PER_TASK
    seconds = runs * per_run / (workers or 1)
    if memory <= MAX_TASK_BYTES and seconds <= MAX_STUDY_SECONDS:
        return
    on = f"on {workers} worker{'s' if workers > 1 else ''}" if workers else "on one worker"
    raise ScenarioError(
        f"{where}this study is too large to start unasked: {runs:,} runs of "
        f"{study.scenario.stop_time - study.scenario.start_time:g} s would hold about "
        f"{_size(memory)} of tasks in memory and take about {_duration(seconds)} {on} "
        f"(estimated at {_size(BYTES_PER_TASK)} per task and {per_run:.2g} s per run); the "
        f"limits are {_size(MAX_TASK_BYTES)} and {_duration(MAX_STUDY_SECONDS)}. Take fewer "
        "`samples` (or fewer grid points: smaller `num`, shorter lists), fewer gain sets, "
        "shorter runs, or pass --allow-large-run to start it anyway")


def make_plan(study: Study, compare: list[Path] | None = None,
              log_runs: Path | None = None, allow_large: bool = False) -> Plan:
    """Every check that needs no run: the FMUs' model descriptions against the study."""
    from .system import open_archives

    base = study.scenario
    instance = study.relative_to
    archives = open_archives(base)
    check_variables(study, archives)
    study = resolve(study, archives)  # "±20%" around the controller's model, from base FMUs
    controllers: list[tuple[str, Path | None]] = [("", None)]
    if compare:
        controllers = list(zip(_labels(compare), compare, strict=True))
        for _, path in controllers:
            if not Path(path).is_file():
                raise ScenarioError(f"--compare {path}: no such FMU file")
    variants = []
    for fmu_label, path in controllers:
        scenario = base
        if path is not None:
            scenario = replace(base, instances=tuple(
                replace(s, fmu=Path(path).resolve()) if s.name == instance else s
                for s in base.instances))
        variant_archives = open_archives(scenario)
        check_study(replace(study, scenario=scenario), variant_archives)
        for gains_label, assignments in gain_sets(study).items():
            label = ":".join(x for x in (fmu_label, gains_label) if x)
            variants.append(Variant(label, assignments, scenario,
                                    {n: a.sha256 for n, a in variant_archives.items()}))
    fmu_files = {}
    for v in variants:
        for spec in v.scenario.instances:
            fmu_files[v.fmus[spec.name]] = Path(spec.fmu)
    samples = draw(study)
    tasks = []
    for v in variants:
        for i, sample in enumerate(samples):
            assignments = v.assignments + tuple(sample_assignments(study, sample))
            key = run_key(v.scenario, assignments, v.fmus)
            log = None
            if log_runs is not None:
                name = f"run-{i:05d}{'-' + v.label.replace(':', '-') if v.label else ''}.mcap"
                log = str(Path(log_runs).resolve() / name)
            tasks.append(RunTask(i, v.label, key, dict(sample), assignments, v.scenario,
                                 v.fmus, log, allow_large))
    return Plan(study, variants, samples, tasks, fmu_files)


# ---------------------------------------------------------------------------- results file
def results_schema(names: tuple[str, ...]):
    import pyarrow as pa

    columns = [("sample", pa.int64()), ("gains", pa.string())]
    columns += [(n, pa.float64()) for n in names]
    columns += [("status", pa.string()), ("message", pa.string())]
    columns += [(m, pa.float64()) for m in METRICS]
    columns += [("wall_time", pa.float64()), ("run_key", pa.string())]
    return pa.schema(columns)


STUDY_KEY = b"fivebar.study"  # the Parquet file's metadata: the study that wrote its rows


def study_identity(study: Study) -> dict[str, str]:
    """What a study file says about its runs, item by item (the FMUs are left out: their
    SHA-256 is in each row's run_key, and a changed FMU's runs are meant to run again)."""
    settle = (study.scenario.summary or {}).get("settle_time")
    scenario = Path(study.scenario_path).resolve() if study.scenario_path else None
    identity = {"scenario": str(scenario or study.scenario_argument),
                "stop_time": repr(study.scenario.stop_time), "step": repr(study.scenario.step),
                "settle_time": repr(settle), "samples": repr(study.samples),
                "seed": repr(study.seed), "relative_to": study.relative_to}
    for v in study.vary:
        fields = ("values", "low", "high", "num", "mean", "std", "relative")
        identity[f"[vary] {v.name}"] = ", ".join(
            f"{f} = {getattr(v, f)!r}" for f in fields if getattr(v, f) is not None)
    for label, assignments in study.gains.items():
        identity[f"[gains] {label}"] = " ".join(assignments)
    return identity


def identity_changes(earlier: dict[str, str], now: dict[str, str]) -> list[str]:
    keys = list(now) + [k for k in earlier if k not in now]
    return [f"{key}: {earlier.get(key, '(none)')} in the file, {now.get(key, '(none)')} now"
            for key in keys if earlier.get(key) != now.get(key)]


class ResultsFile:
    """The rows so far, rewritten as a whole Parquet file (temp file, then rename): a reader,
    or --resume after a kill, always finds a complete file. Its metadata holds the study's
    identity, so that --resume can refuse the file of another study."""

    def __init__(self, path: Path, names: tuple[str, ...], rows: list[dict] | None = None,
                 identity: dict[str, str] | None = None):
        self.path = Path(path)
        self.schema = results_schema(names)
        if identity is not None:
            self.schema = self.schema.with_metadata({STUDY_KEY: json.dumps(identity)})
        self.rows = list(rows or [])
        self.written_at = 0.0
        self.dirty = False

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self.dirty = True
        if time.monotonic() - self.written_at >= WRITE_EVERY:
            self.write()

    def write(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        columns = {}
        for f in self.schema:
            default = math.nan if pa.types.is_floating(f.type) else None
            columns[f.name] = [row.get(f.name, default) for row in self.rows]
        table = pa.Table.from_pydict(columns, schema=self.schema)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.partial")
        pq.write_table(table, tmp)
        os.replace(tmp, self.path)
        self.written_at = time.monotonic()
        self.dirty = False


def read_results(path: Path, names: tuple[str, ...],
                 identity: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """The rows of an earlier results file, refused when its columns are not this study's or
    it records another study (`identity`: this one's)."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds
        raise ScenarioError(f"--resume: cannot read {path} as Parquet ({exc}); remove it or "
                            "give another --out") from None
    want = results_schema(names).names
    if table.schema.names != want:
        raise ScenarioError(f"--resume: {path} holds the results of another study (columns "
                            f"{', '.join(table.schema.names)}; this study writes "
                            f"{', '.join(want)}); give another --out")
    recorded = (table.schema.metadata or {}).get(STUDY_KEY)
    if identity is not None and recorded is not None:
        changes = identity_changes(json.loads(recorded), identity)
        if changes:
            raise ScenarioError(f"--resume: {path} holds the rows of another study ("
                                f"{'; '.join(changes)}), which the rows of this one would "
                                "join under the same sample numbers; pass --overwrite to "
                                "discard them and run this study from the start, or give "
                                "another --out")
    return table.to_pylist()


class OutputLock:
    """One `fivebar sweep` at a time writes a results file: an exclusive lock (flock) on
    `<temp dir>/fivebar-sweep-<hash of the file's absolute path>.lock`, held for the study,
    refused at once to a second writer. Kept out of the results' folder, which may not exist
    yet; removed on release (the inode is checked after locking, so that a writer who opened
    the file just before it was removed tries again with the new one)."""

    def __init__(self, out: Path) -> None:
        import tempfile

        digest = hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:24]
        self.out = Path(out)
        self.path = Path(tempfile.gettempdir()) / f"fivebar-sweep-{digest}.lock"
        self.fd: int | None = None

    def acquire(self) -> None:
        import fcntl

        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            except PermissionError:  # another user's lock file: theirs is running
                raise ScenarioError(self._taken("")) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
                os.close(fd)
                raise ScenarioError(self._taken(holder)) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, str(os.getpid()).encode(), 0)
                self.fd = fd
                return
            os.close(fd)  # removed by the writer that just finished: lock the new file
        raise ScenarioError(self._taken(""))

    def _taken(self, holder: str) -> str:
        who = f" (process {holder})" if holder.isdigit() else ""
        return (f"--out {self.out} is being written by another fivebar sweep{who}; wait for "
                "it to finish (then --resume adds to its rows), or give another --out")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self.fd)  # unlocks
        self.fd = None


# ---------------------------------------------------------------------------- progress
class Progress:
    """One line on stderr: runs done, failed, rate, estimated time left (redrawn in a
    terminal; without one, a line at every tenth of the study)."""

    def __init__(self, total: int, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.total = total
        self.done = self.failed = 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.started = time.monotonic()
        self.last_tenth = 0

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        if not self.enabled:
            return
        tenth = 10 * self.done // max(self.total, 1)
        if self.tty or tenth > self.last_tenth:
            self.last_tenth = tenth
            self.draw()

    def line(self) -> str:
        elapsed = time.monotonic() - self.started
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        eta = f"{left:.0f} s" if left < 120 else f"{left / 60:.1f} min" if math.isfinite(
            left) else "?"
        filled = int(30 * self.done / max(self.total, 1))
        return (f"[{'#' * filled}{'-' * (30 - filled)}] {self.done}/{self.total} runs, "
                f"{self.failed} failed, {rate:.2f} runs/s, about {eta} left")

    def draw(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + " ")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------- the cluster
def _quiet_distributed() -> None:
    for name in ("distributed", "distributed.worker", "distributed.nanny",
                 "distributed.scheduler", "distributed.core"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _probe(scheduler: str) -> None:
    """A TCP scheduler's port, tried at once: a closed port is said in a second, not after the
    client's 20 s of retries (other protocols are left to the client)."""
    import socket

    match = SCHEDULER_ADDRESS.match(scheduler)
    if match is None or (match.group(1) or "tcp://") not in ("tcp://", "tls://"):
        return
    host = match.group(2).strip("[]")
    port = int(scheduler.rsplit(":", 1)[1])
    try:
        socket.create_connection((host, port), timeout=PROBE_SECONDS).close()
    except OSError as exc:
        if isinstance(exc, TimeoutError):
            why = f"no answer in {PROBE_SECONDS:g} s"
        else:
            why = exc.strerror or type(exc).__name__
        raise CosimError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                         f"({host}:{port}: {why}); start one with `dask scheduler --port "
                         f"{port}` and give its tcp://host:port") from None


def ignore_interrupts(worker: Any = None) -> None:
    """A local worker leaves Ctrl-C to the client, which stops the study and closes the
    cluster: without this, each worker prints its own KeyboardInterrupt traceback. Run as
    the workers' preload (`dask_setup`), so that a worker restarted by its nanny ignores it
    too."""
    import signal

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        pass


dask_setup = ignore_interrupts  # the preload hook: LocalCluster(preload=["cosim.sweep"])


# Dask's own periodic work in a study's private local cluster, made rarer: the workers'
# statistical profiler (a stack sample every 10 ms, for a dashboard nobody here opens), the
# system monitor (every 0.5 s), the event loop's watchdog tick (20 ms) and the nannies'
# memory check (0.1 s) take 14 % of a core while two workers run (measured on the 2-core
# machine with tasks that wait), 6 % after this; on two cores every per cent is taken from
# the runs. A cluster of the user's own (--scheduler) is left as it is configured.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.tick.interval": "200ms",
    "distributed.worker.memory.monitor-interval": "1s",
}


def local_cluster(workers: int, **kwargs: Any):
    """A LocalCluster of `workers` processes of one thread each, quiet (see above)."""
    import copy

    import dask
    from distributed import LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # the scheduler and nannies, in this process
        # and, given as the nannies' `config` (the whole of it: a worker process starts
        # with exactly that), their worker processes, also one a nanny restarts
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=logging.ERROR,
                            config=copy.deepcopy(dask.config.config), **kwargs)


def connect(scheduler: str | None, workers: int | None, say: Callable[[str], None],
            worker_timeout: float = NO_WORKER_SECONDS):
    """(client, cluster or None): the scheduler named, or a LocalCluster started here."""
    import signal
    import threading

    from distributed import Client

    _quiet_distributed()
    if scheduler:
        _probe(scheduler)
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise CosimError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                             f"({exc}); start one with `dask scheduler` and give its "
                             "tcp://host:port") from None
        try:
            client.wait_for_workers(1, timeout=None if math.isinf(worker_timeout) else
                                    worker_timeout)
        except TimeoutError:
            client.close()
            raise CosimError(f"--scheduler {scheduler}: no worker joined it within "
                             f"{worker_timeout:g} s; start one with `dask worker {scheduler} "
                             "--nthreads 1` (or pass --worker-timeout inf to wait for "
                             "one)") from None
        return client, None
    from .runner import cores_available

    n = workers or cores_available()
    say(f"starting a local Dask cluster of {n} worker process{'es' if n > 1 else ''}, one "
        "thread each")
    # the worker processes inherit an ignored SIGINT (the preload keeps it so in a worker
    # the nanny restarts); a Ctrl-C while they start is the one moment it is not heard
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = local_cluster(n, preload=["cosim.sweep"])
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster), cluster


MAX_BATCH = 8  # runs per Dask task, at most
TASKS_PER_WORKER = 8  # at least this many tasks per worker (balance, progress)


def batch_size(plan: Plan, runs: int, workers: int) -> int:
    """Runs per Dask task: one for pythonfmu FMUs (1-2 s a run: the task's 4 ms do not
    matter, and the progress bar moves run by run); for native ones up to MAX_BATCH, keeping
    TASKS_PER_WORKER tasks per worker so that the workers stay evenly busy to the end."""
    from .fmu import FmuArchive

    tools = {(FmuArchive.open(path).model_description.generationTool or "")
             for path in plan.fmu_files.values()}
    if any(tool.lower().startswith("pythonfmu") for tool in tools):
        return 1
    return max(1, min(MAX_BATCH, runs // (max(1, workers) * TASKS_PER_WORKER)))


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is (the rows so far written, exit 130, as `fivebar run`)."""


def _on_sigterm(signum: int, frame: Any) -> None:
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the clean-up is not interrupted
    raise Terminated


class NoWorker(CosimError):
    pass


class WorkerWatch:
    """How long the scheduler has had no worker (asked once a second)."""

    def __init__(self, client: Any, timeout: float) -> None:
        self.client = client
        self.timeout = timeout
        self.asked = 0.0
        self.since: float | None = None

    def gone(self) -> bool:
        now = time.monotonic()
        if now - self.asked < 1.0:
            return False
        self.asked = now
        try:
            alive = bool(self.client.nthreads())
        except Exception:  # noqa: BLE001 - a scheduler that does not answer has none for us
            alive = False
        self.since = None if alive else (self.since or now)
        return self.since is not None and now - self.since >= self.timeout


def _failed_row(task: RunTask, message: str) -> dict[str, Any]:
    return {"sample": task.sample, "gains": task.gains, **task.values, "status": "failed",
            "message": message, "wall_time": math.nan, "run_key": task.key}


def execute(plan: Plan, results: ResultsFile, scheduler: str | None = None,
            workers: int | None = None, progress: bool = True,
            say: Callable[[str], None] = print,
            worker_timeout: float = NO_WORKER_SECONDS) -> tuple[int, int]:
    """Run the plan's tasks whose key is not in `results` yet; (runs done, runs failed).
    On a remote scheduler left without a worker for `worker_timeout` s, the study ends
    (NoWorker, the rows so far written)."""
    from distributed import as_completed

    done_keys = {row["run_key"] for row in results.rows}
    todo = [t for t in plan.tasks if t.key not in done_keys]
    if not todo:
        return 0, 0
    blobs = {sha: path.read_bytes() for sha, path in plan.fmu_files.items()}
    plugin_name = "fivebar-fmus-" + hashlib.sha256("".join(sorted(blobs)).encode()).hexdigest()[
        :16]
    client, cluster = connect(scheduler, workers, say, worker_timeout)
    bar = Progress(len(todo), enabled=progress)
    futures = {}
    try:
        client.register_plugin(FmuDelivery(blobs), name=plugin_name)
        size = batch_size(plan, len(todo), len(client.scheduler_info().get("workers", {})))
        for i in range(0, len(todo), size):
            batch = todo[i:i + size]
            future = client.submit(run_batch, batch, key=f"fivebar-runs-{i}-{batch[0].key}",
                                   retries=RETRIES, pure=False)
            futures[future] = batch
        ready = as_completed(futures)
        watch = WorkerWatch(client, worker_timeout) if scheduler else None
        while not ready.is_empty():
            done = ready.next_batch(block=False)
            if not done:
                time.sleep(0.05)
                if watch is not None and watch.gone():
                    raise NoWorker(
                        f"--scheduler {scheduler}: no worker for {worker_timeout:g} s (the "
                        f"last one left); {bar.done} of {len(todo)} runs done, their rows in "
                        f"{results.path}: start a worker (`dask worker {scheduler} --nthreads "
                        "1`) and run the study again with --resume, or pass --worker-timeout "
                        "inf to wait for one")
            for future in done:
                batch = futures[future]
                try:
                    rows = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after the retries
                    rows = [_failed_row(task, f"the task was lost: {type(exc).__name__}: "
                                              f"{exc}") for task in batch]
                for row in rows:
                    results.add(row)
                    bar.update(row["status"] != "ok")
    except KeyboardInterrupt as exc:
        how = "stopped by SIGTERM" if isinstance(exc, Terminated) else "interrupted"
        raise Interrupted(f"{how} after {bar.done} of {len(todo)} runs; the results so "
                          f"far are in {results.path}, and `--resume` runs the rest") from None
    finally:
        bar.close()
        results.write()
        for future in futures:
            future.cancel()
        if scheduler:
            try:
                client.unregister_worker_plugin(plugin_name)
            except Exception:  # noqa: BLE001 - the cluster is the user's; leave it be
                pass
        client.close()
        if cluster is not None:
            cluster.close()
    return bar.done, bar.failed


# ---------------------------------------------------------------------------- the command
def local_workers(asked: int | None, oversubscribe: bool, say: Callable[[str], None]) -> int:
    """The local cluster's size: --workers, at most one per core unless --oversubscribe."""
    from .runner import cores_available

    cores = cores_available()
    if asked is None:
        return cores
    if asked > cores and not oversubscribe:
        say(f"--workers {asked}: this machine has {cores} core{'s' if cores > 1 else ''}; "
            f"starting {cores} worker{'s' if cores > 1 else ''} (pass --oversubscribe to start "
            f"{asked})")
        return cores
    return asked


def load(args: Any, say: Callable[[str], None], ensure_fmus: Callable[..., Path]) -> Study:
    """The study, its shipped scenario's FMUs built into the cache when no --fmu-dir is given
    (as `fivebar run` does); ensure_fmus: what builds them and designs their gains
    (cosim/pipeline/designed_fmus.py, the layer above, docs/layers.md: the command line
    passes it)."""
    from .study import load_study

    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else None
    native = getattr(args, "native", False)
    study = load_study(Path(args.study), fmu_dir=fmu_dir)
    shipped = study.scenario_argument in (None, "paper")
    if native and (fmu_dir is not None or not shipped):
        raise ScenarioError("--native runs the study on the shipped paper scenario with the "
                            "cached native FMUs; give a study with scenario = \"paper\" and "
                            "no --fmu-dir (or give native FMUs with --fmu-dir, without --native)")
    robot = getattr(args, "robot", None)
    if robot and (fmu_dir is not None or not shipped):
        raise ScenarioError(f"--robot runs the study on the default scenario of {robot}; give "
                            "a study with scenario = \"paper\" (the shipped one, replaced by "
                            "the robot's) and no --fmu-dir")
    if shipped and fmu_dir is None:
        fmu_dir = ensure_fmus(say, native=native)
        if robot:  # the robot's FMUs and default scenario, cached together
            study = load_study(Path(args.study), fmu_dir=fmu_dir,
                               robot_scenario=fmu_dir / "scenario.toml")
            say(f"the study runs the default scenario of {robot} with the "
                f"{'native ' if native else ''}FMUs in {fmu_dir}")
            return study
        study = load_study(Path(args.study), fmu_dir=fmu_dir)
        say(f"the study runs the shipped paper scenario with the {'native ' if native else ''}"
            f"FMUs in {fmu_dir}")
    return study


def sweep_main(args: Any, say: Callable[[str], None] = print, *,
               ensure_fmus: Callable[..., Path]) -> int:
    out = Path(args.out)
    if out.is_dir():
        raise ScenarioError(f"--out {out} is a directory; give the results file's name, e.g. "
                            f"--out {out / 'results.parquet'}")
    if args.resume and args.overwrite:
        raise ScenarioError("--resume keeps the rows of --out, --overwrite discards them: give "
                            "one of the two")
    if not args.worker_timeout > 0:
        raise ScenarioError(f"--worker-timeout {args.worker_timeout:g} must be positive (inf: "
                            "wait for a worker as long as it takes)")
    import signal
    import threading

    lock = OutputLock(out)
    lock.acquire()  # before --out is looked at: a second writer is refused, not raced
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main else None
    try:
        return _sweep(args, out, say, ensure_fmus)
    except KeyboardInterrupt as exc:
        # outside the loop over the runs (which says how many were done): loading the study,
        # starting the cluster, or the report and figures after the last run
        how = "stopped by SIGTERM" if isinstance(exc, Terminated) else "interrupted"
        raise Interrupted(f"{how} outside the runs (loading the study, starting the cluster, or "
                          f"writing the report and figures); any rows done are in {out}, and "
                          "`--resume` runs the rest") from None
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)
        lock.release()


def _sweep(args: Any, out: Path, say: Callable[[str], None],
           ensure_fmus: Callable[..., Path]) -> int:
    from .sweep_report import figures, summary_table, worst_row

    if out.exists() and not (args.resume or args.overwrite):
        raise ScenarioError(f"--out {out} exists: pass --resume to run only the runs it does "
                            "not hold yet, --overwrite to replace it, or give another --out")
    if args.workers is not None and args.workers < 1:
        raise ScenarioError(f"--workers {args.workers} must be at least 1")
    if args.scheduler and not SCHEDULER_ADDRESS.match(args.scheduler):
        raise ScenarioError(f"--scheduler {args.scheduler!r} is not a scheduler's address; give "
                            "it as tcp://host:port, e.g. tcp://127.0.0.1:8786 (what `dask "
                            "scheduler` prints)")
    if args.workers is not None and args.scheduler:
        raise ScenarioError("--workers starts a local cluster of that size; with --scheduler "
                            "the cluster's own workers run the study: give one of the two")
    workers = None if args.scheduler else local_workers(args.workers, args.oversubscribe, say)
    if args.scheduler:
        _probe(args.scheduler)  # a closed port is said before the study is even loaded
    study = load(args, say, ensure_fmus)
    compare = [Path(p) for p in args.compare] if args.compare else None
    check_study_size(study, count_runs(study, compare), workers, log=bool(args.log_runs),
                     allow_large=args.allow_large_run)
    plan = make_plan(study, compare, Path(args.log_runs) if args.log_runs else None,
                     allow_large=args.allow_large_run)
    study = plan.study
    identity = study_identity(study)
    earlier = read_results(out, study.names, identity) if args.resume and out.exists() else []
    results = ResultsFile(out, study.names, earlier, identity)
    keys = {t.key for t in plan.tasks}
    kept = sum(1 for r in earlier if r["run_key"] in keys)
    todo = len(plan.tasks) - kept
    say(f"{len(plan.samples)} samples x {len(plan.variants)} gain set(s) = {len(plan.tasks)} "
        f"runs of {study.scenario.stop_time - study.scenario.start_time:g} s"
        + (f"; {kept} already in {out}, {todo} to run" if args.resume else ""))
    if args.log_runs:
        Path(args.log_runs).mkdir(parents=True, exist_ok=True)
    done, failed = execute(plan, results, args.scheduler, workers,
                           progress=not args.quiet, say=say, worker_timeout=args.worker_timeout)
    say(f"wrote {out}: {len(results.rows)} rows ({done} run now, {failed} of them failed)")
    rows = [r for r in results.rows if r["run_key"] in keys]
    print(summary_table(rows, study))
    figure_dir = Path(args.figures) if args.figures else out.with_name(out.stem + "-figures")
    for path in figures(rows, study, figure_dir):
        say(f"wrote {path}")
    metric = next((m for m in study.metrics if worst_row(rows, m) is not None),
                  study.metrics[0])  # max_error is NaN when the runs end before settle_time
    worst = worst_row(rows, metric)
    by_key = {t.key: t for t in plan.tasks}

    def alone(row: dict[str, Any]) -> str:
        task = by_key[row["run_key"]]
        return "  " + reproduce(plan, task, out, args, say)

    if worst is not None:
        print(f"worst {metric} ({worst[metric]:.3g} {METRICS[metric][0]}): sample "
              f"{worst['sample']}{', gains ' + worst['gains'] if worst['gains'] else ''}; "
              "run it alone with")
        print(alone(worst))
    failed_rows = [r for r in rows if r["status"] != "ok"]
    if failed_rows:
        first = failed_rows[0]
        message = first["message"].splitlines()[0] if first["message"] else ""
        print(f"{len(failed_rows)} run(s) failed; the first (sample {first['sample']}"
              f"{', gains ' + first['gains'] if first['gains'] else ''}): {message}")
        print(alone(first))
    return 0


def reproduce(plan: Plan, task: RunTask, out: Path, args: Any,
              say: Callable[[str], None]) -> str:
    """The `fivebar run` line that gives this task's row again. When its options cannot say
    the run (another controller FMU, the study's own settle_time), the variant's scenario is
    written beside --out, as OUT-scenarios/LABEL.toml, and the line runs that file."""
    from .sweep_report import needs_scenario_file, run_command, scenario_toml

    study = plan.study
    variant = next(v for v in plan.variants if v.label == task.gains)
    if not needs_scenario_file(study, variant.scenario):
        return run_command(study, task.assignments, native=getattr(args, "native", False),
                           fmu_dir=Path(args.fmu_dir) if args.fmu_dir else None)
    name = variant.label.replace(":", "-") or "runs"
    path = out.with_name(f"{out.stem}-scenarios") / f"{name}.toml"
    header = (f"The runs of {study.source or 'a study'}"
              f"{' with ' + variant.label if variant.label else ''}, written by fivebar "
              "sweep:\nrun one with `fivebar run THIS_FILE --set ...` (the row's values).")
    text = scenario_toml(variant.scenario, header)
    if not path.is_file() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        say(f"wrote {path} (the scenario the line below runs)")
    return run_command(study, task.assignments, scenario_file=path.resolve())
