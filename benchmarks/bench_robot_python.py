"""The pythonfmu robot FMUs (generated Python, fmu_src/robot/codegen_python.py) against today's
hand-written pythonfmu five-bar pair, in one run.

Run: .venv/bin/python benchmarks/bench_robot_python.py [--steps N] [--repeats R] [--no-loop]

1. Per call through fmpy (the FMUs built into a temp dir): the plant's 1 ms step with the held
   inputs set and every output read (fmi2SetReal, fmi2DoStep, fmi2GetReal), and the
   controller's evaluation (the measurements set, every output read, fmi2DoStep), for today's
   FiveBarPlant / FiveBarController (`fivebar build`) and each shipped robot's
   `<Model>Plant` / `<Model>Controller` (`fivebar build --robot`); CPU time of this process,
   the best of 5 rounds, each the same steps from a reset (other processes' load only adds).
2. The 20 s closed loop through the master, whole processes: `fivebar run --no-log` against
   `fivebar run --robot R.xml --no-log` (FMUs from the per-user cache, filled by a first run
   that is not timed); the summary's "wall time" of the simulation and the process's CPU
   time, the minimum of R runs. Target: fivebar.xml within ~1.3x of today's pair.
Ratios are to today's pair measured in the same run.
"""

from __future__ import annotations

import argparse
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fmu_helpers import Instance  # noqa: E402

from fmu_src import build as python_build  # noqa: E402
from fmu_src.robot_build import build_robot_fmus  # noqa: E402

PROJECT = Path(__file__).resolve().parents[1]
ROBOTS = PROJECT / "fmu_src" / "robots"
FIVEBAR = PROJECT / ".venv" / "bin" / "fivebar"
H = 1e-3
LOOP_ROBOTS = ("fivebar.xml", "threerrr.xml")
ROBOTS_PER_CALL = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")


def cpu_per_call(fn, steps: int, rounds: int = 5, restart=None) -> float:
    """Microseconds of this process's CPU time per call: the best of `rounds` rounds, each
    after `restart()` (not timed) when given."""
    best = float("inf")
    for _ in range(rounds):
        if restart is not None:
            restart()
        t0 = time.process_time()
        for _ in range(steps):
            fn()
        best = min(best, (time.process_time() - t0) / steps)
    return best * 1e6


def outputs_of(inst: Instance) -> list[int]:
    return [v.valueReference for v in inst.md.modelVariables if v.causality == "output"]


def inputs_of(inst: Instance) -> list[str]:
    return [v.name for v in inst.md.modelVariables if v.causality == "input"]


def pair(plant_fmu: Path, controller_fmu: Path, steps: int) -> tuple[float, float]:
    """(plant step + outputs, controller evaluation) [us] through fmpy."""
    plant, ctrl = Instance(plant_fmu, "plant"), Instance(controller_fmu, "ctrl")
    plant.initialise()
    ctrl.initialise()
    p_out, c_out = outputs_of(plant), outputs_of(ctrl)
    # connected by name (today's controller's other inputs, a reference, keep their starts)
    measured = {n: plant.get(n)[0] for n in inputs_of(ctrl) if n in plant.vr}
    c_in = [ctrl.vr[n] for n in measured]
    c_values = list(measured.values())
    controls = ctrl.get(*inputs_of(plant))
    p_in = [plant.vr[n] for n in inputs_of(plant)]
    small = [0.5 * u for u in controls]  # held, and small: clear of the singularities

    def plant_step() -> None:
        plant.fmu.setReal(p_in, small)
        plant.step(H)
        plant.fmu.getReal(p_out)

    def controller_step() -> None:
        ctrl.fmu.setReal(c_in, c_values)
        ctrl.fmu.getReal(c_out)
        ctrl.step(H)

    def restart(inst: Instance) -> None:  # every round the same steps from the start
        inst.fmu.reset()
        inst.fmu.setupExperiment(startTime=0.0)
        inst.time = 0.0
        inst.initialise()

    rows = (cpu_per_call(plant_step, steps, restart=lambda: restart(plant)),
            cpu_per_call(controller_step, steps, restart=lambda: restart(ctrl)))
    plant.close()
    ctrl.close()
    return rows


def closed_loop(args: list[str], repeats: int) -> tuple[float, float]:
    """(simulation wall time [s] from the summary, process CPU time [s]), minima of runs."""
    subprocess.run([str(FIVEBAR), "run", *args, "--no-log"], check=True,
                   capture_output=True)  # fills the cache: not timed
    walls, cpus = [], []
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run([str(FIVEBAR), "run", *args, "--no-log"], check=True,
                             capture_output=True, text=True).stdout
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        walls.append(float(re.search(r"wall time\s+([0-9.]+) s", out).group(1)))
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return min(walls), min(cpus)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-loop", action="store_true", help="skip the closed loops")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_robot_python_") as tmp:
        out = Path(tmp)
        today = {k.kind: python_build.build_fmu(k, out / "today")
                 for k in (python_build.PLANT, python_build.CONTROLLER)}
        t0 = time.perf_counter()
        base = pair(today["plant"], today["controller"], args.steps)
        print(f"per call [us of CPU], {args.steps} calls, best of 5 "
              "(plant: 1 ms step + all outputs; controller: inputs, all outputs, doStep)")
        print(f"  {'today FiveBarPlant/Controller':32s} {base[0]:8.1f} {base[1]:8.1f}")
        for name in ROBOTS_PER_CALL:
            t1 = time.perf_counter()
            plant, ctrl = build_robot_fmus(ROBOTS / name, out / name)
            built = time.perf_counter() - t1
            p, c = pair(plant, ctrl, args.steps)
            print(f"  {name:32s} {p:8.1f} {c:8.1f}   ({p / base[0]:.2f}x, {c / base[1]:.2f}x;"
                  f" build of both {built:.1f} s)")
        print(f"  (section 1: {time.perf_counter() - t0:.0f} s)")
    if args.no_loop:
        return
    print(f"20 s closed loop at 1 ms, `fivebar run ... --no-log`, min of {args.repeats}: "
          "simulation wall time / process CPU time")
    wall0, cpu0 = closed_loop([], args.repeats)
    print(f"  {'today (no --robot)':32s} {wall0:7.2f} s {cpu0:7.2f} s")
    for name in LOOP_ROBOTS:
        wall, cpu = closed_loop(["--robot", str(ROBOTS / name)], args.repeats)
        print(f"  {name:32s} {wall:7.2f} s {cpu:7.2f} s   ({wall / wall0:.2f}x, "
              f"{cpu / cpu0:.2f}x)")


if __name__ == "__main__":
    main()
