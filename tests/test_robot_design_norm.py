"""The norm-bounded robust design (||Delta||_2 <= delta; design/robust.py's (R10n), (R11n)):
chosen automatically for three or more actuated joints (the entry-wise polytope's 2^(n^2)
vertices), selectable for two, where it must be at least as conservative as the polytope.

The 3-RRR with the platform's mass ±10 %: the certified bound, the independent numpy
re-check (the two LMIs at the bound, the sphere ||Delta||_2 = delta, the fresh samples' true
Delta) and the co-simulation of the perturbed plant (native robot FMUs through
tests/robot_loop.py, the designed controller FMU) within the certified bound."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from design.robot_design import RobotDesignOptions, design_robot
from design.robot_reference import Circle, default_circle
from design.robot_robust import robot_sampler
from design.robust import RobustOptions, build_robust
from design.robust_verify import verify_robust
from fmu_src.robot.model import load_model, parameters
from fmu_src.robot_build import build_robot_fmus

sys.path.insert(0, str(Path(__file__).parent))
from robot_loop import run_loop  # noqa: E402

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
PAPER_CIRCLE = Circle(0.0, 0.19, 0.01, 1.0, 0.0)
FIVEBAR_BOX = (("link12.mass", 0.2), ("link22.mass", 0.2))
RRR_BOX = (("platform.mass", 0.1),)
SETTLE = (5.0, 10.0)  # s: the window the measured error is taken on


def rrr_circle() -> Circle:
    """A 2 cm circle around the keyframe's end effector (tests/test_robot_design.py's)."""
    c = default_circle(load_model(ROBOTS / "threerrr.xml"))
    return Circle(c.center_x, c.center_y, 0.02, 1.0, 0.0)


# ---------------------------------------------------------------------- two joints: compare
def test_norm_bounded_form_for_two_joints_is_no_less_conservative_than_the_polytope():
    """The five-bar file, link12/link22.mass ±20 % (decay 0.5, U = 10): the ball holds every
    polytope vertex, so the norm-bounded gains pass the polytope's verification, its gamma at
    its own (lam, c0) is >= the polytope problem's there, and its certified bound >= the
    polytope design's."""
    model = load_model(ROBOTS / "fivebar.xml")
    norm = design_robot(ROBOTS / "fivebar.xml", "robust", RobotDesignOptions(
        decay_rate=0.5, max_input=10.0, circle=PAPER_CIRCLE, uncertainty=FIVEBAR_BOX,
        robust_form="norm"))
    assert norm.verification.passed and norm.mismatch["form"] == "norm-bounded"
    names = [c.name for c in norm.verification.checks]
    assert "norm-bounded decay (R10n)" in names and "norm-bounded ultimate bound (R11n)" in names
    poly = norm.robust_mismatch.__class__(**{**norm.robust_mismatch.__dict__,
                                             "norm_bound": None})
    delta = norm.robust_mismatch.norm_bound
    assert max(np.linalg.norm(d, 2) for d in poly.vertex_deltas()) <= delta
    x0 = norm.start_error[None, :]
    as_polytope = verify_robust(dict(norm.values), poly, 0.5, "optimal", 1e-6, x0, 10.0,
                                robot_sampler(model, poly, PAPER_CIRCLE), report_input=True)
    assert as_polytope.passed, as_polytope.explanation()
    problem = build_robust(poly, RobustOptions(), x0, 10.0)
    problem.compile("CLARABEL")
    at_same = problem._trial(0.5, float(norm.values["lam"]), float(norm.values["c0"]))
    assert float(at_same.values["gamma"]) <= float(norm.values["gamma"]) * (1.0 + 1e-6)
    best = problem.solve(0.5)
    assert float(best.values["bound"]) <= norm.bound * (1.0 + 1e-6)


# ---------------------------------------------------------------------- three joints
@pytest.fixture(scope="module")
def rrr(tmp_path_factory):
    """The 3-RRR's native FMUs, the robust design (auto form) written into its controller."""
    out = tmp_path_factory.mktemp("rrr_norm")
    plant, controller = build_robot_fmus(ROBOTS / "threerrr.xml", out, native=True)
    r = design_robot(ROBOTS / "threerrr.xml", "robust", RobotDesignOptions(
        decay_rate=0.5, circle=rrr_circle(), uncertainty=RRR_BOX), controller=controller)
    return {"design": r, "plant": plant, "controller": controller, "dir": out,
            "model": load_model(ROBOTS / "threerrr.xml")}


def test_three_joints_take_the_norm_bounded_form_and_are_verified(rrr):
    r = rrr["design"]
    mm = r.robust_mismatch
    assert r.mismatch["form"] == "norm-bounded" and r.mismatch["polytope_vertices"] == 512
    assert r.verification.passed, r.verification.explanation()
    assert r.bound is not None and 0.0 < r.bound < 0.05  # inside the error box's rho
    # delta covers the sampled norms with the inflation, and the whole entry box
    assert mm.norm_bound >= 1.1 * mm.grid_norm and mm.norm_bound >= mm.entry_box_norm()
    assert "norm-bounded, ||Delta||_2 <=" in r.report()


def test_the_recheck_fails_a_certificate_for_a_larger_ball_and_samples_outside_it(rrr):
    """The numpy re-check is not the solver's: the same values against 10 delta fail (R10n),
    (R11n) (the design's P and multipliers have slack at delta: measured, they still hold at
    2 delta), against delta / 4 the fresh samples' true ||Delta||_2 leave the ball; against
    delta itself everything holds."""
    r, model = rrr["design"], rrr["model"]
    mm = r.robust_mismatch
    x0 = r.start_error[None, :]

    def recheck(mismatch):
        v = verify_robust(dict(r.values), mismatch, r.decay_rate, "optimal", 1e-6, x0,
                          r.max_input, robot_sampler(model, mismatch, r.circle),
                          report_input=True)
        return {c.name: c.passed for c in v.checks}

    assert all(recheck(mm).values())
    larger = recheck(replace(mm, norm_bound=10.0 * mm.norm_bound))
    assert not larger["norm-bounded decay (R10n)"]
    assert not larger["norm-bounded ultimate bound (R11n)"]
    smaller = recheck(replace(mm, norm_bound=0.25 * mm.norm_bound))
    assert not smaller["polytope covers fresh samples (R7, R8)"]


def test_perturbed_three_rrr_cosimulation_stays_inside_the_certified_bound(rrr):
    """The platform's mass at -10 %, +10 % (the box's vertices) and nominal in the plant FMU,
    the designed controller FMU (its written gains, its model nominal): 10 s at 1 ms, max
    |e|_2 on [5, 10] s within the certified bound."""
    r, model = rrr["design"], rrr["model"]
    mass = parameters(model)["platform.mass"]
    circle = {n: getattr(r.circle, n) for n in ("center_x", "center_y", "radius", "rate",
                                                 "phase")}
    joints = [model.joints[k].name for k in model.actuated]
    measured = {}
    for f in (-0.1, 0.1, 0.0):
        run = run_loop(rrr["plant"], rrr["controller"], rrr["dir"], SETTLE[1],
                       controller_start=circle, plant_start={"platform.mass": mass * (1 + f)})
        e = np.column_stack([run[f"error_{j}"] for j in joints])
        late = run["time"] >= SETTLE[0]
        measured[f] = float(np.max(np.linalg.norm(e[late], axis=1)))
    assert max(measured.values()) <= r.bound, (measured, r.bound)
    assert measured[0.0] < min(measured[-0.1], measured[0.1])  # the mismatch is what moves it


def test_robust_form_on_the_command_line_is_one_clear_line(capsys):
    from cosim.cli import main

    assert main(["design", "--robust-form", "norm"]) == 2  # the five-bar: its polytope
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robust-form is for --robot" in err[0]
    assert main(["design", "--robot", str(ROBOTS / "threerrr.xml"), "--method", "robust",
                 "--uncertainty", "platform.mass=±10%", "--robust-form", "polytope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2^9 = 512 vertices" in err[0] and "norm-bounded" in err[0]
    assert main(["design", "--robot", str(ROBOTS / "threerrr.xml"), "--method", "lyapunov",
                 "--robust-form", "norm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robust-form is for --method robust" in err[0]
