"""The generated Python of fmu_src/robot/codegen_python.py (what the pythonfmu robot FMUs run)
held to the scalar core (the reference) and to the generated C, for every shipped robot, at
random asymmetric states on the closure; PlanarDAE and the controller's law on it held to
their scalar-core runs; the kernel's choice between the built and the run-time-p functions."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

from fmu_src.robot import control, load_model  # noqa: E402
from fmu_src.robot.codegen_python import load_python_module, python_module_source  # noqa: E402
from fmu_src.robot.dynamics import dynamics_terms, potential_energy_from_frames  # noqa: E402
from fmu_src.robot.errors import RobotError  # noqa: E402
from fmu_src.robot.kernel import Kernel  # noqa: E402
from fmu_src.robot.kinematics import (  # noqa: E402
    closure_bias_from_frames,
    closure_from_frames,
    closure_jacobian_from_frames,
    end_effector_jacobian_from_frames,
    end_effector_pose,
    frames,
    motion,
    point_bias_acceleration,
    point_position,
)
from fmu_src.robot.model import parameters, with_parameters  # noqa: E402
from fmu_src.robot.reduction import merge, reduced_terms, solve_passive, split  # noqa: E402
from fmu_src.robot.simulation import PlanarDAE, consistent_start  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
SHIPPED = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
HELD = {"fivebar.xml": (0.01, -0.02), "threerrr.xml": (0.002, -0.004, 0.006),
        "fivebar_vertical.xml": (-0.98, 0.80)}


def changed(model):
    """The model with every kind of parameter moved off the file's values (asymmetric)."""
    known = parameters(model)
    body, joint = model.bodies[-1].name, model.joints[0].name
    return with_parameters(model, {
        f"{body}.mass": 1.7 * known[f"{body}.mass"], f"{body}.Izz": 0.02,
        f"{body}.com_x": 0.01, f"{model.bodies[1].name}.pos_x":
        0.97 * known[f"{model.bodies[1].name}.pos_x"], f"{joint}.damping": 0.3,
        "gravity_x": 1.5, "gravity_y": -7.0})


def states(model, count: int, seed: int):
    """(q on the closure, q_a', u) near the keyframe, asymmetric."""
    rng = np.random.default_rng(seed)
    start = consistent_start(model)
    q_a0, q_p0 = split(model, start.q)
    for _ in range(count):
        q_a = list(np.array(q_a0) + rng.uniform(-0.05, 0.05, len(q_a0)))
        q = merge(model, q_a, solve_passive(model, q_a, q_p0)[0])
        yield q, list(rng.normal(size=len(q_a))), list(rng.normal(size=len(q_a)))


def close(ours, theirs, tol: float = 1e-13) -> None:
    ours, theirs = np.ravel(np.asarray(ours, dtype=float)), np.ravel(np.asarray(theirs,
                                                                             dtype=float))
    scale = max(1.0, float(np.max(np.abs(theirs)))) if theirs.size else 1.0
    assert ours.shape == theirs.shape
    assert np.max(np.abs(ours - theirs), initial=0.0) <= tol * scale, (ours, theirs)


def flat(rows) -> list[float]:
    """Column-major entries of a list of rows (the generated functions' layout)."""
    return list(np.array(rows, dtype=float).reshape(len(rows), -1).ravel(order="F"))


@pytest.fixture(scope="module")
def modules():
    return {name: load_python_module(load_model(ROBOTS / name)) for name in SHIPPED}


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("variant", ["built", "runtime"])
def test_the_generated_functions_equal_the_scalar_core(modules, name, variant) -> None:
    base = load_model(ROBOTS / name)
    model = base if variant == "built" else changed(base)
    kernel = Kernel(modules[name], model)
    assert kernel.built == (variant == "built")
    act, pas, m, n = list(model.actuated), list(model.passive), model.nc, model.nq
    for q, qd_a, u in states(model, 6, seed=7):
        fr = frames(model, q)
        jac = closure_jacobian_from_frames(model, fr)
        phi_p = [[row[k] for k in pas] for row in jac]
        phi, pp = kernel.closure(q)
        close(phi, closure_from_frames(model, fr))
        close(pp, flat(phi_p))

        mt, vt, gt, ft, _, _, qd, _, det = reduced_terms(model, fr, q, qd_a)
        k_mt, k_vt, k_gt, k_ft, k_qd, k_pp = kernel.reduced(q, qd_a)
        for ours, theirs in ((k_mt, flat(mt)), (k_vt, vt), (k_gt, gt), (k_ft, ft),
                             (k_qd, qd), (k_pp, flat(phi_p))):
            close(ours, theirs)

        mo = motion(model, fr, qd)
        mass, v, g = dynamics_terms(model, fr, mo)
        h = [a + b + j.damping * w for a, b, j, w in zip(v, g, model.joints, qd, strict=True)]
        o = kernel.outputs(q, qd)
        close(o[0], flat(mass))
        close(o[1], h)
        close(o[2], flat(jac))
        close(o[3], closure_bias_from_frames(model, fr, mo))
        close(o[4], closure_from_frames(model, fr))
        close(o[5], end_effector_pose(model, q))
        close(o[6], flat(end_effector_jacobian_from_frames(model, fr)))
        close(o[7], [potential_energy_from_frames(model, fr)])

        gear = [a.gear for a in model.actuators]
        acc = np.linalg.solve(np.array(mt), np.array(gear) * np.array(u) - np.array(vt)
                              - np.array(gt) - np.array(ft))
        s_phi, s_pp, s_acc, s_qd, s_det, s_norms = kernel.stage(q, qd_a, u)
        close(s_phi, closure_from_frames(model, fr))
        close(s_pp, flat(phi_p))
        close(s_acc, acc, 1e-12)
        close(s_qd, qd)
        close(s_det, [det])
        close(s_norms, [np.prod(np.linalg.norm(np.array(phi_p), axis=0))])

        k_phi, k_e, k_a = kernel.kin(q)
        close(k_phi, closure_from_frames(model, fr))
        close(k_e, control._task_value(model, fr))
        je = end_effector_jacobian_from_frames(model, fr)[: control.task_rows(model)]
        close(k_a, jac + je)
        site = model.sites[model.end_effector]
        bias = closure_bias_from_frames(model, fr, mo) + list(point_bias_acceleration(
            fr, mo, site.body, *point_position(fr, site.body, site.pos)))
        close(kernel.bias(q, qd), bias + [0.0] * (model.dof - 2))
        assert len(act) + m == n


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("name", SHIPPED)
def test_the_generated_python_equals_the_generated_c(modules, name) -> None:
    """The same SX function as C (codegen.compile_reduced_terms) and as Python: the reduced
    terms agree to round-off, with the parameters passed at run time too."""
    from fmu_src.robot.codegen import compile_reduced_terms

    base = load_model(ROBOTS / name)
    call, _ = compile_reduced_terms(base)
    for model in (base, changed(base)):
        kernel = Kernel(modules[name], model)
        p = list(parameters(model).values())
        for q, qd_a, _ in states(model, 5, seed=3):
            c_terms = call(q, qd_a, p)
            py_terms = kernel.reduced(q, qd_a)[:5]
            for ours, theirs in zip(py_terms, c_terms, strict=True):
                close(ours, theirs)


@pytest.mark.parametrize("name", SHIPPED)
def test_the_plant_on_the_kernel_follows_the_scalar_core(modules, name) -> None:
    """PlanarDAE with the generated kernel against PlanarDAE on the scalar core, 0.3 s of held
    asymmetric inputs at 1 ms, the built and a changed model: every output at every point to
    1e-10 (relative to max(1, |value|); the contract between the back-ends), the joints to
    1e-12 rad (seen: outputs 2e-16 .. 2e-15 on the built models, up to 8e-12 on the changed
    3-RRR, its constraint forces of 50 N; joints 0 on the built models, up to 4e-13 rad)."""
    base = load_model(ROBOTS / name)
    for model in (base, changed(base)):
        ref = PlanarDAE(model, refuse_serial=True)
        fast = PlanarDAE(model, refuse_serial=True, kernel=Kernel(modules[name], model))
        for dae in (ref, fast):
            dae.initialise()
        worst = 0.0
        for _ in range(300):
            for dae in (ref, fast):
                dae.step(HELD[name], 1e-3)
            a, b = ref.outputs(), fast.outputs()
            assert list(a) == list(b)
            worst = max(worst, max(abs(a[k] - b[k]) / max(1.0, abs(a[k])) for k in a))
            assert max(abs(b[k]) for k in b if k.startswith("closure_residual")) <= 1e-12
        assert worst <= 1e-10, worst
        assert np.allclose(fast.q, ref.q, rtol=0, atol=1e-12), np.max(np.abs(fast.q - ref.q))


@pytest.mark.parametrize("name", SHIPPED)
def test_the_controller_on_the_kernel_follows_the_scalar_core(modules, name) -> None:
    """reference_at and control_law with the kernel against the scalar core along 200 ms of
    the default circle (the first call's continuation included), gains off the diagonal."""
    model = changed(load_model(ROBOTS / name))
    kernel = Kernel(modules[name], model)
    circle = control.Circle(*(model.reference_circle or (*end_effector_pose(
        model, control.start_posture(model))[:2], 0.01, 1.0, 0.0)))
    q_start = control.start_posture(model)
    states_ = [control.reference_start(model, q_start)] * 2
    passive = [[q_start[k] for k in model.passive]] * 2
    na = len(model.actuated)
    kp = [[1.5 + 0.1 * i - 0.05 * j for j in range(na)] for i in range(na)]
    kv = [[2.5 if i == j else 0.2 for j in range(na)] for i in range(na)]
    ki = [[0.3 * (i + 1) if i == j else 0.0 for j in range(na)] for i in range(na)]
    lo, hi = control.ctrl_limits(model)
    q_a = [q_start[k] + 0.01 * (i + 1) for i, k in enumerate(model.actuated)]
    qd_a = [0.02 * (-1) ** i for i in range(na)]
    label = control.mode_labels(model, q_start)[1]
    for step in range(200):
        t = 1e-3 * step
        outs = []
        for i, k in enumerate((None, kernel)):
            ref = control.reference_at(model, circle, t, states_[i], k)
            states_[i] = ref.state
            law = control.control_law(model, kp, kv, ki, q_a, qd_a, passive[i], label,
                                      *ref.actuated(model), [0.01] * na, lo, hi, k)
            passive[i] = [law.q[j] for j in model.passive]
            outs.append((ref, law))
        (r0, l0), (r1, l1) = outs
        for a, b in ((r0.q, r1.q), (r0.qd, r1.qd), (r0.qdd, r1.qdd), (l0.ctrl, l1.ctrl),
                     (l0.tau, l1.tau), (l0.q, l1.q)):
            close(b, a, 1e-12)
        q_a = [v + 1e-3 * w for v, w in zip(q_a, qd_a, strict=True)]


def test_the_kernel_refuses_a_module_of_another_robot(modules) -> None:
    with pytest.raises(RobotError, match="not generated for robot ThreeRRR"):
        Kernel(modules["fivebar.xml"], load_model(ROBOTS / "threerrr.xml"))


def test_the_kernel_takes_the_runtime_functions_for_a_parameter_a_bit_off(modules) -> None:
    """Bit for bit the built values: the specialised functions; one ulp off: run-time p."""
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    assert Kernel(modules["fivebar_vertical.xml"], model).built
    name = next(iter(parameters(model)))
    value = parameters(model)[name]
    nudged = with_parameters(model, {name: float(np.nextafter(value, np.inf))})
    kernel = Kernel(modules["fivebar_vertical.xml"], nudged)
    assert not kernel.built and kernel.p[0] != value


def test_the_generated_module_needs_only_math() -> None:
    """What the pythonfmu FMUs bundle imports nothing but math (no casadi at run time)."""
    source = python_module_source(load_model(ROBOTS / "threerrr.xml"))
    imports = [line for line in source.splitlines() if line.startswith(("import", "from"))]
    assert imports == [imports[0]] and imports[0].startswith("from math import ")


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_the_pythonfmu_robot_fmus_bundle_the_generated_python(tmp_path, kind) -> None:
    """The FMU carries robot/generated_kernel.py (the robot's own) and not the generators."""
    from fmu_src.robot_build import build_robot_fmus

    (fmu,) = build_robot_fmus(ROBOTS / "fivebar.xml", tmp_path, kinds=(kind,))
    names = zipfile.ZipFile(fmu).namelist()
    generated = [n for n in names if n.endswith("/robot/generated_kernel.py")]
    assert len(generated) == 1
    text = zipfile.ZipFile(fmu).read(generated[0]).decode()
    assert "STRUCTURE = {'name': 'FiveBar'" in text
    assert not [n for n in names if n.rsplit("/", 1)[-1].startswith("codegen")]


def test_the_measures_from_column_major_entries_are_numpys_svd() -> None:
    """reduction.unit_column_measures (the kernel's path: 2 x 2 in closed form, square ones
    padded into one LAPACK call) against equilibrated_smallest_singular_value (numpy's SVD
    of the column-scaled rows): random, near-singular and singular, 2 to 7, a zero column,
    an empty matrix, the last row scaled first."""
    from fmu_src.robot.reduction import (
        equilibrated_smallest_singular_value,
        unit_column_measures,
    )

    rng = np.random.default_rng(5)
    cases = []
    for size in (2, 2, 4, 7):
        a = rng.normal(size=(size, size))
        near = a.copy()
        near[:, 1] = near[:, 0] * 2.0 + 1e-9 * rng.normal(size=size)
        cases += [a, near, np.vstack([a[:-1], a[:1]])]
    zero = rng.normal(size=(3, 3))
    zero[:, 2] = 0.0
    for a in cases + [zero]:
        for last in (1.0, 0.37):
            scaled = a.copy()
            scaled[-1] *= last
            (got,) = unit_column_measures([(list(a.ravel(order="F")), a.shape[0], last)])
            want = equilibrated_smallest_singular_value(scaled)
            assert abs(got - want) <= 1e-14, (a.shape, got, want)
    batch = unit_column_measures([(list(a.ravel(order="F")), a.shape[0], 1.0)
                                  for a in cases])
    assert batch == pytest.approx([equilibrated_smallest_singular_value(a) for a in cases],
                                  abs=1e-14)
    assert unit_column_measures([((), 0, 1.0)]) == [1.0]


@pytest.mark.parametrize("name", SHIPPED)
def test_inlining_the_entries_read_once_changes_no_bit(monkeypatch, name) -> None:
    """codegen_python writes an entry read once into its reader's expression; the functions
    without that (every entry a local) give the same bits at random inputs."""
    import random

    from fmu_src.robot import codegen_python

    model = load_model(ROBOTS / name)
    functions = codegen_python.kernel_functions(model)
    inlined = {n: codegen_python.function_source(f, n) for n, f in functions}
    monkeypatch.setattr(codegen_python, "MAX_INLINE_DEPTH", 0)
    plain = {n: codegen_python.function_source(f, n) for n, f in functions}
    rng = random.Random(11)
    for n, fn in functions:
        assert inlined[n] != plain[n] or n == "scale"
        spaces: list[dict] = [{}, {}]
        for space, source in zip(spaces, (inlined[n], plain[n]), strict=True):
            exec("from math import *\n" + source, space)
        args = [[rng.uniform(-1.0, 1.0) for _ in range(fn.nnz_in(i))]
                for i in range(fn.n_in())]
        args[fn.index_in("p")] = list(parameters(model).values())
        assert spaces[0][n](*args) == spaces[1][n](*args), n
