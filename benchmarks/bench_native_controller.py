"""The native FiveBarController before/after a change, side by side in one run.

Run: .venv/bin/python benchmarks/bench_native_controller.py --before SRC
SRC: a checkout of the former sources (e.g. `git archive <commit> | tar -x -C SRC`), whose
`fivebar build --native` is run with SRC first on PYTHONPATH, next to this checkout's.
Prints, for both, the wall time of `fivebar build --native` (all three FMUs, best of
--builds, builds interleaved) and the controller evaluation (set 4 measurements, get 14
outputs, doStep): from C (benchmarks/c/time_fmu_steps.c, the FMU's own work, default
parameters) and through ctypes with the defaults and with m11 changed (the run-time
parameter path of a study's `--set controller.m11=...`); and the law alone
(fb_computed_torque) in a C loop, defaults and m11 changed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import zipfile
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


# the law alone (fb_computed_torque: passive angles, dynamics, PD) in a C loop, linked
# against one FMU's own sources; the measured angles vary every call
_LAW_LOOP = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "five_bar.h"
FbStatus fb_computed_torque(const FiveBarParams *p, const double kp[4], const double kv[4],
                            const double q[2], const double w[2], const double qd[2],
                            const double qd_dot[2], const double qd_ddot[2], int up,
                            double tau_max, double singularity_threshold, double out[10],
                            char *why);
int main(int argc, char **argv) {
    double values[FB_N_PARAMETERS] = {0.102, 0.18, 0.102, 0.18, 0.8, 1.2, 0.8, 1.2, 0.0027,
        0.0013, 0.0027, 0.0013, 0.05, 0.09, 0.05, 0.09, 0.0, 0.0, 0.0, 0.0, 0.0};
    values[4] = atof(argv[1]); /* m11 */
    FiveBarParams p;
    char why[1024];
    if (fb_make_parameters(&p, values, why)) return 3;
    const double kp[4] = {1.5, 0, 0, 1.5}, kv[4] = {2.5, 0, 0, 2.5};
    const double qd[2] = {2.77, 0.37}, qd_dot[2] = {0.1, -0.1}, qd_ddot[2] = {0.01, 0.02};
    double out[10], sink = 0.0, best = 1e300;
    long n = 200000;
    for (int r = 0; r < 5; r++) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (long k = 0; k < n; k++) {
            const double q[2] = {2.3 + 1e-7 * k, 1.1}, w[2] = {0.01, -0.02};
            if (fb_computed_torque(&p, kp, kv, q, w, qd, qd_dot, qd_ddot, 1, 0.0, 1e-3, out,
                                   why)) return 4;
            sink += out[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        double t = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n;
        if (t < best) best = t;
    }
    printf("%.6g %.17g\n", best, sink);
    return 0;
}
"""


def law_program(fmu: Path, work: Path) -> Path:
    """_LAW_LOOP compiled against the FMU's five_bar*.c, text_format.c and generated model,
    with the FMU's own flags."""
    from fmu_src.native.build import ROUNDING_FLAGS, find_compiler

    src = work / f"{fmu.parent.name}-law"
    src.mkdir()
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                (src / Path(name).name).write_bytes(z.read(name))
    (src / "law_loop.c").write_text(_LAW_LOOP)
    files = [p for p in src.glob("*.c") if p.name.startswith(("five_bar", "text_format"))]
    exe = src / "law_loop"
    subprocess.run([find_compiler(), *ROUNDING_FLAGS, f"-I{src}", "-o", str(exe),
                    str(src / "law_loop.c"), *map(str, files), "-lm"], check=True)
    return exe


def time_law(exe: Path, m11: float) -> float:
    out = subprocess.run([str(exe), repr(m11)], check=True, capture_output=True, text=True)
    return float(out.stdout.split()[0]) * 1e-9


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
        laws = {label: law_program(work / label / "FiveBarController.fmu", work)
                for label in sources}
        for _ in range(3):
            for label, exe in laws.items():
                keep(label, "law from C, defaults", time_law(exe, 0.8))
                keep(label, "law from C, m11 = 0.85", time_law(exe, 0.85))
    print(f"fivebar build --native (3 FMUs), best of {args.builds}: "
          + ", ".join(f"{k} {min(v):.2f} s" for k, v in builds.items()))
    print("controller evaluation (set 4 measurements, get 14 outputs, doStep) [us]:")
    for key in rows["after"]:
        b, a = rows["before"][key], rows["after"][key]
        print(f"  {key:>20}: before {b * 1e6:7.3f}  after {a * 1e6:7.3f}  ({a / b:.2f}x)")


if __name__ == "__main__":
    main()
