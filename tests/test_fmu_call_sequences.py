"""The FMUs under random FMI call sequences: the host never crashes, every status is an
fmi2Status, and after fmi2Fatal every call returns fmi2Fatal (fmi2FreeInstance and process
exit included).

Each FMU runs in child processes of its own (pythonfmu FMUs from different sources must not
share a process), many sequences per child (tests/fmu_call_sequences.py); a child that dies
is restarted after the sequence it died in, which is reported with its seed and its calls up
to the crash (`calls(read_model(fmu), seed)` rebuilds the whole sequence).

Our slaves refuse every misuse with fmi2Error (fmu_src/fmi_glue.py and the guard in front of
pythonfmu's wrapper, fmu_src/wrapper_guard.c), so they never return fmi2Fatal here. The
Fatal path is exercised by a small pythonfmu slave that raises, built with the same guard:
without the guard, the same sequences crash its host.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest
from fmu_call_sequences import DISCARD, ERROR, FATAL, OK, calls, read_model
from fmu_helpers import Instance
from native_helpers import native_dir  # noqa: F401  (fixture)

HOST = Path(__file__).with_name("fmu_call_sequences.py")
SEQUENCES = {"python": 150, "native": 150}  # per FMU: 600 sequences for the four FMUs
# a child that takes longer hangs (after a use-after-free, say): reported like a crash
CHILD_SECONDS, SEQUENCE_SECONDS = 30.0, 1.0


def run_sequences(fmu: Path, first: int, count: int, tmp: Path) -> dict:
    """Run seeds first..first+count-1 in child processes; returns the statuses by seed, the
    crashes (seed, returncode, calls up to the crash) and the problems by seed."""
    model = read_model(fmu)
    statuses: dict[int, list[int]] = {}
    crashes: list[dict] = []
    problems: dict[int, list[str]] = {}
    seed, end = first, first + count
    # a crashed child's extraction stays in tmp; Python's debug allocator fills freed memory
    # with 0xDD, so that a use of a freed object crashes instead of passing by luck
    env = {**os.environ, "TMPDIR": str(tmp), "PYTHONMALLOC": "debug"}
    while seed < end:
        command = [sys.executable, str(HOST), str(fmu), str(seed), str(end - seed)]
        try:
            proc = subprocess.run(command, capture_output=True, text=True, env=env,
                                  timeout=CHILD_SECONDS + SEQUENCE_SECONDS * (end - seed))
        except subprocess.TimeoutExpired as exc:  # a hang counts as a crash
            proc = subprocess.CompletedProcess(command, "hung", _text(exc.stdout),
                                               _text(exc.stderr))
        current, last_call, finished = None, -1, False
        for line in proc.stdout.splitlines():
            record = json.loads(line)
            if "seed" in record:
                current, last_call = record["seed"], -1
            elif "call" in record and isinstance(record["call"], int):
                last_call = record["call"]
            elif "done" in record:
                statuses[record["done"]] = record["statuses"]
                if record["problems"]:
                    problems[record["done"]] = record["problems"]
                current = None
            elif "finished" in record:
                finished = True
        if proc.returncode == 0 and finished:
            break
        if current is None:  # every sequence ran: the process died at exit
            crashes.append({"at exit after seeds": [seed, end - 1],
                            "returncode": proc.returncode, "stderr": proc.stderr[-500:]})
            break
        crashes.append({"seed": current, "returncode": proc.returncode,
                        "calls up to the crash": calls(model, current)[:last_call + 1],
                        "stderr": proc.stderr[-500:]})
        seed = current + 1
    return {"statuses": statuses, "crashes": crashes, "problems": problems}


def _text(output: str | bytes | None) -> str:
    return output.decode(errors="replace") if isinstance(output, bytes) else output or ""


def describe(result: dict) -> str:
    return json.dumps({k: result[k] for k in ("crashes", "problems")}, indent=1)[:6000]


@pytest.mark.parametrize("backend", ["python", "native"])
@pytest.mark.parametrize("name", ["FiveBarPlant.fmu", "FiveBarController.fmu"])
def test_random_call_sequences_never_crash_and_never_end_in_fatal(
        fmu_dir: Path, native_dir: Path, tmp_path: Path, backend: str,  # noqa: F811
        name: str) -> None:
    fmu = (fmu_dir if backend == "python" else native_dir) / name
    seeds = SEQUENCES[backend]
    result = run_sequences(fmu, 1000, seeds, tmp_path)
    assert not result["crashes"] and not result["problems"], describe(result)
    assert len(result["statuses"]) == seeds
    every = [s for run in result["statuses"].values() for s in run]
    assert FATAL not in every, "a misuse our slaves can detect must be fmi2Error, not Fatal"
    # the sequences do reach both sides: accepted calls and refused ones
    assert every.count(0) > 0.1 * len(every) and every.count(3) > 0.1 * len(every)


def test_both_sides_of_the_main_calls_are_reached(fmu_dir: Path, tmp_path: Path) -> None:
    """The sequences are not all refusals: steps, sets and gets are accepted in some and
    refused in others (so the test above checks a running instance too)."""
    fmu = fmu_dir / "FiveBarController.fmu"
    model = read_model(fmu)
    result = run_sequences(fmu, 1000, 30, tmp_path)
    seen: dict[str, set[int]] = {}
    for seed, run in result["statuses"].items():
        for call, status in zip(calls(model, seed), run, strict=True):
            seen.setdefault(call[0], set()).add(status)
    for function in ("fmi2DoStep", "fmi2SetReal", "fmi2GetReal", "fmi2ExitInitializationMode"):
        assert {OK, ERROR} <= seen[function], (function, seen[function])


def raw(inst: Instance, function: str, *args) -> int:
    """The status of a raw FMI call (fmpy's wrappers raise above fmi2Warning)."""
    return getattr(inst.fmu.dll, function)(inst.fmu.component, *args)


def uints(*values: int):
    return (ctypes.c_uint * len(values))(*values)


@pytest.mark.parametrize("backend", ["python", "native"])
def test_the_issues_sequence_is_refused_with_error_and_the_instance_goes_on(
        controller_fmu: Path, native_dir: Path, backend: str) -> None:  # noqa: F811
    """Issue 20's sequence (doStep before initialisation, fmi2Reset, fmi2SetInteger on value
    reference 9) gave fmi2Fatal, then SIGSEGV at exit. Every misuse is fmi2Error with the
    same message in both back-ends, and the instance runs on."""
    fmu = controller_fmu if backend == "python" else native_dir / "FiveBarController.fmu"
    inst = Instance(fmu, "misuse")
    name = inst.fmu.instanceName
    assert raw(inst, "fmi2DoStep", ctypes.c_double(0.0), ctypes.c_double(1e-3), 1) == ERROR
    assert raw(inst, "fmi2Reset") == OK
    assert raw(inst, "fmi2SetInteger", uints(9), 1, (ctypes.c_int * 1)(1)) == ERROR
    assert raw(inst, "fmi2GetReal", uints(59), 1, (ctypes.c_double * 1)()) == ERROR
    assert raw(inst, "fmi2SetString", uints(0), 1, (ctypes.c_char_p * 1)(b"up")) == ERROR
    assert raw(inst, "fmi2ExitInitializationMode") == ERROR  # not in initialisation mode
    said = [m for s, m in inst.log if s == ERROR]
    assert said == [
        f"{name}: fmi2DoStep is not allowed in the current state of the instance "
        "(instantiated)",
        f"{name}: value reference 9 is not a Integer variable of this FMU",
        f"{name}: value reference 59 is not a Real variable of this FMU",
        f"{name}: value reference 0 is not a String variable of this FMU",
        f"{name}: fmi2ExitInitializationMode is not allowed in the current state of the "
        "instance (instantiated)"], said
    inst.fmu.setupExperiment(startTime=0.0)
    inst.initialise()
    inst.step(1e-3)
    assert inst.get("x_ref") != [0.0]
    inst.fmu.terminate()
    assert raw(inst, "fmi2SetReal", uints(0), 1, (ctypes.c_double * 1)(2.3)) == ERROR
    assert "fmi2SetReal is not allowed in the current state of the instance (terminated)" \
        in inst.messages()
    inst.fmu.freeInstance()
    inst.closed = True
    shutil.rmtree(inst.unzip, ignore_errors=True)


# the name each FMU's "not following" message gives itself; whether doStep checks the step
# (the plant's DAE step reports a bad one itself)
STEP_CHECKS = {"FiveBarPlant.fmu": ("plant", False),
               "FiveBarController.fmu": ("controller", True),
               "FiveBarTrajectory.fmu": ("trajectory", True)}


@pytest.mark.parametrize("backend", ["python", "native"])
@pytest.mark.parametrize("name", sorted(STEP_CHECKS))
def test_a_step_out_of_turn_is_refused_in_the_same_words_by_every_fmu_and_back_end(
        fmu_dir: Path, native_dir: Path, backend: str, name: str) -> None:  # noqa: F811
    """doStep before initialisation is an fmi2Error (the lifecycle); after it, a step that is
    not finite and positive or that does not start at the FMU's own time is discarded with
    one message that names the FMU, word for word the same in both back-ends, and the
    instance goes on from where it was."""
    fmu = (fmu_dir if backend == "python" else native_dir) / name
    model, checks_step = STEP_CHECKS[name]
    inst = Instance(fmu, "turns")
    n = inst.fmu.instanceName
    assert raw(inst, "fmi2DoStep", ctypes.c_double(0.0), ctypes.c_double(1e-3), 1) == ERROR
    assert inst.messages() == (f"{n}: fmi2DoStep is not allowed in the current state of the "
                               "instance (instantiated)")
    inst.initialise()
    cases = [(0.5, 1e-3, f"{n}: doStep at t = 0.5 s but the {model} is at t = 0.0 s; "
                         "communication points must follow each other")]
    if checks_step:
        bad = "the time must be finite and the step positive"
        cases += [(0.0, -5.0, f"{n}: doStep(t = 0.0 s, h = -5.0 s): {bad}"),
                  (math.nan, 1e-3, f"{n}: doStep(t = nan s, h = 0.001 s): {bad}"),
                  (0.0, math.inf, f"{n}: doStep(t = 0.0 s, h = inf s): {bad}")]
    for t, h, message in cases:
        before = len(inst.log)
        assert raw(inst, "fmi2DoStep", ctypes.c_double(t), ctypes.c_double(h), 1) == DISCARD
        assert [m for _, m in inst.log[before:]] == [message], (t, h)
    inst.step(1e-3)  # the right time still works
    before = len(inst.log)
    assert raw(inst, "fmi2DoStep", ctypes.c_double(1e-3), ctypes.c_double(1e-3), 1) == OK
    assert inst.log[before:] == []
    inst.close()


@pytest.mark.parametrize("backend", ["python", "native"])
def test_a_percent_sign_in_a_message_reaches_the_host_as_text(
        controller_fmu: Path, native_dir: Path, backend: str) -> None:  # noqa: F811
    """The logger's message is a printf format; pythonfmu passed the text itself as the
    format, so "%s%n" in a logged value made the host's formatter read (and write through)
    arguments that are not there."""
    fmu = controller_fmu if backend == "python" else native_dir / "FiveBarController.fmu"
    inst = Instance(fmu, "percent")
    inst.enter()
    inst.fmu.setString([inst.vr["assembly_mode"]], ["100%s%n%d"])
    assert raw(inst, "fmi2ExitInitializationMode") == ERROR
    assert "assembly_mode = '100%s%n%d' must be 'up' or 'down'" in inst.messages()
    inst.fmu.freeInstance()
    inst.closed = True
    shutil.rmtree(inst.unzip, ignore_errors=True)


def test_the_pythonfmu_fmus_refuse_the_fmu_state_functions(controller_fmu: Path) -> None:
    """They declare canGetAndSetFMUstate="false"; pythonfmu's wrapper would still hand out
    raw PyObject pointers and copy as many bytes as a host names."""
    inst = Instance(controller_fmu, "state")
    inst.initialise()
    state = ctypes.c_void_p()
    assert raw(inst, "fmi2GetFMUstate", ctypes.byref(state)) == ERROR and not state.value
    assert "fmi2GetFMUstate is not supported by this FMU (canGetAndSetFMUstate=\"false\")" \
        in inst.messages()
    inst.step(1e-3)
    inst.close()


# ------------------------------------------------------------------ the Fatal path
RAISING_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Raising(Fmi2Slave):
    """A slave that raises (fmi2Fatal through pythonfmu) when its input is not finite or
    above 1, or its step is not positive."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.y = 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output,
                                    getter=self.output))

    def output(self):
        if not abs(self.x) <= 1.0:
            raise ValueError(f"x = {self.x} is out of range")
        return 2.0 * self.x

    def do_step(self, current_time, step_size):
        if not step_size > 0.0:
            raise ValueError(f"step {step_size}")
        self.y = self.output()
        return True
'''


@pytest.fixture(scope="module")
def raising_fmus(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(guarded, unguarded) builds of RAISING_SLAVE, both with the exit fix."""
    from pythonfmu.builder import FmuBuilder

    from fmu_src.build import _read_entry
    from fmu_src.exit_fix import patch_fmu
    from fmu_src.wrapper_guard import guard_fmu

    out = tmp_path_factory.mktemp("raising")
    script = out / "raising.py"
    script.write_text(textwrap.dedent(RAISING_SLAVE))
    built = []
    for tag in ("guarded", "unguarded"):
        dest = out / tag
        dest.mkdir()
        saved = list(sys.path)
        try:
            fmu = Path(FmuBuilder.build_FMU(script, dest=dest))
        finally:
            sys.path[:] = saved
        patch_fmu(fmu)
        if tag == "guarded":
            import xml.etree.ElementTree as ET

            guid = ET.fromstring(_read_entry(fmu, "modelDescription.xml")).get("guid")
            assert guard_fmu(fmu, "Raising", guid)
        built.append(fmu)
    return built[0], built[1]


def test_after_fatal_every_call_is_fatal_and_free_and_exit_are_safe(
        raising_fmus: tuple[Path, Path], tmp_path: Path) -> None:
    guarded, _ = raising_fmus
    result = run_sequences(guarded, 0, 60, tmp_path)
    assert not result["crashes"] and not result["problems"], describe(result)
    fatal = [seed for seed, run in result["statuses"].items() if FATAL in run]
    # the sequences do go on after Fatal (the latch is what is tested), in most of them
    assert len(fatal) > 30
    assert sum(len(run) - run.index(FATAL) - 1 for run in result["statuses"].values()
               if FATAL in run) > 300


@pytest.mark.slow
def test_without_the_guard_the_same_sequences_crash_the_host(
        raising_fmus: tuple[Path, Path], tmp_path: Path) -> None:
    """pythonfmu's own wrapper, for contrast: the test above can fail."""
    _, unguarded = raising_fmus
    result = run_sequences(unguarded, 0, 10, tmp_path)
    assert result["crashes"], "pythonfmu 0.7.0's wrapper no longer crashes: revisit the guard"
    assert all(c["returncode"] != 0 for c in result["crashes"])


def test_a_compiler_that_fails_builds_the_fmu_unguarded_with_a_warning(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fmu_src.build import PLANT, build_fmu

    monkeypatch.setenv("CC", "false")
    with pytest.warns(UserWarning, match=r"FiveBarPlant\.fmu: compiling the guard for "
                      r"FiveBarPlant with \S*false failed \(exit 1: no output\); so "
                      r"pythonfmu's wrapper is not guarded"):
        fmu = build_fmu(PLANT, tmp_path)
    with zipfile.ZipFile(fmu) as zf:
        binaries = [n for n in zf.namelist() if n.startswith("binaries/linux64/")]
    assert binaries == ["binaries/linux64/FiveBarPlant.so"]  # pythonfmu's own, exit-fixed
