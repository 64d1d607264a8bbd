"""Same behaviour, same errors: every check of the pythonfmu FMUs gives the same message
through the logger and the same status as in the native FMUs: fmi2Error for a bad set-up or
a refused call (the pythonfmu slaves log it and return; the build's guard in front of
pythonfmu's wrapper returns fmi2Error, fmu_src/wrapper_guard.c) and fmi2Discard for a step
that cannot be taken."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException
from fmu_helpers import Instance
from native_helpers import native_dir  # noqa: F401  (fixture)

OK, WARNING, DISCARD, ERROR, FATAL = range(5)


def attempt(call: Callable[[], object]) -> int:
    """The status of an FMI call through fmpy (which raises above fmi2Warning)."""
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return OK


def run_case(fmu: Path, script: Callable[[Instance], int]) -> tuple[int, list[tuple[int, str]]]:
    inst = Instance(fmu, "case")
    status = script(inst)
    # the lines a user reads: warnings and errors (pythonfmu adds its own Fatal traceback)
    return status, [(s, re.sub(r"case#\d+", "case", m)) for s, m in inst.log
                    if s in (WARNING, ERROR)]


def set_up(**values) -> Callable[[Instance], int]:
    """Parameters set in initialisation mode, then fmi2ExitInitializationMode."""
    def script(inst: Instance) -> int:
        inst.enter()
        strings = {k: v for k, v in values.items() if isinstance(v, str)}
        reals = {k: v for k, v in values.items() if not isinstance(v, str)}
        if reals:
            inst.set(**reals)
        for name, value in strings.items():
            inst.fmu.setString([inst.vr[name]], [value])
        return attempt(inst.exit)
    return script


def after_start(action: Callable[[Instance], object], **start) -> Callable[[Instance], int]:
    def script(inst: Instance) -> int:
        inst.initialise(**start)
        return attempt(lambda: action(inst))
    return script


def step_at(t: float, h: float) -> Callable[[Instance], object]:
    return lambda inst: inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


def measured(**values) -> Callable[[Instance], object]:
    def action(inst: Instance) -> object:
        inst.set(**values)
        return inst.get("tau1", "tau2")
    return action


PLANT_SETUP = {
    "negative length": dict(l11=-1.0),
    "NaN mass": dict(m12=math.nan),
    "zero tolerance": dict(tolerance=0.0),
    "tiny singularity threshold": dict(singularity_threshold=1e-9),
    "infinite guess": dict(theta12_start=math.inf),
    "no assembly": dict(l12=0.05, l22=0.05),
    "elbows coincide": dict(theta11_start=1.0, theta21_start=1.0),
    "start at the branch point": dict(theta11_start=1.0, theta21_start=1.0 + 1e-4),
}
PLANT_STEPS = {
    "non-finite torque": lambda inst: (inst.set(tau1=math.nan), step_at(0.0, 1e-3)(inst)),
    "communication points skip": step_at(0.5, 1e-3),
    "negative step": step_at(0.0, -1e-3),
    # the integrator gives up; the message names the cause (not "singularity" far from one)
    "torque beyond any physical range": lambda inst: (inst.set(tau1=1e306, tau2=-5e305),
                                                      step_at(0.0, 1e-3)(inst)),
    "step below the time resolution": step_at(0.0, 1e-15),
    "accelerations beyond any physical range": lambda inst: (inst.set(tau1=1e6, tau2=1e6),
                                                             step_at(0.0, 1e-3)(inst)),
}
PLANT_STEP_CAUSES = {
    "torque beyond any physical range": "the input torque (tau1 = 1e+306 N.m, tau2 = "
                                        "-5e+305 N.m) is beyond any physical range",
    "step below the time resolution": "below the integrator's time resolution",
    "accelerations beyond any physical range": "give joint accelerations of 4.92e+20 rad/s^2, "
                                               "beyond any physical range",
}
# the masses and inertias are tiny, so a torque below the torque bound still gives
# accelerations beyond any physical range
PLANT_STEP_PARAMETERS = {"accelerations beyond any physical range": {
    n: 1e-15 for n in ("m11", "m12", "m21", "m22", "Iz11", "Iz12", "Iz21", "Iz22")}}
CONTROLLER_SETUP = {
    "assembly mode": dict(assembly_mode="sideways"),
    "working mode": dict(working_mode1="middle"),
    "negative saturation": dict(tau_max=-1.0),
    "NaN gain": {"Kp_1_2": math.nan},
    "negative radius": dict(radius=-0.01),
    "unreachable reference": dict(center_y=0.4),
    "threshold": dict(singularity_threshold=1.5),
    "NaN fault time": dict(fault_time=math.nan),
    "modes disagree": dict(assembly_mode="down"),
}
CONTROLLER_USE = {
    "measured theta = 0 (no assembly exists)": measured(theta11=0.0, theta21=0.0),
    "non-finite measurement": measured(omega21=math.inf),
    "measurement at a singularity": measured(theta11=1.0, theta21=1.0 + 1e-5),
}
CONTROLLER_STEPS = {
    "communication points skip": step_at(1.0, 1e-3),
    "zero step": step_at(0.0, 0.0),
    "NaN time": step_at(math.nan, 1e-3),
}


# The native plant is the generic derivation of fmu_src/robots/fivebar.xml (behind today's
# variables); the pythonfmu plant is today's hand-written model. Where today's words come
# from the hand-written closed-form assembly (the two circles about the elbows, the branch
# point where the elbows coincide), the native plant refuses the same set-up in the generic
# plant's words (fmu_src/robot/simulation.py's): these phrases.
PLANT_FILE_WORDS = {
    "no assembly": "no assembly found for theta11_start = 2.3, theta21_start = 1.1 rad, "
                   "neither near the guesses theta12_start = 0.7, theta22_start = 1.9 rad",
    # every assembly is aligned: the nearest found is refused by its measure
    "elbows coincide": "reached a parallel singularity (distal links aligned): "
                       "|sin(theta12 - theta22)| = ",
    "start at the branch point": "reached a parallel singularity (distal links aligned): "
                                 "|sin(theta12 - theta22)| = 5.67e-05 < singularity_threshold",
}
# the generic integrator reaches its time resolution by another sequence of trial steps (its
# stages lose the closure on the way, retried at h / 4, where the closed form never fails):
# the same words, another smallest step and count
GRIND = re.compile(r"internal steps below \S+ s \(\d+ in this communication step\)")


def _compare(native: Path, python: Path, script, expected: int,
             file_words: str | None = None) -> str:
    n_status, n_lines = run_case(native, script)
    p_status, p_lines = run_case(python, script)
    assert p_status == expected, p_lines
    assert n_status == expected, n_lines
    assert n_lines, "the refusal must say why"
    if file_words is not None:
        assert len(n_lines) == 1 and file_words in n_lines[0][1], n_lines
    else:
        assert ([(s, GRIND.sub("GRIND", m)) for s, m in n_lines]
                == [(s, GRIND.sub("GRIND", m)) for s, m in p_lines])
    return n_lines[-1][1]


@pytest.mark.parametrize("case", PLANT_SETUP)
def test_plant_set_up_errors(native_dir: Path, plant_fmu: Path, case: str) -> None:  # noqa: F811
    _compare(native_dir / "FiveBarPlant.fmu", plant_fmu, set_up(**PLANT_SETUP[case]), ERROR,
             PLANT_FILE_WORDS.get(case))


@pytest.mark.parametrize("case", PLANT_STEPS)
def test_plant_steps_that_cannot_be_taken_are_discarded(native_dir: Path, plant_fmu: Path,  # noqa: F811
                                                         case: str) -> None:
    said = _compare(native_dir / "FiveBarPlant.fmu", plant_fmu,
                    after_start(PLANT_STEPS[case], **PLANT_STEP_PARAMETERS.get(case, {})), DISCARD)
    if case in PLANT_STEP_CAUSES:  # the cause, and not "singularity" far from one
        assert PLANT_STEP_CAUSES[case] in said and "singularity" not in said, said


@pytest.mark.parametrize("case", CONTROLLER_SETUP)
def test_controller_set_up_errors(native_dir: Path, controller_fmu: Path, case: str) -> None:  # noqa: F811
    _compare(native_dir / "FiveBarController.fmu", controller_fmu,
             set_up(**CONTROLLER_SETUP[case]), ERROR)


@pytest.mark.parametrize("case", CONTROLLER_USE)
def test_controller_refuses_impossible_measurements(
        native_dir: Path, controller_fmu: Path, case: str) -> None:  # noqa: F811
    _compare(native_dir / "FiveBarController.fmu", controller_fmu,
             after_start(CONTROLLER_USE[case]), ERROR)


@pytest.mark.parametrize("case", CONTROLLER_STEPS)
def test_controller_steps_that_cannot_be_taken_are_discarded(
        native_dir: Path, controller_fmu: Path, case: str) -> None:  # noqa: F811
    _compare(native_dir / "FiveBarController.fmu", controller_fmu,
             after_start(CONTROLLER_STEPS[case]), DISCARD)


@pytest.mark.parametrize("name", ["FiveBarPlant.fmu", "FiveBarController.fmu"])
def test_fixed_parameters_are_refused_after_initialisation(
        native_dir: Path, fmu_dir: Path, name: str) -> None:  # noqa: F811
    script = after_start(lambda inst: inst.set(l11=0.2))
    _compare(native_dir / name, fmu_dir / name, script, ERROR)
    # and the instance goes on: the refusal changed nothing
    for fmu in (native_dir / name, fmu_dir / name):
        inst = Instance(fmu, "goes_on")
        inst.initialise()
        assert attempt(lambda inst=inst: inst.set(l11=0.2)) == ERROR
        assert inst.get("l11") == [0.102]
        inst.step(1e-3)
        inst.close()


def test_fault_injection_warns_once_with_the_same_message(native_dir: Path,  # noqa: F811
                                                          controller_fmu: Path) -> None:
    def script(inst: Instance) -> int:
        inst.initialise(fault_time=0.002)
        for _ in range(4):
            inst.get("tau1")
            inst.step(1e-3)
        return OK if all(math.isnan(x) for x in inst.get("tau1", "tau2")) else ERROR
    _compare(native_dir / "FiveBarController.fmu", controller_fmu, script, OK)


@pytest.mark.parametrize("backend", ["python", "native"])
def test_misuse_is_refused_with_error_not_fatal(native_dir: Path, controller_fmu: Path,  # noqa: F811
                                                backend: str) -> None:
    """What pythonfmu's own slave base answered with fmi2Fatal ('NoneType' object is not
    callable, a TypeError): an output set, an unknown value reference, a call out of order."""
    fmu = controller_fmu if backend == "python" else native_dir / "FiveBarController.fmu"
    inst = Instance(fmu, "misuse")
    inst.initialise()
    assert attempt(lambda: inst.set(tau1=1.0)) == ERROR
    assert attempt(lambda: inst.fmu.getReal([999])) == ERROR
    assert attempt(inst.fmu.enterInitializationMode) == ERROR
    assert "tau1 is an output" in inst.messages()
    assert "value reference 999 is not a Real variable" in inst.messages()
    assert "fmi2EnterInitializationMode is not allowed" in inst.messages()
    assert inst.get("x_ref") == [0.01]  # still usable
    inst.close()
