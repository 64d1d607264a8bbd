"""The design stage for any robot file (issue 17): the Lyapunov method for n actuated joints.

Each shipped robot's design is checked here independently of design/verify.py (the LMIs
rebuilt from the returned Q, Y; the ellipsoid and the input bound by sampling its boundary),
and the designed gains close the loop on the generic model (fmu_src/robot PlanarDAE under the
controller's law, fmu_src/robot/control.py, in-process). The 20 s figure of the acceptance
(max |e| from 10 s <= 1e-4 rad) is held on the FMUs by tests/test_robot_acceptance.py;
here a 3 s run is held to the certificate's envelope and the hold floor to its prediction.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from design.errors import (
    DesignError,
    FmuError,
    InfeasibleSpecification,
    SpecificationError,
)
from design.robot_closed_loop import simulate
from design.robot_design import RobotDesignOptions, design_robot
from design.robot_fmu_writer import (
    CIRCLE_NAMES,
    read_robot_circle,
    read_robot_gains,
    write_robot_gains,
)
from design.robot_mismatch import RobotParameterBox, mismatch_at, mismatch_bounds
from design.robot_reference import Circle, default_circle
from fmu_src.robot import interface
from fmu_src.robot.model import load_model

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
NAMES = ("fivebar", "threerrr", "fivebar_vertical")
PAPER_CIRCLE = Circle(0.0, 0.19, 0.01, 1.0, 0.0)  # the paper's (docs/method.md section 3)


def robot_circle(name: str) -> Circle:
    """The file's reference_circle; without one, the five-bar's paper circle, else a 2 cm
    circle around the keyframe's end effector (the contract's default radius, 0.1 x the length
    scale, leaves the 3-RRR's and the vertical five-bar's workspace)."""
    model = load_model(ROBOTS / f"{name}.xml")
    if model.reference_circle is not None:
        return default_circle(model)
    if name == "fivebar":
        return PAPER_CIRCLE
    c = default_circle(model)
    return Circle(c.center_x, c.center_y, 0.02, 1.0, 0.0)


@pytest.fixture(scope="module")
def designs():
    return {n: design_robot(ROBOTS / f"{n}.xml", "lyapunov",
                            RobotDesignOptions(circle=robot_circle(n))) for n in NAMES}


def _sphere(rng, dim: int, count: int) -> np.ndarray:
    z = rng.standard_normal((count, dim))
    return z / np.linalg.norm(z, axis=1, keepdims=True)


@pytest.mark.parametrize("name", NAMES)
def test_lyapunov_design_satisfies_its_lmis_checked_independently(designs, name):
    r = designs[name]
    model = load_model(ROBOTS / f"{name}.xml")
    n = len(model.actuated)
    assert r.Kp.shape == r.Kv.shape == r.Ki.shape == (n, n)
    assert r.verification.passed
    alpha = r.decay_rate
    # closed-loop eigenvalues of e'' = -Kp e - Kv e'
    a_cl = np.block([[np.zeros((n, n)), np.eye(n)], [-r.Kp, -r.Kv]])
    assert np.max(np.linalg.eigvals(a_cl).real) <= -alpha + 1e-7
    # the decay LMI at the returned Q, Y, and K = Y Q^-1
    q, y = r.values["Q"], r.values["Y"]
    a = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, 2 * n))]])
    b = np.vstack([np.zeros((n, n)), np.eye(n)])
    assert np.min(np.linalg.eigvalsh(q)) > 0.0
    lhs = a @ q + b @ y
    assert np.max(np.linalg.eigvalsh(lhs + lhs.T + 2 * alpha * q)) < 0.0
    k = np.hstack([-r.Kp, -r.Kv])
    np.testing.assert_allclose(k @ q, y, atol=1e-8 * np.abs(y).max())
    # the start error lies in the ellipsoid {x' Q^-1 x <= 1}
    p = np.linalg.inv(q)
    x0 = r.start_error
    assert x0 @ p @ x0 <= 1.0
    # sampled boundary of the ellipsoid: |u_k| = |(K x)_k| <= sqrt(gamma) = input_bound,
    # the samples reach close to it, and V decays at rate 2 alpha there
    rng = np.random.default_rng(17)
    chol = np.linalg.cholesky(q)
    xs = _sphere(rng, 2 * n, 4000) @ chol.T  # x' Q^-1 x = 1
    u = np.abs(xs @ k.T)
    assert np.max(u) <= r.input_bound * (1.0 + 1e-9)
    assert np.max(u) >= 0.9 * r.input_bound
    vdot = np.einsum("ij,jk,ik->i", xs, a_cl.T @ p + p @ a_cl, xs)
    assert np.all(vdot <= -2.0 * alpha * np.einsum("ij,jk,ik->i", xs, p, xs) * (1 - 1e-9))
    if r.torque_rule is not None:  # ctrlrange: the input bound derived from the limits
        assert r.input_bound <= r.torque_rule.u_max * (1.0 + 1e-9)


def test_start_error_is_the_reference_at_zero_against_the_keyframe(designs):
    """The five-bar file's start error is the hand-written five-bar's (design/config.py's
    default, from fmu_src/model's own inverse kinematics) with the paper's circle."""
    from design.config import DesignConfig, default_initial_errors

    np.testing.assert_allclose(designs["fivebar"].start_error,
                               default_initial_errors(DesignConfig())[0], atol=1e-10)


def test_fivebar_file_design_is_the_hand_written_five_bar_design():
    """design_robot(fivebar.xml) = `fivebar design --method lyapunov --decay-rate 1.5
    --max-input 10` (the demo's): the same certified peak input (the minimiser's gains are
    not unique, so 1e-10 in x0 moves them by 1e-3), and to the bit the same design when the
    hand-written path is given the file's start error."""
    from design.api import design
    from design.config import DesignConfig

    mine = design_robot(ROBOTS / "fivebar.xml", "lyapunov",
                        RobotDesignOptions(decay_rate=1.5, max_input=10.0, circle=PAPER_CIRCLE))
    config = replace(DesignConfig(), method="lyapunov", decay_rate=1.5, max_input=10.0)
    theirs = design(config)
    assert mine.input_bound == pytest.approx(float(theirs.values["input_bound"]), rel=1e-6)
    same = design(replace(config, initial_errors=(tuple(mine.start_error),)))
    for name in ("Kp", "Kv", "Q", "Y", "gamma"):
        np.testing.assert_array_equal(mine.values[name], same.values[name])


def test_torque_limits_come_from_ctrlrange(designs):
    """The vertical five-bar (ctrlrange +-3 N m, gear 1) gets U = (3 - peak reference torque)
    / max row sum of |M~|; the horizontal five-bar has no ctrlrange, hence no rule."""
    rule = designs["fivebar_vertical"].torque_rule
    assert rule is not None and designs["fivebar"].torque_rule is None
    np.testing.assert_array_equal(rule.limits, [3.0, 3.0])
    assert 0.0 < rule.reference_peak.max() < 3.0  # gravity: the payload is held
    assert rule.u_max == pytest.approx(np.min((3.0 - rule.reference_peak) / rule.mass_row_sum))


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_with_designed_gains_stays_in_the_certificate(designs, name):
    """3 s of the nonlinear closed loop (1 ms steps) on the generic model from the keyframe:
    |x(t)| within the certificate's envelope sqrt(cond P) e^(-alpha t) |x0| plus twice the
    predicted hold floor, inputs within ctrlrange, the closure at round-off."""
    r = designs[name]
    model = load_model(ROBOTS / f"{name}.xml")
    run = simulate(model, r.Kp, r.Kv, 3.0, circle=r.circle)
    p = np.linalg.inv(r.values["Q"])
    envelope = np.sqrt(np.linalg.cond(p)) * np.exp(-r.decay_rate * run.times) \
        * np.linalg.norm(r.start_error)
    slack = 2.0 * np.sqrt(r.n) * r.predicted_floor
    assert np.all(np.linalg.norm(run.errors, axis=1) <= envelope + slack)
    np.testing.assert_allclose(run.errors[0], r.start_error[:r.n], atol=1e-12)
    assert run.max_closure <= 1e-12
    for k, a in enumerate(model.actuators):
        if a.ctrlrange is not None:
            assert np.all(run.inputs[:, k] >= a.ctrlrange[0])
            assert np.all(run.inputs[:, k] <= a.ctrlrange[1])
    assert run.saturated_steps == 0


def test_the_hold_floor_is_predicted_and_kept_below_max_error(designs):
    """The vertical five-bar (gravity, a payload: its torque varies most) needs a higher decay
    rate than 1.5 for the 1 ms hold's floor to stay below 5e-5 rad; started on the reference
    (no transient), the measured error over [1, 2.5] s is the predicted floor to +-40 %."""
    r = designs["fivebar_vertical"]
    assert r.requested_decay_rate == 1.5 < r.decay_rate
    assert r.predicted_floor <= 5e-5
    assert designs["fivebar"].decay_rate == 1.5  # its floor (1.6e-5) is already below
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    run = simulate(model, r.Kp, r.Kv, 2.5, circle=r.circle, on_reference=True)
    measured = run.max_error_after(1.0)
    assert 0.6 * r.predicted_floor <= measured <= 1.4 * r.predicted_floor


# ---------------------------------------------------------------------- the controller FMU
def _description(model) -> str:
    """A modelDescription.xml of `<Model>Controller` from fmu_src/robot/interface.py."""
    variables = interface.controller_variables(model)
    units = sorted({v.unit for v in variables if v.unit})
    rows, outputs = [], []
    for vr, v in enumerate(variables):
        start = "" if v.start is None else f' start="{v.start!r}"'
        unit = f' unit="{v.unit}"' if v.unit else ""
        rows.append(f'    <ScalarVariable name="{v.name}" valueReference="{vr}" '
                    f'causality="{v.causality}" variability="{v.variability}">'
                    f'<Real{unit}{start}/></ScalarVariable>')
        if v.causality == "output":
            outputs.append(vr + 1)
    name = interface.model_identifier(model, "controller")
    unknowns = "".join(f'<Unknown index="{i}"/>' for i in outputs)
    unit_defs = "".join(f'<Unit name="{u}"/>' for u in units)
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" '
            f'modelName="{name}" guid="{{00000000-0000-0000-0000-000000000017}}" '
            f'generationTool="tests">\n  <CoSimulation modelIdentifier="{name}"/>\n'
            f'  <UnitDefinitions>{unit_defs}</UnitDefinitions>\n  <ModelVariables>\n'
            + "\n".join(rows) + "\n  </ModelVariables>\n  <ModelStructure><Outputs>"
            f"{unknowns}</Outputs><InitialUnknowns>{unknowns}</InitialUnknowns>"
            "</ModelStructure>\n</fmiModelDescription>\n")


def _controller_fmu(tmp_path: Path, name: str) -> Path:
    model = load_model(ROBOTS / f"{name}.xml")
    fmu = tmp_path / f"{interface.model_identifier(model, 'controller')}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", _description(model))
        z.writestr("resources/keep.txt", "other entries are kept")
    return fmu


def test_design_writes_n_by_n_gains_into_the_robot_controller(tmp_path):
    fmu = _controller_fmu(tmp_path, "threerrr")
    before = zipfile.ZipFile(fmu).read("modelDescription.xml").decode()
    r = design_robot(ROBOTS / "threerrr.xml", "lyapunov",
                     RobotDesignOptions(circle=robot_circle("threerrr")), controller=fmu)
    gains = read_robot_gains(fmu)
    np.testing.assert_array_equal(gains["Kp"], r.Kp)  # 17 digits: the doubles round-trip
    np.testing.assert_array_equal(gains["Kv"], r.Kv)
    np.testing.assert_array_equal(gains["Ki"], np.zeros((3, 3)))
    with zipfile.ZipFile(fmu) as z:
        after = z.read("modelDescription.xml").decode()
        assert json.loads(z.read("resources/gains.json"))["Kp"] == r.Kp.tolist()
        record = json.loads(z.read("resources/design.json"))
        assert z.read("resources/keep.txt") == b"other entries are kept"
    assert record["robot"] == "ThreeRRR" and record["actuators"] == ["tau1", "tau2", "tau3"]
    c = r.circle  # the circle the gains were designed on (tests/test_robot_design_circle.py)
    assert read_robot_circle(fmu) == (c.center_x, c.center_y, c.radius, c.rate, c.phase)
    # only the gains' and the circle's start attributes changed
    names = ("Kp[", "Kv[", "Ki[") + tuple(f'name="{n}"' for n in CIRCLE_NAMES)

    def strip(text: str) -> list[str]:
        return [line for line in text.splitlines() if not any(n in line for n in names)]

    assert strip(before) == strip(after)


def test_a_design_is_not_written_into_another_robots_controller(tmp_path):
    fmu = _controller_fmu(tmp_path, "fivebar")
    before = fmu.read_bytes()
    with pytest.raises(FmuError, match="not of robot ThreeRRR"):
        design_robot(ROBOTS / "threerrr.xml", "lyapunov",
                     RobotDesignOptions(circle=robot_circle("threerrr")), controller=fmu)
    with pytest.raises(FmuError, match="2 x 2 gains but the design is for 3"):
        write_robot_gains(fmu, np.eye(3), np.eye(3))
    assert fmu.read_bytes() == before  # untouched
    with pytest.raises(FmuError, match="does not exist"):
        write_robot_gains(tmp_path / "missing.fmu", np.eye(2), np.eye(2))


# ---------------------------------------------------------------------- bad input
def test_bad_requests_are_one_clear_error(tmp_path):
    with pytest.raises(SpecificationError, match="does not exist"):
        design_robot(tmp_path / "none.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco model='x'><worldbody><body name='b'><joint type='ball'/>"
                   "</body></worldbody></mujoco>")
    with pytest.raises(SpecificationError, match=r"robot file: .*bad.xml:\d+"):
        design_robot(bad)
    for method in ("theorem1", "nonsense"):
        with pytest.raises(SpecificationError, match=f"--method {method} is not available"):
            design_robot(ROBOTS / "fivebar.xml", method)
    with pytest.raises(SpecificationError, match="not reachable|reference cannot be followed"):
        design_robot(ROBOTS / "fivebar.xml", "lyapunov",
                     RobotDesignOptions(circle=Circle(0.0, 0.19, 0.5, 1.0, 0.0)))
    with pytest.raises(SpecificationError, match="decay rate"):
        design_robot(ROBOTS / "fivebar.xml", "lyapunov", RobotDesignOptions(decay_rate=-1.0))


def test_a_torque_limit_below_the_reference_is_refused(tmp_path):
    text = (ROBOTS / "fivebar_vertical.xml").read_text().replace('ctrlrange="-3 3"',
                                                                  'ctrlrange="-0.2 0.2"')
    weak = tmp_path / "weak.xml"
    weak.write_text(text)
    with pytest.raises(SpecificationError, match=r"needs \|tau\d\| up to .* above its limit 0.2"):
        design_robot(weak, "lyapunov", RobotDesignOptions(circle=robot_circle(
            "fivebar_vertical")))


def test_an_infeasible_decay_rate_names_the_best_verified_one():
    options = RobotDesignOptions(decay_rate=20.0, max_input=2.0, circle=PAPER_CIRCLE,
                                 max_error=None)
    with pytest.raises(InfeasibleSpecification) as info:
        design_robot(ROBOTS / "fivebar.xml", "lyapunov", options)
    best = info.value.best
    assert best is not None and 0.0 < best < 20.0
    ok = design_robot(ROBOTS / "fivebar.xml", "lyapunov", replace(options, decay_rate=best))
    assert ok.verification.passed and ok.input_bound <= 2.0 * (1 + 1e-9)
    assert isinstance(info.value, DesignError)


# ---------------------------------------------------------------------- robust: the mismatch
def test_fivebar_file_mismatch_is_the_hand_written_five_bars():
    """The robot path's bounds of Delta = I - M^-1 M^ and |w| for link12.mass, link22.mass
    ±20 % are the hand-written five-bar's (design/uncertainty.py, m12, m22 ±20 %): both grids
    reach the same extremes."""
    from design.config import DesignConfig
    from design.uncertainty import ParameterBox, mismatch_polytope

    model = load_model(ROBOTS / "fivebar.xml")
    mine = mismatch_bounds(model, RobotParameterBox((("link12.mass", 0.2),
                                                     ("link22.mass", 0.2))), PAPER_CIRCLE)
    config = DesignConfig()
    theirs = mismatch_polytope(config.params, config.reference,
                               ParameterBox((("m12", 0.2), ("m22", 0.2))))
    np.testing.assert_allclose(mine.grid_delta_bounds, theirs.grid_delta_bounds, rtol=1e-6,
                               atol=1e-12)
    assert mine.grid_wbar == pytest.approx(theirs.grid_wbar, rel=1e-6)
    assert mine.n_vertices == 16


def test_gravity_uncertainty_is_a_pure_disturbance():
    """gravity_y 10 % off leaves M~ alone (Delta = 0) and puts w = M~^-1 (G~ - G~^) =
    0.1 M~^-1 G~^ on e'' (the hanging payload's weight)."""
    from fmu_src.robot.reduction import reduced_dynamics

    model = load_model(ROBOTS / "fivebar_vertical.xml")
    plant = RobotParameterBox((("gravity_y", 0.1),)).plant(model, np.array([0.1]))
    assert plant.gravity[1] == pytest.approx(1.1 * model.gravity[1])
    q = np.array(model.qpos0)
    act, pas = list(model.actuated), list(model.passive)
    qd_a, qdd = np.array([0.3, -0.2]), np.array([1.0, 2.0])
    delta, w = mismatch_at(model, plant, q[act], qd_a, qdd, q[pas])
    from fmu_src.robot.reduction import newton_closure

    red = reduced_dynamics(model, newton_closure(model, q[act], q[pas])[0], qd_a)
    np.testing.assert_allclose(delta, 0.0, atol=1e-14)
    np.testing.assert_allclose(w, 0.1 * np.linalg.solve(red.M, red.G), rtol=1e-10)


def test_uncertainty_names_are_the_robots_parameters():
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    for box, text in (((("m12", 0.2),), "has no such parameter"),
                      ((("payload.mass", 1.5),), "fraction in"),
                      ((("link11.com_y", 0.2),), "is 0 in the nominal model"),
                      ((("payload.mass", 0.1), ("payload.mass", 0.2)), "given twice")):
        with pytest.raises(SpecificationError, match=text):
            RobotParameterBox(box).check(model)


def test_diagonal_design_for_three_joints_decouples_the_gains():
    """--diagonal for n = 3: Q and Y = K Q zero between joints, so Kp, Kv are diagonal and
    still K Q = Y (the structure, not a rounding of a coupled K)."""
    r = design_robot(ROBOTS / "threerrr.xml", "lyapunov",
                     RobotDesignOptions(diagonal=True, circle=robot_circle("threerrr")))
    assert r.verification.passed
    for g in (r.Kp, r.Kv):
        np.testing.assert_array_equal(g, np.diag(np.diag(g)))
    q, y = r.values["Q"], r.values["Y"]
    np.testing.assert_allclose(np.hstack([-r.Kp, -r.Kv]) @ q, y, atol=1e-7 * np.abs(y).max())


# ---------------------------------------------------------------------- robust: the design
def test_robust_without_uncertainty_is_the_lyapunov_design():
    lyap = design_robot(ROBOTS / "fivebar.xml", "lyapunov", RobotDesignOptions(
        max_input=10.0, circle=PAPER_CIRCLE, max_error=None))
    rob = design_robot(ROBOTS / "fivebar.xml", "robust", RobotDesignOptions(
        max_input=10.0, circle=PAPER_CIRCLE))
    np.testing.assert_allclose(rob.Kp, lyap.Kp, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(rob.Kv, lyap.Kv, rtol=1e-6, atol=1e-9)
    assert rob.bound is None and rob.method == "robust"


def test_robust_five_bar_file_is_the_hand_written_robust_design():
    """link12.mass, link22.mass ±20 % on the file = m12, m22 ±20 % on the hand-written model:
    the same polytope, hence the same certified bound (decay 0.5, U = 10)."""
    from design.config import DesignConfig, default_initial_errors
    from design.robust import RobustOptions, build_robust
    from design.uncertainty import ParameterBox, mismatch_polytope

    mine = design_robot(ROBOTS / "fivebar.xml", "robust", RobotDesignOptions(
        decay_rate=0.5, max_input=10.0, circle=PAPER_CIRCLE,
        uncertainty=(("link12.mass", 0.2), ("link22.mass", 0.2))))
    config = DesignConfig()
    poly = mismatch_polytope(config.params, config.reference,
                             ParameterBox((("m12", 0.2), ("m22", 0.2))))
    problem = build_robust(poly, RobustOptions(), default_initial_errors(config), 10.0)
    problem.compile("CLARABEL")
    theirs = problem.solve(0.5)
    assert mine.verification.passed
    assert mine.bound == pytest.approx(float(theirs.values["bound"]), rel=1e-3)


def test_robust_vertical_five_bar_holds_its_bound_on_a_perturbed_plant():
    """Damping of theta11 +50 % and link12's inertia +20 % (a vertex of the box) in the
    plant, the controller nominal: after the transient the error stays within the certified
    ultimate bound (2.5e-3 rad; measured 3.7e-4 on [1, 2] s, 1.8e-5 with the nominal
    plant), the inputs within ctrlrange."""
    from fmu_src.robot.model import with_parameters

    box = (("theta11.damping", 0.5), ("link12.Izz", 0.2))
    r = design_robot(ROBOTS / "fivebar_vertical.xml", "robust", RobotDesignOptions(
        decay_rate=0.5, circle=robot_circle("fivebar_vertical"), uncertainty=box))
    assert r.verification.passed and r.bound is not None
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    plant = with_parameters(model, {"theta11.damping": 0.02 * 1.5, "link12.Izz": 0.0017 * 1.2})
    run = simulate(model, r.Kp, r.Kv, 2.0, circle=r.circle, plant_model=plant)
    late = run.times >= 1.0
    assert np.max(np.linalg.norm(run.errors[late], axis=1)) <= r.bound
    assert np.all(np.abs(run.inputs) <= 3.0)


def test_the_polytope_for_three_joints_is_refused_with_the_vertex_count():
    """Asked for explicitly, the 3-RRR's entry-wise polytope (512 vertices) is refused with the
    count and the way out (the norm-bounded form, which "auto" takes:
    tests/test_robot_design_norm.py)."""
    with pytest.raises(SpecificationError, match=r"2\^9 = 512 vertices.*norm-bounded"):
        design_robot(ROBOTS / "threerrr.xml", "robust", RobotDesignOptions(
            circle=robot_circle("threerrr"), uncertainty=(("platform.mass", 0.2),),
            robust_form="polytope"))
    with pytest.raises(SpecificationError, match="needs method robust"):
        design_robot(ROBOTS / "fivebar.xml", "lyapunov", RobotDesignOptions(
            circle=PAPER_CIRCLE, uncertainty=(("link12.mass", 0.2),)))


def test_robot_uncertainty_text_names_robot_parameters():
    from design.robot_mismatch import parse_robot_uncertainty

    assert parse_robot_uncertainty(["payload.mass=±20%", "plant.theta11.damping=+-50%"]) == (
        ("payload.mass", 0.2), ("theta11.damping", 0.5))
    with pytest.raises(SpecificationError, match="NAME=±P%"):
        parse_robot_uncertainty(["payload.mass=20"])
