"""FiveBarController.fmu and the model behind it: reference, control law, closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import handwritten_kinematics as hand_kin
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_helpers import Instance
from handwritten_dynamics import constrained_accelerations
from scipy.linalg import expm
from test_plant_fmu import c_host, host_signal, run_in_c_host  # noqa: F401  (fixture)

from cosim.reference_loop import closed_loop
from fmu_src.model import kinematics as k
from fmu_src.model.control import PAPER_KP, PAPER_KV, Gains, computed_torque
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active

P = FiveBarParameters()
REF = CircleReference()
ACTIVE = ("theta11", "theta21", "omega11", "omega21")
GAIN_NAMES = [f"{m}[{i},{j}]" for m in ("Kp", "Kv") for i in (1, 2) for j in (1, 2)]


def gain_values(kp, kv) -> dict[str, float]:
    flat = [kp[0][0], kp[0][1], kp[1][0], kp[1][1], kv[0][0], kv[0][1], kv[1][0], kv[1][1]]
    return dict(zip(GAIN_NAMES, flat, strict=True))


# ------------------------------------------------------------------ reference
def test_reference_stays_on_the_circle_and_its_derivatives_match_finite_differences():
    h = 1e-5
    for t in np.linspace(0.0, 2 * math.pi, 37):
        qd, qd_dot, qd_ddot = desired_active(P, REF, t)
        th12 = k.chain_inverse_kinematics(P, 1, *REF.point(t)[:2], "left")[1]
        th22 = k.chain_inverse_kinematics(P, 2, *REF.point(t)[:2], "right")[1]
        e1x, e1y, e2x, e2y = hand_kin.chain_tips(P, (qd[0], qd[1], th12, th22))
        for x, y in ((e1x, e1y), (e2x, e2y)):
            assert abs(math.hypot(x - REF.center_x, y - REF.center_y) - REF.radius) < 1e-12
        before, after = desired_active(P, REF, t - h), desired_active(P, REF, t + h)
        for i in range(2):
            assert (after[0][i] - before[0][i]) / (2 * h) == pytest.approx(qd_dot[i], abs=1e-8)
            assert (after[1][i] - before[1][i]) / (2 * h) == pytest.approx(qd_ddot[i], abs=1e-8)
    # the paper's posture: chain 1 elbow-left, chain 2 elbow-right
    qd0 = desired_active(P, REF, 0.0)[0]
    assert 2.6 < qd0[0] < 2.9 and 0.2 < qd0[1] < 0.5


# ------------------------------------------------------------------ control law
def test_computed_torque_gives_the_commanded_acceleration_on_the_full_dae():
    """Applied to the index-1 DAE, tau yields q~'' = q~d'' - u exactly (perfect model)."""
    rng = np.random.default_rng(3)
    gains = Gains(Kp=PAPER_KP, Kv=PAPER_KV)
    for _ in range(50):
        th11, th21 = 2.3 + rng.normal(scale=0.3), 1.1 + rng.normal(scale=0.3)
        w = rng.normal(scale=0.5, size=2)
        t = rng.uniform(0, 10)
        qd, qd_dot, qd_ddot = desired_active(P, REF, t)
        out = computed_torque(P, gains, (th11, th21), tuple(w), qd, qd_dot, qd_ddot)
        q = (th11, th21, *out.passive)
        w_full = (w[0], w[1], *k.passive_rates(P, q, w[0], w[1]))
        qdd, _ = constrained_accelerations(P, q, w_full, out.tau)
        expected = np.array(qd_ddot) - np.array(out.u)
        assert np.max(np.abs(qdd[:2] - expected)) < 1e-10 * max(1.0, np.max(np.abs(expected)))
        e = np.array(qd) - [th11, th21]
        ed = np.array(qd_dot) - w
        assert np.allclose(out.u, -np.array(PAPER_KP) @ e - np.array(PAPER_KV) @ ed,
                           atol=1e-14)


def test_a_reference_crossing_pi_gives_no_2pi_jump_in_the_error():
    """IK angles live in (-pi, pi], the plant's are continuous: the error is the shortest
    angular difference (a circle left of the bases puts theta11_ref across pi)."""
    ref = CircleReference(center_x=-0.1, center_y=0.18, radius=0.01)
    angles = [desired_active(P, ref, t)[0][0] for t in np.linspace(0, 2 * math.pi, 200)]
    assert max(angles) > 3.1 and min(angles) < -3.1  # the reference does cross pi
    qd, qd_dot, qd_ddot = desired_active(P, ref, 3.3)
    measured = (qd[0] + 2 * math.pi - 0.01 if qd[0] < 0 else qd[0] - 2 * math.pi + 0.01,
                qd[1])  # the same posture, one turn away, 0.01 rad off
    out = computed_torque(P, Gains(), measured, qd_dot, qd, qd_dot, qd_ddot)
    assert abs(out.error[0]) == pytest.approx(0.01, abs=1e-12)


def test_saturation_limits_the_torque():
    qd, qd_dot, qd_ddot = desired_active(P, REF, 0.0)
    out = computed_torque(P, Gains(Kp=((50.0, 0), (0, 50.0))), (2.3, 1.1), (0.0, 0.0),
                          qd, qd_dot, qd_ddot, tau_max=0.01)
    assert max(map(abs, out.tau)) == pytest.approx(0.01)


# ------------------------------------------------------------------ the FMU
def test_fmpy_validation_and_declared_feedthrough(controller_fmu: Path) -> None:
    assert validate_fmu(str(controller_fmu)) == []
    md = read_model_description(str(controller_fmu))
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    # the external reference's inputs (reference_kind = 'external') reach the torque and the
    # reference outputs; the measurements reach the torque and the errors
    external = ["theta11_d", "theta21_d", "omega11_d", "omega21_d", "alpha11_d", "alpha21_d"]
    assert deps["tau1"] == deps["tau2"] == deps["u1"] == sorted(ACTIVE + tuple(external))
    assert deps["error1"] == ["theta11", "theta11_d"]
    assert deps["error_rate2"] == ["omega21", "omega21_d"]
    assert deps["theta11_ref"] == ["theta11_d"] and deps["omega21_ref"] == ["omega21_d"]
    assert deps["x_ref"] == deps["y_ref"] == ["theta11_d", "theta21_d"]
    names = {v.name: v for v in md.modelVariables}
    for name in GAIN_NAMES:
        assert names[name].variability == "tunable" and names[name].causality == "parameter"
    for name in ("l11", "m22", "center_x", "center_y", "radius", "angular_rate", "phase",
                 "tau_max", "assembly_mode", "working_mode1", "working_mode2"):
        assert names[name].causality == "parameter"
    assert names["theta11"].start == "2.3" and names["theta21"].start == "1.1"
    assert all(v.unit for v in md.modelVariables if v.type == "Real")


def test_internal_default_gains_equal_the_model_description(controller_fmu: Path) -> None:
    md = read_model_description(str(controller_fmu))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.name in GAIN_NAMES}
    ctrl = Instance(controller_fmu, "ctrl")
    ctrl.initialise()
    assert dict(zip(GAIN_NAMES, ctrl.get(*GAIN_NAMES), strict=True)) == starts
    ctrl.close()


def test_outputs_are_available_before_any_step_and_follow_the_inputs(controller_fmu):
    ctrl = Instance(controller_fmu, "ctrl")
    ctrl.enter()
    tau_init = ctrl.get("tau1", "tau2")  # a master may read outputs in initialisation mode
    assert all(math.isfinite(x) for x in tau_init)
    ctrl.exit()
    ctrl.set(theta11=2.31)
    moved = ctrl.get("tau1", "tau2", "error1")
    assert moved[:2] != tau_init  # direct feedthrough, no doStep needed
    qd = desired_active(P, REF, 0.0)[0]
    assert moved[2] == pytest.approx(qd[0] - 2.31, abs=1e-15)
    ctrl.step(0.5)
    assert ctrl.get("x_ref", "y_ref") == pytest.approx(list(REF.point(0.5)[:2]), abs=1e-15)
    ctrl.close()


def couple(plant_fmu: Path, controller_fmu: Path, gains: dict[str, float], stop: float,
           h: float = 1e-3) -> dict[str, np.ndarray]:
    """Plant and controller FMUs in one process: controller evaluated before each plant step."""
    plant, ctrl = Instance(plant_fmu, "plant"), Instance(controller_fmu, "controller")
    plant.initialise()
    ctrl.enter()
    ctrl.fmu.setReal([ctrl.vr[n] for n in gains], list(gains.values()))
    ctrl.exit()
    rows = {n: [] for n in ("theta11", "theta21", "error1", "error2", "error_rate1",
                            "error_rate2", "closure")}
    for kk in range(round(stop / h) + 1):
        measured = plant.get(*ACTIVE)
        ctrl.set(**dict(zip(ACTIVE, measured, strict=True)))
        tau1, tau2, e1, e2, ed1, ed2 = ctrl.get("tau1", "tau2", "error1", "error2",
                                                "error_rate1", "error_rate2")
        px, py = plant.get("constraint_x", "constraint_y")
        for n, v in zip(rows, (*measured[:2], e1, e2, ed1, ed2, max(abs(px), abs(py))),
                        strict=True):
            rows[n].append(v)
        if kk == round(stop / h):
            break
        plant.set(tau1=tau1, tau2=tau2)
        ctrl.step(h)
        plant.step(h)
    plant.close()
    ctrl.close()
    return {n: np.array(v) for n, v in rows.items()}


def test_fmu_loop_equals_the_model_loop_and_the_linear_error_system(plant_fmu, controller_fmu):
    stop, h = 3.0, 1e-3
    gains = gain_values(PAPER_KP, PAPER_KV)
    fmi = couple(plant_fmu, controller_fmu, gains, stop, h)
    direct = closed_loop(stop, h, gains=Gains(Kp=PAPER_KP, Kv=PAPER_KV))
    assert np.max(np.abs(fmi["theta11"] - direct.theta[:, 0])) < 1e-9
    assert np.max(np.abs(fmi["theta21"] - direct.theta[:, 1])) < 1e-9
    # e'' = u, u = -Kp e - Kv e' (paper eqs. 9, 16), sampled with a hold: u_k held over each
    # step gives x_k+1 = (Ad - Bd K) x_k. The torque, not u, is what is held, so the FMU loop
    # differs from it by the variation of M~ and V~ within a step; the continuous flow
    # expm(A t) x0 is further off (the hold's O(h) delay).
    kp, kv = np.array(PAPER_KP), np.array(PAPER_KV)
    x0 = np.array([fmi["error1"][0], fmi["error2"][0], fmi["error_rate1"][0],
                   fmi["error_rate2"][0]])
    i2, z2 = np.eye(2), np.zeros((2, 2))
    ad = np.block([[i2, h * i2], [z2, i2]])
    bd = np.vstack([0.5 * h * h * i2, h * i2])
    held = ad - bd @ np.hstack([kp, kv])
    flow = expm(np.block([[z2, i2], [-kp, -kv]]) * h)
    x_held, x_flow, worst_held, worst_flow = x0.copy(), x0.copy(), 0.0, 0.0
    for kk in range(len(fmi["error1"])):
        e_fmu = np.array([fmi["error1"][kk], fmi["error2"][kk]])
        worst_held = max(worst_held, np.max(np.abs(x_held[:2] - e_fmu)))
        worst_flow = max(worst_flow, np.max(np.abs(x_flow[:2] - e_fmu)))
        x_held, x_flow = held @ x_held, flow @ x_flow
    scale = np.max(np.abs(x0))
    assert worst_held < 1e-4 * scale
    assert worst_flow < 2e-3 * scale


@pytest.mark.slow
@pytest.mark.parametrize("kp, kv", [(((1.5, 0.0), (0.0, 1.5)), ((2.5, 0.0), (0.0, 2.5))),
                                    (PAPER_KP, PAPER_KV)], ids=["baseline", "paper-lmi"])
def test_paper_scenario_tracks(plant_fmu, controller_fmu, kp, kv) -> None:
    rows = couple(plant_fmu, controller_fmu, gain_values(kp, kv), 20.0)
    error = np.maximum(np.abs(rows["error1"]), np.abs(rows["error2"]))
    assert error[0] > 0.3  # the paper's start is far from the reference
    assert np.max(error[10000:]) < 2e-4
    assert np.max(rows["closure"]) < 1e-12


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "parameters, cause",
    [({"radius": 0.2}, "leaves the workspace"),
     ({"Kp[1,2]": math.nan}, "Kp[1,2]"),
     ({"l11": 0.0}, "l11")],
)
def test_bad_set_up_is_refused_at_initialisation(controller_fmu, parameters, cause) -> None:
    ctrl = Instance(controller_fmu, "bad")
    ctrl.enter()
    ctrl.fmu.setReal([ctrl.vr[n] for n in parameters], list(parameters.values()))
    with pytest.raises(FMICallException):
        ctrl.exit()
    assert cause in ctrl.messages()


@pytest.mark.parametrize(
    "inputs, cause",
    [({"theta11": math.nan}, "theta11 = nan"),
     ({"omega21": math.inf}, "omega21 = inf"),
     # th11 = th21 folds both chains onto each other (the branch point); next to it the
     # distal links are nearly aligned (a parallel singularity)
     ({"theta11": 1.5, "theta21": 1.5}, "branch point"),
     ({"theta11": 1.5, "theta21": 1.5001}, "parallel singularity")],
)
def test_bad_measurements_give_an_error_naming_the_cause(controller_fmu, inputs, cause):
    ctrl = Instance(controller_fmu, "bad")
    ctrl.initialise()
    ctrl.set(**inputs)
    with pytest.raises(FMICallException):
        ctrl.get("tau1")
    assert cause in ctrl.messages()


def test_a_non_python_host_runs_the_controller(c_host, controller_fmu, tmp_path) -> None:  # noqa: F811
    outputs = ["tau1", "tau2", "error1", "u2"]
    bases = {"theta11": 2.3, "theta21": 1.1, "omega11": 0.0, "omega21": 0.0}
    table = run_in_c_host(c_host, controller_fmu, tmp_path, 200, 1e-3, 0.01, bases, outputs)
    ctrl = Instance(controller_fmu, "reference")
    ctrl.initialise()
    for kk in range(201):
        assert np.allclose(table[kk, 1:], ctrl.get(*outputs), rtol=0, atol=1e-13), kk
        values = host_signal(kk * 1e-3, list(bases.values()), 0.01)
        ctrl.set(**dict(zip(bases, values, strict=True)))
        ctrl.step(1e-3)
    ctrl.close()


def test_controller_refuses_bad_communication_points(controller_fmu) -> None:
    ctrl = Instance(controller_fmu, "steps")
    ctrl.initialise()
    for t, h, cause in ((math.nan, 1e-3, "must be finite"), (0.0, -5.0, "step positive"),
                        (100.0, 1e-3, "communication points must follow")):
        with pytest.raises(FMICallException, match="discard"):
            ctrl.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        assert cause in ctrl.messages()
    ctrl.step(1e-3)  # the right time still works
    assert ctrl.get("x_ref")[0] == pytest.approx(REF.point(1e-3)[0], abs=1e-15)


def test_assembly_mode_that_cannot_track_the_reference_is_refused(controller_fmu) -> None:
    """The default working modes put the paper's reference in the 'up' assembly."""
    ctrl = Instance(controller_fmu, "modes")
    ctrl.enter()
    ctrl.fmu.setString([ctrl.vr["assembly_mode"]], ["down"])
    with pytest.raises(FMICallException):
        ctrl.exit()
    assert "reference in assembly mode 'up' but assembly_mode = 'down'" in ctrl.messages()


def test_gains_are_tunable_during_the_run_but_fixed_parameters_are_not(controller_fmu):
    ctrl = Instance(controller_fmu, "tune")
    ctrl.initialise()
    ctrl.step(1e-3)
    e1, e2, ed1, ed2, u1 = ctrl.get("error1", "error2", "error_rate1", "error_rate2", "u1")
    ctrl.set(Kp_1_1=10.0)
    u1_new = ctrl.get("u1")[0]
    assert u1_new == pytest.approx(-(10.0 * e1 + 0.0 * e2) - (2.5 * ed1), rel=1e-12)
    assert u1_new != u1
    with pytest.raises(FMICallException) as refused:  # fmi2Error, not Fatal: it goes on
        ctrl.set(radius=0.02)
    assert refused.value.status == 3
    assert (3, f"{ctrl.fmu.instanceName}: parameter radius is fixed and cannot be set "
            "after initialisation; set it before fmi2ExitInitializationMode (or reset "
            "the instance)") in ctrl.log
    assert ctrl.get("radius") == [0.01]  # unchanged: the reference still uses 0.01 m
    ctrl.step(1e-3)
