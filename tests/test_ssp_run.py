"""The exported paper system in three masters: ours from the .ssp (identical to the scenario
run), FMPy's simulate_ssp (as it is it hands the controller theta = 0 at its first step; with
its connections started from the SSP's start values it runs, one step of torque lag behind),
and ecos (the same parallel stepping, bit for bit the same as FMPy's)."""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np
import pytest
from test_cosim_master import PAPER_GAINS

from cosim.execution import Execution
from cosim.observers.memory import MemoryRecorder
from cosim.scenario import load_scenario, with_overrides
from cosim.ssp_export import export_ssp
from cosim.ssp_import import read_ssp
from cosim.system import build_system, open_archives

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STOP = 10.0
ANGLES = ["plant.theta11", "plant.theta21"]
RECORDED = ANGLES + ["controller.error1", "controller.error2", "controller.tau1"]


def run_ours(scenario) -> MemoryRecorder:
    plan = build_system(scenario, open_archives(scenario), observe_all=True)
    recorder = MemoryRecorder(RECORDED)
    result = Execution(scenario, plan, [recorder], log_printer=None).run()
    assert result.error is None, result.error
    return recorder


@pytest.fixture(scope="module")
def system(fmu_dir: Path, controller_fmu: Path, tmp_path_factory: pytest.TempPathFactory):
    """The paper scenario with the paper's LMI gains (not the FMU's built-in ones, so a master
    that drops the parameter sets shows), its .ssp, and our run of the scenario file."""
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), PAPER_GAINS, STOP)
    ssp = export_ssp(scenario, tmp_path_factory.mktemp("ssp") / "paper.ssp")
    return scenario, ssp, run_ours(scenario)


def angles(recorder: MemoryRecorder) -> np.ndarray:
    return np.array([recorder[name] for name in ANGLES])


@pytest.mark.slow
def test_our_master_runs_the_ssp_exactly_as_the_scenario(system, tmp_path: Path) -> None:
    """Round trip: export, read the .ssp back, run it: every recorded value identical."""
    scenario, ssp, reference = system
    again = run_ours(read_ssp(ssp, tmp_path))
    assert np.array_equal(again.t, reference.t)
    for name in RECORDED:
        assert np.array_equal(again[name], reference[name]), name
    assert abs(reference["controller.error2"][-1]) < 1e-4  # it tracks: a meaningful run


def fmpy_parameter_set(ssp: Path):
    """What an FMPy user passes: simulate_ssp applies no binding from the SSD, only a
    parameter set given to it, with names COMPONENT.VARIABLE (its set_parameters)."""
    from fmpy.ssp.ssd import ParameterSet, read_ssd, read_ssv

    merged = ParameterSet(name="paper")
    for component in read_ssd(str(ssp)).system.elements:
        for binding in component.parameterBindings:
            for p in read_ssv(str(ssp), resource=binding.source).parameters:
                p.name = f"{component.name}.{p.name}"
                merged.parameters.append(p)
    return merged


AS_IT_IS = """
import json, sys
import fmpy.ssp.simulation as simulation
from test_ssp_run import fmpy_parameter_set
ssp = sys.argv[1]
parameters = fmpy_parameter_set(ssp)
handed = []
step = simulation.do_step
def recording_step(component, time, step_size):
    handed.append((component.name, time, {c.name: c.value for c in component.connectors
                                           if c.kind == "input"}))
    step(component, time, step_size)
simulation.do_step = recording_step
try:
    simulation.simulate_ssp(ssp, stop_time=0.01, step_size=1e-3, parameter_set=parameters)
    error = None
except Exception as exc:
    error = str(exc)
print(json.dumps({"error": error, "last": handed[-1] if handed else None,
                  "theta11_start": {p.name: p.value for p in parameters.parameters}[
                      "controller.theta11"]}))
"""


def fmpy_as_it_is(ssp: Path, tmp_path: Path) -> dict:
    """FMPy's simulate_ssp for 10 steps in a process of its own (FMPy leaves a failed run's
    instances unfreed and their extracted files behind, here in tmp_path): its error and
    the inputs of the last component it stepped."""
    import json
    import os
    import subprocess

    env = dict(os.environ, TMPDIR=str(tmp_path),
               PYTHONPATH=os.pathsep.join([str(Path(__file__).parent),
                                           os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", AS_IT_IS, str(ssp)], capture_output=True,
                          text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_fmpy_as_it_is_hands_the_controller_zero_angles(system, tmp_path: Path) -> None:
    """FMPy 0.3.32 (the newest on PyPI) sets every connector to 0.0, reads no start value
    from the SSD (SSP 1.0 has none on connectors) and, before every doStep, overwrites each
    input with its connector: the start values it was given in the parameter set
    (controller.theta11 = 2.3) are replaced by 0 at the first step. The controller then
    refuses its first output: at theta = 0 the five-bar cannot close."""
    _, ssp, _ = system
    report = fmpy_as_it_is(ssp, tmp_path)
    assert float(report["theta11_start"]) == 2.3
    assert report["error"] == "fmi2GetReal failed with status 3 (error)."
    name, time, inputs = report["last"]
    assert (name, time) == ("controller", 0.0)
    assert inputs == {"theta11": 0.0, "theta21": 0.0, "omega11": 0.0, "omega21": 0.0}


def test_fmpy_cannot_set_string_parameters(fmu_dir: Path, controller_fmu: Path,
                                           tmp_path: Path) -> None:
    """FMPy's set_value knows Real, Integer, Enumeration and Boolean: a parameter set with
    an ssv:String (assembly_mode) stops simulate_ssp before the first step."""
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir),
                              ["controller.assembly_mode=up"], 0.01)
    ssp = export_ssp(scenario, tmp_path / "strings.ssp")
    report = fmpy_as_it_is(ssp, tmp_path)
    assert report["error"] == "Unsupported type: String"
    assert report["last"] is None


def fmpy_with_start_values(ssp: Path, monkeypatch) -> np.ndarray:
    """FMPy's own stepping, with each input connector started from the SSP's start value
    (what a master that initialises its connections from the SSD does): FMPy calls
    instantiate_fmu after zeroing the connectors, so the start value is put there."""
    import fmpy.ssp.simulation as simulation

    parameters = fmpy_parameter_set(ssp)
    starts = {p.name: float(p.value) for p in parameters.parameters}
    instantiate = simulation.instantiate_fmu

    def instantiate_and_start(component, *args, **kwargs):
        instantiate(component, *args, **kwargs)
        for connector in component.connectors:
            if connector.kind == "input":
                connector.value = starts[f"{component.name}.{connector.name}"]

    monkeypatch.setattr(simulation, "instantiate_fmu", instantiate_and_start)
    rows = simulation.simulate_ssp(str(ssp), stop_time=STOP, step_size=1e-3,
                                   parameter_set=parameters)
    # row k: the time t_k (summed: 9.999999999999897 at the end, so one row more than
    # 10 000 steps) and the values after the step, i.e. the outputs at t_{k+1}
    return np.array([rows[name] for name in ANGLES])[:, :round(STOP / 1e-3)]


def lag_effect(parallel: np.ndarray, reference: MemoryRecorder) -> tuple[float, float]:
    """(largest, final) |angle difference| from our sequential run over t_1 .. t_N."""
    diff = np.abs(parallel - angles(reference)[:, 1:])
    return float(diff.max()), float(diff[:, -1].max())


@pytest.mark.slow
def test_fmpy_runs_it_one_step_of_torque_lag_behind(system, monkeypatch) -> None:
    """FMPy steps all components, then transfers (Jacobi): the torque the plant gets on
    [t_k, t_k+1] was computed from the angles of t_k-1. Measured against our sequential
    master: at most 8.1e-4 rad apart over 10 s and 1.25e-4 rad at 10 s, where the tracking
    error itself is 3e-5 rad: about 1e-4 rad, not 1e-10."""
    _, ssp, reference = system
    largest, final = lag_effect(fmpy_with_start_values(ssp, monkeypatch), reference)
    assert 1e-4 < largest < 2e-3
    assert 3e-5 < final < 3e-4


def import_ecospy():
    """ecospy, or a skip saying why. Its library links libtbb.so.12, which the `tbb` wheel
    installs into the environment's lib directory (not on the loader's path): load it
    first."""
    tbb = Path(sys.prefix) / "lib" / "libtbb.so.12"
    if tbb.is_file():
        ctypes.CDLL(str(tbb), mode=ctypes.RTLD_GLOBAL)
    try:
        import ecospy
    except ImportError:
        pytest.skip("ecospy is not installed (pip install ecospy tbb; Linux x86_64 only)")
    except OSError as exc:
        pytest.skip(f"ecospy is installed but its library does not load: {exc}")
    return ecospy


@pytest.mark.slow
def test_ecos_runs_the_exported_file(system, monkeypatch) -> None:
    """ecos applies the component-level parameter sets of the name given to init (the
    scenario's) and steps in parallel as FMPy does: its trajectory is FMPy's, bit for bit,
    so it is one step of torque lag from ours too."""
    ecospy = import_ecospy()
    _, ssp, reference = system
    rows = []
    with ecospy.EcosSimulation(ssp_path=str(ssp), step_size=1e-3) as sim:
        sim.init(parameter_set="paper")
        assert sim.get_real("controller::theta11") == 2.3
        for _ in range(round(STOP / 1e-3)):
            sim.step(1)
            rows.append([sim.get_real(f"{n.replace('.', '::')}") for n in ANGLES])
    ecos = np.array(rows).T
    assert np.array_equal(ecos, fmpy_with_start_values(ssp, monkeypatch))
    largest, final = lag_effect(ecos, reference)
    assert 1e-4 < largest < 2e-3 and 3e-5 < final < 3e-4
