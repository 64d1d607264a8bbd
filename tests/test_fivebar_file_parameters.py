"""The five-bar's contract parameters set the right parameters of fmu_src/robots/fivebar.xml:
at the defaults the file's own values, and for asymmetric values the file's derivation has the
hand-written five-bar's geometry, mass matrix and kinetic energy (the paper's absolute angles
(th11, th21, th12, th22) are the file's theta11, theta21, theta11 + theta12, theta21 + theta22)."""

from __future__ import annotations

import math
from dataclasses import fields

import handwritten_dynamics as hand_dynamics
import handwritten_kinematics as hand_kinematics
import numpy as np
import pytest

from fmu_src.model.file_parameters import FIVEBAR_FILE, contract_names, file_parameters
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.robot import dynamics as file_dynamics
from fmu_src.robot.kinematics import site_positions
from fmu_src.robot.model import load_model, parameters, with_parameters

ASYMMETRIC = FiveBarParameters(
    l11=0.11, l12=0.17, l21=0.095, l22=0.2, m11=0.7, m12=1.3, m21=0.9, m22=1.1,
    Iz11=0.0031, Iz12=0.0012, Iz21=0.0024, Iz22=0.0016, r11=0.045, r12=0.1, r21=0.055,
    r22=0.08, base_distance=0.06, friction11=0.01, friction21=0.02, friction12=0.03,
    friction22=0.04,
)


def _file_model(p: FiveBarParameters):
    return with_parameters(load_model(FIVEBAR_FILE), file_parameters(p))


def _relative(q_abs):
    """(th11, th21, th12, th22) absolute -> the file's joint order and relative angles."""
    model = load_model(FIVEBAR_FILE)
    absolute = {"theta11": q_abs[0], "theta21": q_abs[1],
                "theta12": q_abs[2] - q_abs[0], "theta22": q_abs[3] - q_abs[1]}
    return [absolute[name] for name in model.joint_names]


def test_every_contract_name_is_covered():
    assert set(contract_names()) == {f.name for f in fields(FiveBarParameters)}


def test_defaults_are_the_files_values():
    model = load_model(FIVEBAR_FILE)
    known = parameters(model)
    for name, value in file_parameters(FiveBarParameters()).items():
        assert known[name] == value, name


@pytest.mark.parametrize("seed", range(5))
def test_geometry_mass_matrix_and_energy_agree_with_the_hand_written_model(seed):
    rng = np.random.default_rng(seed)
    p = ASYMMETRIC
    model = _file_model(p)
    order = list(model.joint_names)
    q_abs = rng.uniform(-math.pi, math.pi, 4)
    w_abs = rng.normal(size=4)
    q = _relative(q_abs)
    # the file's sites: both chain tips and the end effector
    sites = dict(zip([s.name for s in model.sites], site_positions(model, q), strict=True))
    e1x, e1y, e2x, e2y = hand_kinematics.chain_tips(p, q_abs)
    assert sites["tip1"] == pytest.approx((e1x, e1y), abs=1e-15)
    assert sites["end_effector"] == pytest.approx((e1x, e1y), abs=1e-15)
    assert sites["tip2"] == pytest.approx((e2x, e2y), abs=1e-15)
    # q_rel = T q_abs, so M_abs = T^T M_rel T and T = w_rel / w_abs's linear map
    index = {name: i for i, name in enumerate(order)}
    t = np.zeros((4, 4))
    for name, columns in (("theta11", {0: 1.0}), ("theta21", {1: 1.0}),
                          ("theta12", {2: 1.0, 0: -1.0}), ("theta22", {3: 1.0, 1: -1.0})):
        for column, value in columns.items():
            t[index[name], column] = value
    m_rel = np.array(file_dynamics.mass_matrix(model, q))
    m_abs = hand_dynamics.chain_mass_matrices(p, q_abs)
    assert t.T @ m_rel @ t == pytest.approx(m_abs, abs=1e-15)
    w_rel = t @ w_abs
    assert file_dynamics.kinetic_energy(model, q, list(w_rel)) == pytest.approx(
        hand_dynamics.kinetic_energy(p, q_abs, w_abs), rel=1e-13)
