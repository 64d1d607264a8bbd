"""The MCAP log: protobuf (the default) against JSON, and ros2msg + CDR for the choice.

Run: .venv/bin/python benchmarks/bench_log.py [--repeats 5] [--stop-time 20]
     (or `make bench`)

In one run, on the values of a real run of the paper's scenario:
1. encode cost per message, a /plant message (20 doubles): JSON (%r template), protobuf (the
   batch encoder of cosim/observers/encodings.py), CDR (header + the row's bytes);
2. write cost per message: the mcap package's Writer.add_message against the Foxglove SDK's
   Channel.log (its native MCAP writer);
3. encode + write per message in the writer: the recorder on the instance topics, JSON
   (mcap writer) against protobuf (SDK), and the bytes per simulated second of each; the
   writer process's start-up;
4. the paper's 20 s run fully logged, with the native FMUs and with the pythonfmu FMUs,
   each against the same run without logging, interleaved: the run loop's wall time, x real
   time and what the log adds to it; the whole run (set-up, loop, finishing the file) and
   what the log adds to that; the writer process's CPU per step; and where the log's time
   goes (the master's copy into the batch, measured with a sink that discards the batches;
   the pipe and the other core; the wait for the writer at the start; finishing the file).
   The writer process is started before the scenario is loaded, as `fivebar run` does;
5. `fivebar run --native` end to end in a fresh process, logged and not.
The minimum of the repeats is the least disturbed figure (the machine is shared); the
median is shown too.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_cosim import WRITER_CPU, master_run
from mcap.writer import CompressionType, Writer

import cosim.observers.mcap_logger as mcap_logger
from cosim.observers.encodings import ProtoRows
from cosim.observers.recorder import McapRecorder
from cosim.pipeline.designed_fmus import ensure_fmus
from cosim.runlog import read_run
from cosim.runner import run, start_writer
from cosim.scenario import load_scenario, with_overrides
from fmu_src.build import build_fmus

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"

CDR_HEADER = b"\x00\x01\x00\x00"  # CDR, little endian: float64 fields need no padding after
BATCH = 100  # rows per batch, as the logger sends them (0.1 s at h = 1e-3)


def best_of(repeats: int, fn) -> float:
    return min(fn() for _ in range(repeats))


def rows_of(path: Path) -> tuple[np.ndarray, list[dict]]:
    """Every logged value of a run as a (points, width) array, and the recorder's topics."""
    log = read_run(path)
    columns, topics, offset = [], [], 0
    for name in ("/plant", "/controller"):
        topic = log.topics[name]
        columns += [topic.column(f) for f in topic.fields]
        topics.append({"topic": name, "instance": name[1:],
                       "schema_name": topic.schema_name.split(".")[-1], "offset": offset,
                       "fields": [{"name": f, "unit": topic.unit(f), "description": "",
                                   "causality": ""} for f in topic.fields]})
        offset += len(topic.fields)
    return np.column_stack(columns), topics


def encode_costs(rows: np.ndarray, width: int, repeats: int) -> dict[str, float]:
    """us per /plant-sized message (the first `width` values of each row)."""
    values = rows[:, :width]
    n = values.shape[0] - values.shape[0] % BATCH
    template = "{" + ",".join(f'"v{i}":%r' for i in range(width)) + "}"
    as_lists = values.tolist()

    def json_text() -> float:
        a = time.perf_counter()
        for row in as_lists[:n]:
            (template % tuple(row)).encode()
        return time.perf_counter() - a

    coder = ProtoRows(width, BATCH)

    def protobuf() -> float:
        a = time.perf_counter()
        for k0 in range(0, n, BATCH):
            blob, size = coder.encode(values[k0:k0 + BATCH]), coder.size
            for r in range(BATCH):
                blob[r * size:(r + 1) * size]
        return time.perf_counter() - a

    def cdr() -> float:
        a = time.perf_counter()
        for k0 in range(0, n, BATCH):
            raw, size = values[k0:k0 + BATCH].tobytes(), 8 * width
            for r in range(BATCH):
                CDR_HEADER + raw[r * size:(r + 1) * size]
        return time.perf_counter() - a

    return {name: best_of(repeats, fn) / n * 1e6 for name, fn in
            (("JSON", json_text), ("protobuf", protobuf), ("CDR", cdr))}


def write_costs(payload: bytes, n: int, repeats: int) -> dict[str, float]:
    """us per message handed to each writer (lz4 chunks, closed every 250 messages)."""
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    def mcap_writer() -> float:
        with tempfile.TemporaryDirectory() as tmp, open(Path(tmp) / "m.mcap", "wb") as f:
            w = Writer(f, chunk_size=64 * 2**20, compression=CompressionType.LZ4)
            w.start()
            channel = w.register_channel("/x", "protobuf", w.register_schema(
                "x", "protobuf", b""))
            a = time.perf_counter()
            for k in range(n):
                w.add_message(channel, k, payload, k, k)
                if k % 250 == 0:
                    w.flush()
            elapsed = time.perf_counter() - a
            w.finish()
        return elapsed

    def sdk_writer() -> float:
        with tempfile.TemporaryDirectory() as tmp:
            context = foxglove.Context()
            w = foxglove.open_mcap(Path(tmp) / "s.mcap", context=context,
                                   writer_options=MCAPWriteOptions(
                                       compression=MCAPCompression.Lz4, chunk_size=64 * 2**20))
            channel = foxglove.Channel("/x", schema=foxglove.Schema(
                name="x", encoding="protobuf", data=b""), message_encoding="protobuf",
                context=context).base
            a = time.perf_counter()
            for k in range(n):
                channel.log(payload, k, None)
                if k % 250 == 0:
                    w.flush()
            elapsed = time.perf_counter() - a
            w.close()
        return elapsed

    return {"mcap Writer.add_message": best_of(repeats, mcap_writer) / n * 1e6,
            "Foxglove SDK Channel.log": best_of(repeats, sdk_writer) / n * 1e6}


def recorder_costs(rows: np.ndarray, topics: list[dict], step: float,
                   repeats: int) -> dict[str, dict[str, float]]:
    """The recorder on the instance topics (everything the writer does but /scene)."""
    count = rows.shape[0] - rows.shape[0] % BATCH
    flat = np.ascontiguousarray(rows[:count])
    messages = count * len(topics)
    out = {}
    for encoding in ("json", "protobuf"):
        elapsed, size = math.inf, 0
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "r.mcap"
                recorder = McapRecorder({
                    "path": str(path), "start_time": 0.0, "step": step,
                    "steps": count - 1, "topics": topics, "encoding": encoding,
                    "batch_steps": BATCH})
                a = time.perf_counter()
                for k0 in range(0, count, BATCH):
                    recorder.rows(k0, BATCH, memoryview(flat[k0:k0 + BATCH]).cast("B").cast("d"))
                elapsed = min(elapsed, time.perf_counter() - a)
                recorder.finish({"status": "ok"})
                size = path.stat().st_size
        out[encoding] = {"us per message": elapsed / messages * 1e6,
                         "us per step": elapsed / count * 1e6,
                         "kB per simulated second": size / (count * step) / 1e3}
    return out


def scene_costs(rows: np.ndarray, repeats: int) -> dict[str, float]:
    """us per /scene message (the paper's geometry, a 6.5 s trace at 25 Hz: 162 points)."""
    from cosim.scene import FiveBarScene, Geometry

    geometry = Geometry(l11=0.1, l12=0.15, l21=0.1, l22=0.15, base_distance=0.1,
                        center_x=0.0, center_y=0.19, radius=0.01)
    angles = rows[::40, :4].tolist()
    out = {}
    for encoding in ("json", "protobuf"):
        def draw(encoding: str = encoding) -> float:
            scene = FiveBarScene(geometry, trace_points=163, encoding=encoding)
            for th in angles[:163]:  # fill the trace first: the cost of a full one
                scene.update(0, *th)
            a = time.perf_counter()
            for i, th in enumerate(angles):
                scene.update(i, *th, (0.0, 0.19))
            return time.perf_counter() - a
        out[encoding] = best_of(repeats, draw) / len(angles) * 1e6
    return out


class DiscardingSink:
    """A sink that drops the batches: what the log costs the master alone."""

    def start(self, setup: dict) -> None:
        pass

    def rows(self, k0: int, count: int, data: memoryview) -> None:
        pass

    def log(self, *line) -> None:
        pass

    def finish(self, summary: dict) -> None:
        pass


def one_run(scenario, case: str, out: Path) -> dict[str, float]:
    """One run of `scenario`: case in (no log, master only, protobuf, protobuf inline, json).
    The writer process is started before the run is set up, as `fivebar run` starts it."""
    timings: dict[str, float] = {}
    writer = None
    if case in ("protobuf", "json"):
        writer = start_writer(out)
        time.sleep(0.2)  # `fivebar run` loads the scenario meanwhile (0.1-0.3 s)
    original = mcap_logger.InlineSink
    if case == "master only":
        mcap_logger.InlineSink = DiscardingSink
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    finish = mcap_logger.McapLogger.simulation_finished

    def timed_finish(logger, execution, error) -> None:
        a = time.perf_counter()
        finish(logger, execution, error)
        timings["finish"] = time.perf_counter() - a

    mcap_logger.McapLogger.simulation_finished = timed_finish
    try:
        a = time.perf_counter()
        outcome = run(scenario, None if case == "no log" else out, progress=False,
                      background_log=writer is not None if case != "no log" else None,
                      log_encoding="json" if case == "json" else "protobuf", writer=writer)
        timings["whole"] = time.perf_counter() - a
    finally:
        mcap_logger.InlineSink = original
        mcap_logger.McapLogger.simulation_finished = finish
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if outcome.result.error is not None:
        raise SystemExit(f"benchmark run failed ({case}): {outcome.result.error}")
    timings["loop"] = outcome.result.wall_time
    if writer is not None:
        timings["ready wait"] = writer.ready_wait
        timings["writer cpu"] = (after.ru_utime + after.ru_stime - before.ru_utime
                                 - before.ru_stime)
    return timings


def full_runs(kind: str, stop: float, repeats: int, work: Path, fixed_cpu: float) -> None:
    """Section 4 for one kind of FMU: every case interleaved, `repeats` times. fixed_cpu:
    the writer's CPU for a 10-step protobuf run (start-up, set-up, finishing the file), the
    part of its CPU that does not grow with the run (section 3)."""
    step = 1e-3
    steps = round(stop / step)
    fmu_dir = ensure_fmus(lambda m: print(m, file=sys.stderr), native=(kind == "native"))
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), stop_time=stop)
    cases = ("no log", "master only", "protobuf", "protobuf inline", "json")
    got: dict[str, list[dict[str, float]]] = {c: [] for c in cases}
    sizes: dict[str, int] = {}
    one_run(scenario, "protobuf", work / "warm.mcap")  # page cache, FMU load paths
    for _ in range(repeats):
        for case in cases:
            out = work / f"{kind}-{case.replace(' ', '-')}.mcap"
            got[case].append(one_run(scenario, case, out))
            if case != "no log" and case != "master only":
                sizes[case] = out.stat().st_size

    def low(case: str, key: str) -> float:
        return min(t[key] for t in got[case])

    def mid(case: str, key: str) -> float:
        return statistics.median(t[key] for t in got[case])

    base_loop, base_whole = low("no log", "loop"), low("no log", "whole")
    print(f"4. the paper's run, {stop:g} s at h = 1e-3 ({steps} steps), {kind} FMUs, "
          f"{repeats} repeats interleaved; loop = the run loop, whole = set-up + loop + "
          "finishing the file (min, median):")
    for case in cases:
        lo, md = low(case, "loop"), mid(case, "loop")
        line = (f"  {case:15s} loop {lo:6.3f} s ({md:6.3f})  {stop / lo:6.1f}x real time"
                f"  {lo / steps * 1e6:6.2f} us/step")
        if case != "no log":
            line += f"  log adds {100 * (lo / base_loop - 1):+6.1f} % to the loop"
        whole = low(case, "whole")
        line += f"   whole {whole:6.3f} s"
        if case != "no log":
            line += f" ({1e3 * (whole - base_whole):+5.0f} ms)"
        print(line)
    print("  files: " + ", ".join(f"{c} {n / 1e6:.1f} MB" for c, n in sizes.items()))
    pb = "protobuf"
    cpu = low(pb, "writer cpu")
    print(f"  writer process (protobuf): {cpu:.3f} s of CPU in all = "
          f"{cpu / steps * 1e6:.1f} us/step; of it start-up, set-up and finish (a 10-step "
          f"run) {fixed_cpu:.3f} s, so "
          f"{max(0.0, cpu - fixed_cpu) / steps * 1e6:.1f} us/step for the rows (2 messages a "
          f"step, /scene at 25 Hz) = {max(0.0, cpu - fixed_cpu) / (2 * steps) * 1e6:.2f} "
          "us/message")
    copy = low("master only", "loop") - base_loop
    pipe = low(pb, "loop") - low("master only", "loop")
    print(f"  where the log's time goes (protobuf, writer process; minima): in the loop, "
          f"the master's copy into the batch {1e3 * copy:+.1f} ms "
          f"({copy / steps * 1e6:+.2f} us/step), the pipe and the other core busy "
          f"{1e3 * pipe:+.1f} ms; outside it, waiting for the writer to be ready "
          f"{1e3 * low(pb, 'ready wait'):.1f} ms (median {1e3 * mid(pb, 'ready wait'):.1f}), "
          f"finishing the file {1e3 * low(pb, 'finish'):.1f} ms "
          f"(median {1e3 * mid(pb, 'finish'):.1f})")


def command_runs(stop: float, repeats: int, work: Path) -> None:
    """Section 5: `fivebar run --native` as a user runs it, in a fresh process each time."""
    cases = {"--no-log": ["--no-log"], "logged (default)": ["--out", str(work / "cli.mcap")],
             "--inline-log": ["--out", str(work / "cli.mcap"), "--inline-log"]}
    walls: dict[str, list[float]] = {c: [] for c in cases}
    for _ in range(repeats):
        for case, extra in cases.items():
            a = time.perf_counter()
            subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--native", "--quiet",
                            "--stop-time", f"{stop:g}", *extra], check=True,
                           capture_output=True, cwd=work)
            walls[case].append(time.perf_counter() - a)
    base = min(walls["--no-log"])
    print(f"5. `fivebar run --native --stop-time {stop:g}` end to end in a fresh process "
          f"(interpreter start, imports, loading, the run, the file finished), {repeats} "
          "repeats interleaved (min, median):")
    for case, values in walls.items():
        lo = min(values)
        line = f"  {case:17s} {lo:6.3f} s ({statistics.median(values):6.3f})"
        if case != "--no-log":
            line += f"  {1e3 * (lo - base):+5.0f} ms ({100 * (lo / base - 1):+5.1f} %)"
        print(line)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stop-time", type=float, default=20.0)
    args = parser.parse_args()
    stop, repeats = args.stop_time, args.repeats
    step = 1e-3
    with tempfile.TemporaryDirectory(prefix="bench_log_") as tmp:
        work = Path(tmp)
        build_fmus(work)
        master_run(work, min(stop, 5.0), "inline", work / "values.mcap")
        rows, topics = rows_of(work / "values.mcap")
        width = len(topics[0]["fields"])

        print(f"1. encode, one /plant message ({width} doubles, a run's values) [us/message]:")
        enc = encode_costs(rows, width, repeats)
        for name, us in enc.items():
            print(f"  {name:9s} {us:6.2f}   ({enc['JSON'] / us:5.1f}x faster than JSON)")
        template = "{" + ",".join(f'"{f["name"]}":%r' for f in topics[0]["fields"]) + "}"
        sizes = {"JSON": len((template % tuple(rows[len(rows) // 2, :width])).encode()),
                 "protobuf": ProtoRows(width, 1).size, "CDR": len(CDR_HEADER) + 8 * width}
        print("  bytes per message: " + ", ".join(f"{k} {v}" for k, v in sizes.items()))

        payload = ProtoRows(width, 1).encode(rows[:1, :width])
        print("2. write, one message of that size [us/message]:")
        wr = write_costs(payload, 40_000, repeats)
        for name, us in wr.items():
            print(f"  {name:26s} {us:6.2f}")
        ratio = wr["mcap Writer.add_message"] / wr["Foxglove SDK Channel.log"]
        print(f"  ratio: the SDK writes {ratio:.1f}x faster")

        print("3. encode + write in the writer (the recorder, instance topics, lz4):")
        rec = recorder_costs(rows, topics, step, repeats)
        for encoding, c in rec.items():
            print(f"  {encoding:9s} {c['us per message']:6.2f} us/message  "
                  f"{c['us per step']:6.2f} us/step  "
                  f"{c['kB per simulated second']:7.1f} kB per simulated second")
        js, pb = rec["json"], rec["protobuf"]
        print(f"  ratio JSON / protobuf: {js['us per message'] / pb['us per message']:.1f}x the "
              f"time, {js['kB per simulated second'] / pb['kB per simulated second']:.2f}x the "
              "bytes")

        sc = scene_costs(rows, repeats)
        print("  /scene (25 Hz, 162-point trace): " + ", ".join(
            f"{k} {v:.0f} us/message = {v * 25 * step:.1f} us/step" for k, v in sc.items()))
        fixed_cpu: dict[str, float] = {}
        for encoding in ("json", "protobuf"):
            before = len(WRITER_CPU)
            for _ in range(repeats):
                master_run(work, 0.01, "process", work / "startup.mcap", encoding=encoding)
            fixed_cpu[encoding] = min(WRITER_CPU[before:])
            print(f"  writer process start-up, set-up and finish ({encoding}, a 10-step run, "
                  f"min of {repeats}): {fixed_cpu[encoding]:.2f} s of CPU")

        for kind in ("native", "pythonfmu"):
            full_runs(kind, stop, repeats, work, fixed_cpu["protobuf"])
        command_runs(stop, repeats, work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
