"""Issue 12: integral action in the controller FMU, u = -Kp e - Kv e' - Ki int(e).

Ki = 0 (the default) is today's control law to the bit; Ki != 0 runs the same in the
pythonfmu and the native controller; the integral is part of the native FMU state; it is
held while tau_max saturates (anti-windup)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fmu_helpers import Instance
from native_helpers import mixed_dir, native_dir  # noqa: F401  (fixture)

from cosim.execution import Execution
from cosim.observers.memory import MemoryRecorder
from cosim.scenario import load_scenario, with_overrides
from cosim.system import build_system, open_archives
from fmu_src.model.control import torque_terms
from fmu_src.model.kinematics import passive_directions
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
KI = {"Ki[1,1]": 0.8, "Ki[1,2]": -0.3, "Ki[2,1]": 0.2, "Ki[2,2]": 0.6}
P = FiveBarParameters()


def todays_torque(q, w, t: float) -> tuple[float, float]:
    """The law before integral action, in its operation order (baseline gains), on the
    dynamics generated from fivebar.xml at the closed form's sines and cosines."""
    qd, qd_dot, qd_ddot = desired_active(P, CircleReference(), t)
    s11, c11, s21, c21 = math.sin(q[0]), math.cos(q[0]), math.sin(q[1]), math.cos(q[1])
    c12, s12, c22, s22 = passive_directions(P, s11, c11, s21, c21, True)
    m11, m12, m22, v1, v2 = torque_terms(P, (c11, s11, c12, s12, c21, s21, c22, s22), w)
    e1 = math.remainder(qd[0] - q[0], 2.0 * math.pi)
    e2 = math.remainder(qd[1] - q[1], 2.0 * math.pi)
    ed1, ed2 = qd_dot[0] - w[0], qd_dot[1] - w[1]
    u1 = -(1.5 * e1 + 0.0 * e2) - (2.5 * ed1 + 0.0 * ed2)
    u2 = -(0.0 * e1 + 1.5 * e2) - (0.0 * ed1 + 2.5 * ed2)
    a1, a2 = qd_ddot[0] - u1, qd_ddot[1] - u2
    return m11 * a1 + m12 * a2 + v1, m12 * a1 + m22 * a2 + v2


def pd_part(c: Instance) -> np.ndarray:
    """-(Kp e + Kv e') with the baseline gains, from the controller's own outputs."""
    e1, e2, ed1, ed2 = c.get("error1", "error2", "error_rate1", "error_rate2")
    return np.array([-1.5 * e1 - 2.5 * ed1, -1.5 * e2 - 2.5 * ed2])


def set_ki(c: Instance, **extra: float) -> None:
    names = list(KI) + list(extra)
    c.fmu.setReal([c.vr[n] for n in names], list(KI.values()) + list(extra.values()))


@pytest.mark.parametrize("backend", ["python", "native"])
def test_ki_zero_is_todays_law_to_the_bit(backend, controller_fmu, native_dir):  # noqa: F811
    fmu = controller_fmu if backend == "python" else native_dir / "FiveBarController.fmu"
    c = Instance(fmu, "c")
    c.initialise()
    rng = np.random.default_rng(5)
    for k in range(300):
        q = (2.5 + 0.2 * rng.random(), 0.6 + 0.3 * rng.random())
        w = tuple(rng.normal(size=2))
        c.set(theta11=q[0], theta21=q[1], omega11=w[0], omega21=w[1])
        tau = c.get("tau1", "tau2")
        if backend == "python":
            assert tuple(tau) == todays_torque(q, w, c.time), k
        else:  # the C's operations may round differently: to round-off, not to the bit
            assert np.allclose(tau, todays_torque(q, w, c.time), rtol=1e-12, atol=1e-15), k
        c.step(1e-2)
    c.close()


def run_with_ki(fmu_dir: Path, ki: dict[str, float], stop_time: float = 6.0) -> MemoryRecorder:
    sets = [f"controller.{n}={v!r}" for n, v in ki.items()]
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), sets, stop_time)
    plan = build_system(scenario, open_archives(scenario), observe_all=True)
    names = ["plant.theta11", "plant.theta21", "controller.tau1", "controller.tau2",
             "controller.u1", "controller.u2", "controller.error1", "controller.error2",
             "controller.error_rate1", "controller.error_rate2"]
    recorder = MemoryRecorder(names)
    result = Execution(scenario, plan, [recorder], log_printer=None).run()
    assert result.error is None, result.error
    return recorder


@pytest.mark.slow
def test_ki_nonzero_pythonfmu_and_native_agree(fmu_dir, native_dir, tmp_path):  # noqa: F811
    python = run_with_ki(fmu_dir, KI)
    native = run_with_ki(native_dir, KI)
    mixed = run_with_ki(mixed_dir(tmp_path / "mixed", native_dir, fmu_dir), KI)
    plain = run_with_ki(native_dir, {})
    for name in python.names:
        assert np.max(np.abs(python[name] - native[name])) <= 1e-10, name
        assert np.max(np.abs(python[name] - mixed[name])) <= 1e-10, name
    # u = -Kp e - Kv e' - Ki z with z_k = h sum_{j<k} e_j (the FMUs' default baseline gains)
    e = np.stack([native["controller.error1"], native["controller.error2"]], axis=1)
    ed = np.stack([native["controller.error_rate1"], native["controller.error_rate2"]], axis=1)
    z = np.vstack([[0.0, 0.0], np.cumsum(e[:-1] * 1e-3, axis=0)])
    ki = np.array([[KI["Ki[1,1]"], KI["Ki[1,2]"]], [KI["Ki[2,1]"], KI["Ki[2,2]"]]])
    u = np.stack([native["controller.u1"], native["controller.u2"]], axis=1)
    assert np.max(np.abs(u - (-1.5 * e - 2.5 * ed - z @ ki.T))) <= 1e-12
    assert np.max(np.abs(z @ ki.T)) > 1e-2  # the integral term is not negligible
    assert np.max(np.abs(native["plant.theta11"] - plain["plant.theta11"])) > 1e-4


def test_the_integral_is_part_of_the_native_state(native_dir):  # noqa: F811
    c = Instance(native_dir / "FiveBarController.fmu", "c")
    c.enter()
    set_ki(c)
    c.exit()
    c.set(theta11=2.6, theta21=0.7, omega11=0.0, omega21=0.0)
    for _ in range(200):
        c.step(1e-2)
    state = c.fmu.getFMUstate()
    blob = c.fmu.serializeFMUstate(state)
    tau_saved, t_saved = c.get("tau1", "tau2"), c.time
    for _ in range(100):
        c.step(1e-2)
    later = c.get("tau1", "tau2")
    c.fmu.setFMUstate(c.fmu.deSerializeFMUstate(blob))
    c.time = t_saved
    assert c.get("tau1", "tau2") == tau_saved
    for _ in range(100):
        c.step(1e-2)
    assert c.get("tau1", "tau2") == later
    # and the integral is in it: the same time and inputs without it give another torque
    fresh = Instance(native_dir / "FiveBarController.fmu", "fresh", start_time=3.0)
    fresh.initialise()
    fresh.set(theta11=2.6, theta21=0.7, omega11=0.0, omega21=0.0)
    assert abs(fresh.get("tau1")[0] - later[0]) > 1e-6
    c.fmu.freeFMUstate(state)
    fresh.close()
    c.close()


@pytest.mark.parametrize("backend", ["python", "native"])
def test_the_integral_is_held_while_the_torque_saturates(backend, controller_fmu,
                                                         native_dir):  # noqa: F811
    """Anti-windup: with every step saturated (tau_max tiny, posture far off) u stays the
    PD part; without saturation u = PD - Ki z has moved away from it."""
    fmu = controller_fmu if backend == "python" else native_dir / "FiveBarController.fmu"
    runs = {}
    for name, extra in (("held", {"tau_max": 1e-4}), ("free", {})):
        c = Instance(fmu, name)
        c.enter()
        set_ki(c, **extra)
        c.exit()
        for _ in range(50):
            c.set(theta11=2.3, theta21=1.1, omega11=0.0, omega21=0.0)
            c.get("tau1")
            c.step(1e-2)
        c.set(theta11=2.3, theta21=1.1)
        runs[name] = np.array(c.get("u1", "u2")) - pd_part(c)
        c.close()
    assert np.max(np.abs(runs["held"])) <= 1e-15
    assert np.max(np.abs(runs["free"])) > 1e-3


@pytest.mark.parametrize("backend", ["python", "native"])
def test_written_integral_gains_are_the_controllers_defaults(backend, controller_fmu,
                                                             native_dir, tmp_path):  # noqa: F811
    """resources/gains.json's Ki (fivebar design --integral) is what both back-ends run."""
    import shutil

    from design.fmu_writer import write_gains

    src = controller_fmu if backend == "python" else native_dir / "FiveBarController.fmu"
    fmu = tmp_path / "FiveBarController.fmu"
    shutil.copy2(src, fmu)
    ki = np.array([[0.7, -0.2], [0.1, 0.9]])
    write_gains(fmu, np.diag([2.0, 3.0]), np.diag([2.5, 3.5]), {"test": True}, ki)
    c = Instance(fmu, "c")
    c.initialise()
    assert c.get("Ki[1,1]", "Ki[1,2]", "Ki[2,1]", "Ki[2,2]") == ki.ravel().tolist()
    assert c.get("Kp[2,2]", "Kv[2,2]") == [3.0, 3.5]
    c.close()
