"""`fivebar sweep` on Dask: runs per second of the shipped study, shortened, on 1 and 2 local
workers, against the same runs in a plain loop in one process; the scheduling overhead.

Run: .venv/bin/python benchmarks/bench_sweep.py [--samples 16] [--stop-time 2] [--repeats 2]
     (or `make bench`)

With the pythonfmu FMUs and with the native (C) ones (`fivebar sweep --native`); the plain
loop runs in a fresh process for each kind.
The study is cosim/studies/mass_mismatch.toml (six masses and inertias ±20 % around the
controller's model) with its designed gains only, `--samples` samples of `--stop-time` s.
Each cluster is started before the clock starts (its start-up is shown apart) and runs the
study once to warm up (the worker's child process starts and loads the FMUs once per worker)
before the timed repeats. The overhead per task is measured twice: on one worker, the study's
wall time less the sum of its runs' own wall times (the `wall_time` column, measured in the
child around the run), i.e. Dask, the pipe to the child and the results file; and Dask alone
(a task that does nothing). The first is immune to the load that other processes put on the
shared machine between configurations, which the difference "1 worker - loop" is not.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT))

from cosim.pipeline.designed_fmus import ensure_fmus  # noqa: E402
from cosim.runner import run  # noqa: E402
from cosim.scenario import with_overrides  # noqa: E402
from cosim.study import load_study, parse_study  # noqa: E402
from cosim.sweep import ResultsFile, execute, local_cluster, make_plan  # noqa: E402

STUDY = PROJECT / "cosim" / "studies" / "mass_mismatch.toml"
KINDS = ("pythonfmu", "native")


def shortened(samples: int, stop: float, fmu_dir: Path):
    import tomllib

    data = tomllib.loads(STUDY.read_text())
    data.update(samples=samples, stop_time=stop, settle_time=stop / 2,
                gains={"designed": {}})
    study = parse_study(data, path=STUDY, fmu_dir=fmu_dir)
    load_study(STUDY, fmu_dir=fmu_dir)  # the shipped file itself is valid
    return make_plan(study)


def loop(plan) -> float:
    """The same runs, one after the other in this process (as `fivebar run --no-log`)."""
    started = time.perf_counter()
    for task in plan.tasks:
        outcome = run(with_overrides(task.scenario, list(task.assignments)), None,
                      progress=False)
        if outcome.result.error is not None:
            raise SystemExit(f"benchmark run failed: {outcome.result.error}")
    return time.perf_counter() - started


OUTSIDE_RUNS: dict[str, list[float]] = {}  # per kind: seconds per task outside the runs


def sweep(plan, address: str, out: Path, kind: str | None = None) -> float:
    out.unlink(missing_ok=True)
    results = ResultsFile(out, plan.study.names)
    started = time.perf_counter()
    done, failed = execute(plan, results, scheduler=address, progress=False,
                           say=lambda m: None)
    elapsed = time.perf_counter() - started
    if failed or done != len(plan.tasks):
        raise SystemExit(f"benchmark sweep: {failed} of {done} runs failed")
    if kind is not None:  # one worker: the time no run was running, per task
        inside = sum(row["wall_time"] for row in results.rows)
        OUTSIDE_RUNS.setdefault(kind, []).append((elapsed - inside) / done)
    return elapsed


def noop(x: int) -> int:
    return x


def dask_overhead(client, n: int = 400) -> float:
    """Seconds per task of a task that does nothing, one worker busy."""
    started = time.perf_counter()
    futures = [client.submit(noop, i, pure=False) for i in range(n)]
    client.gather(futures)
    return (time.perf_counter() - started) / n


def fmu_dir_of(kind: str) -> Path:
    return ensure_fmus(lambda m: print(m, file=sys.stderr), native=(kind == "native"))


def loop_in_fresh_process(kind: str, samples: int, stop: float) -> float:
    """The plain loop in a fresh interpreter: pythonfmu and native FMUs of one model
    identifier are not mixed in one process (see cosim/sweep_worker.py)."""
    done = subprocess.run([sys.executable, __file__, "--loop-only", kind, "--samples",
                           str(samples), "--stop-time", str(stop)], capture_output=True,
                          text=True, check=True)
    return float(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--stop-time", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--loop-only", choices=KINDS, help=argparse.SUPPRESS)
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS),
                        help="the FMUs to measure (e.g. --kinds native --samples 200 "
                             "--stop-time 20: the native study of issue 19)")
    args = parser.parse_args()
    if args.loop_only:
        plan = shortened(args.samples, args.stop_time, fmu_dir_of(args.loop_only))
        loop(replace(plan, tasks=plan.tasks[:2]))  # warm: imports, first FMU load
        print(loop(plan))
        return
    from distributed import Client

    logging.getLogger("distributed").setLevel(logging.ERROR)
    kinds = tuple(args.kinds)
    plans = {kind: shortened(args.samples, args.stop_time, fmu_dir_of(kind)) for kind in kinds}
    n = len(plans[kinds[0]].tasks)
    print(f"study: {STUDY.name}, {n} runs of {args.stop_time:g} s (designed gains); load "
          f"average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (other "
          "processes' load takes cores from the workers)")
    configurations = ("loop", "1 worker", "2 workers")
    times = {(k, c): [] for k in kinds for c in configurations}
    start_up = {}
    overhead_noop = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.parquet"
        clusters = {}
        try:
            for workers in (1, 2):
                started = time.perf_counter()
                clusters[workers] = local_cluster(workers)  # as `fivebar sweep` starts it
                start_up[workers] = time.perf_counter() - started
                for plan in plans.values():  # warm-up: children started, FMUs loaded
                    sweep(plan, clusters[workers].scheduler_address, out)
            for _ in range(args.repeats):  # interleaved: the machine is shared
                for kind, plan in plans.items():
                    times[kind, "loop"].append(
                        loop_in_fresh_process(kind, args.samples, args.stop_time))
                    times[kind, "1 worker"].append(
                        sweep(plan, clusters[1].scheduler_address, out, kind))
                    times[kind, "2 workers"].append(
                        sweep(plan, clusters[2].scheduler_address, out))
            with Client(clusters[1].scheduler_address) as client:
                dask_overhead(client, 50)
                overhead_noop = dask_overhead(client)
        finally:
            for cluster in clusters.values():
                cluster.close()
    best = {k: min(v) for k, v in times.items()}
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(f"cluster start-up: 1 worker {start_up[1]:.2f} s, 2 workers {start_up[2]:.2f} s")
    print(f"{'FMUs':<11}{'configuration':<14}{'wall [s]':>9}{'runs/s':>9}{'s/run':>8}"
          "   (median wall)")
    for (kind, name), t in best.items():
        print(f"{kind:<11}{name:<14}{t:>9.2f}{n / t:>9.2f}{t / n:>8.3f}   "
              f"({statistics.median(times[kind, name]):.2f})")
    for kind in kinds:
        speedup = best[kind, "1 worker"] / best[kind, "2 workers"]
        run_time = best[kind, "loop"] / n
        outside = min(OUTSIDE_RUNS[kind])
        print(f"{kind}: 2 workers / 1 worker {speedup:.2f}x (target >= 1.8x), 2 workers / "
              f"loop {best[kind, 'loop'] / best[kind, '2 workers']:.2f}x; overhead per task "
              f"on 1 worker (study's wall time - its runs' wall times) {outside * 1e3:.1f} ms "
              f"= {100 * outside / run_time:.1f} % of a {args.stop_time:g} s run "
              f"({run_time * 1e3:.0f} ms in the loop; target < 5 %)")
    kind = kinds[0]
    print(f"overhead per task, Dask alone (a task doing nothing, 1 worker): "
          f"{overhead_noop * 1e3:.2f} ms = "
          f"{100 * overhead_noop / (best[kind, 'loop'] / n):.2f} % of a {kind} "
          f"{args.stop_time:g} s run")


if __name__ == "__main__":
    main()
