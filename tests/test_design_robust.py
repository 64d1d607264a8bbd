"""Issue 12: the robust design (docs/robust.md): the error system with a wrong inertial model,
its polytope, the certified bound, and the co-simulation that checks it."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import shutil
import zipfile

import numpy as np
import pytest
from handwritten_dynamics import reduced_model
from test_design_cli import run

from cosim.pipeline.robust_vertices import run_vertices, vertex_runner
from design.api import design
from design.cli import add_design_arguments, config_from_args
from design.config import DesignConfig
from design.errors import NotCertified, SpecificationError
from design.robust_verify import check_vertex_runs, closed_loops
from design.uncertainty import (
    ParameterBox,
    mismatch,
    mismatch_polytope,
    parse_uncertainty,
    random_mismatch,
    sample_configurations,
)
from design.verify import Verification
from design.vertex_runs import VertexRun
from fmu_src.model.control import Gains, computed_torque
from fmu_src.model.kinematics import passive_angles
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active

NOMINAL = FiveBarParameters()
REF = CircleReference()
SIX = ("m11", "m12", "m21", "m22", "Iz12", "Iz22")  # masses and distal inertias (issue 12)
TWO = ParameterBox((("m12", 0.2), ("m22", 0.2)))


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    return parser.parse_args(list(argv))


# ------------------------------------------------------------------ the error system (R1-R6)
def test_the_reduced_model_is_linear_in_the_masses_and_inertias():
    """(R6): M^ + sum d_k dM/dd_k and the rate quadratics rebuild the plant's own M~, V~."""
    box = ParameterBox(tuple((n, 0.3) for n in ("m11", "m12", "Iz21", "Iz22")))
    rng = np.random.default_rng(3)
    s = sample_configurations(NOMINAL, REF, box, np.array([0.7, 2.9]),
                              np.array([[0.02, -0.03], [-0.04, 0.01]]))
    for _ in range(5):
        d = (2 * rng.random(4) - 1) * 0.3
        plant = box.plant(NOMINAL, d)
        r = rng.normal(size=2)
        for c, (t, e) in enumerate([(0.7, (0.02, -0.03)), (0.7, (-0.04, 0.01)),
                                    (2.9, (0.02, -0.03)), (2.9, (-0.04, 0.01))]):
            qd = desired_active(NOMINAL, REF, t)[0]
            th11, th21 = qd[0] - e[0], qd[1] - e[1]
            q4 = (th11, th21, *passive_angles(NOMINAL, th11, th21, "up"))
            true, hat = reduced_model(plant, q4, *r), reduced_model(NOMINAL, q4, *r)
            m = s.m_hat[c] + np.tensordot(d, s.m_k[c], axes=1)
            assert np.allclose(m, true.mass, rtol=1e-12, atol=1e-15)
            mono = np.array([r[0] ** 2, r[0] * r[1], r[1] ** 2, 1.0])
            dv = np.tensordot(d, s.v_k[c] @ mono, axes=1)
            assert np.allclose(dv, true.velocity - hat.velocity, rtol=1e-10, atol=1e-16)
            assert np.max(np.abs(true.velocity - hat.velocity)) > 1e-6  # not vacuous


def test_the_mismatch_basis_keeps_a_rate_free_term(monkeypatch):
    """h = V~ + G~ + F~ q~': a gravity term, linear in the masses and free of the rates, is
    rebuilt by the basis too (the paper's robot is horizontal, so the generated h has none:
    one is added here, m12 g cos(th11) and -m22 g, as a vertical robot's would be)."""
    import design.uncertainty as U

    generated = U.torque_terms

    def with_gravity(p, sc, w):
        m11, m12, m22, h1, h2 = generated(p, sc, w)
        return m11, m12, m22, h1 + 9.81 * p.m12 * sc[0], h2 - 9.81 * p.m22

    monkeypatch.setattr(U, "torque_terms", with_gravity)
    box = ParameterBox((("m12", 0.3), ("m22", 0.2), ("Iz12", 0.3)))
    s = sample_configurations(NOMINAL, REF, box, np.array([1.3]), np.array([[0.02, -0.01]]))
    qd = desired_active(NOMINAL, REF, 1.3)[0]
    th11, th21 = qd[0] - 0.02, qd[1] + 0.01
    th12, th22 = passive_angles(NOMINAL, th11, th21, "up")
    sc = tuple(f(a) for a in (th11, th12, th21, th22) for f in (math.cos, math.sin))
    rng = np.random.default_rng(5)
    for _ in range(4):
        d, r = (2 * rng.random(3) - 1) * 0.2, rng.normal(size=2)
        true = np.array(with_gravity(box.plant(NOMINAL, d), sc, r)[3:])
        hat = np.array(with_gravity(NOMINAL, sc, r)[3:])
        mono = np.array([r[0] ** 2, r[0] * r[1], r[1] ** 2, 1.0])
        assert np.allclose(np.tensordot(d, s.v_k[0] @ mono, axes=1), true - hat,
                           rtol=1e-10, atol=1e-14)


def test_the_error_system_with_mismatch_is_what_the_plant_does():
    """(R4): e'' = G u + w with the plant's true acceleration under the controller's torque
    (nominal model), at random states, plants and gains."""
    box = ParameterBox(tuple((n, 0.25) for n in SIX))
    rng = np.random.default_rng(7)
    for _ in range(6):
        t = float(rng.random() * 6.0)
        e = (2 * rng.random(2) - 1) * 0.04
        ed = (2 * rng.random(2) - 1) * 0.15
        d = (2 * rng.random(6) - 1) * 0.25
        plant = box.plant(NOMINAL, d)
        kp, kv = rng.normal(size=(2, 2)) + 3 * np.eye(2), rng.normal(size=(2, 2)) + 2 * np.eye(2)
        qd, qd_dot, qd_ddot = desired_active(NOMINAL, REF, t)
        q = (qd[0] - e[0], qd[1] - e[1])
        w = (qd_dot[0] - ed[0], qd_dot[1] - ed[1])
        out = computed_torque(NOMINAL, Gains(tuple(map(tuple, kp)), tuple(map(tuple, kv))),
                              q, w, qd, qd_dot, qd_ddot)
        q4 = (*q, *passive_angles(NOMINAL, *q, "up"))
        acc = reduced_model(plant, q4, *w).accelerations(*out.tau)
        e_ddot = np.array(qd_ddot) - np.array(acc)
        s = sample_configurations(NOMINAL, REF, box, np.array([t]), e[None])
        delta, w_norm = mismatch(s, d[None], ed[None])
        m = s.m_hat[0] + np.tensordot(d, s.m_k[0], axes=1)
        mono = np.array([w[0] ** 2, w[0] * w[1], w[1] ** 2, 1.0])
        dist = delta[0, 0] @ qd_ddot + np.linalg.solve(m, np.tensordot(d, s.v_k[0] @ mono,
                                                                       axes=1))
        u = np.array(out.u)
        assert np.allclose(e_ddot, (np.eye(2) - delta[0, 0]) @ u + dist, rtol=1e-9,
                           atol=1e-12)
        # the disturbance the polytope bounds is this one: |e'' - G u|
        assert w_norm[0, 0] == pytest.approx(
            np.linalg.norm(e_ddot - (np.eye(2) - delta[0, 0]) @ u), rel=1e-8)
        assert np.max(np.abs(delta[0, 0])) > 1e-3  # a real mismatch


def test_the_polytope_covers_fresh_samples_and_vanishes_without_uncertainty():
    poly = mismatch_polytope(NOMINAL, REF, ParameterBox(tuple((n, 0.2) for n in SIX)))
    deltas, ws = random_mismatch(NOMINAL, REF, poly.box, poly.error_box, 300, seed=99)
    inside, what = poly.contains(deltas, ws)
    assert inside, what
    assert 0.9 * poly.wbar / 1.1 >= 0.5 * np.max(ws)  # the bound is not absurdly loose
    # and a sample outside is named: Delta beyond its interval, |w| beyond wbar
    inside, what = poly.contains(deltas * 3.0, ws)
    assert not inside and what.startswith("Delta_") and "leaves" in what
    inside, what = poly.contains(deltas, ws * 0 + 1.01 * poly.wbar)
    assert not inside and "exceeds wbar" in what
    zero = mismatch_polytope(NOMINAL, REF, ParameterBox())
    assert zero.n_vertices == 1 and zero.wbar == 0.0
    assert np.array_equal(zero.vertex_gains()[0], np.eye(2))


@pytest.mark.parametrize(("text", "expected"), [
    ("plant.m12=±20%", ("m12", 0.2)), ("plant.Iz22=+-5%", ("Iz22", 0.05))])
def test_uncertainty_specs_parse(text, expected):
    assert parse_uncertainty([text]) == (expected,)


@pytest.mark.parametrize(("argv", "message"), [
    (["--method", "robust", "--uncertainty", "plant.l11=±20%"], "only the masses and inertias"),
    (["--method", "robust", "--uncertainty", "plant.m12=20"], "not of the form plant.NAME=±P%"),
    (["--method", "robust", "--uncertainty", "plant.m12=±120%"], "must lie in [0, 100) %"),
    (["--method", "robust", "--mass-uncertainty", "1.5"], "must be a fraction in [0, 1)"),
    (["--method", "lyapunov", "--mass-uncertainty", "0.2"], "use --method robust"),
    (["--method", "robust", "--box", "2.3", "3", "0.2", "1.2"], "--box (--method robust"),
    (["--method", "robust", "--max-decay"], "--max-decay (--method robust"),
    (["--method", "robust", "--restrictions", "exact"], "--restrictions (--method robust"),
    (["--check-certificate", "paper", "--mass-uncertainty", "0.2"], "--check-certificate"),
    (["--check-gains", "paper", "--mass-uncertainty", "0.2", "--max-input", "3"],
     "--check-gains certifies"),
])
def test_bad_or_unused_robust_flags_are_refused_with_the_reason(argv, message):
    with pytest.raises(SpecificationError) as info:
        config_from_args(parse(*argv))
    assert message in str(info.value)


def test_the_two_uncertainty_forms_exclude_each_other_and_imply_robust():
    with pytest.raises(SystemExit):
        parse("--mass-uncertainty", "0.2", "--uncertainty", "plant.m12=±20%")
    config = config_from_args(parse("--check-gains", "paper", "--uncertainty",
                                    "plant.m12=±20%"))
    assert config.method == "robust" and config.uncertainty == (("m12", 0.2),)
    assert len(config_from_args(parse("--mass-uncertainty", "0.1")).uncertainty) == 8


# ------------------------------------------------------------------ the synthesis
def test_zero_uncertainty_reduces_to_the_lyapunov_design():
    lyap = design(DesignConfig(method="lyapunov", decay_rate=1.5, max_input=10.0))
    rob = design(DesignConfig(method="robust", decay_rate=1.5, max_input=10.0,
                              cosimulate=False))
    assert rob.decay_rate == lyap.decay_rate == 1.5
    assert rob.n_vertices == 1
    for a, b in ((rob.Kp, lyap.Kp), (rob.Kv, lyap.Kv)):
        assert np.allclose(a, b, rtol=1e-6, atol=1e-8), (a, b)
    assert rob.input_bound == pytest.approx(lyap.input_bound, rel=1e-6)
    assert rob.robust["certified_bound_rad"] is None


def test_the_certified_bound_holds_for_every_vertex_and_constant_disturbance():
    """Independent of the LMIs: the linear error system at every vertex G_v driven by a
    constant w of norm wbar (any direction) settles at e = (G_v Kp)^-1 w, which must lie
    within the certified bound; the vertices' closed loops decay at the certified rate."""
    r = design(DesignConfig(method="robust", uncertainty=TWO.fractions, decay_rate=0.5,
                            max_input=10.0, cosimulate=False))
    bound = r.robust["certified_bound_rad"]
    poly = mismatch_polytope(NOMINAL, REF, TWO)
    assert r.robust["polytope"]["wbar"] == pytest.approx(poly.wbar)
    worst = 0.0
    for g, a_cl in zip(poly.vertex_gains(), closed_loops(r.Kp, r.Kv, poly.vertex_gains()),
                       strict=True):
        assert np.max(np.linalg.eigvals(a_cl).real) <= -0.5 + 1e-8
        for angle in np.linspace(0, 2 * np.pi, 24, endpoint=False):
            w = poly.wbar * np.array([np.cos(angle), np.sin(angle)])
            worst = max(worst, float(np.linalg.norm(np.linalg.solve(g @ r.Kp, w))))
    assert worst <= bound
    assert worst >= 0.2 * bound  # and the bound is not vacuous: within a factor 5
    names = [c.name for c in r.verification.checks]
    assert "polytope covers fresh samples (R7, R8)" in names
    assert "ultimate bound (R11) at every vertex" in names


def test_the_decay_rate_is_certified_at_every_vertex():
    """(R10) at every G_v, not only at G = I: a box wide enough (±60 %) that the ultimate
    bound's own decay (lam / 2) does not imply it."""
    alpha, wide = 1.0, ParameterBox(tuple((n, 0.6) for n in ("m12", "Iz12", "m22", "Iz22")))
    r = design(DesignConfig(method="robust", uncertainty=wide.fractions, decay_rate=alpha,
                            max_input=40.0, cosimulate=False))
    poly = mismatch_polytope(NOMINAL, REF, wide)
    worst = max(np.max(np.linalg.eigvals(a).real)
                for a in closed_loops(r.Kp, r.Kv, poly.vertex_gains()))
    assert worst <= -alpha + 1e-8


def test_integral_action_removes_a_constant_disturbance_at_every_vertex():
    """--integral: on [z; e; e'] the vertices' closed loops decay at alpha and a constant w
    leaves no steady error (z absorbs it), while the PD design keeps (G Kp)^-1 w."""
    r = design(DesignConfig(method="robust", uncertainty=TWO.fractions, decay_rate=0.5,
                            integral=True, max_input=10.0, cosimulate=False))
    ki = r.values["Ki"]
    assert np.max(np.abs(ki)) > 0.1
    poly = mismatch_polytope(NOMINAL, REF, TWO)
    b = np.vstack([np.zeros((4, 2)), np.eye(2)])
    for a_cl in closed_loops(r.Kp, r.Kv, poly.vertex_gains(), ki):
        assert np.max(np.linalg.eigvals(a_cl).real) <= -0.5 + 1e-8
        x_ss = -np.linalg.solve(a_cl, b @ np.array([poly.wbar, -poly.wbar]))
        assert np.max(np.abs(x_ss[2:])) <= 1e-12 * poly.wbar  # e = e' = 0
        assert np.max(np.abs(x_ss[:2])) > 1e-4  # the integral holds the disturbance
    assert r.robust["integral"] and r.robust["certified_bound_rad"] > 0


def test_a_vertex_beyond_the_certified_bound_is_named():
    poly = mismatch_polytope(NOMINAL, REF, TWO)
    runs = [VertexRun((-0.2, -0.2), {"m12": 0.96, "m22": 0.96}, 1e-3, 1e-3, 1e-3, 0.1,
                      (10.0, 20.0)),
            VertexRun((-0.2, 0.2), {"m12": 0.96, "m22": 1.44}, 5e-3, 1e-3, 4e-3, 0.1,
                      (10.0, 20.0))]
    v = Verification()
    check_vertex_runs(v, runs, 4e-3, poly)
    assert not v.passed
    assert "vertex 1 (m12=0.96, m22=1.44)" in v.explanation()
    assert "exceeds the certified bound" in v.explanation()
    v = Verification()
    check_vertex_runs(v, runs, 6e-3, poly)
    assert v.passed and v.checks[-1].value == 5e-3


# ------------------------------------------------------------------ end to end
@pytest.mark.slow
def test_check_gains_paper_under_mismatch_reports_a_bound_the_cosimulation_keeps(capsys,
                                                                                  tmp_path):
    out = tmp_path / "check.json"
    code, text, err = run(capsys, "--check-gains", "paper", "--uncertainty", "plant.m12=±20%",
                          "--uncertainty", "plant.m22=±20%", "--out", str(out))
    assert code == 0, err
    record = json.loads(out.read_text())["robust"]
    bound = record["certified_bound_rad"]
    measured = record["measured"]
    assert len(measured["vertices"]) == 4
    assert 1e-3 < measured["worst_max_error_rad"] <= bound  # the mismatch shows, and is held
    assert f"certified ultimate bound |e|_2 <= {bound:.6g} rad" in text


@pytest.mark.slow
def test_robust_design_writes_the_box_bound_and_measured_worst_case_into_the_fmu(
        capsys, tmp_path, controller_fmu):
    fmu = tmp_path / "FiveBarController.fmu"
    shutil.copy2(controller_fmu, fmu)
    code, text, err = run(capsys, "--method", "robust", "--uncertainty", "plant.m12=±20%",
                          "--max-input", "10", "--controller", str(fmu))
    assert code == 0, err
    with zipfile.ZipFile(fmu) as z:
        record = json.loads(z.read("resources/design.json"))
    rob = record["robust"]
    assert rob["uncertainty"] == {"plant.m12": 0.2}
    assert rob["measured"]["worst_max_error_rad"] <= rob["certified_bound_rad"]
    assert record["method"] == "robust" and record["verdict"] == "accepted"


@pytest.mark.slow
def test_an_integral_design_writes_ki_that_both_controllers_run(capsys, tmp_path,
                                                               controller_fmu):
    from fmu_helpers import Instance

    from design.fmu_writer import read_internal_gains

    fmu = tmp_path / "FiveBarController.fmu"
    shutil.copy2(controller_fmu, fmu)
    code, text, err = run(capsys, "--method", "robust", "--uncertainty", "plant.m12=±20%",
                          "--integral", "--max-input", "10", "--controller", str(fmu))
    assert code == 0, err
    ki = np.array(read_internal_gains(fmu)["Ki"])
    assert np.max(np.abs(ki)) > 0.1 and "Ki = [" in text
    with zipfile.ZipFile(fmu) as z:
        record = json.loads(z.read("resources/design.json"))
    assert np.array_equal(np.array(record["gains"]["Ki"]), ki)
    c = Instance(fmu, "c")
    c.initialise()
    assert np.array_equal(np.array(c.get("Ki[1,1]", "Ki[1,2]", "Ki[2,1]", "Ki[2,2]")),
                          ki.ravel())
    c.close()
    # written again without --integral: Ki back to 0, not left stale
    code, _, err = run(capsys, "--method", "lyapunov", "--decay-rate", "1.5", "--controller",
                       str(fmu))
    assert code == 0, err
    assert read_internal_gains(fmu)["Ki"] == [[0.0, 0.0], [0.0, 0.0]]


@pytest.mark.slow
def test_monte_carlo_mass_mismatch_stays_inside_the_certified_bound():
    """A bounded stand-in for issue 11's study: 20 plants with the masses and distal inertias
    drawn uniformly within ±20 % (seed fixed), native FMUs through the master, the controller
    saturating at tau_max = 0.1 N.m, robust gains of that box designed with --max-input 40:
    no sample exceeds the certified bound, the worst max |e|_2 on [10, 20] s is below
    1e-3 rad (issue 12's acceptance figure) with peak |tau| <= 0.1 N.m, and below the paper
    gains' worst case on the same plants."""
    from fmu_src.model.control import PAPER_KP, PAPER_KV

    box = ParameterBox(tuple((n, 0.2) for n in SIX))
    r = design(DesignConfig(method="robust", uncertainty=box.fractions, decay_rate=0.5,
                            max_input=40.0, cosimulate=False))
    bound = r.robust["certified_bound_rad"]
    samples = (2 * np.random.default_rng(2026).random((20, 6)) - 1) * 0.2
    saturate = ("controller.tau_max=0.1",)
    runs = run_vertices(r.Kp, r.Kv, box.names, samples, NOMINAL, extra=saturate)
    paper = run_vertices(np.array(PAPER_KP), np.array(PAPER_KV), box.names, samples, NOMINAL,
                         extra=saturate)
    assert all(x.failure is None for x in runs + paper)
    worst = max(x.max_error for x in runs)
    assert worst <= bound
    assert worst <= 1e-3
    assert max(x.peak_torque for x in runs) <= 0.1
    assert worst < 0.5 * max(x.max_error for x in paper)
    assert not math.isnan(worst)


def test_without_native_fmus_the_robust_design_says_why_and_exits_2(capsys, monkeypatch):
    """Said before any solving (the search takes minutes on a large box)."""
    import cosim.pipeline.designed_fmus
    from cosim.errors import CosimError
    from design import robust_design

    def no_compiler(*args, **kwargs):
        raise CosimError("no C compiler found: set $CC or install cc, gcc or clang")

    def no_solving(*args, **kwargs):
        raise AssertionError("the LMIs were built before the native FMUs were looked for")

    monkeypatch.setattr(cosim.pipeline.designed_fmus, "ensure_fmus", no_compiler)
    monkeypatch.setattr(robust_design, "build_robust", no_solving)
    code, _, err = run(capsys, "--method", "robust", "--uncertainty", "plant.m12=±10%")
    assert code == 2
    assert "co-simulates with the native FMUs" in err and "no C compiler" in err


def test_a_robust_design_given_no_vertex_runner_says_what_to_pass() -> None:
    """The design stage does not import the master (docs/layers.md): its co-simulation at
    the vertices is given (the command line gives it); without it, it says so before any
    solving, not with a traceback after."""
    with pytest.raises(SpecificationError, match=r"vertex_runner=cosim\.pipeline\.robust_vertices"
                       r"\.vertex_runner to design\(\), or DesignConfig\(cosimulate=False\)"):
        design(DesignConfig(method="robust", uncertainty=TWO.fractions))


# ------------------------------------------------------------------ issue 20: torque limit
def _candidates(r) -> list[dict]:
    return [c for c in r.robust["input_search"]["candidates"]
            if c["certified_bound_rad"] is not None]


@pytest.mark.slow
def test_the_default_design_keeps_the_torque_limit_and_its_bound_at_the_vertices():
    """No --max-input, no --max-torque: the input bound is chosen for the default limit
    0.1 N.m. At every vertex (the controller clipping at 0.1 N.m) the torque stays within
    it, is never clipped on the settle window (where the certificate assumes no saturation)
    and stays below the torque the search found on the certified set; the error stays
    within the certified bound, which is well below the former default's (--max-input 10).
    The clipping is not vacuous: the law asks more than the limit at t = 0."""
    r = design(DesignConfig(method="robust", uncertainty=TWO.fractions), vertex_runner)
    rob = r.robust
    assert rob["torque_limit"]["max_torque_Nm"] == 0.1
    assert rob["torque_limit"]["source"] == "default"
    assert rob["max_input_source"] == "chosen from the torque limit"
    chosen = next(c for c in _candidates(r) if c["max_input"] == rob["max_input_used"])
    assert chosen["within_limit"] and chosen["peak_torque_Nm"] <= 0.1
    assert chosen["initial_torque_Nm"] > 0.1
    bound = rob["certified_bound_rad"]
    m = rob["measured"]
    assert m["controller_tau_max_Nm"] == 0.1 and len(m["vertices"]) == 4
    for v in m["vertices"]:
        assert v["failure"] is None
        assert {f"plant.{n}": x for n, x in v["plant"].items()} == {
            k: x for k, x in v["plant_received"].items() if k.startswith("plant.")}
        assert v["peak_torque_Nm"] <= 0.1
        assert v["settle_peak_torque_Nm"] < 0.1
        assert v["settle_peak_torque_Nm"] <= chosen["peak_torque_Nm"]
        assert v["max_error_rad"] <= bound
    former = design(DesignConfig(method="robust", uncertainty=TWO.fractions, max_input=10.0,
                                 cosimulate=False))
    assert bound < 0.5 * former.robust["certified_bound_rad"]
    assert former.robust["torque_limit"] is None  # --max-input alone: no limit applied


@pytest.mark.slow
@pytest.mark.slow
def test_the_tradeoff_is_monotone_and_the_choice_is_the_best_within_the_limit():
    """The search's report (--max-torque 0.03): the certified bound never rises with the
    input bound (a larger U only relaxes R14, and each candidate tries the best (lam, c0) of
    the smaller ones); a candidate is within the limit exactly when its torque is; the
    chosen one is within it and every candidate with a smaller bound is not (so a larger
    limit can only choose a larger U and a smaller bound); the limit did bind."""
    limit = 0.03
    r = design(DesignConfig(method="robust", uncertainty=TWO.fractions, max_torque=limit,
                            cosimulate=False))
    cands = _candidates(r)
    us = [c["max_input"] for c in cands]
    assert us == sorted(us) and len(us) >= 4
    for a, b in itertools.pairwise(cands):
        assert b["certified_bound_rad"] <= a["certified_bound_rad"] * (1.0 + 1e-6)
    for c in cands:
        assert c["within_limit"] == (c["peak_torque_Nm"] <= limit)
    chosen = next(c for c in cands if c["max_input"] == r.robust["max_input_used"])
    assert chosen["within_limit"]
    assert chosen["certified_bound_rad"] == pytest.approx(r.robust["certified_bound_rad"])
    beyond = [c for c in cands if c["certified_bound_rad"] < chosen["certified_bound_rad"]]
    assert beyond and not any(c["within_limit"] for c in beyond)
    assert min(c["max_input"] for c in beyond) <= 2.0 ** (1 / 8) * chosen["max_input"] * 1.001
    assert r.input_bound <= chosen["max_input"] * (1.0 + 1e-6)


def test_max_input_overrides_the_search_and_an_inconsistent_max_torque_is_refused(capsys,
                                                                                 tmp_path):
    """--max-input U is used as given (one point of the trade-off, no search); with
    --max-torque T as well, T is checked against it: inconsistent is one line, exit 2, no
    record written."""
    r = design(DesignConfig(method="robust", uncertainty=(("m12", 0.2),), max_input=10.0,
                            max_torque=0.1, cosimulate=False))
    rob = r.robust
    assert rob["max_input_used"] == 10.0 and rob["max_input_source"] == "--max-input"
    assert rob["torque_limit"]["max_torque_Nm"] == 0.1
    (only,) = rob["input_search"]["candidates"]
    assert only["max_input"] == 10.0 and only["within_limit"]
    from design.cli import summary

    text = summary(r)
    assert "<- used" in text and "run it with --set controller.tau_max=0.1" in text
    out = tmp_path / "d.json"
    code, _, err = run(capsys, "--uncertainty", "plant.m12=±20%", "--max-input", "40",
                       "--max-torque", "0.02", "--out", str(out))
    assert code == 2 and not out.exists()
    # one error line, the last (a first run also reports building the native FMUs)
    assert err.count("error:") == 1 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(
        "fivebar design: error: --max-input 40 and --max-torque 0.02 are inconsistent")
    for argv, message in ((["--max-torque", "0.1"], "--max-torque (it chooses"),
                          (["--check-gains", "paper", "--uncertainty", "plant.m12=±20%",
                            "--max-torque", "0.1"], "--max-torque (it chooses"),
                          (["--method", "robust", "--max-torque", "0.1"],
                           "no bound to minimise"),
                          (["--uncertainty", "plant.m12=±20%", "--max-torque", "-1"],
                           "must be positive")):
        code, _, err = run(capsys, *argv)
        assert code == 2 and message in err and err.count("error:") == 1, err
        assert "Traceback" not in err


def test_check_gains_takes_ki_verifies_an_integral_design_and_refuses_a_destabilising_ki():
    """--check-gains with twelve numbers: an integral design's own Kp, Kv, Ki are certified
    (a bound no larger than the design's, the design's P being feasible for the check),
    and a Ki beyond the Routh limit (Ki > Kv Kp per decoupled joint) is refused with the
    unstable eigenvalue."""
    from design.check_gains import check_gains, parse_gains

    d = design(DesignConfig(method="robust", uncertainty=TWO.fractions, integral=True,
                            max_input=10.0, cosimulate=False))
    kp, kv, ki = d.values["Kp"], d.values["Kv"], d.values["Ki"]
    tokens = [repr(float(x)) for m in (kp, kv, ki) for x in m.ravel()]
    parsed = parse_gains(tokens)
    assert len(parsed) == 3 and np.array_equal(np.array(parsed[2]), ki)
    config = DesignConfig(method="robust", uncertainty=TWO.fractions, cosimulate=False)
    c = check_gains(kp, kv, config, ki=ki)
    assert c.mode == "check" and c.verification.passed
    assert np.array_equal(c.values["Ki"], ki) and c.robust["integral"]
    assert c.robust["certified_bound_rad"] <= 1.05 * d.robust["certified_bound_rad"]
    kp_d, kv_d = np.diag([10.0, 10.0]), np.diag([4.0, 4.0])
    bad = np.diag([60.0, 60.0])  # s^3 + 4 s^2 + 10 s + 60: unstable (60 > 4 * 10)
    poly = mismatch_polytope(NOMINAL, REF, TWO)
    assert max(np.max(np.linalg.eigvals(a).real)
               for a in closed_loops(kp_d, kv_d, poly.vertex_gains(), bad)) > 0.0
    with pytest.raises(NotCertified, match="max Re eigenvalue"):
        check_gains(kp_d, kv_d, config, ki=bad)


def test_a_robust_design_without_uncertainty_reports_its_input_bound(capsys):
    """No uncertainty and no --max-input: the Lyapunov problem minimising the peak input;
    the report says so (it raised a TypeError formatting the absent input bound)."""
    from design.cli import summary

    r = design(DesignConfig(method="robust", cosimulate=False))
    text = summary(r)
    assert "no input bound asked: the smallest certifiable" in text
    assert f"certified |u_k| <= {r.input_bound:.6g} rad/s^2" in text
    assert r.record["input_bound"]["u_max"] is None


def test_the_torque_limit_defaults_to_the_controller_fmus_tau_max(tmp_path, controller_fmu):
    """Without --max-torque, a --controller FMU whose tau_max is positive gives the limit
    (what that controller clips at); --max-torque overrides it; tau_max = 0 (no clipping,
    the shipped default) leaves the default limit to the design."""
    from design.fmu_writer import MODEL_DESCRIPTION, set_start_values

    fmu = tmp_path / "FiveBarController.fmu"
    with zipfile.ZipFile(controller_fmu) as src, zipfile.ZipFile(fmu, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == MODEL_DESCRIPTION:
                data = set_start_values(data.decode(), {"tau_max": 0.05}).encode()
            dst.writestr(item, data)
    base = ("--uncertainty", "plant.m12=±20%", "--controller")
    config = config_from_args(parse(*base, str(fmu)))
    assert config.max_torque == 0.05 and "tau_max" in config.max_torque_source
    config = config_from_args(parse(*base, str(fmu), "--max-torque", "0.2"))
    assert config.max_torque == 0.2 and config.max_torque_source == "--max-torque"
    assert config_from_args(parse(*base, str(controller_fmu))).max_torque is None
