"""FiveBarPlant.fmu under fmpy and under a non-Python C host: physics and FMI contract."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_helpers import (
    VALGRIND_ENV,
    Instance,
    invalid_accesses_in_fmu_binaries,
    valgrind_prefix,
)

from fmu_src.build import PLANT, SOURCE_DIR, build_fmu, host_environment
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE

STATE = ("theta11", "theta21", "theta12", "theta22", "omega11", "omega21", "omega12", "omega22")
RESIDUALS = ("constraint_x", "constraint_y", "constraint_vx", "constraint_vy")


def open_loop_torque(t: float) -> tuple[float, float]:
    """A small torque that keeps the mechanism clear of the branch point for 5 s."""
    return 0.002 * math.sin(t), -0.002 * math.cos(t)


def test_fmpy_validation_reports_no_problem(plant_fmu: Path) -> None:
    assert validate_fmu(str(plant_fmu)) == []


def test_model_description_is_complete_and_declares_no_feedthrough(plant_fmu: Path) -> None:
    md = read_model_description(str(plant_fmu))
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert {v.name for v in outputs} >= set(STATE + RESIDUALS) | {
        "x_E", "y_E", "lambda_x", "lambda_y", "kinetic_energy"}
    assert [u.variable for u in md.outputs] == outputs
    assert all(u.dependencies == [] for u in md.outputs)  # no direct feedthrough
    assert [u.variable for u in md.initialUnknowns] == outputs
    for v in md.modelVariables:
        assert v.unit, f"{v.name} has no unit"
        assert v.description, f"{v.name} has no description"
    names = {v.name: v for v in md.modelVariables}
    for name in ("l11", "l12", "l21", "l22", "m11", "Iz22", "r21", "base_distance",
                 "friction11", "theta11_start", "theta22_start", "tolerance"):
        assert names[name].causality == "parameter"
    assert names["tau1"].causality == "input" and names["tau1"].unit == "N.m"
    assert float(md.defaultExperiment.stopTime) == 20.0
    assert float(md.defaultExperiment.stepSize) == 1e-3
    assert names["theta12_start"].start == "0.7"


def test_outputs_hold_the_consistent_start_during_initialisation(plant_fmu: Path) -> None:
    plant = Instance(plant_fmu, "plant")
    plant.enter()
    plant.set(omega11_start=0.2, omega21_start=-0.1)
    in_init = plant.get(*STATE, *RESIDUALS)
    plant.exit()
    assert plant.get(*STATE, *RESIDUALS) == in_init
    th12, th22 = in_init[2], in_init[3]
    assert abs(th12 - 0.7) > 0.5  # the paper's guess is inconsistent and was moved
    assert math.sin(th22 - th12) > 0  # "up"
    assert max(map(abs, in_init[8:])) < 1e-15
    assert "assembly mode 'up'" in plant.messages() and "moved by" in plant.messages()
    plant.close()


@pytest.mark.slow
def test_free_motion_conserves_energy_and_holds_the_closure(plant_fmu: Path) -> None:
    """Zero torque and friction, nonzero start rates, 20 s at h = 1e-3."""
    plant = Instance(plant_fmu, "plant")
    plant.initialise(omega11_start=0.1, omega21_start=-0.1)
    energy0 = plant.get("kinetic_energy")[0]
    assert energy0 > 1e-5
    worst_drift = worst_phi = worst_vphi = 0.0
    for _ in range(20000):
        plant.set(tau1=0.0, tau2=0.0)
        plant.step(1e-3)
        energy, px, py, vx, vy = plant.get("kinetic_energy", *RESIDUALS)
        worst_drift = max(worst_drift, abs(energy / energy0 - 1.0))
        worst_phi = max(worst_phi, abs(px), abs(py))
        worst_vphi = max(worst_vphi, abs(vx), abs(vy))
    assert worst_drift <= 1e-9
    assert worst_phi <= 1e-12 and worst_vphi <= 1e-12
    plant.close()


def test_work_of_the_held_torque_equals_the_change_of_kinetic_energy(plant_fmu: Path) -> None:
    plant = Instance(plant_fmu, "plant")
    plant.initialise()
    h, work = 1e-3, 0.0
    q_prev = plant.get("theta11", "theta21")
    energy0 = plant.get("kinetic_energy")[0]
    for k in range(5000):
        tau = open_loop_torque(k * h)
        plant.set(tau1=tau[0], tau2=tau[1])
        plant.step(h)
        q = plant.get("theta11", "theta21")
        work += tau[0] * (q[0] - q_prev[0]) + tau[1] * (q[1] - q_prev[1])
        q_prev = q
    delta = plant.get("kinetic_energy")[0] - energy0
    assert delta > 1e-6
    assert abs(work - delta) <= 1e-9 * abs(delta)
    plant.close()


def run_open_loop(fmu: Path, h: float, hold: float, stop: float) -> dict[int, list[float]]:
    """States at every multiple of `hold`, keyed by the index of that multiple."""
    plant = Instance(fmu, f"plant_{h}")
    plant.initialise()
    out = {}
    per_hold = round(hold / h)
    for k in range(round(stop / h)):
        if k % per_hold == 0:
            out[k // per_hold] = plant.get(*STATE)
        tau = open_loop_torque((k // per_hold) * hold)  # identical piecewise-constant torque
        plant.set(tau1=tau[0], tau2=tau[1])
        plant.step(h)
    plant.close()
    return out


def test_result_does_not_depend_on_the_communication_step(plant_fmu: Path) -> None:
    fine = run_open_loop(plant_fmu, 1e-3, 1e-2, 5.0)
    coarse = run_open_loop(plant_fmu, 1e-2, 1e-2, 5.0)
    diff = max(max(abs(a - b) for a, b in zip(fine[k][:4], coarse[k][:4], strict=True))
               for k in coarse)
    moved = abs(fine[max(fine)][0] - fine[0][0])
    assert moved > 1e-3  # the mechanism really moved
    assert diff <= 1e-8


def test_fmu_runs_the_model_it_bundles(plant_fmu: Path) -> None:
    """The FMU gives the in-process model's answer (same code, same numbers)."""
    plant = Instance(plant_fmu, "plant")
    plant.initialise()
    dae = FiveBarDAE(FiveBarParameters())
    dae.initialise(2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
    for k in range(500):
        tau = open_loop_torque(k * 1e-3)
        plant.set(tau1=tau[0], tau2=tau[1])
        plant.step(1e-3)
        dae.step(*tau, 1e-3)
    direct = dae.outputs()
    assert plant.get(*STATE) == [direct[n] for n in STATE]
    plant.close()


def test_two_instances_are_independent_and_reset_restores_the_start(plant_fmu: Path) -> None:
    a, b = Instance(plant_fmu, "a"), Instance(plant_fmu, "b")
    a.initialise()
    b.initialise(theta11_start=2.5)
    start_a = a.get(*STATE)
    for _ in range(200):
        a.set(tau1=0.002, tau2=-0.001)
        b.set(tau1=-0.002, tau2=0.0)
        a.step(1e-3)
        b.step(1e-3)
    assert a.get("theta11")[0] != pytest.approx(b.get("theta11")[0], abs=1e-3)
    solo = Instance(plant_fmu, "solo")
    solo.initialise()
    for _ in range(200):
        solo.set(tau1=0.002, tau2=-0.001)
        solo.step(1e-3)
    assert solo.get(*STATE) == a.get(*STATE)  # b did not disturb a
    a.fmu.reset()
    a.time = 0.0
    a.fmu.setupExperiment(startTime=0.0)
    a.initialise()
    assert a.get(*STATE) == start_a
    for inst in (a, b, solo):
        inst.close()


@pytest.mark.parametrize(
    "parameters, cause",
    [({"l22": 0.1, "theta21_start": 2.3}, "cannot close"),  # elbows coincide: no assembly
     ({"base_distance": 1.0}, "cannot close"),  # bases too far apart for any assembly
     ({"m12": -1.0}, "m12"),
     ({"theta11_start": math.nan}, "theta11_start")],
)
def test_bad_set_up_fails_initialisation_with_the_cause(plant_fmu: Path, parameters, cause):
    plant = Instance(plant_fmu, "bad")
    plant.enter()
    plant.set(**parameters)
    with pytest.raises(FMICallException):
        plant.exit()
    assert cause in plant.messages()


def test_non_finite_torque_fails_the_step_with_the_cause(plant_fmu: Path) -> None:
    plant = Instance(plant_fmu, "nan")
    plant.initialise()
    plant.step(1e-3)
    before = plant.get(*STATE)
    plant.set(tau1=math.nan)
    with pytest.raises(FMICallException, match="discard"):
        plant.step(1e-3)
    assert "tau1 = nan" in plant.messages()
    assert plant.get(*STATE) == before  # nothing garbage was integrated
    # fmi2Discard: the state was kept, so the master may retry with a corrected input, and
    # the retry gives exactly what an instance that never saw the NaN gives
    plant.set(tau1=0.0)
    plant.step(1e-3)
    clean = Instance(plant_fmu, "clean")
    clean.initialise()
    clean.step(1e-3)
    clean.set(tau1=0.0)
    clean.step(1e-3)
    assert plant.get(*STATE) == clean.get(*STATE)


def test_fixed_parameters_cannot_be_changed_after_initialisation(plant_fmu: Path) -> None:
    """FMI 2.0 allows it only before; rebuilding the start from it would rewind the state."""
    plant = Instance(plant_fmu, "fixed")
    plant.initialise()
    for _ in range(100):
        plant.set(tau1=0.002)
        plant.step(1e-3)
    before = plant.get(*STATE)
    with pytest.raises(FMICallException) as refused:  # fmi2Error, not Fatal: it goes on
        plant.set(l11=0.11)
    assert refused.value.status == 3
    assert (3, f"{plant.fmu.instanceName}: parameter l11 is fixed and cannot be set "
            "after initialisation; set it before fmi2ExitInitializationMode (or reset "
            "the instance)") in plant.log
    assert plant.get(*STATE) == before and plant.get("l11") == [0.102]
    plant.step(1e-3)  # and the run goes on


def test_a_discarded_step_can_be_retried_smaller(plant_fmu: Path) -> None:
    plant = Instance(plant_fmu, "retry")
    plant.initialise()
    plant.set(tau1=0.01, tau2=-0.01)
    with pytest.raises(FMICallException, match="discard"):
        plant.step(10.0)  # folds into the branch point at about 2.7 s
    assert "branch point" in plant.messages()
    plant.step(1.0)  # the same time, a smaller step: fine
    assert plant.time == 1.0 and plant.get("singularity_measure")[0] > 0.1


def test_a_step_into_the_branch_point_is_refused(plant_fmu: Path) -> None:
    plant = Instance(plant_fmu, "fold")
    plant.initialise()
    with pytest.raises(FMICallException, match="discard"):
        for k in range(8000):
            t = k * 1e-2
            plant.set(tau1=0.01 * math.sin(t), tau2=-0.01 * math.cos(t))
            plant.step(1e-2)
    assert "branch point" in plant.messages()
    assert 5.0 < plant.time < 7.0


def test_fmus_built_from_different_sources_run_their_own_code(plant_fmu, tmp_path) -> None:
    """pythonfmu shares sys.path between FMUs: a modified copy must not run the original."""
    source = tmp_path / "fmu_src_modified"
    shutil.copytree(SOURCE_DIR, source, ignore=shutil.ignore_patterns("__pycache__"))
    generated = source / "model" / "generated_plant.py"
    # the copy's plant reports twice the kinetic energy (its outputs' third entry)
    generated.write_text(generated.read_text() + "".join(
        f"\n_{name} = {name}\n\ndef {name}(w, p, sc, tau):\n"
        f"    r = _{name}(w, p, sc, tau)\n    return (*r[:2], (2.0 * r[2][0],), *r[3:])\n"
        for name in ("plant_outputs", "plant_outputs_built")))
    modified = build_fmu(PLANT, tmp_path / "out", source)
    original, twin = Instance(plant_fmu, "original"), Instance(modified, "modified")
    for inst in (original, twin):
        inst.initialise(omega11_start=0.1, omega21_start=-0.1)
    e_original, e_twin = original.get("kinetic_energy")[0], twin.get("kinetic_energy")[0]
    assert e_twin == pytest.approx(2.0 * e_original, rel=1e-14)
    # and loading them in the other order changes nothing
    late = Instance(plant_fmu, "late")
    late.initialise(omega11_start=0.1, omega21_start=-0.1)
    assert late.get("kinetic_energy")[0] == e_original


HOST_SOURCE = Path(__file__).parent / "c_host" / "fmu_host.c"


@pytest.fixture(scope="module")
def c_host(tmp_path_factory) -> Path:
    import fmpy

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.fail("gcc is required to build the C host (apt-get install gcc)")
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([gcc, "-O1", "-Wall", "-Werror", f"-I{headers}", "-o", str(exe),
                    str(HOST_SOURCE), "-ldl", "-lm"], check=True)
    return exe


def host_signal(t: float, bases: list[float], amp: float) -> list[float]:
    """The inputs the C host applies: base_i + amp sin(t + i pi/2)."""
    return [b + amp * math.sin(t + i * math.pi / 2) for i, b in enumerate(bases)]


def run_in_c_host(host: Path, fmu: Path, workdir: Path, steps: int, h: float, amp: float,
                  inputs: dict[str, float], outputs: list[str],
                  prefix: tuple[str, ...] = (), env: dict[str, str] | None = None) -> np.ndarray:
    """Run `fmu` in the C host (under `prefix`, e.g. valgrind); one row per communication
    point: t, outputs."""
    shutil.unpack_archive(str(fmu), str(workdir), "zip")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    lib = workdir / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    env = {**os.environ, **host_environment(), **(env or {})}
    result = subprocess.run(
        [*prefix, str(host), str(lib), md.guid, (workdir / "resources").as_uri(), str(steps),
         str(h), str(amp), str(len(inputs)), *(f"{vr[n]}:{b!r}" for n, b in inputs.items()),
         *(str(vr[n]) for n in outputs)],
        env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return np.loadtxt(result.stdout.splitlines())


def test_a_non_python_host_runs_the_plant(c_host, plant_fmu, tmp_path) -> None:
    outputs = list(STATE[:4]) + ["constraint_x", "kinetic_energy"]
    inputs = {"tau1": 0.0, "tau2": 0.0}
    table = run_in_c_host(c_host, plant_fmu, tmp_path, 300, 1e-3, 0.002, inputs, outputs)
    assert table.shape == (301, 1 + len(outputs))
    plant = Instance(plant_fmu, "reference")
    plant.initialise()
    for k in range(301):
        assert np.allclose(table[k, 1:], plant.get(*outputs), rtol=0, atol=1e-13), k
        plant.set(**dict(zip(inputs, host_signal(k * 1e-3, [0.0, 0.0], 0.002), strict=True)))
        plant.step(1e-3)
    assert abs(table[-1, 1] - table[0, 1]) > 1e-6  # the torque really moved it
    plant.close()



@pytest.mark.slow
def test_the_c_host_exits_without_invalid_access_in_the_fmu(c_host, plant_fmu, tmp_path) -> None:
    """In a C host the FMU's PyState owns the interpreter and finalises it at exit."""
    log = tmp_path / "valgrind.txt"
    table = run_in_c_host(c_host, plant_fmu, tmp_path / "fmu", 20, 1e-3, 0.002,
                          {"tau1": 0.0, "tau2": 0.0}, ["theta11"],
                          prefix=valgrind_prefix(log), env=VALGRIND_ENV)
    assert table.shape == (21, 2)
    assert invalid_accesses_in_fmu_binaries(log.read_text()) == []
