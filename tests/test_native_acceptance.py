"""Issue 9's acceptance: the native FMUs replace the pythonfmu ones in any combination, run in
fmpy and in a C host with no Python at all, survive reset and state restore bit for bit, leak
nothing under valgrind, and their own sources compile into a binary that runs the same."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_helpers import Instance, run_shipped_scenario
from native_helpers import NAMES, mixed_dir, native_dir  # noqa: F401  (fixture)

from cosim.observers.memory import MemoryRecorder
from fmu_src.native.build import find_compiler

HOSTS = Path(__file__).resolve().parent / "c_host"
ANGLES = [f"plant.theta{j}" for j in ("11", "21", "12", "22")]
RATES = [f"plant.omega{j}" for j in ("11", "21", "12", "22")]
TORQUES = ["controller.tau1", "controller.tau2", "plant.tau1", "plant.tau2"]
CLOSURE = ["plant.constraint_x", "plant.constraint_y", "plant.constraint_vx",
           "plant.constraint_vy"]
RECORDED = ANGLES + RATES + TORQUES + CLOSURE


def run_paper(fmu_dir: Path, stop_time: float = 20.0) -> MemoryRecorder:
    """The shipped paper scenario (h = 1e-3) through the master, recording RECORDED."""
    return run_shipped_scenario(fmu_dir, stop_time, [], RECORDED)


@pytest.fixture(scope="module")
def python_run(fmu_dir: Path, controller_fmu: Path) -> MemoryRecorder:
    return run_paper(fmu_dir)


@pytest.mark.slow
@pytest.mark.parametrize("plant, controller", [("native", "native"), ("native", "python"),
                                               ("python", "native")])
def test_the_paper_closed_loop_equals_the_pythonfmu_run(
        native_dir: Path, fmu_dir: Path, python_run: MemoryRecorder, tmp_path: Path,  # noqa: F811
        plant: str, controller: str) -> None:
    dirs = {"native": native_dir, "python": fmu_dir}
    run = run_paper(mixed_dir(tmp_path, dirs[plant], dirs[controller]))
    assert len(run.t) == len(python_run.t) == 20001
    for name in RECORDED:
        difference = np.max(np.abs(run[name] - python_run[name]))
        assert difference <= 1e-10, (name, difference)
    # the comparison is not empty: the loop tracks, the closure holds
    assert np.max(np.abs(np.diff(run["plant.theta11"]))) > 1e-5
    assert np.max(np.abs(run["plant.constraint_x"])) < 1e-12


def open_loop_until_refused(fmu: Path, h: float = 1e-3) -> tuple[int, str]:
    """tau = 0.01 [sin t, -cos t] from the paper's start: the step at which the plant
    refuses to go on, and why (the chains fold onto each other near 6.3 s)."""
    plant = Instance(fmu, "open")
    plant.initialise()
    for k in range(20_000):
        t = k * h
        plant.set(tau1=0.01 * math.sin(t), tau2=-0.01 * math.cos(t))
        try:
            plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            assert exc.status == 2  # fmi2Discard
            message = [m for s, m in plant.log if s == 3][-1]
            return k, re.sub(r"open#\d+", "open", message)
    raise AssertionError("the open-loop run did not reach the branch point")


@pytest.mark.slow
def test_the_open_loop_run_stops_at_the_same_step_with_the_same_message(
        native_dir: Path, plant_fmu: Path) -> None:  # noqa: F811
    native, python = (open_loop_until_refused(native_dir / NAMES[0]),
                      open_loop_until_refused(plant_fmu))
    # the same step, the same time and measure; the native plant (the generic model of
    # fivebar.xml) names it a parallel singularity, where today's hand-written one can tell
    # the branch point by its elbows
    assert native[0] == python[0] and 6000 < native[0] < 7000
    assert "the branch point" in python[1]
    same = "the mechanism reached a parallel singularity (distal links aligned)"
    assert native[1] == python[1].replace(python[1][python[1].index("the mechanism reached "):
                                                     python[1].index(": |sin(")], same)


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validation_finds_no_problem(native_dir: Path, name: str) -> None:  # noqa: F811
    assert validate_fmu(str(native_dir / name)) == []


@pytest.mark.parametrize("name, start, outputs", [
    ("FiveBarPlant.fmu", {"omega11_start": 0.5}, ["theta11", "theta12", "lambda_x"]),
    ("FiveBarController.fmu", {"theta11": 2.5}, ["tau1", "tau2", "x_ref"]),
])
def test_simulate_fmu_three_times_in_one_process_gives_identical_results(
        native_dir: Path, name: str, start: dict, outputs: list[str]) -> None:  # noqa: F811
    runs = [simulate_fmu(str(native_dir / name), stop_time=2.0, start_values=start,
                         output=outputs) for _ in range(3)]
    for run in runs[1:]:
        for key in outputs:
            assert np.array_equal(run[key], runs[0][key]), key
    assert np.ptp(runs[0][outputs[0]]) > 1e-3  # it moved


# ------------------------------------------------------------------ C hosts
@pytest.fixture(scope="module")
def hosts(tmp_path_factory) -> dict[str, Path]:
    import fmpy

    compiler = find_compiler()
    if compiler is None:
        pytest.fail("a C compiler is required to build the C hosts (apt-get install gcc)")
    out = tmp_path_factory.mktemp("hosts")
    built = {}
    for name in ("fmu_host", "fmu_lifecycle_host"):
        built[name] = out / name
        subprocess.run([compiler, "-O1", "-Wall", "-Werror",
                        f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(built[name]),
                        str(HOSTS / f"{name}.c"), "-ldl", "-lm"], check=True)
    return built


def host_command(host: Path, fmu: Path, workdir: Path, steps: int, h: float, amp: float,
                 inputs: dict[str, float], outputs: list[str]) -> list[str]:
    shutil.unpack_archive(str(fmu), str(workdir), "zip")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    lib = workdir / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return [str(host), str(lib), md.guid, (workdir / "resources").as_uri(), str(steps), str(h),
            str(amp), str(len(inputs)), *(f"{vr[n]}:{b!r}" for n, b in inputs.items()),
            *(str(vr[n]) for n in outputs)]


NO_PYTHON = {"PATH": "/nonexistent"}  # no python3 to find, no LD_PRELOAD, nothing else


def test_the_c_host_runs_the_native_pair_with_no_python(hosts, native_dir: Path,  # noqa: F811
                                                        tmp_path: Path) -> None:
    outputs = ["theta11", "theta21", "theta12", "constraint_x", "kinetic_energy"]
    command = host_command(hosts["fmu_host"], native_dir / NAMES[0], tmp_path / "plant", 300,
                           1e-3, 0.002, {"tau1": 0.0, "tau2": 0.0}, outputs)
    result = subprocess.run(command, env=NO_PYTHON, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    table = np.loadtxt(result.stdout.splitlines())
    plant = Instance(native_dir / NAMES[0], "reference")
    plant.initialise()
    for k in range(301):
        assert list(table[k, 1:]) == plant.get(*outputs), k
        t = k * 1e-3
        plant.set(tau1=0.002 * math.sin(t), tau2=0.002 * math.sin(t + math.pi / 2))
        plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
    assert abs(table[-1, 1] - table[0, 1]) > 1e-6
    command = host_command(hosts["fmu_host"], native_dir / NAMES[1], tmp_path / "ctl", 50,
                           1e-3, 0.01, {"theta11": 2.3, "theta21": 1.1}, ["tau1", "tau2"])
    result = subprocess.run(command, env=NO_PYTHON, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert np.all(np.isfinite(np.loadtxt(result.stdout.splitlines())))


LIFECYCLE = {
    "FiveBarPlant.fmu": ({"tau1": 0.0, "tau2": 0.0}, ["theta11", "theta22", "omega21",
                                                     "lambda_y", "kinetic_energy"]),
    "FiveBarController.fmu": ({"theta11": 2.3, "theta21": 1.1, "omega11": 0.0},
                              ["tau1", "tau2", "error1", "x_ref"]),
}


def run_lifecycle(hosts, fmu: Path, workdir: Path, steps: int, prefix=()) -> dict[str, np.ndarray]:
    inputs, outputs = LIFECYCLE[fmu.name]
    command = host_command(hosts["fmu_lifecycle_host"], fmu, workdir, steps, 1e-3, 0.002,
                           inputs, outputs)
    result = subprocess.run([*prefix, *command], env=NO_PYTHON, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    rows: dict[str, list] = {}
    for line in result.stdout.splitlines():
        tag, *values = line.split()
        rows.setdefault(tag, []).append([float(v) for v in values])
    return {tag: np.array(r) for tag, r in rows.items()}


@pytest.mark.parametrize("name", NAMES)
def test_reset_reinstantiation_and_a_state_restored_at_5_s_continue_bit_for_bit(
        hosts, native_dir: Path, tmp_path: Path, name: str) -> None:  # noqa: F811
    """Run A saves (and serialises) its state at t = 5 s; after fmi2Reset run B repeats A; the
    deserialised state then continues (C) exactly as A did from 5 s; a new instance (D)
    repeats A."""
    runs = run_lifecycle(hosts, native_dir / name, tmp_path, 10_000)
    a = runs["A"]
    assert a.shape[0] == 10_001 and np.ptp(a[:, 1]) > 1e-4
    assert np.array_equal(runs["B"], a)
    assert np.array_equal(runs["D"], a)
    assert runs["C"][0, 0] == 5.0
    assert np.array_equal(runs["C"], a[5000:])


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_valgrind_sees_no_invalid_access_and_no_leak_over_the_lifecycle(
        hosts, native_dir: Path, tmp_path: Path, name: str) -> None:  # noqa: F811
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed (apt-get install valgrind): lifecycle memory "
                    "check not run")
    log = tmp_path / "valgrind.txt"
    runs = run_lifecycle(hosts, native_dir / name, tmp_path / "fmu", 200,
                         prefix=(valgrind, f"--log-file={log}", "--leak-check=full",
                                 "--errors-for-leak-kinds=definite,indirect"))
    assert np.array_equal(runs["B"], runs["A"])
    text = log.read_text()
    assert "ERROR SUMMARY: 0 errors" in text, text
    assert re.search(r"definitely lost: 0 bytes|All heap blocks were freed", text), text


def _compile_with_cc(unzipped: Path) -> None:
    root = ET.parse(unzipped / "modelDescription.xml").getroot()
    listed = [f.get("name") for f in root.find("CoSimulation/SourceFiles")]
    binary = unzipped / "binaries" / "linux64" / "FiveBarPlant.so"
    binary.parent.mkdir(parents=True, exist_ok=True)
    compiled = subprocess.run(
        [find_compiler(), "-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-Werror",
         f"-I{unzipped / 'sources'}", "-o", str(binary),
         *(str(unzipped / "sources" / f) for f in listed), "-lm"],
        capture_output=True, text=True)
    assert compiled.returncode == 0, compiled.stderr


def _compile_with_fmpy(unzipped: Path) -> None:
    from fmpy.build import build_platform_binary

    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed: fmpy's build_platform_binary needs it")
    build_platform_binary(str(unzipped.resolve()))


@pytest.mark.parametrize("compile_sources", [_compile_with_cc, _compile_with_fmpy],
                         ids=["cc of the listed files", "fmpy build_platform_binary"])
def test_the_fmus_own_sources_compile_into_a_binary_that_runs_the_same(
        native_dir: Path, tmp_path: Path, compile_sources) -> None:  # noqa: F811
    """What a user on another platform does: compile the files listed in <SourceFiles> from
    sources/ with nothing but a compiler and the FMU (plain -O2, or fmpy's CMake project)."""
    outputs = ["theta11", "theta12", "omega22", "lambda_x"]
    unzipped = tmp_path / "unzipped"
    shutil.unpack_archive(str(native_dir / NAMES[0]), str(unzipped), "zip")
    shutil.rmtree(unzipped / "binaries")
    compile_sources(unzipped)
    rebuilt = tmp_path / "FiveBarPlant.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for path in sorted(unzipped.rglob("*")):
            if path.is_file():
                z.write(path, path.relative_to(unzipped).as_posix())
    runs = [simulate_fmu(str(fmu), stop_time=3.0, start_values={"omega11_start": 0.5},
                         output=outputs) for fmu in (native_dir / NAMES[0], rebuilt)]
    for key in outputs:
        assert np.array_equal(runs[1][key], runs[0][key]), key
    assert np.ptp(runs[0]["theta11"]) > 1e-3


def paper_tracking_error(plant: Instance, controller: Instance, jacobi: bool) -> np.ndarray:
    """|e1|, |e2| at every point of the 20 s paper loop (h = 1e-3) driven from fmpy: the
    sequential order of the master (plant outputs, controller, its torque into the plant in
    the same point) or a parallel-stepping (Jacobi) host that sets every input from the
    outputs all slaves had at the start of the exchange (libcosim, ecos)."""
    measured = ["theta11", "theta21", "omega11", "omega21"]
    errors = []
    for k in range(20_000):
        t = k * 1e-3
        y = plant.get(*measured)
        if jacobi:
            tau = controller.get("tau1", "tau2")  # from the inputs of the previous exchange
            controller.set(**dict(zip(measured, y, strict=True)))
        else:
            controller.set(**dict(zip(measured, y, strict=True)))
            tau = controller.get("tau1", "tau2")
        plant.set(tau1=tau[0], tau2=tau[1])
        errors.append(controller.get("error1", "error2"))
        for inst in (plant, controller):
            inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
    return np.abs(np.array(errors))


@pytest.mark.slow
def test_a_jacobi_host_lags_the_torque_one_step_as_the_readme_says(
        native_dir: Path, tmp_path: Path, capsys) -> None:  # noqa: F811
    """With the designed gains of `fivebar run` the error from 10 s on is ~1e-5 rad in the
    master's sequential order and ~1e-4 rad in a Jacobi host (docs/fmus.md, "Native FMUs")."""
    from cosim.pipeline.designed_fmus import design_gains

    shutil.copytree(native_dir, tmp_path / "fmus")
    design_gains(tmp_path / "fmus" / NAMES[1], tmp_path / "design.json")
    capsys.readouterr()
    peaks = {}
    for jacobi in (False, True):
        plant = Instance(tmp_path / "fmus" / NAMES[0], "plant")
        controller = Instance(tmp_path / "fmus" / NAMES[1], "controller")
        plant.initialise()
        controller.initialise()
        peaks[jacobi] = paper_tracking_error(plant, controller, jacobi)[10_000:].max()
    assert 5e-6 < peaks[False] < 3e-5
    assert 5e-5 < peaks[True] < 5e-4
