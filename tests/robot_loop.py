"""A plain fmpy closed loop of a robot's `<Model>Plant` and `<Model>Controller` FMUs, in the
master's order (cosim/algorithm.py): at each communication point the plant's outputs go to the
controller's inputs of the same name, the controller's outputs are read and go to the plant's
inputs of the same name (the contract of issue 17: the scenario connects by name), then both
step with the input held over the step. Every output of both FMUs is recorded at every point,
so a test can hold two back-ends to each other or a figure to the master's summary without
the master itself in the loop.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


class _Slave:
    def __init__(self, fmu: Path, workdir: Path) -> None:
        md = read_model_description(str(fmu))
        unzipped = extract(str(fmu), unzipdir=tempfile.mkdtemp(prefix=fmu.stem, dir=workdir))
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=fmu.stem)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]


def run_loop(plant_fmu: Path, controller_fmu: Path, workdir: Path, stop_time: float,
             step: float = 1e-3, controller_start: dict[str, float] | None = None,
             plant_start: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """Every output of both FMUs (by its name; the two FMUs share no output name) at t = 0,
    step, ..., stop_time, and "time". `controller_start` sets controller parameters (e.g.
    "Kp[1,1]") before initialisation, `plant_start` the plant's (e.g. a perturbed
    "platform.mass"); without them the FMUs run their own start values, as an importer that
    sets nothing does. An FMU error raises (fmpy checks every status)."""
    plant, ctrl = _Slave(Path(plant_fmu), workdir), _Slave(Path(controller_fmu), workdir)
    for s in (plant, ctrl):
        s.slave.instantiate()
        s.slave.setupExperiment(startTime=0.0)
    for s, start in ((ctrl, controller_start), (plant, plant_start)):
        if start:
            s.slave.setReal([s.vr[n] for n in start], [float(v) for v in start.values()])
    for s in (plant, ctrl):
        s.slave.enterInitializationMode()
        s.slave.exitInitializationMode()
    p_out = [plant.vr[n] for n in plant.outputs]
    c_out = [ctrl.vr[n] for n in ctrl.outputs]
    # the connections by name, as indices into the recorded output rows
    to_ctrl = [plant.outputs.index(n) for n in ctrl.inputs]
    to_plant = [ctrl.outputs.index(n) for n in plant.inputs]
    c_in = [ctrl.vr[n] for n in ctrl.inputs]
    p_in = [plant.vr[n] for n in plant.inputs]
    n = round(stop_time / step)
    py, cy = np.empty((n + 1, len(p_out))), np.empty((n + 1, len(c_out)))
    try:
        for k in range(n + 1):
            py[k] = plant.slave.getReal(p_out)
            ctrl.slave.setReal(c_in, [float(py[k, i]) for i in to_ctrl])
            cy[k] = ctrl.slave.getReal(c_out)
            if k == n:
                break
            plant.slave.setReal(p_in, [float(cy[k, i]) for i in to_plant])
            t = k * step
            for s in (plant, ctrl):
                s.slave.doStep(currentCommunicationPoint=t, communicationStepSize=step)
    finally:
        for s in (plant, ctrl):
            s.slave.terminate()
            s.slave.freeInstance()
    out = {"time": np.arange(n + 1) * step}
    out.update({name: py[:, i] for i, name in enumerate(plant.outputs)})
    out.update({name: cy[:, i] for i, name in enumerate(ctrl.outputs)})
    return out
