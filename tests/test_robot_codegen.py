"""The C back-end's first brick: each robot's reduced terms traced from the same scalar core
with CasADi SX, generated as self-contained C (math.h only) and compiled, equal to the Python
reduced terms."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

from fmu_src.robot import load_model  # noqa: E402
from fmu_src.robot.codegen import compile_reduced_terms, generate_c  # noqa: E402
from fmu_src.robot.kinematics import frames  # noqa: E402
from fmu_src.robot.model import parameters, with_parameters  # noqa: E402
from fmu_src.robot.reduction import merge, reduced_terms, solve_passive, split  # noqa: E402
from fmu_src.robot.simulation import consistent_start  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("name", ["fivebar.xml", "threerrr.xml", "fivebar_vertical.xml"])
def test_generated_c_gives_the_python_reduced_terms(name) -> None:
    model = load_model(ROBOTS / name)
    call, info = compile_reduced_terms(model)
    assert info["native per call [us]"] > 0.0
    rng = np.random.default_rng(12)
    start = consistent_start(model)
    q_a0, q_p0 = split(model, start.q)
    for _ in range(10):
        q_a = list(np.array(q_a0) + rng.uniform(-0.05, 0.05, len(q_a0)))
        q = merge(model, q_a, solve_passive(model, q_a, q_p0)[0])
        qd_a = list(rng.normal(size=len(q_a)))
        mt, vt, gt, ft, _, _, qd, _, _ = reduced_terms(model, frames(model, q), q, qd_a)
        c_m, c_v, c_g, c_f, c_qd = call(q, qd_a)
        scale = max(1.0, float(np.max(np.abs(mt))))
        assert np.allclose(c_m, np.array(mt).ravel(order="F"), rtol=0, atol=1e-13 * scale)
        for ours, theirs in ((c_v, vt), (c_g, gt), (c_f, ft), (c_qd, qd)):
            assert np.allclose(ours, theirs, rtol=1e-12, atol=1e-13)


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("name", ["threerrr.xml", "fivebar_vertical.xml"])
def test_the_parameters_are_a_runtime_input_of_the_generated_c(name) -> None:
    """Changed masses, offsets, damping and gravity passed at run time give the reduced terms
    of with_parameters' model (nothing of the file's values is folded into the C)."""
    model = load_model(ROBOTS / name)
    call, _ = compile_reduced_terms(model)
    known = parameters(model)
    body, joint = model.bodies[-1].name, model.joints[0].name
    changes = {f"{body}.mass": 1.7 * known[f"{body}.mass"], f"{body}.Izz": 0.02,
               f"{body}.com_x": 0.01, f"{model.bodies[1].name}.pos_x": 0.9
               * known[f"{model.bodies[1].name}.pos_x"], f"{joint}.damping": 0.3,
               "gravity_x": 1.5, "gravity_y": -7.0}
    other = with_parameters(model, changes)
    p = list(parameters(other).values())
    start = consistent_start(other)
    qd_a = [0.3, -0.2, 0.1][: len(model.actuated)]
    mt, vt, gt, ft, _, _, qd, _, _ = reduced_terms(other, frames(other, start.q), start.q, qd_a)
    c_m, c_v, c_g, c_f, c_qd = call(start.q, qd_a, p)
    assert np.allclose(c_m, np.array(mt).ravel(order="F"), rtol=1e-12, atol=1e-14)
    for ours, theirs in ((c_v, vt), (c_g, gt), (c_f, ft), (c_qd, qd)):
        assert np.allclose(ours, theirs, rtol=1e-12, atol=1e-13)
    # and the file's own values are really replaced: the model's terms differ
    base = call(start.q, qd_a)
    assert not np.allclose(base[2], c_g, rtol=1e-3)


def test_the_generated_c_includes_only_math_h(tmp_path) -> None:
    src = generate_c(load_model(ROBOTS / "threerrr.xml"), tmp_path)
    includes = set(re.findall(r"#include\s*<([^>]+)>", src.read_text()))
    assert includes <= {"math.h"}, includes
