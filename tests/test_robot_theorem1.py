"""Theorem 1 for any robot file (issue 17): the restrictions derived from the closure are an
exact factorisation, their bounds hold, the five-bar's equal today's, the count guard refuses
with its reason, and the 3-RRR outcome of docs/design.md ("Theorem 1 for the 3-RRR")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from design.config import Box, DesignConfig
from design.errors import DesignRejected, SpecificationError
from design.restrictions import five_bar_restrictions, outside_bounds
from design.robot_restrictions import (
    CHOICES,
    TooManyLmis,
    absolute_angle_map,
    angle_groups,
    closure_from_groups,
    guard_count,
    load_robot,
    robot_restrictions,
)
from design.robot_theorem1 import (
    UNSTABLE_PROBE,
    check_induced_loop,
    theorem1_robot,
)
from design.verify import Verification
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.robot.kinematics import closure
from fmu_src.robot.simulation import consistent_start

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
FILES = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
# a box of +-0.25 rad about the 3-RRR's start (a1 = 0.7817, a2 = 0.9055, a3 = 0.8778 rad)
THREERRR_TIGHT = {"a1": (0.53, 1.03), "a2": (0.65, 1.15), "a3": (0.63, 1.13)}


def _pair(model, choice, rng):
    """q, q_d and the error e of the choice with Phi(q_d) - Phi(q) = R1 e: 'all' any two
    configurations; 'reduced' q_d with the passive bodies' absolute angles held."""
    q = rng.uniform(-4.0, 4.0, model.nq)
    qd = rng.uniform(-4.0, 4.0, model.nq)
    if choice == "all":
        return q, qd, qd - q
    a = absolute_angle_map(model)
    psi_d = a @ q
    act = list(model.actuated)
    psi_d[act] = (a @ qd)[act]
    qd = np.linalg.solve(a, psi_d)
    return q, qd, (qd - q)[act]


@pytest.mark.parametrize("name", FILES)
def test_the_factorisation_is_exact_for_random_configurations(name):
    model = load_robot(ROBOTS / name)
    rng = np.random.default_rng(17)
    const, groups = angle_groups(model)
    for _ in range(50):  # the grouped closure is the kinematics' closure
        q = rng.uniform(-4.0, 4.0, model.nq)
        assert np.max(np.abs(closure_from_groups(const, groups, q)
                             - np.array(closure(model, q)))) <= 1e-14
    for choice in CHOICES:
        rr = robot_restrictions(model, choice)
        worst = 0.0
        for _ in range(200):
            q, qd, e = _pair(model, choice, rng)
            diff = np.array(closure(model, list(qd))) - np.array(closure(model, list(q)))
            worst = max(worst, float(np.max(np.abs(rr.r1(np.concatenate([q, qd])) @ e - diff))))
        assert worst <= 1e-12, (name, choice, worst)
        # e -> 0: R1 tends to the Jacobian (reduced: its actuated columns, passive held)
        assert rr.restrictions.m == model.nc


@pytest.mark.parametrize("name", FILES)
@pytest.mark.parametrize("box", [None, "tight"])
def test_every_bound_holds_inside_the_box(name, box):
    model = load_robot(ROBOTS / name)
    if box == "tight":  # +-0.3 rad about the start, every joint
        q0 = consistent_start(model).q
        box = {j: (v - 0.3, v + 0.3) for j, v in zip(model.joint_names, q0, strict=True)}
    rng = np.random.default_rng(3)
    for choice in CHOICES:
        rr = robot_restrictions(model, choice, box)
        iv = rr.restrictions.box.intervals()
        qbar = iv[:, 0] + rng.random((20000, len(iv))) * np.ptp(iv, axis=1)
        z = rr.restrictions.term_values(qbar)
        assert not np.any(outside_bounds(z, rr.restrictions.bounds)), (name, choice)
        if choice == "all":
            continue  # distal angles are sums of joints: uniform samples seldom reach the ends
        # and they are the range, not a loose enclosure: samples come within 5 % of each end
        width = np.ptp(rr.restrictions.bounds, axis=1)
        assert np.all(z.min(axis=0) - rr.restrictions.bounds[:, 0] <= 0.05 * width)
        assert np.all(rr.restrictions.bounds[:, 1] - z.max(axis=0) <= 0.05 * width)


def test_the_fivebar_reduced_restriction_is_todays_exact_one():
    """The relation: MJCF's theta12 is relative to theta11, the hand-written model's absolute;
    the reduced restriction holds the passive bodies' *absolute* angles, so its R(q_bar) is
    design/restrictions.py's 'exact' R at (th11, th21, th11_d, th21_d) = the actuated
    coordinates, to round-off, whatever the passive ones; its terms are today's z1..z4 divided
    by -l11, l21 (sigma) and l11, -l21 (kappa), so the two polytopes have the same vertices."""
    model = load_robot(ROBOTS / "fivebar.xml")
    box = {"theta11": (0.0, math.pi), "theta21": (0.0, math.pi)}
    rr = robot_restrictions(model, "reduced", box)
    today = five_bar_restrictions("exact", FiveBarParameters(), Box())
    assert rr.coordinates == ("theta11", "theta21") and rr.p == today.p == 4
    rng = np.random.default_rng(5)
    i11, i21 = model.joint_names.index("theta11"), model.joint_names.index("theta21")
    for _ in range(100):
        q, qd = rng.uniform(-4, 4, 4), rng.uniform(-4, 4, 4)
        mine = rr.restrictions.evaluate(np.concatenate([q, qd]))
        theirs = today.evaluate(np.array([q[i11], q[i21], qd[i11], qd[i21]]))
        assert np.max(np.abs(mine - theirs)) <= 1e-15
    ours = sorted(np.round(r, 12).ravel().tolist() for r in rr.restrictions.vertex_matrices())
    old = sorted(np.round(r, 12).ravel().tolist() for r in today.vertex_matrices())
    assert ours == old
    # choice all, in the hand-written model's absolute angles: R1_all A^-1 has today's exact
    # R1 in the actuated columns (and the distal links' sum-to-product in the passive ones)
    full = robot_restrictions(model, "all", box)
    a_inv = np.linalg.inv(absolute_angle_map(model))
    q, qd = rng.uniform(0, math.pi, 4), rng.uniform(0, math.pi, 4)
    r_abs = full.r1(np.concatenate([q, qd])) @ a_inv
    theirs = today.evaluate(np.array([q[i11], q[i21], qd[i11], qd[i21]]))[:, :2]
    assert np.max(np.abs(r_abs[:, [i11, i21]] - theirs)) <= 1e-15


def test_the_generic_design_on_the_fivebar_gives_todays_gains():
    from design.api import design

    box = {"theta11": (0.0, math.pi), "theta21": (0.0, math.pi)}
    mine = theorem1_robot(ROBOTS / "fivebar.xml", box, "reduced", decay_rate=0.5, say=None)
    today = design(DesignConfig(restrictions="exact", decay_rate=0.5))
    assert mine.n_lmis == today.n_lmis == 81 and mine.n_vertices == today.n_vertices == 16
    assert np.allclose(mine.Kp, today.Kp, atol=1e-5)
    assert np.allclose(mine.Kv, today.Kv, atol=1e-5)
    assert mine.verification.passed
    record = json.loads(json.dumps(mine.as_record()))
    assert record["Kp"] == mine.Kp.tolist() and record["n_lmis"] == 81
    assert [t["name"] for t in record["terms"]] == [
        "sigma[theta(link11)]", "kappa[theta(link11)]", "sigma[theta(link21)]",
        "kappa[theta(link21)]"]
    assert all(c["passed"] for c in record["verification"])


def test_the_count_guard_says_the_count_and_refuses_above_the_limit(capsys):
    with pytest.raises(TooManyLmis) as info:
        theorem1_robot(ROBOTS / "threerrr.xml", choice="all")
    message = str(info.value)
    assert "\n" not in message
    assert "14 bounded terms give 3^14 = 4782969 grouped LMIs, above the limit 2000" in message
    assert "choice 'reduced' (6 terms, 729 LMIs)" in message
    said = capsys.readouterr().out
    assert "14 bounded terms, 16384 vertices, 4782969 grouped LMIs of size 14" in said
    with pytest.raises(TooManyLmis, match="3\\^4 = 81 grouped LMIs, above the limit 80"):
        theorem1_robot(ROBOTS / "fivebar.xml", choice="reduced", limit=80, say=None)
    five = robot_restrictions(load_robot(ROBOTS / "fivebar.xml"), "reduced")
    assert guard_count(five, limit=81) == 81  # at the limit: allowed
    assert guard_count(five, limit=80, finsler=False) == 1  # N = 0: one LMI
    # a box that fixes joints (lo = hi) turns their terms into constants: fewer terms
    q0 = consistent_start(load_robot(ROBOTS / "fivebar.xml")).q
    fixed = robot_restrictions(load_robot(ROBOTS / "fivebar.xml"), "all",
                               {"theta12": (q0[1], q0[1]), "theta22": (q0[3], q0[3]),
                                "theta11": (2.2, 2.4), "theta21": (1.0, 1.2)})
    assert fixed.p == 8 and len(fixed.folded) == 0  # theta11 + theta12 still varies
    both = robot_restrictions(load_robot(ROBOTS / "fivebar.xml"), "all",
                              {"theta11": (q0[0], q0[0]), "theta12": (q0[1], q0[1]),
                               "theta21": (1.0, 1.2)})
    assert both.p == 4 and len(both.folded) == 4  # link11 and link12 fixed


def test_bad_boxes_are_refused_with_the_fix():
    with pytest.raises(SpecificationError, match="no joint named th11"):
        robot_restrictions(load_robot(ROBOTS / "fivebar.xml"), "all", {"th11": (0, 1)})
    with pytest.raises(SpecificationError, match="does not contain the robot's start"):
        theorem1_robot(ROBOTS / "fivebar.xml", {"theta11": (0.0, 1.0)}, "reduced", say=None)


def test_threerrr_reduced_on_the_file_box_is_vacuous():
    """Every term's interval holds 0, so R = 0 is in the polytope: any Finsler certificate
    is one without the restriction (docs/design.md, Theorem 1 for the 3-RRR)."""
    result = theorem1_robot(ROBOTS / "threerrr.xml", choice="reduced", decay_rate=0.5, say=None)
    b = result.restrictions.restrictions.bounds
    assert result.n_terms == 6 and result.n_lmis == 729 and result.n_vertices == 64
    assert np.all(b[:, 0] <= 0.0) and np.all(b[:, 1] >= 0.0)
    assert result.verification.passed
    assert result.verification.restriction_free_margin > 0.0  # it never leaned on R


def test_threerrr_reduced_on_a_tight_box_is_unsound():
    """On +-0.25 rad about the start no interval holds every zero: the Finsler LMIs accept the
    unstable Kp = -I, Kv = 2.5 I, and the verification rejects it."""
    model = load_robot(ROBOTS / "threerrr.xml")
    rr = robot_restrictions(model, "reduced", THREERRR_TIGHT)
    b = rr.restrictions.bounds
    assert not np.all((b[:, 0] <= 0.0) & (b[:, 1] >= 0.0))
    probe = (UNSTABLE_PROBE[0] * np.eye(3), UNSTABLE_PROBE[1] * np.eye(3))
    with pytest.raises(DesignRejected) as info:
        theorem1_robot(ROBOTS / "threerrr.xml", THREERRR_TIGHT, "reduced", gains=probe,
                       decay_rate=0.0, say=None)
    assert info.value.result.attempt.feasible  # the solver "certified" an unstable loop
    text = str(info.value)
    assert "closed-loop eigenvalues" in text and "without the restriction" in text


def test_the_induced_loop_check_sees_what_the_motors_apply():
    """Choice all: n x n gains reach the robot through S^T; stable ones pass, Kp = -I fails."""
    model = load_robot(ROBOTS / "fivebar.xml")
    rr = robot_restrictions(model, "all")
    good = Verification()
    check_induced_loop(good, rr, 1.5 * np.eye(4), 2.5 * np.eye(4))
    assert good.passed and good.checks[0].value == pytest.approx(-1.0, abs=1e-9)
    bad = Verification()
    check_induced_loop(bad, rr, -np.eye(4), 2.5 * np.eye(4))
    assert not bad.passed and "unstable on the robot" in bad.checks[0].detail


def test_the_module_command_exits_2_with_one_line(capsys):
    from design.robot_theorem1 import main

    assert main([str(ROBOTS / "threerrr.xml"), "--choice", "all"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "3^14 = 4782969 grouped LMIs" in err
    assert main([str(ROBOTS / "fivebar.xml"), "--box", "theta11=0,1"]) == 2
    assert "give JOINT:LO:HI" in capsys.readouterr().err


def test_choice_all_runs_end_to_end_when_the_box_fixes_joints():
    """Fixing theta11, theta12 (lo = hi at the start) folds link11's and link12's terms into
    constants: 4 terms, 81 LMIs of size 8; the design passes the verification, including the
    loop the motors induce on the actuated joints."""
    q0 = consistent_start(load_robot(ROBOTS / "fivebar.xml")).q
    box = {"theta11": (q0[0], q0[0]), "theta12": (q0[1], q0[1]), "theta21": (0.8, 1.4)}
    result = theorem1_robot(ROBOTS / "fivebar.xml", box, "all", decay_rate=0.3, say=None)
    assert result.n_terms == 4 and result.n_lmis == 81 and result.Kp.shape == (4, 4)
    assert result.restrictions.folded and result.verification.passed
    names = [c.name for c in result.verification.checks]
    assert "induced reduced closed loop (motors on the actuated joints)" in names
