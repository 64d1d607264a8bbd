"""`fivebar sweep` on Dask: runs per second of the shipped study, shortened, on 1 and 2 local
workers, against the same runs in a plain loop in one process; the scheduling overhead.

Run: .venv/bin/python benchmarks/bench_sweep.py [--samples 16] [--stop-time 2] [--repeats 2]
     (or `make bench`)

The study is cosim/studies/mass_mismatch.toml (six masses and inertias ±20 % around the
controller's model) with its designed gains only, `--samples` samples of `--stop-time` s.
Each cluster is started before the clock starts (its start-up is shown apart) and runs the
study once to warm up (the worker's child process starts and loads the FMUs once per worker)
before the timed repeats. The overhead per task is measured twice: the sweep on one worker
against the loop (the same runs, so what is left is Dask, the child's pipe, the results
file), and Dask alone (a task that does nothing).
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT))

from cosim.cache import ensure_fmus  # noqa: E402
from cosim.runner import run  # noqa: E402
from cosim.scenario import with_overrides  # noqa: E402
from cosim.study import load_study, parse_study  # noqa: E402
from cosim.sweep import ResultsFile, execute, make_plan  # noqa: E402

STUDY = PROJECT / "cosim" / "studies" / "mass_mismatch.toml"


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


def sweep(plan, address: str, out: Path) -> float:
    out.unlink(missing_ok=True)
    results = ResultsFile(out, plan.study.names)
    started = time.perf_counter()
    done, failed = execute(plan, results, scheduler=address, progress=False,
                           say=lambda m: None)
    elapsed = time.perf_counter() - started
    if failed or done != len(plan.tasks):
        raise SystemExit(f"benchmark sweep: {failed} of {done} runs failed")
    return elapsed


def noop(x: int) -> int:
    return x


def dask_overhead(client, n: int = 400) -> float:
    """Seconds per task of a task that does nothing, one worker busy."""
    started = time.perf_counter()
    futures = [client.submit(noop, i, pure=False) for i in range(n)]
    client.gather(futures)
    return (time.perf_counter() - started) / n


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--stop-time", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    fmu_dir = ensure_fmus(lambda m: print(m, file=sys.stderr))
    plan = shortened(args.samples, args.stop_time, fmu_dir)
    n = len(plan.tasks)
    print(f"study: {STUDY.name}, {n} runs of {args.stop_time:g} s (designed gains); load "
          f"average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (other "
          "processes' load takes cores from the workers)")
    times: dict[str, list[float]] = {"loop": [], "1 worker": [], "2 workers": []}
    start_up = {}
    overhead_noop = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.parquet"
        loop(replace(plan, tasks=plan.tasks[:2]))  # warm: imports, first FMU load
        clusters = {}
        for workers in (1, 2):
            started = time.perf_counter()
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
            start_up[workers] = time.perf_counter() - started
            clusters[workers] = cluster
            sweep(plan, cluster.scheduler_address, out)  # warm-up: children, FMUs loaded
        try:
            for _ in range(args.repeats):  # interleaved: the machine is shared
                times["loop"].append(loop(plan))
                times["1 worker"].append(sweep(plan, clusters[1].scheduler_address, out))
                times["2 workers"].append(sweep(plan, clusters[2].scheduler_address, out))
            with Client(clusters[1].scheduler_address) as client:
                dask_overhead(client, 50)
                overhead_noop = dask_overhead(client)
        finally:
            for cluster in clusters.values():
                cluster.close()
    best = {k: min(v) for k, v in times.items()}
    print(f"{'configuration':<24}{'wall [s]':>10}{'runs/s':>9}{'s/run':>8}   (median wall)")
    for name, t in best.items():
        print(f"{name:<24}{t:>10.2f}{n / t:>9.2f}{t / n:>8.3f}   "
              f"({statistics.median(times[name]):.2f})")
    speedup = best["1 worker"] / best["2 workers"]
    run_time = best["loop"] / n
    per_task = (best["1 worker"] - best["loop"]) / n
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(f"cluster start-up: 1 worker {start_up[1]:.2f} s, 2 workers {start_up[2]:.2f} s")
    print(f"2 workers / 1 worker: {speedup:.2f}x (target >= 1.8x); 2 workers / loop: "
          f"{best['loop'] / best['2 workers']:.2f}x")
    print(f"overhead per task, sweep on 1 worker - loop: {per_task * 1e3:.1f} ms = "
          f"{100 * per_task / run_time:.1f} % of a {args.stop_time:g} s run "
          f"({run_time:.3f} s in the loop; target < 5 %)")
    print(f"overhead per task, Dask alone (a task doing nothing, 1 worker): "
          f"{overhead_noop * 1e3:.2f} ms = {100 * overhead_noop / run_time:.2f} % of that run")


if __name__ == "__main__":
    main()
