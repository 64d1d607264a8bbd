"""The native FiveBarController before/after a change, side by side in one run.

Run: .venv/bin/python benchmarks/bench_native_controller.py --before SRC
SRC: a checkout of the former sources (e.g. `git archive <commit> | tar -x -C SRC`), whose
`fivebar build --native` is run with SRC first on PYTHONPATH, next to this checkout's.
Prints, for both, the wall time of `fivebar build --native` (all three FMUs, best of
--builds, builds interleaved) and the controller evaluation (set 4 measurements, get 14
outputs, doStep): from C (benchmarks/c/time_fmu_steps.c, the FMU's own work, default
parameters) and through ctypes with the defaults and with m11 changed (the run-time
parameter path of a study's `--set controller.m11=...`).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_native import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    Raw,
    time_controller_fmu,
    time_from_c,
    timer_program,
)
from fmpy import read_model_description

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def build(source: Path, out: Path) -> float:
    """Wall time of `fivebar build --native --out out` run from `source`'s code."""
    env = {**os.environ, "PYTHONPATH": str(source)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from cosim.cli import main; "
                    "sys.exit(main(sys.argv[1:]))", "build", "--native", "--out", str(out)],
                   check=True, env=env, cwd=out.parent, capture_output=True)
    return time.perf_counter() - t0


def time_changed(raw: Raw, fmu: Path, name: str, value: float) -> float:
    """time_controller_fmu with one parameter set before initialisation."""
    s = raw.slave
    vr = {v.name: v.valueReference for v in read_model_description(str(fmu)).modelVariables}
    original = raw.start

    def start() -> None:
        s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setReal([vr[name]], [value])
        s.exitInitializationMode()

    raw.start = start
    try:
        return time_controller_fmu(raw)
    finally:
        raw.start = original


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True,
                        help="a checkout of the former sources")
    parser.add_argument("--builds", type=int, default=3)
    args = parser.parse_args()
    sources = {"before": args.before.resolve(), "after": ROOT}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        builds = {k: [] for k in sources}
        for _ in range(args.builds):
            for label, src in sources.items():
                out = work / label
                builds[label].append(build(src, out))
        exe = timer_program(work)
        rows: dict[str, dict[str, float]] = {k: {} for k in sources}

        def keep(label: str, key: str, seconds: float) -> None:
            rows[label][key] = min(rows[label].get(key, seconds), seconds)

        raws = {label: Raw(work / label / "FiveBarController.fmu", CONTROLLER_INPUTS,
                           CONTROLLER_OUTPUTS, work / f"{label}-ctl") for label in sources}
        for _ in range(3):  # interleaved: the machine's load hits both alike
            for label, raw in raws.items():
                fmu = work / label / "FiveBarController.fmu"
                keep(label, "ctypes, defaults", time_controller_fmu(raw))
                keep(label, "ctypes, m11 = 0.85", time_changed(raw, fmu, "m11", 0.85))
                keep(label, "from C, defaults", time_from_c(
                    exe, fmu, work / f"{label}-c", "get-then-step", CONTROLLER_INPUTS,
                    CONTROLLER_OUTPUTS))
        for raw in raws.values():
            raw.close()
    print(f"fivebar build --native (3 FMUs), best of {args.builds}: "
          + ", ".join(f"{k} {min(v):.2f} s" for k, v in builds.items()))
    print("controller evaluation (set 4 measurements, get 14 outputs, doStep) [us]:")
    for key in rows["after"]:
        b, a = rows["before"][key], rows["after"][key]
        print(f"  {key:>20}: before {b * 1e6:7.3f}  after {a * 1e6:7.3f}  ({a / b:.2f}x)")


if __name__ == "__main__":
    main()
