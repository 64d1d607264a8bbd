"""Cost per communication step of the plant and the controller: direct vs through fmpy.

Run: .venv/bin/python benchmarks/bench_fmus.py   (or `make bench`)
Prints absolute times and the FMU/direct ratios measured in the same run.
"""

from __future__ import annotations

import ctypes
import math
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmu_src.build import CONTROLLER, PLANT, build_fmu
from fmu_src.model.control import Gains, computed_torque
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active
from fmu_src.model.simulation import OUTPUT_NAMES, FiveBarDAE

H, STOP = 1e-3, 20.0
N = round(STOP / H)


def torque(k: int) -> tuple[float, float]:
    t = k * H
    return 0.002 * math.sin(t), -0.002 * math.cos(t)


def load(fmu: Path, name: str) -> tuple[FMU2Slave, dict[str, int]]:
    md = read_model_description(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, {v.name: v.valueReference for v in md.modelVariables}


def time_plant_direct() -> float:
    """Seconds for N steps of the plant's Python model with every output evaluated (what
    the FMU's getters do), without FMI."""
    dae = FiveBarDAE(FiveBarParameters())
    dae.initialise(2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
    t0 = time.perf_counter()
    for k in range(N):
        dae.step(*torque(k), H)
        dae.outputs()
    return time.perf_counter() - t0


def bench_plant(fmu: Path) -> dict[str, float]:
    direct = time_plant_direct()

    slave, vr = load(fmu, "plant")
    outs = [vr[n] for n in OUTPUT_NAMES]
    t0 = time.perf_counter()
    for k in range(N):
        slave.setReal([vr["tau1"], vr["tau2"]], list(torque(k)))
        slave.doStep(k * H, H)
        slave.getReal(outs)
    wrapped = time.perf_counter() - t0
    slave.terminate()
    slave.freeInstance()

    slave, vr = load(fmu, "plant_raw")
    vr_in = (ctypes.c_uint * 2)(vr["tau1"], vr["tau2"])
    vr_out = (ctypes.c_uint * len(outs))(*outs)
    val_in, val_out = (ctypes.c_double * 2)(), (ctypes.c_double * len(outs))()
    t0 = time.perf_counter()
    for k in range(N):
        val_in[0], val_in[1] = torque(k)
        slave.fmi2SetReal(slave.component, vr_in, 2, val_in)
        slave.fmi2DoStep(slave.component, k * H, H, 1)
        slave.fmi2GetReal(slave.component, vr_out, len(outs), val_out)
    raw = time.perf_counter() - t0
    slave.terminate()
    slave.freeInstance()
    return {"direct": direct, "fmpy": wrapped, "fmpy_raw": raw}


def bench_controller(fmu: Path) -> dict[str, float]:
    p, ref, gains = FiveBarParameters(), CircleReference(), Gains()
    t0 = time.perf_counter()
    for k in range(N):
        qd, qd_dot, qd_ddot = desired_active(p, ref, k * H)
        computed_torque(p, gains, (2.3 + 1e-6 * k, 1.1), (0.0, 0.0), qd, qd_dot, qd_ddot)
    direct = time.perf_counter() - t0

    slave, vr = load(fmu, "controller")
    inputs = [vr[n] for n in ("theta11", "theta21", "omega11", "omega21")]
    outs = [vr[n] for n in ("tau1", "tau2", "theta11_ref", "theta21_ref", "omega11_ref",
                            "omega21_ref", "error1", "error2", "error_rate1", "error_rate2",
                            "u1", "u2", "x_ref", "y_ref")]
    vr_in, vr_out = (ctypes.c_uint * 4)(*inputs), (ctypes.c_uint * len(outs))(*outs)
    val_in, val_out = (ctypes.c_double * 4)(), (ctypes.c_double * len(outs))()
    t0 = time.perf_counter()
    for k in range(N):
        val_in[0], val_in[1], val_in[2], val_in[3] = 2.3 + 1e-6 * k, 1.1, 0.0, 0.0
        slave.fmi2SetReal(slave.component, vr_in, 4, val_in)
        slave.fmi2GetReal(slave.component, vr_out, len(outs), val_out)
        slave.fmi2DoStep(slave.component, k * H, H, 1)
    raw = time.perf_counter() - t0
    slave.terminate()
    slave.freeInstance()
    return {"direct": direct, "fmpy_raw": raw}


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        plant_fmu = build_fmu(PLANT, Path(tmp))
        controller_fmu = build_fmu(CONTROLLER, Path(tmp))
        plant = bench_plant(plant_fmu)
        ctrl = bench_controller(controller_fmu)
    us = 1e6 / N
    print(f"plant, {STOP:g} s at h = {H:g} s ({N} steps), torque held per step, all "
          f"{len(OUTPUT_NAMES)} outputs read every step:")
    for name, seconds in plant.items():
        print(f"  {name:>9}: {seconds:6.3f} s wall  {seconds * us:6.1f} us/step  "
              f"{STOP / seconds:5.1f}x real time  ratio to direct {seconds / plant['direct']:.2f}")
    print("controller: set 4 inputs, get 14 outputs, doStep (raw fmpy calls) vs direct:")
    for name, seconds in ctrl.items():
        print(f"  {name:>9}: {seconds * us:6.1f} us/call  "
              f"ratio to direct {seconds / ctrl['direct']:.2f}")


if __name__ == "__main__":
    main()
