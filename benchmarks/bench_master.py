"""The master at the speed of its FMUs (issue 19): the compiled stepping core side by side with
a plain C loop over the same FMUs, with ecos, and with the master's own Python loop.

Run: .venv/bin/python benchmarks/bench_master.py [--repeats 5]   (or `make bench`)

All in one run, interleaved, minimum of the repeats (median in brackets); the machine is
shared, so read the ratios, which are taken within one run:
1. the stepping loop, paper scenario 20 s at 1 ms, native pair, the plan of `fivebar run
   --native --no-log`: a plain C loop (benchmarks/c/closed_loop.c, built here, the master's
   plan: every doStep, then the gets and sets in order; its final values must equal the
   master's, bit for bit), the compiled core, the Python loop, ecos (`ecospy`, on the same
   FMUs exported as SSP; needs libtbb.so.12);
2. whole processes: `fivebar run --native --no-log`, a Python process that imports ecospy and
   runs the same system, `fivebar --help`;
3. the log: the native run fully logged (protobuf, writer process; until the file is
   finished: the loop and the logger's end) against unlogged, and the
   pythonfmu pair fully logged against the in-process Python loop
   (`cosim.reference_loop.closed_loop(20, 1e-3, outputs=True)`).
Targets: loop <= 1.5x the C loop and faster than ecos; the whole run no slower than the
ecos process; the logged native run at least half the speed of the unlogged one; the
logged pythonfmu run <= 1.5x the in-process loop.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cosim.execution import Execution
from cosim.observers.mcap_logger import McapLogger
from cosim.observers.summary import SummaryObserver
from cosim.pipeline.designed_fmus import ensure_fmus
from cosim.reference_loop import closed_loop
from cosim.runner import prepare
from cosim.scenario import load_scenario
from fmu_src.native.build import find_compiler, fmi_headers_dir

HERE = Path(__file__).resolve().parent
SCENARIO = HERE.parent / "cosim" / "scenarios" / "paper.toml"
FIVEBAR = str(Path(sys.executable).with_name("fivebar"))


def fmt(values: list[float]) -> str:
    return f"{min(values):.4f} s ({statistics.median(values):.4f})"


# ------------------------------------------------------------------------------ the C loop
def build_c_loop(out: Path) -> Path:
    exe = out / "closed_loop"
    subprocess.run([find_compiler(), "-std=c99", "-O2", f"-I{fmi_headers_dir()}",
                    "-o", str(exe), str(HERE / "c" / "closed_loop.c"), "-ldl"], check=True)
    return exe


def write_plan(scenario, plan, execution: Execution, path: Path) -> list[int]:
    """The master's plan as closed_loop.c reads it; returns the buffer positions the
    operations write (the values both loops must agree on)."""
    from fmpy import extract, platform, sharedLibraryExtension

    alg = execution.algorithm
    names = list(plan.instances)
    lines = [f"instances {len(names)}"]
    for name in names:
        inst = plan.instances[name]
        unzipped = Path(extract(str(inst.archive.path), str(path.parent / name)))
        binary = (unzipped / "binaries" / platform
                  / f"{inst.archive.model_identifier}{sharedLibraryExtension}")
        lines.append(f"{binary} {inst.archive.guid} {(unzipped / 'resources').as_uri()} "
                     f"{name}")
    params = [(names.index(n), inst.variable(p).valueReference, float(v))
              for n, inst in plan.instances.items() for p, v in inst.parameters.items()
              if inst.variable(p).type == "Real"]
    lines.append(f"params {len(params)}")
    lines += [f"{i} {vr} {v!r}" for i, vr, v in params]
    lines.append(f"run {scenario.start_time!r} {scenario.steps} {scenario.step!r}")
    lines.append(f"width {len(alg.buffer)} ops {len(plan.operations)}")
    written = []
    for op in plan.operations:
        inst = plan.instances[op.instance]
        off = alg.offsets[op.instance] + alg.index[op.instance][op.names[0]]
        vrs = " ".join(str(inst.variable(n).valueReference) for n in op.names)
        written += range(off, off + len(op.names))
        if hasattr(op, "sources"):
            copies = " ".join(f"{off + j} {alg.offsets[s] + alg.index[s][o]}"
                              for j, (s, o) in enumerate(op.sources))
            lines.append(f"s {names.index(op.instance)} {len(op.names)} {off} {vrs} "
                         f"{len(op.sources)} {copies}")
        else:
            lines.append(f"g {names.index(op.instance)} {len(op.names)} {off} {vrs}")
    path.write_text("\n".join(lines) + "\n")
    return written


def c_loop(exe: Path, plan_file: Path) -> tuple[float, list[float]]:
    out = subprocess.run([str(exe), str(plan_file)], capture_output=True, text=True,
                         check=True).stdout.split()
    return float(out[0]), [float(x) for x in out[1:]]


# ------------------------------------------------------------------------------ the master
class FinishTimed(McapLogger):
    """The logger, timing its end (the last rows sent, the writer's flush, close and
    rename): a logged run is done when its file is, so that time counts as the run's."""

    finish_seconds = 0.0

    def simulation_finished(self, execution, error) -> None:
        started = time.perf_counter()
        super().simulation_finished(execution, error)
        self.finish_seconds = time.perf_counter() - started


def master(fmu_dir: Path, stepping: str, log: Path | None = None, keep: bool = False):
    """(seconds of the loop, with a log until its file is finished; the final buffer)."""
    scenario = load_scenario(SCENARIO, fmu_dir=fmu_dir)
    plan, spec = prepare(scenario, log=log is not None)
    summary = SummaryObserver(spec)
    logger = (FinishTimed(log, summary_source=lambda: summary.result) if log is not None
              else None)
    observers = [summary] + ([logger] if logger is not None else [])
    execution = Execution(scenario, plan, observers, log_printer=None, stepping=stepping)
    if keep:  # for the plan file: the extracted FMUs, loaded and initialised
        execution.initialize()
        return scenario, plan, execution
    result = execution.run()
    if result.error is not None:
        raise SystemExit(f"benchmark run failed: {result.error}")
    assert execution.compiled == (stepping == "auto"), "the compiled core did not load"
    finish = logger.finish_seconds if logger is not None else 0.0
    return result.wall_time + finish, list(execution.algorithm.buffer)


# ------------------------------------------------------------------------------ ecos
ECOS_RUN = """
import sys, time
import ecospy
sim = ecospy.EcosSimulation(ssp_path=sys.argv[1], step_size=1e-3)
sim.init(parameter_set="paper")
t = time.perf_counter()
sim.step(20000)
print(time.perf_counter() - t)
sim.terminate()
"""


def ecos_available() -> str | None:
    probe = subprocess.run([sys.executable, "-c", "import ecospy"], capture_output=True,
                           text=True)
    if probe.returncode == 0:
        return None
    return (probe.stderr.strip().splitlines() or ["?"])[-1]


def ecos_process(ssp: Path) -> tuple[float, float]:
    """(seconds in its 20 000 steps, whole process seconds)."""
    started = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", ECOS_RUN, str(ssp)], capture_output=True,
                         text=True, check=True, env=PROCESS_ENV)
    return float(out.stdout.split()[-1]), time.perf_counter() - started


# The processes run as a user's do: with the bytecode cache. PYTHONDONTWRITEBYTECODE (set
# in some sandboxes) makes every process compile this package's modules from source, 35-40
# ms of `fivebar run` that ecospy, compiled when pip installed it, never pays.
PROCESS_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def process(*args: str, cwd: Path) -> float:
    started = time.perf_counter()
    subprocess.run([FIVEBAR, *args], cwd=cwd, capture_output=True, check=True,
                   env=PROCESS_ENV)
    return time.perf_counter() - started


# ------------------------------------------------------------------------------ start pieces
# Each in a fresh process (what `fivebar run` pays once), min of the repeats: the FMUs'
# check and description with the validation already recorded for their content, against a
# fresh cache (fmpy's XSD and model validation); the FMU cache's key from its stamp, against
# hashing every source (and importing the FMU build to list them).
START_PIECES = {
    "open, validated before": """
import sys, time
from pathlib import Path
import fmpy.model_description, lxml.etree, fmpy.validation
from cosim.fmu import FmuArchive
t = time.perf_counter()
for name in ("FiveBarPlant.fmu", "FiveBarController.fmu"):
    FmuArchive.open(Path(sys.argv[1]) / name)
print(time.perf_counter() - t)
""",
    "key from the stamp": """
import time
t = time.perf_counter()
from cosim.cache import cache_key
cache_key(native=True)
print(time.perf_counter() - t)
""",
    "key, every source hashed": """
import time
t = time.perf_counter()
from cosim import cache
cache.stamped_digests = lambda name, inputs, compute, context="": compute()
cache.cache_key(native=True)
print(time.perf_counter() - t)
""",
}


def start_piece(code: str, *args: str, env: dict[str, str] | None = None) -> float:
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         check=True, env=env or PROCESS_ENV)
    return float(out.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    native = ensure_fmus(native=True, say=lambda s: print(s, file=sys.stderr))
    python_fmus = ensure_fmus(say=lambda s: print(s, file=sys.stderr))
    with tempfile.TemporaryDirectory(prefix="bench_master_") as tmp:
        tmp = Path(tmp)
        exe = build_c_loop(tmp)
        scenario, plan, execution = master(native, "auto", keep=True)
        written = write_plan(scenario, plan, execution, tmp / "plan.txt")
        c_seconds, c_final = c_loop(exe, tmp / "plan.txt")
        for slave in execution.slaves.values():
            slave.close()
        _, core_final = master(native, "auto")
        same = all(c_final[i] == core_final[i] for i in written)
        print(f"C loop and master end in the same state, bit for bit: {same}")
        ecos_missing = ecos_available()
        ssp = None
        if ecos_missing is None:
            from cosim.ssp_export import export_ssp

            ssp = export_ssp(load_scenario(SCENARIO, fmu_dir=native), tmp / "paper.ssp")
        else:
            print(f"ecos not measured: {ecos_missing} (pip install ecospy; apt-get install "
                  "libtbb12)")

        t: dict[str, list[float]] = {k: [] for k in (
            "c", "core", "python", "ecos", "run", "ecos process", "help", "logged",
            "logged run", "pyfmu logged", "pyfmu loop")}
        process("run", "--native", "--no-log", "--quiet", cwd=tmp)  # the bytecode cache
        for _ in range(args.repeats):
            t["c"].append(c_loop(exe, tmp / "plan.txt")[0])
            t["core"].append(master(native, "auto")[0])
            t["python"].append(master(native, "python")[0])
            t["logged"].append(master(native, "auto", log=tmp / "run.mcap")[0])
            if ssp is not None:
                steps, whole = ecos_process(ssp)
                t["ecos"].append(steps)
                t["ecos process"].append(whole)
            t["run"].append(process("run", "--native", "--no-log", "--quiet", cwd=tmp))
            t["logged run"].append(process("run", "--native", "--quiet", "--out", "r.mcap",
                                           cwd=tmp))
            t["help"].append(process("--help", cwd=tmp))
        pieces: dict[str, list[float]] = {k: [] for k in (*START_PIECES, "open, fresh cache")}
        code = START_PIECES["open, validated before"]
        for i in range(args.repeats):
            start_piece(code, str(native))  # the validation recorded (if it was not)
            for name, piece in START_PIECES.items():
                pieces[name].append(start_piece(piece, str(native)))
            fresh = {**PROCESS_ENV, "FIVEBAR_CACHE_DIR": str(tmp / f"fresh-cache-{i}")}
            pieces["open, fresh cache"].append(start_piece(code, str(native), env=fresh))
        for _ in range(args.repeats):  # the min of as many as the others: one pair is 2.5 s
            t["pyfmu logged"].append(master(python_fmus, "auto", log=tmp / "py.mcap")[0])
            started = time.perf_counter()
            closed_loop(20.0, 1e-3, outputs=True, record=False)
            t["pyfmu loop"].append(time.perf_counter() - started)

    print("\n1. the stepping loop, paper 20 s at 1 ms, native pair (20 000 steps)")
    print(f"   plain C loop                 {fmt(t['c'])}")
    print(f"   master, compiled core        {fmt(t['core'])}")
    print(f"   master, Python loop          {fmt(t['python'])}")
    if t["ecos"]:
        print(f"   ecos (ecospy)                {fmt(t['ecos'])}")
    c, core = min(t["c"]), min(t["core"])
    print(f"   core / C loop = {core / c:.2f} (target <= 1.5); Python loop / core = "
          f"{min(t['python']) / core:.1f}")
    if t["ecos"]:
        print(f"   core / ecos = {core / min(t['ecos']):.2f} (target < 1)")
    print("\n2. whole processes")
    print(f"   fivebar run --native --no-log    {fmt(t['run'])}")
    if t["ecos process"]:
        print(f"   python: import ecospy, same run  {fmt(t['ecos process'])}")
        print(f"   fivebar / ecos process = {min(t['run']) / min(t['ecos process']):.2f} "
              "(target <= 1)")
    print(f"   fivebar --help                   {fmt(t['help'])}")
    print("\n3. the log")
    logged = min(t["logged"])
    print(f"   native, logged (protobuf, writer process; the loop and the file's end) "
          f"{fmt(t['logged'])}: speed {core / logged:.2f} of the unlogged (target >= 0.5)")
    print(f"   fivebar run --native (logged), whole process   {fmt(t['logged run'])}")
    ratio = min(t["pyfmu logged"]) / min(t["pyfmu loop"])
    print(f"   pythonfmu, logged loop {fmt(t['pyfmu logged'])}; in-process Python loop "
          f"{fmt(t['pyfmu loop'])}: ratio {ratio:.2f} (target <= 1.5)")
    print("\n4. pieces of the start, each in a fresh process")
    print(f"   both FMUs checked and described: {fmt(pieces['open, validated before'])} with "
          f"their validation recorded, {fmt(pieces['open, fresh cache'])} validating")
    print(f"   the FMU cache's key: {fmt(pieces['key from the stamp'])} from its stamp, "
          f"{fmt(pieces['key, every source hashed'])} hashing every source")
    print(f"\nload average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
