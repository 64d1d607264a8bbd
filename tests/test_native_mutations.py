"""Contracts of the native FMUs that a mutation audit found untested (issue 20): each test
fails with the mutation named in its docstring and passes without it."""

from __future__ import annotations

import ctypes
import math
import re
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_helpers import Instance
from independent_model import P_ASYM, PLANT_PARAMETERS_ASYM, START_ASYM, passive_rates
from native_helpers import native_dir  # noqa: F401  (fixture)

OK, WARNING, DISCARD, ERROR, FATAL = range(5)


def status_of(call) -> int:
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return OK


@pytest.mark.parametrize("backend", ["python", "native"])
def test_a_failed_exit_stays_in_initialisation_mode_fixable_and_retryable(
        native_dir: Path, plant_fmu: Path, backend: str) -> None:  # noqa: F811
    """Mutation: fmi2ExitInitializationMode leaving initialisation mode after fmi2Error
    (`status <= fmi2Warning` made `<= fmi2Error` in c/fmi2_glue.c)."""
    fmu = plant_fmu if backend == "python" else native_dir / "FiveBarPlant.fmu"
    plant = Instance(fmu, "retry")
    plant.enter()
    plant.set(l11=-1.0)
    assert status_of(plant.exit) == ERROR
    assert "parameter l11 = -1.0 m must be positive" in plant.messages()
    # still in initialisation mode: no step yet, and the fixed parameter may still be set
    step = lambda: plant.fmu.doStep(currentCommunicationPoint=0.0,  # noqa: E731
                                    communicationStepSize=1e-3)
    assert status_of(step) == ERROR
    assert ("fmi2DoStep is not allowed in the current state of the instance (initialization "
            "mode)") in plant.messages()
    plant.set(l11=0.102)  # fixed: accepted
    assert status_of(plant.exit) == OK  # retried: accepted
    assert plant.get("l11") == [0.102]
    plant.step(1e-3)
    assert math.isfinite(plant.get("theta12")[0])
    plant.close()


REPORT_RATES = re.compile(r"passive rates omega12 = (\S+), omega22 = (\S+) rad/s")


@pytest.mark.parametrize("backend", ["python", "native"])
def test_the_start_report_gives_the_passive_rates_of_nonzero_start_rates(
        native_dir: Path, plant_fmu: Path, backend: str) -> None:  # noqa: F811
    """Mutation: the sign of w22 flipped in the rates of the start report (c/five_bar.c,
    fb_passive_rates, which only the report used; it now takes them from the model's rate
    computation, fb_reduced_terms). The asymmetric robot, start rates 0.3 and -0.2 rad/s,
    against the independent model (numpy's solve of Phi_q q' = 0)."""
    fmu = plant_fmu if backend == "python" else native_dir / "FiveBarPlant.fmu"
    plant = Instance(fmu, "report")
    plant.initialise(**PLANT_PARAMETERS_ASYM)
    (match,) = [m for s, text in plant.log if s == OK and (m := REPORT_RATES.search(text))]
    reported = np.array([float(match.group(1)), float(match.group(2))])
    q = [START_ASYM[0], START_ASYM[1], *plant.get("theta12", "theta22")]
    expected = passive_rates(P_ASYM, q, START_ASYM[2], START_ASYM[3])
    assert abs(expected[1]) > 0.1  # omega22 well away from 0: its sign shows
    assert np.allclose(reported, expected, rtol=1e-5, atol=0.0), (reported, expected)
    # and the outputs at the start agree with the report
    assert np.allclose(plant.get("omega12", "omega22"), expected, rtol=1e-9, atol=0.0)
    plant.close()


def _saved_state(inst: Instance) -> bytes:
    state = inst.fmu.getFMUstate()
    blob = bytes(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    return blob


def _restore(inst: Instance, blob: bytes) -> int:
    buf = ctypes.create_string_buffer(blob, len(blob))
    state = ctypes.c_void_p()
    return inst.fmu.dll.fmi2DeSerializeFMUstate(inst.fmu.component, buf, len(blob),
                                                ctypes.byref(state))


@pytest.mark.parametrize("source", ["the plant", "another build"])
def test_a_state_saved_by_another_fmu_or_build_is_refused(
        native_dir: Path, source: str) -> None:  # noqa: F811
    """Mutation: fmi2DeSerializeFMUstate without the instantiation-token check (only the
    size compared, c/fmi2_glue.c). The plant's state given to the controller, and the
    controller's own state as a build with another token would have written it (same size,
    same layout, another token), are refused with fmi2Error and a message; the controller's
    own state is accepted."""
    controller = Instance(native_dir / "FiveBarController.fmu", "restore")
    controller.initialise()
    controller.step(1e-3)
    own = _saved_state(controller)
    token = controller.md.guid.encode()
    assert own.startswith(token + b"\0")
    if source == "the plant":
        plant = Instance(native_dir / "FiveBarPlant.fmu", "saver")
        plant.initialise()
        blob = _saved_state(plant)
        plant.close()
    else:
        other = token[:-2] + (b"0}" if token[-2:-1] != b"0" else b"1}")
        assert len(other) == len(token) and other != token
        blob = other + own[len(token):]
    assert _restore(controller, blob) == ERROR
    said = [m for s, m in controller.log if s == ERROR]
    assert said == [f"{controller.fmu.instanceName}: fmi2DeSerializeFMUstate: the "
                    f"{len(blob)} bytes are not a state of this FMU"], said
    assert _restore(controller, own) == OK  # its own state is accepted
    controller.step(1e-3)
    controller.close()
