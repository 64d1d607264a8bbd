"""Kinematics: FK/IK round trips, Jacobians against finite differences, assembly modes.

The closed forms (fmu_src/model/kinematics.py) checked against the hand-derived closure and
modes (tests/handwritten_kinematics.py), and that oracle's Jacobians against finite differences.
"""

import math

import handwritten_kinematics as hand_kin
import numpy as np
import pytest

from fmu_src.model import kinematics as k
from fmu_src.model.errors import UnreachablePose
from fmu_src.model.parameters import FiveBarParameters

P = FiveBarParameters()
P_SEPARATED = FiveBarParameters(base_distance=0.08, l21=0.11, l22=0.17)
RNG = np.random.default_rng(20201)


def random_assembly(p: FiveBarParameters, mode: str, n: int = 50):
    """Consistent configurations q in the given assembly mode, sampled over the workspace."""
    found = []
    while len(found) < n:
        th11, th21 = RNG.uniform(-math.pi, math.pi, 2)
        try:
            th12, th22 = k.passive_angles(p, th11, th21, mode)
        except UnreachablePose:
            continue
        if abs(math.sin(th12 - th22)) > 0.05:
            found.append((th11, th21, th12, th22))
    return found


@pytest.mark.parametrize("p", [P, P_SEPARATED])
@pytest.mark.parametrize("mode", hand_kin.ASSEMBLY_MODES)
def test_passive_angles_close_the_chain_in_the_requested_mode(p, mode) -> None:
    for q in random_assembly(p, mode):
        assert max(map(abs, hand_kin.closure_residual(p, q))) < 1e-15
        assert hand_kin.assembly_mode(q) == mode


@pytest.mark.parametrize("p", [P, P_SEPARATED])
@pytest.mark.parametrize("mode1", k.WORKING_MODES)
@pytest.mark.parametrize("mode2", k.WORKING_MODES)
def test_fk_ik_round_trip_in_every_working_mode(p, mode1, mode2) -> None:
    for q in random_assembly(p, "up") + random_assembly(p, "down"):
        x, y = k.end_effector(p, q)
        th11, th12 = k.chain_inverse_kinematics(p, 1, x, y, mode1)
        th21, th22 = k.chain_inverse_kinematics(p, 2, x, y, mode2)
        q_ik = (th11, th21, th12, th22)
        e1x, e1y, e2x, e2y = hand_kin.chain_tips(p, q_ik)
        assert max(abs(e1x - x), abs(e1y - y), abs(e2x - x), abs(e2y - y)) < 1e-12
        assert hand_kin.working_mode(p, 1, q_ik) == mode1
        assert hand_kin.working_mode(p, 2, q_ik) == mode2
        # a chain that is in the same working mode as q recovers q's angles
        if hand_kin.working_mode(p, 1, q) == mode1:
            assert abs(math.remainder(th11 - q[0], 2 * math.pi)) < 1e-12
            assert abs(math.remainder(th12 - q[2], 2 * math.pi)) < 1e-12
        if hand_kin.working_mode(p, 2, q) == mode2:
            assert abs(math.remainder(th21 - q[1], 2 * math.pi)) < 1e-12
            assert abs(math.remainder(th22 - q[3], 2 * math.pi)) < 1e-12


def test_jacobian_and_its_rate_term_match_finite_differences() -> None:
    h = 1e-6
    for q in random_assembly(P_SEPARATED, "up", 20):
        q = np.array(q)
        w = RNG.normal(size=4)
        jac = hand_kin.closure_jacobian(P_SEPARATED, q)
        fd = np.column_stack([
            (np.array(hand_kin.closure_residual(P_SEPARATED, q + h * e))
             - np.array(hand_kin.closure_residual(P_SEPARATED, q - h * e))) / (2 * h)
            for e in np.eye(4)])
        assert np.max(np.abs(jac - fd)) < 1e-9
        # gamma = d/dt(Phi_q) q' along q(t) = q + t w
        jdot = (hand_kin.closure_jacobian(P_SEPARATED, q + h * w)
                - hand_kin.closure_jacobian(P_SEPARATED, q - h * w)) / (2 * h)
        assert np.max(np.abs(jdot @ w - np.array(
            hand_kin.closure_acceleration_term(P_SEPARATED, q, w)))) < 1e-8


def test_passive_rates_satisfy_the_velocity_constraint() -> None:
    for q in random_assembly(P, "down", 20):
        w11, w21 = RNG.normal(size=2)
        w = (w11, w21, *k.passive_rates(P, q, w11, w21))
        assert max(map(abs, hand_kin.velocity_residual(P, q, w))) < 1e-15


def test_newton_from_the_papers_guess_finds_the_up_assembly() -> None:
    th12, th22, iterations = k.solve_passive_newton(P, 2.3, 1.1, 0.7, 1.9)
    q = (2.3, 1.1, th12, th22)
    assert max(map(abs, hand_kin.closure_residual(P, q))) < 1e-15
    assert hand_kin.assembly_mode(q) == "up" and iterations < 20
    # the paper's q(0) = [2.3 1.1 0.7 1.9] violates its own eq. 20 by centimetres
    assert math.hypot(*hand_kin.closure_residual(P, (2.3, 1.1, 0.7, 1.9))) > 0.05


def test_unreachable_pose_is_an_error_naming_the_distance() -> None:
    with pytest.raises(UnreachablePose, match="cannot close"):
        k.passive_angles(FiveBarParameters(base_distance=0.9), 3.0, 0.0)
    with pytest.raises(UnreachablePose, match="tip"):
        k.chain_inverse_kinematics(P, 1, 0.0, 0.5, "left")


def test_singularity_measure_vanishes_when_distal_links_align() -> None:
    assert hand_kin.singularity_measure((0.0, 0.0, 1.0, 1.0)) == 0.0
    assert hand_kin.singularity_measure((0.0, 0.0, 0.0, math.pi / 2)) == pytest.approx(1.0)


def test_the_product_kinematics_holds_only_what_the_product_runs() -> None:
    """Issue 17: fmu_src/model/kinematics.py is the five-bar's closed-form fast path; a
    hand-written function no product module (fmu_src, design, cosim) runs belongs in the
    tests' oracle (tests/handwritten_kinematics.py), not here. Every public name must be
    imported by a product module or reached from one that is."""
    import ast
    from pathlib import Path

    root = Path(k.__file__).resolve().parents[2]
    tree = ast.parse(Path(k.__file__).read_text())
    public = {}
    for node in tree.body:
        targets = [node.name] if isinstance(node, ast.FunctionDef) else [
            t.id for t in getattr(node, "targets", []) if isinstance(t, ast.Name)]
        for name in targets:
            public[name] = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}
    imported = set()
    for path in [p for d in ("fmu_src", "design", "cosim") for p in (root / d).rglob("*.py")]:
        if path == Path(k.__file__).resolve():
            continue
        package = ".".join(path.relative_to(root).parent.parts)
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            module = node.module or ""
            if node.level:  # relative: resolve against the importing module's package
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                module = ".".join([*base, module] if module else base)
            if module == "fmu_src.model.kinematics":
                imported |= {a.name for a in node.names}
            elif module == "fmu_src.model" and any(a.name == "kinematics" for a in node.names):
                raise AssertionError(f"{path} imports the whole module, whose attribute uses "
                                     "this test does not trace: import the names")
    reached, todo = set(), [n for n in imported if n in public]
    while todo:
        name = todo.pop()
        if name not in reached:
            reached.add(name)
            todo += [n for n in public[name] if n in public]
    unused = sorted(n for n in public if not n.startswith("_") and n not in reached)
    assert not unused, f"no product module runs {unused}: move them to the tests' oracle"
    assert {"passive_directions", "chain_inverse_kinematics", "passive_rates",
            "solve_passive_newton"} <= reached
