"""What the master really does at a communication point, seen from the FMUs' side.

The master's raw fmi2GetReal/fmi2SetReal/fmi2DoStep are wrapped (C callbacks that record and
forward), so the tests see the executed call order and the values each FMU received and
returned, not the master's own buffer or plan. A master that read every output before
setting any input (a one-step measurement delay) keeps its buffer consistent; what the
controller received and what the plant was driven with show it.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest
from independent_model import ASYMMETRIC_OVERRIDES, P_ASYM, REF_ASYM

from cosim import fmu as fmu_module
from cosim.execution import Execution
from cosim.scenario import load_scenario, with_overrides
from cosim.system import build_system, open_archives
from fmu_src.model.control import PAPER_KP, PAPER_KV, Gains, computed_torque
from fmu_src.model.reference import desired_active

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STEP, STEPS = 1e-3, 60
MEASURED = ("theta11", "theta21", "omega11", "omega21")

_REAL = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint),
                         ctypes.c_size_t, ctypes.POINTER(ctypes.c_double))
_DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                            ctypes.c_int)


def record_calls(slave: fmu_module.Slave, calls: list[tuple]) -> None:
    """Replace the slave's raw functions by recording callbacks that forward to them."""
    names = {v.valueReference: v.name for v in slave.archive.model_description.modelVariables
             if v.type == "Real"}
    get, set_, step = slave.fmi2GetReal, slave.fmi2SetReal, slave.fmi2DoStep

    def on_get(component, vr, n, value):
        status = get(component, vr, n, value)
        calls.append((slave.name, "get", {names[vr[i]]: value[i] for i in range(n)}))
        return status

    def on_set(component, vr, n, value):
        calls.append((slave.name, "set", {names[vr[i]]: value[i] for i in range(n)}))
        return set_(component, vr, n, value)

    def on_step(component, t, h, no_set_prior):
        calls.append((slave.name, "step", {"t": t, "h": h}))
        return step(component, t, h, no_set_prior)

    slave._recorders = (_REAL(on_get), _REAL(on_set), _DO_STEP(on_step))  # kept alive
    slave.fmi2GetReal, slave.fmi2SetReal, slave.fmi2DoStep = slave._recorders


@pytest.fixture(scope="module")
def executed(fmu_dir: Path, controller_fmu: Path):
    """The calls of a 60-step run of the paper's loop on the asymmetric robot."""
    overrides = ASYMMETRIC_OVERRIDES + [f"controller.{m}[{i},{j}]={g[i - 1][j - 1]!r}"
                  for m, g in (("Kp", PAPER_KP), ("Kv", PAPER_KV)) for i in (1, 2)
                  for j in (1, 2)]
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), overrides,
                              stop_time=STEPS * STEP)
    plan = build_system(scenario, open_archives(scenario), observe_all=True)
    calls: list[tuple] = []
    original_load = fmu_module.Slave.load

    def load(self) -> None:
        original_load(self)
        record_calls(self, calls)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fmu_module.Slave, "load", load)
        result = Execution(scenario, plan, [], log_printer=None).run()
    assert result.error is None, result.error
    assert result.steps == STEPS
    return calls


def points(calls: list[tuple]) -> list[list[tuple]]:
    """The transfers of each communication point: the calls between two rounds of doStep
    (point 0 is the transfer after initialisation)."""
    out: list[list[tuple]] = [[]]
    for call in calls:
        if call[1] == "step":
            if out[-1]:
                out.append([])
        else:
            out[-1].append(call)
    return out


def test_each_point_measures_then_computes_then_drives(executed) -> None:
    """plant get -> controller set -> controller get (torque) -> plant set, every point."""
    transfers = points(executed)
    assert len(transfers) == STEPS + 1
    for k, calls in enumerate(transfers[1:], start=1):
        order = [(inst, kind) for inst, kind, values in calls
                 if kind == "set" or {"tau1", "theta11"} & set(values)]
        assert order == [("plant", "get"), ("controller", "set"), ("controller", "get"),
                         ("plant", "set")], k
    # one doStep per instance per point, on the grid
    steps = [(inst, v["t"], v["h"]) for inst, kind, v in executed if kind == "step"]
    assert len(steps) == 2 * STEPS
    for i, (_, t, h) in enumerate(steps):
        assert h == STEP and t == pytest.approx((i // 2) * STEP, abs=1e-15)


def test_the_fmus_receive_the_values_of_the_same_point(executed) -> None:
    """The controller gets the plant's measurement of this point, and the plant the torque
    the controller computed from it; the torque is the control law at this point's state."""
    gains = Gains(Kp=PAPER_KP, Kv=PAPER_KV)
    checked = 0
    for k, calls in enumerate(points(executed)):
        if k == 0:
            continue  # the start: the transfers of initialisation come before it
        measured = next(v for inst, kind, v in calls if inst == "plant" and kind == "get"
                        and "theta11" in v)
        received = next(v for inst, kind, v in calls if inst == "controller" and kind == "set")
        computed = next(v for inst, kind, v in calls if inst == "controller" and kind == "get"
                        and "tau1" in v)
        driven = next(v for inst, kind, v in calls if inst == "plant" and kind == "set")
        assert {n: received[n] for n in MEASURED} == {n: measured[n] for n in MEASURED}
        assert (driven["tau1"], driven["tau2"]) == (computed["tau1"], computed["tau2"])
        t = k * STEP
        qd, qd_dot, qd_ddot = desired_active(P_ASYM, REF_ASYM, t)
        law = computed_torque(P_ASYM, gains, (measured["theta11"], measured["theta21"]),
                              (measured["omega11"], measured["omega21"]), qd, qd_dot, qd_ddot)
        assert (driven["tau1"], driven["tau2"]) == pytest.approx(law.tau, rel=1e-12,
                                                                 abs=1e-15)
        checked += 1
    assert checked == STEPS
    taus = np.array([v["tau1"] for inst, kind, v in executed if inst == "plant" and kind == "set"])
    assert np.ptp(taus) > 1e-3  # the torque changes from point to point: a delay would show
