"""The five-bar's exact restriction terms (design/restrictions.py `exact_terms`, paper eqs.
10-13) held to the generic restrictions of fmu_src/robots/fivebar.xml
(design/robot_restrictions.py, choice "reduced") at asymmetric parameters: unequal proximal
links (l11 != l21), bases apart (base_distance != 0), mapped onto the file through
fmu_src/model/file_parameters.py. tests/test_robot_theorem1.py holds them at the paper's
parameters only, where l11 = l21 cannot tell a swapped length.

What exact_terms claims holds at any lengths by construction: it factorises the active-angle
part of the closure, l11 (cos th11, sin th11) - l21 (cos th21, sin th21), with the passive
bodies' absolute angles held; the bases' offset -+d/2 is constant and cancels in
Phi(q_d) - Phi(q). So, for both modules:
- R1(q, q_d) e = Phi(q_d) - Phi(q) (the hand-derived closure of tests/handwritten_kinematics.py
  for the five-bar's, the file's closure for the generic one);
- the same R(q_bar), entry by entry, under the coordinate map (the file's theta12 is relative,
  the five-bar's th12 absolute; the reduced restriction has only the actuated columns);
- term by term, today's z_i = c_i * (the file's sigma/kappa term) with c = (-l11, l21, l11,
  -l21), so their bounds over the same box map onto each other and the two polytopes of eq. 13
  have the same vertex matrices.
"""

from __future__ import annotations

import math

import handwritten_kinematics as hand_kin
import numpy as np
import pytest
from independent_model import P_ASYM

from design.config import Box
from design.restrictions import five_bar_restrictions
from design.robot_restrictions import robot_restrictions
from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.robot import load_model
from fmu_src.robot.kinematics import closure
from fmu_src.robot.model import with_parameters

# chain 2's proximal link longer than chain 1's (P_ASYM the other way round), bases wider
P_WIDE = FiveBarParameters(l11=0.09, l12=0.2, l21=0.12, l22=0.175, base_distance=0.055)
ROBOTS = {"asym": P_ASYM, "wide": P_WIDE}
# an asymmetric box (not the paper's [0, pi]): the terms' ranges differ per joint
BOX = {"th11": (0.4, 2.6), "th21": (0.2, 2.2)}
# today's term i <-> the file's term, and the factor c_i with z_i = c_i * file term
PAIRS = (("z1", "sigma[theta(link11)]", lambda p: -p.l11),
         ("z2", "sigma[theta(link21)]", lambda p: p.l21),
         ("z3", "kappa[theta(link11)]", lambda p: p.l11),
         ("z4", "kappa[theta(link21)]", lambda p: -p.l21))


def _both(p: FiveBarParameters):
    model = with_parameters(load_model(FIVEBAR_FILE), file_parameters(p))
    box = Box(th11=BOX["th11"], th21=BOX["th21"])
    today = five_bar_restrictions("exact", p, box)
    generic = robot_restrictions(model, "reduced",
                                 {"theta11": BOX["th11"], "theta21": BOX["th21"]})
    return model, today, generic


def _file_q(model, th11, th21, th12, th22) -> np.ndarray:
    """Absolute (th11, th21, th12, th22) -> the file's joint order, passive hinges relative."""
    v = {"theta11": th11, "theta21": th21, "theta12": th12 - th11, "theta22": th22 - th21}
    return np.array([v[name] for name in model.joint_names])


@pytest.mark.parametrize("name", ROBOTS)
def test_both_factorise_the_closure_difference_and_give_the_same_r(name):
    p = ROBOTS[name]
    assert p.l11 != p.l21 and p.base_distance != 0.0
    model, today, generic = _both(p)
    assert generic.coordinates == ("theta11", "theta21") and today.p == generic.p == 4
    rng = np.random.default_rng(2017)
    scale = p.l11 + p.l21
    for _ in range(200):
        th11, th21, th11d, th21d, th12, th22 = rng.uniform(-4.0, 4.0, 6)
        e = np.array([th11d - th11, th21d - th21])
        # the passive bodies' absolute angles held: the reduced error system (choice 2)
        q_abs, qd_abs = (th11, th21, th12, th22), (th11d, th21d, th12, th22)
        q, qd = _file_q(model, *q_abs), _file_q(model, *qd_abs)
        # the coordinate and parameter maps: the file's closure is the hand-derived one
        assert np.max(np.abs(np.array(closure(model, list(q)))
                             - hand_kin.closure_residual(p, q_abs))) <= 1e-15
        r_today = today.evaluate(np.array([th11, th21, th11d, th21d]))
        r_file = generic.restrictions.evaluate(np.concatenate([q, qd]))
        hand_diff = (np.array(hand_kin.closure_residual(p, qd_abs))
                     - hand_kin.closure_residual(p, q_abs))
        file_diff = np.array(closure(model, list(qd))) - np.array(closure(model, list(q)))
        assert np.max(np.abs(r_today[:, :2] @ e - hand_diff)) <= 1e-14 * scale
        r1_file = generic.r1(np.concatenate([q, qd]))
        assert np.max(np.abs(r1_file @ e - file_diff)) <= 1e-14 * scale
        assert np.max(np.abs(r_today - r_file)) <= 1e-15


@pytest.mark.parametrize("name", ROBOTS)
def test_the_terms_and_their_bounds_map_onto_each_other(name):
    p = ROBOTS[name]
    model, today, generic = _both(p)
    mine = {t.name: (t, b) for t, b in zip(generic.restrictions.terms,
                                            generic.restrictions.bounds, strict=True)}
    rng = np.random.default_rng(20)
    for (term, bounds), (ours, file_name, factor) in zip(
            zip(today.terms, today.bounds, strict=True), PAIRS, strict=True):
        assert term.name == ours
        theirs, file_bounds = mine[file_name]
        c = factor(p)
        # the same entry of R: today's unit E_i is the file's coefficient divided by c_i
        assert np.max(np.abs(theirs.coefficient - c * term.coefficient)) <= 1e-15
        for _ in range(50):
            th = rng.uniform(-4.0, 4.0, 4)  # (th11, th21, th11_d, th21_d)
            q = _file_q(model, th[0], th[1], 0.3, 1.9)
            qd = _file_q(model, th[2], th[3], 0.3, 1.9)
            assert float(term.func(th)) == pytest.approx(
                c * float(theirs.func(np.concatenate([q, qd]))), abs=1e-15)
        # bounds over the same box: c times the file's (reversed when c < 0)
        mapped = np.sort(c * np.asarray(file_bounds))
        assert np.max(np.abs(np.asarray(bounds) - mapped)) <= 1e-12 * abs(c), (ours, bounds,
                                                                               mapped)
    # hence the polytopes of eq. 13 have the same vertex matrices (as sets; orders differ)
    ours_v = today.vertex_matrices()
    file_v = generic.restrictions.vertex_matrices()
    assert len(ours_v) == len(file_v) == 16
    for r in ours_v:
        assert min(float(np.max(np.abs(r - s))) for s in file_v) <= 1e-12
    assert not math.isclose(p.l11, p.l21)  # the case the paper's parameters cannot test
