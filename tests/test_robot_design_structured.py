"""The structured form of the robot robust design's Delta (design/robust.py (R10s), (R11s)):
the entry box itself, Delta = Delta_c + E diag(theta) F, one S-procedure multiplier per
entry, instead of the norm ball that holds it. On the 3-RRR (platform.mass ±10 %, decay 0.5,
a 2 cm circle: tests/test_robot_design_norm.py's case) it certifies a bound no larger than
the ball's, its numpy re-check holds and fails a certificate for a wider box, and every
vertex of the entry box (all 512) satisfies the vertex LMIs (R10), (R11) the form implies."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from design.robot_mismatch import RobotParameterBox, mismatch_bounds
from design.robot_reference import Circle, default_circle, start_error
from design.robot_robust import choose_form, robot_sampler
from design.robust import RobustOptions, build_robust
from design.robust_verify import verify_robust
from fmu_src.robot.model import load_model

ROBOT = Path(__file__).resolve().parents[1] / "fmu_src" / "robots" / "threerrr.xml"
ALPHA = 0.5


@pytest.fixture(scope="module")
def rrr():
    model = load_model(ROBOT)
    c = default_circle(model)
    circle = Circle(c.center_x, c.center_y, 0.02, 1.0, 0.0)
    mismatch = mismatch_bounds(model, RobotParameterBox((("platform.mass", 0.1),)), circle)
    x0 = start_error(model, circle)[None, :]
    u_max = 137.0  # about the ctrlrange rule's U for this circle

    def solve(form: str):
        mm = choose_form(mismatch, form)
        problem = build_robust(mm, RobustOptions(), x0, u_max)
        problem.compile("CLARABEL")
        attempt = problem.solve(ALPHA)
        assert attempt.feasible, (form, attempt.status)
        return mm, attempt

    return {"model": model, "circle": circle, "x0": x0, "u_max": u_max,
            "norm": solve("norm"), "structured": solve("structured")}


def _verify(rrr, mm, values):
    return verify_robust(dict(values), mm, ALPHA, "optimal", 1e-6, rrr["x0"], rrr["u_max"],
                         robot_sampler(rrr["model"], mm, rrr["circle"]), report_input=True)


def test_the_structured_bound_is_no_larger_than_the_balls(rrr) -> None:
    (_, norm), (mm, structured) = rrr["norm"], rrr["structured"]
    assert mm.describe()["form"] == "structured" and mm.n_vertices == 1
    assert float(structured.values["bound"]) <= float(norm.values["bound"]) * (1.0 + 1e-6)
    assert np.asarray(structured.values["eps_decay"]).shape == (9,)  # one per entry


def test_the_structured_certificate_passes_its_numpy_recheck(rrr) -> None:
    mm, attempt = rrr["structured"]
    v = _verify(rrr, mm, attempt.values)
    assert v.passed, v.explanation()
    names = {c.name for c in v.checks}
    assert {"structured decay (R10s)", "structured ultimate bound (R11s)",
            "decay (R10) at every vertex", "ultimate bound (R11) at every vertex"} <= names
    assert "the 512 vertices" in next(c.detail for c in v.checks
                                      if c.name == "decay (R10) at every vertex")


def test_the_recheck_fails_the_certificate_for_a_wider_entry_box(rrr) -> None:
    """The same values against the entry intervals widened tenfold about their centres:
    (R10s), (R11s) fail (the returned multipliers and P do not cover it), and so do the
    vertex LMIs at its corners; the fresh samples still lie inside (it is wider)."""
    mm, attempt = rrr["structured"]
    lo, hi = mm.delta_bounds[:, 0], mm.delta_bounds[:, 1]
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    wide = replace(mm, delta_bounds=np.stack([mid - 10 * half, mid + 10 * half], axis=1))
    checks = {c.name: c.passed for c in _verify(rrr, wide, attempt.values).checks}
    assert not checks["structured decay (R10s)"]
    assert not checks["structured ultimate bound (R11s)"]
    assert not checks["ultimate bound (R11) at every vertex"]
    assert checks["polytope covers fresh samples (R7, R8)"]
