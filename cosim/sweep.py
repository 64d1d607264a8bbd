"""`fivebar sweep STUDY.toml`: every run of a study as one Dask task, the rows into Parquet.

The plan (study.py: samples; this module: which FMUs, which gain sets, the runs' keys) is
made and checked completely before the cluster is even started: a bad study file costs no
task. Runs go to a `distributed.LocalCluster` (one process per worker, one thread each), or to
the scheduler named by --scheduler; their rows come back as they finish and the results file
is rewritten (atomically) at most once a second, so an interrupted study keeps what it did and
`--resume` runs only the rest.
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
from .study import METRICS, Study, check_study, draw, gain_sets, resolve, sample_assignments
from .sweep_worker import FmuDelivery, RunTask, run_batch

SCHEDULER_ADDRESS = re.compile(r"^([a-z]+://)?(\[[0-9a-fA-F:]+\]|[^\s:/\[\]]+):\d{1,5}$")
# A task that raises (outside its run: a run's own failure is a row) is tried again this many
# times (distributed's `retries`); a lost worker's tasks are rescheduled by the scheduler
# itself, up to its `allowed-failures` (3 by default), then end as KilledWorker: a failed row.
RETRIES = 2
WRITE_EVERY = 1.0  # seconds between rewrites of the results file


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


def make_plan(study: Study, compare: list[Path] | None = None,
              log_runs: Path | None = None) -> Plan:
    """Every check that needs no run: the FMUs' model descriptions against the study."""
    from .system import open_archives

    base = study.scenario
    instance = study.relative_to
    archives = open_archives(base)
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
                                 v.fmus, log))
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


class ResultsFile:
    """The rows so far, rewritten as a whole Parquet file (temp file, then rename): a reader,
    or --resume after a kill, always finds a complete file."""

    def __init__(self, path: Path, names: tuple[str, ...], rows: list[dict] | None = None):
        self.path = Path(path)
        self.schema = results_schema(names)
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


def read_results(path: Path, names: tuple[str, ...]) -> list[dict[str, Any]]:
    """The rows of an earlier results file, refused when its columns are not this study's."""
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
    return table.to_pylist()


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


def connect(scheduler: str | None, workers: int | None, say: Callable[[str], None]):
    """(client, cluster or None): the scheduler named, or a LocalCluster started here."""
    from distributed import Client, LocalCluster

    _quiet_distributed()
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise CosimError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there "
                             f"({exc}); start one with `dask scheduler` and give its "
                             "tcp://host:port") from None
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            client.close()
            raise CosimError(f"--scheduler {scheduler}: no worker joined it within 60 s; start "
                             f"one with `dask worker {scheduler} --nthreads 1`") from None
        return client, None
    from .runner import cores_available

    n = workers or cores_available()
    say(f"starting a local Dask cluster of {n} worker process{'es' if n > 1 else ''}, one "
        "thread each")
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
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


def _failed_row(task: RunTask, message: str) -> dict[str, Any]:
    return {"sample": task.sample, "gains": task.gains, **task.values, "status": "failed",
            "message": message, "wall_time": math.nan, "run_key": task.key}


def execute(plan: Plan, results: ResultsFile, scheduler: str | None = None,
            workers: int | None = None, progress: bool = True,
            say: Callable[[str], None] = print) -> tuple[int, int]:
    """Run the plan's tasks whose key is not in `results` yet; (runs done, runs failed)."""
    from distributed import as_completed

    done_keys = {row["run_key"] for row in results.rows}
    todo = [t for t in plan.tasks if t.key not in done_keys]
    if not todo:
        return 0, 0
    blobs = {sha: path.read_bytes() for sha, path in plan.fmu_files.items()}
    plugin_name = "fivebar-fmus-" + hashlib.sha256("".join(sorted(blobs)).encode()).hexdigest()[
        :16]
    client, cluster = connect(scheduler, workers, say)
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
        for future in as_completed(futures):
            batch = futures[future]
            try:
                rows = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after the retries
                rows = [_failed_row(task, f"the task was lost: {type(exc).__name__}: {exc}")
                        for task in batch]
            for row in rows:
                results.add(row)
                bar.update(row["status"] != "ok")
    except KeyboardInterrupt:
        raise Interrupted(f"interrupted after {bar.done} of {len(todo)} runs; the results so "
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
def load(args: Any, say: Callable[[str], None]) -> Study:
    """The study, its shipped scenario's FMUs built into the cache when no --fmu-dir is given
    (as `fivebar run` does)."""
    from .cache import ensure_fmus
    from .study import load_study

    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else None
    native = getattr(args, "native", False)
    study = load_study(Path(args.study), fmu_dir=fmu_dir)
    shipped = study.scenario_argument in (None, "paper")
    if native and (fmu_dir is not None or not shipped):
        raise ScenarioError("--native runs the study on the shipped paper scenario with the "
                            "cached native FMUs; give a study with scenario = \"paper\" and "
                            "no --fmu-dir (or give native FMUs with --fmu-dir, without --native)")
    if shipped and fmu_dir is None:
        fmu_dir = ensure_fmus(say, native=native)
        study = load_study(Path(args.study), fmu_dir=fmu_dir)
        say(f"the study runs the shipped paper scenario with the {'native ' if native else ''}"
            f"FMUs in {fmu_dir}")
    return study


def sweep_main(args: Any, say: Callable[[str], None] = print) -> int:
    from .sweep_report import figures, run_command, summary_table, worst_row

    out = Path(args.out)
    if out.is_dir():
        raise ScenarioError(f"--out {out} is a directory; give the results file's name, e.g. "
                            f"--out {out / 'results.parquet'}")
    if out.exists() and not args.resume:
        raise ScenarioError(f"--out {out} exists: pass --resume to run only the runs it does "
                            "not hold yet, or give another --out")
    if args.workers is not None and args.workers < 1:
        raise ScenarioError(f"--workers {args.workers} must be at least 1")
    if args.scheduler and not SCHEDULER_ADDRESS.match(args.scheduler):
        raise ScenarioError(f"--scheduler {args.scheduler!r} is not a scheduler's address; give "
                            "it as tcp://host:port, e.g. tcp://127.0.0.1:8786 (what `dask "
                            "scheduler` prints)")
    if args.workers is not None and args.scheduler:
        raise ScenarioError("--workers starts a local cluster of that size; with --scheduler "
                            "the cluster's own workers run the study: give one of the two")
    study = load(args, say)
    compare = [Path(p) for p in args.compare] if args.compare else None
    plan = make_plan(study, compare, Path(args.log_runs) if args.log_runs else None)
    study = plan.study
    earlier = read_results(out, study.names) if args.resume and out.exists() else []
    results = ResultsFile(out, study.names, earlier)
    keys = {t.key for t in plan.tasks}
    kept = sum(1 for r in earlier if r["run_key"] in keys)
    todo = len(plan.tasks) - kept
    say(f"{len(plan.samples)} samples x {len(plan.variants)} gain set(s) = {len(plan.tasks)} "
        f"runs of {study.scenario.stop_time - study.scenario.start_time:g} s"
        + (f"; {kept} already in {out}, {todo} to run" if args.resume else ""))
    if args.log_runs:
        Path(args.log_runs).mkdir(parents=True, exist_ok=True)
    done, failed = execute(plan, results, args.scheduler, args.workers,
                           progress=not args.quiet, say=say)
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
    controllers = {}
    if compare:
        controllers = {v.label: v.scenario.instance(study.relative_to).fmu
                       for v in plan.variants}
    if worst is not None:
        task = by_key[worst["run_key"]]
        print(f"worst {metric} ({worst[metric]:.3g} {METRICS[metric][0]}): sample "
              f"{worst['sample']}{', gains ' + worst['gains'] if worst['gains'] else ''}; "
              "run it alone with")
        print("  " + run_command(study, worst, task.assignments, controllers.get(task.gains)))
    failed_rows = [r for r in rows if r["status"] != "ok"]
    if failed_rows:
        first = failed_rows[0]
        message = first["message"].splitlines()[0] if first["message"] else ""
        print(f"{len(failed_rows)} run(s) failed; the first (sample {first['sample']}): "
              f"{message}")
        task = by_key[first["run_key"]]
        print("  " + run_command(study, first, task.assignments, controllers.get(task.gains)))
    return 0
