"""Native robot plant FMUs (issue 17) next to the native FiveBarPlant, in one run.

Run: .venv/bin/python benchmarks/bench_robot_fmus.py [--steps N] [--rounds R]
Per robot: the native `<Model>Plant` step with all outputs (fmi2SetReal of the held inputs,
fmi2DoStep of 1 ms, fmi2GetReal of every output), timed in a C loop over the FMU's binary
(no Python in it) and per call through fmpy/ctypes, side by side with the retired
hand-written native FiveBarPlant (plant_model.c, the baseline: benchmarks/handwritten_plant.py)
and with today's native FiveBarPlant (`fivebar build --native`: the generic plant of
fivebar.xml behind today's variables) under the same harness; and the build time of each
back-end's robot FMU and of `build_native_fmu(PLANT)`. Targets: the five-bar robot plant
<= 1.3x the hand-written plant; the 3-RRR plant step <= 5 us native; building the 3-RRR FMUs
< 30 s (both back-ends). Prints absolute times [us of CPU time per step] and ratios; build
times are wall time.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, platform, read_model_description, sharedLibraryExtension
from fmpy.fmi2 import FMU2Slave
from handwritten_plant import build_handwritten_plant

from fmu_src import build as python_build
from fmu_src.native import build as native_build
from fmu_src.native.robot_build import build_robot_native
from fmu_src.robot import interface, load_model

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
H = 1e-3
# held inputs that keep each robot clear of its singularities (as the tests)
HELD = {"fivebar.xml": (0.01, -0.02), "threerrr.xml": (0.002, -0.004, 0.006),
        "fivebar_vertical.xml": (-0.98, 0.80)}

# fmi2SetReal (held inputs), fmi2DoStep, fmi2GetReal (all outputs) in a loop; the best mean of
# 15 repetitions, each from a fresh initialisation (the best: other processes' load only adds,
# and on the shared machine 5 left the figures spread by 1.5x). CPU time of the process, not
# wall time: on a shared machine the wall clock also counts the time the loop waits for a core.
# usage: BINARY GUID URI STEPS H N_IN VR_IN... U... VR_OUT...
_HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fmi2Functions.h"
static void quiet(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                  fmi2String m, ...) { (void)e; (void)n; (void)s; (void)c; (void)m; }
#define LOAD(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)dlsym(lib, "fmi2" #name); \
    if (!name) return 3;
int main(int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    LOAD(Instantiate) LOAD(SetupExperiment) LOAD(EnterInitializationMode)
    LOAD(ExitInitializationMode) LOAD(SetReal) LOAD(GetReal) LOAD(DoStep) LOAD(Reset)
    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    size_t n_in = (size_t)atoi(argv[6]), n_out = (size_t)argc - 7 - 2 * n_in;
    fmi2ValueReference vr_in[16], vr_out[128];
    double u[16], out[128], best = INFINITY, checksum = 0.0;
    for (size_t i = 0; i < n_in; i++) {
        vr_in[i] = (fmi2ValueReference)atoi(argv[7 + i]);
        u[i] = atof(argv[7 + n_in + i]);
    }
    for (size_t i = 0; i < n_out; i++) vr_out[i] = (fmi2ValueReference)atoi(argv[7 + 2 * n_in + i]);
    fmi2CallbackFunctions cb = {quiet, calloc, free, NULL, NULL};
    fmi2Component c = Instantiate("timer", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False,
                                  fmi2False);
    if (!c) return 5;
    for (int repeat = 0; repeat < 15; repeat++) {
        Reset(c);
        SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        EnterInitializationMode(c);
        ExitInitializationMode(c);
        struct timespec a, b;
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &a);
        for (int k = 0; k < steps; k++) {
            if (SetReal(c, vr_in, n_in, u) > fmi2Warning) return 4;
            if (DoStep(c, k * h, h, fmi2True) > fmi2Warning) return 4;
            if (GetReal(c, vr_out, n_out, out) > fmi2Warning) return 4;
            checksum += out[0];
        }
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &b);
        double us = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / 1e3 / steps;
        if (us < best) best = us;
    }
    printf("%.6f %.17g\n", best, checksum);
    return 0;
}
"""


def harness(work: Path) -> Path:
    src, exe = work / "time_held_steps.c", work / "time_held_steps"
    src.write_text(_HARNESS)
    subprocess.run([*native_build.compiler_command(), "-O2", "-Wall",
                    f"-I{native_build.fmi_headers_dir()}", "-o", str(exe), str(src), "-ldl",
                    "-lm"], check=True)
    return exe


def _io(fmu: Path):
    md = read_model_description(str(fmu))
    inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    return md, inputs, outputs


def per_step_c(exe: Path, fmu: Path, u, steps: int) -> float:
    """[us] per held-input step with all outputs, from C."""
    md, inputs, outputs = _io(fmu)
    unzip = Path(tempfile.mkdtemp(prefix="bench_robot_"))
    extract(str(fmu), str(unzip))
    binary = f"{md.coSimulation.modelIdentifier}{sharedLibraryExtension}"
    lib = unzip / "binaries" / platform / binary
    result = subprocess.run(
        [str(exe), str(lib), md.guid, (unzip / "resources").as_uri(), str(steps), str(H),
         str(len(inputs)), *map(str, inputs), *map(repr, map(float, u)), *map(str, outputs)],
        capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{fmu.name}: the C loop failed (exit {result.returncode}): "
                           f"{result.stderr.strip()}")
    return float(result.stdout.split()[0])


def per_step_fmpy(fmu: Path, u, steps: int) -> float:
    """[us] per step through fmpy's FMU2Slave (setReal, doStep, getReal of all outputs)."""
    md, inputs, outputs = _io(fmu)
    unzip = extract(str(fmu), unzipdir=tempfile.mkdtemp(prefix="bench_robot_"))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    slave.instantiate()
    best = math.inf
    for _ in range(3):
        slave.reset()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        u_list = [float(v) for v in u]
        t0 = time.process_time()
        for k in range(steps):
            slave.setReal(inputs, u_list)
            slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            slave.getReal(outputs)
        best = min(best, (time.process_time() - t0) / steps * 1e6)
    slave.terminate()
    slave.freeInstance()
    return best


def python_robot_build():
    """The pythonfmu build of a robot FMU (fmu_src/robot_build.py), when present."""
    try:
        from fmu_src.robot_build import build_python_robot_fmu
    except ImportError:
        return None
    return build_python_robot_fmu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps per timed run (1 ms each)")
    ap.add_argument("--rounds", type=int, default=5,
                    help="rounds of the C loops, each plant once per round, interleaved")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_robot_fmus_"))
    exe = harness(work)
    t0 = time.perf_counter()
    handwritten = build_handwritten_plant(work / "handwritten")
    handwritten_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    today = native_build.build_native_fmu(python_build.PLANT, work / "today")
    today_build = time.perf_counter() - t0
    py_build = python_robot_build()
    plants = {"handwritten": (handwritten, HELD["fivebar.xml"], handwritten_build, math.nan, ""),
              "today": (today, HELD["fivebar.xml"], today_build, math.nan, "")}
    for name, u in HELD.items():
        model = load_model(ROBOTS / name)
        t0 = time.perf_counter()
        fmu = build_robot_native(ROBOTS / name, "plant", work / "native")
        native_time = time.perf_counter() - t0
        py_time = math.nan
        if py_build is not None:
            t0 = time.perf_counter()
            py_build(ROBOTS / name, "plant", work / "python")
            py_time = time.perf_counter() - t0
        plants[name] = (fmu, u, native_time, py_time, interface.model_identifier(model, "plant"))
    # the C loops interleaved, the best per plant: a load that comes and goes on the shared
    # machine then falls on every plant alike instead of on whichever ran at the time
    c_us = dict.fromkeys(plants, math.inf)
    for _ in range(args.rounds):
        for key, (fmu, u, *_rest) in plants.items():
            c_us[key] = min(c_us[key], per_step_c(exe, fmu, u, args.steps))
    py_us = {key: per_step_fmpy(fmu, u, args.steps) for key, (fmu, u, *_rest) in plants.items()}
    base = "handwritten"
    print(f"retired hand-written native FiveBarPlant (baseline): {c_us[base]:.2f} us/step from "
          f"C, {py_us[base]:.2f} us/step through fmpy (built in {handwritten_build:.1f} s)")
    print(f"{'plant':<30} {'C loop [us]':>11} {'fmpy [us]':>10} {'vs hand (C)':>12} "
          f"{'vs hand (fmpy)':>15} {'native build [s]':>17} {'pythonfmu build [s]':>20}")
    labels = {"today": "FiveBarPlant (fivebar.xml)"}
    for name in ("today", *HELD):
        _, _, native_time, py_time, identifier = plants[name]
        label = labels.get(name, f"{name} ({identifier})")
        print(f"{label:<30} {c_us[name]:>11.2f} {py_us[name]:>10.2f} "
              f"{c_us[name] / c_us[base]:>11.2f}x {py_us[name] / py_us[base]:>14.2f}x "
              f"{native_time:>17.1f} {py_time:>20.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
