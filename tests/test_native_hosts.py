"""The native pair in two parallel-stepping (Jacobi) masters from PyPI, with no environment
set: libcosim (libcosimpy) and ecos (ecospy). Each skips, saying why, where it does not
install. Both step every slave, then transfer, so the torque lags one step: the plant at
10 s must be exactly where an fmpy-driven Jacobi loop puts it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fmu_helpers import Instance
from native_helpers import NAMES, native_dir  # noqa: F401  (fixture)

MEASURED = ["theta11", "theta21", "omega11", "omega21"]

LIBCOSIM = """
import sys
from fmpy import read_model_description
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
folder = sys.argv[1]
execution = CosimExecution.from_step_size(1_000_000)  # ns
index, vr = {}, {}
for name, fmu in (("plant", "FiveBarPlant.fmu"), ("controller", "FiveBarController.fmu")):
    index[name] = execution.add_local_slave(CosimLocalSlave(fmu_path=f"{folder}/{fmu}",
                                                            instance_name=name))
    vr[name] = {v.name: v.valueReference
                for v in read_model_description(f"{folder}/{fmu}").modelVariables}
for n in ("theta11", "theta21", "omega11", "omega21"):
    execution.connect_real_variables(index["plant"], vr["plant"][n], index["controller"],
                                     vr["controller"][n])
for n in ("tau1", "tau2"):
    execution.connect_real_variables(index["controller"], vr["controller"][n], index["plant"],
                                     vr["plant"][n])
observer = CosimObserver.create_last_value()
execution.add_observer(observer)
assert execution.simulate_until(10_000_000_000)
theta, closure = observer.last_real_values(index["plant"], [vr["plant"]["theta11"],
                                                            vr["plant"]["constraint_x"]])
print("RESULT", repr(theta), repr(closure))
"""

ECOS = """
import sys
from ecospy import EcosSimulation
from ecospy.EcosSimulationStructure import EcosSimulationStructure
folder = sys.argv[1]
structure = EcosSimulationStructure()
structure.add_model("plant", f"{folder}/FiveBarPlant.fmu")
structure.add_model("controller", f"{folder}/FiveBarController.fmu")
for n in ("theta11", "theta21", "omega11", "omega21"):
    structure.make_real_connection(f"plant::{n}", f"controller::{n}")
for n in ("tau1", "tau2"):
    structure.make_real_connection(f"controller::{n}", f"plant::{n}")
with EcosSimulation(structure=structure, step_size=1e-3) as sim:
    sim.init()
    sim.step(10_000)
    print("RESULT", repr(sim.get_real("plant::theta11")), repr(sim.get_real("plant::constraint_x")))
    sim.terminate()
"""


def jacobi_theta11_at_10_s(folder: Path) -> float:
    plant, controller = Instance(folder / NAMES[0], "plant"), Instance(folder / NAMES[1], "ctl")
    plant.initialise()
    controller.initialise()
    for k in range(10_000):
        t = k * 1e-3
        y = plant.get(*MEASURED)
        tau = controller.get("tau1", "tau2")  # computed from the previous exchange's inputs
        controller.set(**dict(zip(MEASURED, y, strict=True)))
        plant.set(tau1=tau[0], tau2=tau[1])
        for inst in (plant, controller):
            inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
    return plant.get("theta11")[0]


def run_host(module: str, script: str, folder: Path) -> tuple[float, float]:
    probe = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True,
                           text=True)
    if probe.returncode != 0:
        reason = (probe.stderr.strip().splitlines() or ["not importable"])[-1]
        pytest.skip(f"{module} is not usable here (pip install {module}; it needs its system "
                    f"libraries): {reason}")
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    result = subprocess.run([sys.executable, "-c", script, str(folder)], capture_output=True,
                            text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    line = next(x for x in result.stdout.splitlines() if x.startswith("RESULT"))
    theta, closure = map(float, line.split()[1:])
    return theta, closure


@pytest.mark.parametrize("module, script", [("libcosimpy", LIBCOSIM), ("ecospy", ECOS)],
                         ids=["libcosim", "ecos"])
def test_a_jacobi_master_from_pypi_runs_the_native_pair(native_dir: Path, module: str,  # noqa: F811
                                                        script: str) -> None:
    theta, closure = run_host(module, script, native_dir)
    # the hosts pass times as int64 ns (libcosim) or a running sum (ecos): the integrator's
    # internal steps then round differently, at the 1e-15 level
    assert theta == pytest.approx(jacobi_theta11_at_10_s(native_dir), rel=1e-12, abs=0)
    assert abs(closure) < 1e-12
