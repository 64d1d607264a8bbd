"""The co-simulation master end to end: the paper's scenario, 20 s at h = 1e-3.

Run: .venv/bin/python benchmarks/bench_cosim.py [--repeats 3] [--stop-time 20]
     (or `make bench`)

In one run, interleaved (the machine is shared; the minimum of the repeats is the least
disturbed figure, the median is shown too):
- FMI + full MCAP logging, writer process (the default of `fivebar run`);
- FMI + full MCAP logging, written in the master's process (--inline-log);
- FMI without logging (only the connected variables are read), and with every output read;
- the same closed loop in-process without FMI (the model's functions), with every plant
  output evaluated (the work the FMUs' getters do) and without;
then the ratios, `fivebar run` end to end in a fresh process, where the time of a step goes
(per FMI call), and the logging costs: JSON encoding, the mcap writer, chunk compression and
chunk size (how much a killed writer can lose).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from cosim.execution import Execution
from cosim.observers.mcap_logger import BATCH_SECONDS, CHUNK_SECONDS, PIPE_BYTES, McapLogger
from cosim.observers.recorder import McapRecorder
from cosim.reference_loop import closed_loop
from cosim.runlog import read_run
from cosim.scenario import load_scenario, with_overrides
from cosim.system import build_system, open_archives
from fmu_src.build import build_fmus

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"


WRITER_CPU: list[float] = []  # CPU seconds of each writer process (children's rusage)


def master_run(fmu_dir: Path, stop: float, log: str | None, out: Path,
               observe_all: bool = True, encoding: str = "protobuf") -> float:
    """Loop wall time [s] of one run: log in (None, 'process', 'inline'), in `encoding`."""
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), stop_time=stop)
    plan = build_system(scenario, open_archives(scenario), observe_all=observe_all)
    observers = [] if log is None else [McapLogger(out, background=(log == "process"),
                                                   encoding=encoding)]
    execution = Execution(scenario, plan, observers, log_printer=None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = execution.run()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if log == "process":
        WRITER_CPU.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    if result.error is not None:
        raise SystemExit(f"benchmark run failed: {result.error}")
    return result.wall_time


def loop_run(stop: float, outputs: bool) -> float:
    started = time.perf_counter()
    closed_loop(stop, 1e-3, outputs=outputs, record=False)
    return time.perf_counter() - started


def profile_step(fmu_dir: Path, steps: int = 3000) -> dict[str, float]:
    """Microseconds per step in each FMI call of the planned sequence (full observation)."""
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), stop_time=steps * 1e-3)
    plan = build_system(scenario, open_archives(scenario), observe_all=True)
    execution = Execution(scenario, plan, [], log_printer=None)
    execution.initialize()
    alg = execution.algorithm
    spent: dict[str, float] = {}
    clock = time.perf_counter
    for k in range(steps):
        t = k * 1e-3
        for op, (is_get, fn, comp, vrs, n, view, copies, _, _) in zip(
                plan.operations, alg._calls, strict=True):
            a = clock()
            for dst, j, src, i in copies:
                dst[j] = src[i]
            fn(comp, vrs, n, view)
            key = f"{'get' if is_get else 'set'} {op.instance} ({len(op.names)} values)"
            spent[key] = spent.get(key, 0.0) + clock() - a
        for fn, comp, t_arg, slave in alg._steppers:
            a = clock()
            t_arg.value = t
            fn(comp, t_arg, alg._h, alg._true)
            key = f"doStep {slave.name}"
            spent[key] = spent.get(key, 0.0) + clock() - a
    for slave in execution.slaves.values():
        slave.close()
    return {k: v / steps * 1e6 for k, v in spent.items()}


def logging_costs(row: list[float], widths: tuple[int, int]) -> dict[str, float]:
    """Per message: JSON encodings of a plant-sized message, mcap add_message; per step: the
    whole recorder for each compression."""
    names = [f"variable_{i}" for i in range(widths[0])]
    values = row[: widths[0]]
    template = "{" + ",".join(f'"{n}":%r' for n in names) + "}"
    n = 20000
    out: dict[str, float] = {}
    a = time.perf_counter()
    for _ in range(n):
        (template % tuple(values)).encode()
    out[f"JSON, %r template ({widths[0]} floats) [us/message]"] = (
        time.perf_counter() - a) / n * 1e6
    a = time.perf_counter()
    for _ in range(n):
        json.dumps(dict(zip(names, values, strict=True))).encode()
    out[f"JSON, json.dumps dict ({widths[0]} floats) [us/message]"] = (
        time.perf_counter() - a) / n * 1e6
    payload = (template % tuple(values)).encode()
    w = Writer(io.BytesIO(), chunk_size=64 * 2**20, compression=CompressionType.NONE)
    w.start()
    channel = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
    a = time.perf_counter()
    for k in range(n):
        w.add_message(channel, k, payload, k, k)
    out["mcap Writer.add_message [us/message]"] = (time.perf_counter() - a) / n * 1e6
    return out


def recorder_costs(log_path: Path, steps: int = 5000) -> dict[str, dict[str, float]]:
    """The recorder (everything the writer process does) on the values of a real run."""
    log = read_run(log_path)
    plant, controller = log.topics["/plant"], log.topics["/controller"]
    fields = [(plant, plant.fields), (controller, controller.fields)]
    rows = []
    for k in range(min(steps, plant.count)):
        rows += [float(plant.rows[k][f]) for f in fields[0][1]]
        rows += [float(controller.rows[k][f]) for f in fields[1][1]]
    count = min(steps, plant.count)
    setup_topics, offset = [], 0
    for topic, names in fields:
        setup_topics.append({"topic": topic.name, "instance": topic.name[1:],
                             # the model identifier ("fivebar.X" in a protobuf log)
                             "schema_name": topic.schema_name.split(".")[-1], "offset": offset,
                             "fields": [{"name": f, "unit": topic.unit(f), "description": "",
                                         "causality": ""} for f in names]})
        offset += len(names)
    run_meta = log.metadata["fivebar.run"]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for compression in ("lz4", "zstd", "none"):
            path = Path(tmp) / f"{compression}.mcap"
            recorder = McapRecorder({
                "path": str(path), "start_time": 0.0, "step": float(run_meta["step"]),
                "steps": 3 * count - 1, "topics": setup_topics, "compression": compression,
                "chunk_seconds": CHUNK_SECONDS})
            width = offset
            elapsed = math.inf
            for again in range(3):  # the same rows again, later in time: keep the best
                a = time.perf_counter()
                for k0 in range(0, count, 100):
                    c = min(100, count - k0)
                    recorder.rows(again * count + k0, c, rows[k0 * width:(k0 + c) * width])
                elapsed = min(elapsed, time.perf_counter() - a)
            recorder.finish({})
            written = read_run(path)
            results[compression] = {
                "us per step": elapsed / count * 1e6,
                "bytes per simulated second": path.stat().st_size / (3 * count * 1e-3),
                "chunks": written.chunks,
            }
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--stop-time", type=float, default=20.0)
    args = parser.parse_args()
    stop, repeats = args.stop_time, args.repeats
    with tempfile.TemporaryDirectory(prefix="bench_cosim_") as tmp:
        work = Path(tmp)
        build_fmus(work)
        cases = {
            "FMI + MCAP logging (writer process)": lambda: master_run(
                work, stop, "process", work / "p.mcap"),
            "FMI + MCAP logging (inline)": lambda: master_run(work, stop, "inline",
                                                               work / "i.mcap"),
            "FMI, no logging (connected variables)": lambda: master_run(
                work, stop, None, work / "n.mcap", observe_all=False),
            "FMI, no logging (every output read)": lambda: master_run(work, stop, None,
                                                                       work / "n.mcap"),
            "in-process loop, every output evaluated": lambda: loop_run(stop, True),
            "in-process loop, minimal": lambda: loop_run(stop, False),
        }
        times: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(repeats):
            for name, case in cases.items():
                times[name].append(case())
        best = {k: min(v) for k, v in times.items()}
        print(f"paper scenario, {stop:g} s at h = 1e-3 ({round(stop / 1e-3)} steps), "
              f"{repeats} repeats (min / median):")
        for name, values in times.items():
            b = min(values)
            print(f"  {name:42s} {b:6.3f} s / {statistics.median(values):6.3f} s   "
                  f"{b / stop * 1e6 / 1e3:6.1f} us/step   {stop / b:5.1f}x real time")
        floor = best["in-process loop, every output evaluated"]
        print("ratios to the in-process loop (every output evaluated):")
        for name in list(cases)[:4]:
            print(f"  {name:42s} {best[name] / floor:5.2f}")
        minimal = best["in-process loop, minimal"]
        print(f"  (to the minimal in-process loop: logging "
              f"{best['FMI + MCAP logging (writer process)'] / minimal:.2f})")

        cli = [sys.executable, "-m", "cosim.cli", "run", str(SCENARIO), "--fmu-dir", str(work),
               "--stop-time", repr(stop), "--out", str(work / "cli.mcap"), "--quiet"]
        walls = []
        for _ in range(repeats):
            a = time.perf_counter()
            subprocess.run(cli, check=True)
            walls.append(time.perf_counter() - a)
        print(f"`fivebar run` end to end in a fresh process (start-up, loading, writer "
              f"finished): {min(walls):.3f} s (median {statistics.median(walls):.3f} s), "
              f"{stop / min(walls):.1f}x real time")

        print("where a step goes (FMI calls, full observation) [us/step]:")
        breakdown = profile_step(work)
        for key, us in breakdown.items():
            print(f"  {key:34s} {us:6.1f}")
        print(f"  {'total FMI calls':34s} {sum(breakdown.values()):6.1f}")

        log = read_run(work / "p.mcap")
        plant = log.topics["/plant"]
        row = [float(plant.rows[len(plant.rows) // 2][f]) for f in plant.fields]
        widths = (len(plant.fields), len(log.topics["/controller"].fields))
        print("logging costs (measured here):")
        for key, value in logging_costs(row + row, widths).items():
            print(f"  {key:58s} {value:6.2f}")
        steps = round(stop / 1e-3)
        print(f"  the writer process, whole run (incl. /scene at 25 Hz, start-up): "
              f"{min(WRITER_CPU):.2f} s of CPU = {min(WRITER_CPU) / steps * 1e6:.1f} us per "
              "step, on the other core")
        print("  the recorder alone (instance topics), per compression:")
        costs = recorder_costs(work / "p.mcap")
        for compression, c in costs.items():
            print(f"    {compression:5s} {c['us per step']:6.1f} us/step, "
                  f"{c['bytes per simulated second'] / 1e3:7.1f} kB per simulated second")
        uncompressed = costs["none"]["bytes per simulated second"]
        chosen = costs["lz4"]["bytes per simulated second"]
        row_bytes = 8 * sum(widths)
        pipe_seconds = PIPE_BYTES / row_bytes * 1e-3
        print(f"  chunks close every {CHUNK_SECONDS:g} s of simulation (and at least every 1 s "
              f"of wall time): {CHUNK_SECONDS * uncompressed / 1e3:.0f} kB on disk without "
              f"compression, {CHUNK_SECONDS * chosen / 1e3:.0f} kB with lz4 (the default).")
        print(f"  a killed master loses nothing (the writer finishes the file); if the writer "
              f"dies too, it loses the open chunk (< {CHUNK_SECONDS:g} s), the pipe "
              f"({PIPE_BYTES // 1024} KiB = {pipe_seconds:.2f} s of rows) and the master's "
              f"batch ({BATCH_SECONDS:g} s): at most "
              f"{CHUNK_SECONDS + pipe_seconds + BATCH_SECONDS:.2f} s of simulation.")
        print(f"  full log file: {(work / 'p.mcap').stat().st_size / 1e6:.1f} MB for {stop:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
