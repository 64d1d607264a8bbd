"""Native (C) FMUs vs pythonfmu FMUs vs the in-process Python model, per step, in one run.

Run: .venv/bin/python benchmarks/bench_native.py   (or `make bench`)
- plant step with all 18 outputs read; controller evaluation (set 4 measurements, get 14
  outputs, doStep): the in-process model, each FMU through raw ctypes calls, and the native
  FMU timed from C (benchmarks/c/time_fmu_steps.c: the FMU's own work, no Python);
- the paper's 20 s closed loop (h = 1e-3) through the fmpy master (cosim.Execution) without
  logging, for both back-ends, and where the master's time per step goes.
Targets (issue 9): native plant step incl. outputs <= 3 us of model work; closed loop >= 200x
real time through the master.
"""

from __future__ import annotations

import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

from bench_fmus import STOP, H, N, time_plant_direct, torque
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from cosim import algorithm
from cosim.execution import Execution
from cosim.scenario import load_scenario
from cosim.system import build_system, open_archives
from fmu_src.build import build_fmus
from fmu_src.model.control import Gains, computed_torque
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active
from fmu_src.model.simulation import OUTPUT_NAMES
from fmu_src.native.build import build_native_fmus, find_compiler, fmi_headers_dir

HERE = Path(__file__).resolve().parent
SCENARIO = HERE.parent / "cosim" / "scenarios" / "paper.toml"
CONTROLLER_INPUTS = ("theta11", "theta21", "omega11", "omega21")
CONTROLLER_OUTPUTS = ("tau1", "tau2", "theta11_ref", "theta21_ref", "omega11_ref",
                      "omega21_ref", "error1", "error2", "error_rate1", "error_rate2", "u1",
                      "u2", "x_ref", "y_ref")


def best_of(runs: int, measure) -> float:
    return min(measure() for _ in range(runs))


class Raw:
    """One FMU instance driven through fmpy's raw fmi2* functions (no per-call wrapping)."""

    def __init__(self, fmu: Path, inputs, outputs, unzip: Path) -> None:
        md = read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(unzip)),
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName="bench")
        self.slave.instantiate()
        self.vr_in = (ctypes.c_uint * len(inputs))(*(vr[n] for n in inputs))
        self.vr_out = (ctypes.c_uint * len(outputs))(*(vr[n] for n in outputs))
        self.u = (ctypes.c_double * len(inputs))()
        self.y = (ctypes.c_double * len(outputs))()

    def start(self) -> None:
        s = self.slave
        s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def time_plant_python() -> float:
    return time_plant_direct() / N


def time_plant_fmu(raw: Raw, steps: int = N) -> float:
    raw.start()
    s, c = raw.slave, raw.slave.component
    n_out = len(raw.vr_out)
    t0 = time.perf_counter()
    for k in range(steps):
        raw.u[0], raw.u[1] = torque(k)
        s.fmi2SetReal(c, raw.vr_in, 2, raw.u)
        s.fmi2DoStep(c, k * H, H, 1)
        s.fmi2GetReal(c, raw.vr_out, n_out, raw.y)
    return (time.perf_counter() - t0) / steps


def time_controller_python() -> float:
    p, ref, gains = FiveBarParameters(), CircleReference(), Gains()
    t0 = time.perf_counter()
    for k in range(N):
        qd, qd_dot, qd_ddot = desired_active(p, ref, k * H)
        computed_torque(p, gains, (2.3 + 1e-6 * k, 1.1), (0.0, 0.0), qd, qd_dot, qd_ddot)
        ref.point(k * H)
    return (time.perf_counter() - t0) / N


def time_controller_fmu(raw: Raw, steps: int = N) -> float:
    raw.start()
    s, c = raw.slave, raw.slave.component
    n_out = len(raw.vr_out)
    t0 = time.perf_counter()
    for k in range(steps):
        raw.u[0], raw.u[1], raw.u[2], raw.u[3] = 2.3 + 1e-6 * k, 1.1, 0.0, 0.0
        s.fmi2SetReal(c, raw.vr_in, 4, raw.u)
        s.fmi2GetReal(c, raw.vr_out, n_out, raw.y)
        s.fmi2DoStep(c, k * H, H, 1)
    return (time.perf_counter() - t0) / steps


def time_ctypes_call(raw: Raw, calls: int = 200_000) -> float:
    """One call as the master makes it (cosim.algorithm.raw: a prototype without argtypes,
    ctypes arguments) into the native FMU, doing no work (fmi2GetReal of no variable)."""
    get = algorithm.raw(raw.slave.dll.fmi2GetReal)
    c, n = ctypes.c_void_p(raw.slave.component), ctypes.c_size_t(0)
    vr, y = raw.vr_out, raw.y
    t0 = time.perf_counter()
    for _ in range(calls):
        get(c, vr, n, y)
    return (time.perf_counter() - t0) / calls


def time_python_loop(steps: int = N) -> float:
    """The master's loop with every FMI call replaced by a no-op Python call of the same
    shape: what the interpreter alone costs per step."""
    def nothing(*args) -> int:
        return 0
    component, h, true = ctypes.c_void_p(0), ctypes.c_double(H), ctypes.c_int(1)
    t_arg = ctypes.c_double(0.0)
    calls = [(nothing, component, None, None, None, (), None) for _ in range(4)]
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * H
        for _ in range(2):
            t_arg.value = t
            if nothing(component, t_arg, h, true):
                raise RuntimeError
        for fn, comp, vrs, n, view, copies, _ in calls:
            for dst, j, src, i in copies:
                dst[j] = src[i]
            if fn(comp, vrs, n, view):
                raise RuntimeError
    return (time.perf_counter() - t0) / steps


def timer_program(work: Path) -> Path:
    exe = work / "time_fmu_steps"
    subprocess.run([find_compiler(), "-O2", "-Wall", f"-I{fmi_headers_dir()}", "-o", str(exe),
                    str(HERE / "c" / "time_fmu_steps.c"), "-ldl", "-lm"], check=True)
    return exe


def time_from_c(exe: Path, fmu: Path, unzip: Path, order: str, inputs, outputs) -> float:
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    extract(str(fmu), str(unzip))
    lib = unzip / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    result = subprocess.run(
        [str(exe), str(lib), md.guid, (unzip / "resources").as_uri(), order, str(N), str(H),
         str(len(inputs)), *(str(vr[n]) for n in inputs), *(str(vr[n]) for n in outputs)],
        capture_output=True, text=True, check=True)
    return float(result.stdout.split()[0]) * 1e-6


def closed_loop(fmu_dir: Path) -> tuple[float, int]:
    """(wall time, steps) of the 20 s paper loop through the master with no observer."""
    scenario = load_scenario(SCENARIO, fmu_dir=fmu_dir)
    walls = []
    for _ in range(5):
        plan = build_system(scenario, open_archives(scenario), observe_all=False)
        result = Execution(scenario, plan, [], log_printer=None).run()
        assert result.error is None, result.error
        walls.append(result.wall_time)
    return min(walls), scenario.steps


def main() -> None:
    if find_compiler() is None:
        raise SystemExit("bench_native: no C compiler found; the native FMUs cannot be built")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        python_dir, native_dir = work / "python", work / "native"
        build_fmus(python_dir)
        build_native_fmus(native_dir)
        exe = timer_program(work)
        plant, ctrl = {}, {}
        plant["in-process Python model"] = time_plant_python()
        ctrl["in-process Python model"] = time_controller_python()
        for label, folder in (("pythonfmu FMU (ctypes)", python_dir),
                              ("native FMU (ctypes)", native_dir)):
            raw = Raw(folder / "FiveBarPlant.fmu", ("tau1", "tau2"), OUTPUT_NAMES,
                      work / f"{label[:6]}-plant")
            plant[label] = best_of(3, lambda r=raw: time_plant_fmu(r))
            if "native" in label:
                call = time_ctypes_call(raw)
            raw.close()
            raw = Raw(folder / "FiveBarController.fmu", CONTROLLER_INPUTS, CONTROLLER_OUTPUTS,
                      work / f"{label[:6]}-ctl")
            ctrl[label] = best_of(3, lambda r=raw: time_controller_fmu(r))
            raw.close()
        plant["native FMU (from C)"] = time_from_c(
            exe, native_dir / "FiveBarPlant.fmu", work / "c-plant", "step-then-get",
            ("tau1", "tau2"), OUTPUT_NAMES)
        ctrl["native FMU (from C)"] = time_from_c(
            exe, native_dir / "FiveBarController.fmu", work / "c-ctl", "get-then-step",
            CONTROLLER_INPUTS, CONTROLLER_OUTPUTS)
        python_loop = time_python_loop()
        loops = {label: closed_loop(folder) for label, folder in
                 (("pythonfmu FMUs", python_dir), ("native FMUs", native_dir))}

    def table(title: str, rows: dict[str, float], native_key: str) -> None:
        print(title)
        for label, seconds in rows.items():
            print(f"  {label:>26}: {seconds * 1e6:8.2f} us/step   "
                  f"{seconds / rows[native_key]:7.1f}x the native FMU from C")

    table(f"plant step (set 2 torques, doStep h = {H:g} s, get all {len(OUTPUT_NAMES)} "
          "outputs), paper start, small varying torque:", plant, "native FMU (from C)")
    table("controller evaluation (set 4 measurements, get 14 outputs, doStep):", ctrl,
          "native FMU (from C)")
    print(f"closed loop: the paper's {STOP:g} s at h = {H:g} s through the fmpy master "
          "(cosim.Execution, no observer, no log), best of 5:")
    for label, (wall, steps) in loops.items():
        print(f"  {label:>26}: {wall:7.3f} s wall  {wall / steps * 1e6:7.2f} us/step  "
              f"{STOP / wall:7.1f}x real time")
    wall, steps = loops["native FMUs"]
    per_step = wall / steps
    fmu_work = plant["native FMU (from C)"] + ctrl["native FMU (from C)"]
    calls = 6  # per step: 2 doStep + get plant, set controller, get controller, set plant
    master = per_step - fmu_work
    print(f"where the {per_step * 1e6:.2f} us per step go with the native FMUs:")
    print(f"  the FMUs' work (plant + controller, timed from C)  {fmu_work * 1e6:6.2f} us")
    print(f"  the master                                         {master * 1e6:6.2f} us, of which")
    print(f"    its Python loop (do_step, transfer; no-op calls) {python_loop * 1e6:6.2f} us")
    print(f"    {calls} ctypes crossings into C                      "
          f"{(master - python_loop) * 1e6:6.2f} us ({(master - python_loop) / calls * 1e6:.2f} "
          f"us each; one empty fmi2GetReal measured alone: {call * 1e6:.2f} us)")
    print(f"targets: native plant step incl. outputs {plant['native FMU (from C)'] * 1e6:.2f} us "
          f"(<= 3 us); closed loop {STOP / wall:.0f}x real time (>= 200x)")


if __name__ == "__main__":
    main()
