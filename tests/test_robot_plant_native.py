"""The native `<Model>Plant` of every shipped robot (issue 17): fmpy-valid, the interface's
variables, PlanarDAE's trajectory, the closure held, energy conserved, parameters tunable at
run time, singular starts refused by kind."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")
pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")

from fmpy.validation import validate_fmu  # noqa: E402

from fmu_src.native.robot_build import build_robot_native  # noqa: E402
from fmu_src.robot import interface, load_model  # noqa: E402
from fmu_src.robot.model import parameters, with_parameters  # noqa: E402
from fmu_src.robot.simulation import PlanarDAE  # noqa: E402
from tests.fmu_helpers import Instance  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
NAMES = ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml")
# held inputs that keep each robot clear of its singularities for 2 s
HELD = {"fivebar.xml": (0.01, -0.02), "threerrr.xml": (0.002, -0.004, 0.006),
        "fivebar_vertical.xml": (-0.98, 0.80)}  # about its weight (G~ = -0.957, 0.816)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("robot_native")
    return {name: build_robot_native(ROBOTS / name, "plant", out) for name in NAMES}


def _run(fmu: Path, model, u, seconds: float = 2.0, h: float = 1e-3, **params):
    """(q per communication point, max |closure residual| over them, the instance)."""
    inst = Instance(fmu, "robot")
    inst.initialise(**params)
    joints = [j.name for j in model.joints]
    inputs = interface.actuator_names(model)
    residuals = [f"closure_residual[{k}]" for k in range(1, model.nc + 1)]
    inst.set(**dict(zip(inputs, u, strict=True)))
    qs, worst = [np.array(inst.get(*joints))], max(abs(v) for v in inst.get(*residuals))
    for _ in range(round(seconds / h)):
        inst.step(h)
        qs.append(np.array(inst.get(*joints)))
        worst = max(worst, max(abs(v) for v in inst.get(*residuals)))
    return np.array(qs), worst, inst


def _reference(model, u, seconds: float = 2.0, h: float = 1e-3, outputs=None) -> np.ndarray:
    """PlanarDAE's q per communication point (its last outputs into `outputs` if given)."""
    dae = PlanarDAE(model, refuse_serial=True)
    dae.initialise()
    qs = [dae.q.copy()]
    for _ in range(round(seconds / h)):
        dae.step(list(u), h)
        qs.append(dae.q.copy())
    if outputs is not None:
        outputs.update(dae.outputs())
    return np.array(qs)


@pytest.mark.parametrize("name", NAMES)
def test_the_native_plant_is_fmpy_valid_with_the_interface_variables(fmus, name) -> None:
    from fmpy import read_model_description

    assert validate_fmu(str(fmus[name])) == []
    model = load_model(ROBOTS / name)
    md = read_model_description(str(fmus[name]))
    declared = [(v.name, v.valueReference, v.causality, v.variability, v.unit,
                 None if v.start is None else float(v.start)) for v in md.modelVariables]
    expected = [(v.name, i, v.causality, v.variability, v.unit, v.start)
                for i, v in enumerate(interface.plant_variables(model))]
    assert declared == expected


@pytest.mark.parametrize("name", NAMES)
def test_the_native_plant_follows_planar_dae_and_holds_the_closure(fmus, name) -> None:
    """2 s of held inputs at 1 ms: every joint to 1e-10 rad of PlanarDAE, and the closure
    residual <= 1e-12 m at every communication point; at the end every output agrees
    (the constraint forces: both from the reduced solution)."""
    model = load_model(ROBOTS / name)
    qs, worst, inst = _run(fmus[name], model, HELD[name])
    theirs: dict[str, float] = {}
    reference = _reference(model, HELD[name], outputs=theirs)
    ours = dict(zip(theirs, inst.get(*theirs), strict=True))
    inst.close()
    assert np.max(np.abs(qs - reference)) <= 1e-10
    for key, value in theirs.items():
        assert ours[key] == pytest.approx(value, rel=1e-9, abs=1e-10), key
    assert worst <= 1e-12
    assert np.max(np.abs(qs[-1] - qs[0])) > 1e-3  # it moved


@pytest.mark.parametrize("name", NAMES)
def test_energy_is_conserved_without_inputs_and_damping(fmus, name) -> None:
    model = load_model(ROBOTS / name)
    undamped = {f"{j.name}.damping": 0.0 for j in model.joints}
    rates = {f"{model.joints[k].name}_rate_start": 0.1 * (-1) ** i
             for i, k in enumerate(model.actuated)}
    _, _, inst = _run(fmus[name], model, [0.0] * len(model.actuators), seconds=0.0,
                      **undamped, **rates)
    energies = []
    # the hanging five-bar falls without torque: 0.2 s before a leg stretches out
    for _ in range(100 if name == "fivebar_vertical.xml" else 500):
        inst.step(2e-3)
        energies.append(sum(inst.get("kinetic_energy", "potential_energy")))
    kinetic = inst.get("kinetic_energy")[0]
    inst.close()
    assert kinetic > 1e-4  # it moves
    assert np.ptp(energies) <= 1e-8 * max(1.0, kinetic)


@pytest.mark.parametrize("name", ["threerrr.xml", "fivebar_vertical.xml"])
def test_a_tunable_parameter_gives_the_change_of_with_parameters(fmus, name) -> None:
    """Mass, damping and gravity set on the FMU before initialisation give PlanarDAE's
    trajectory of with_parameters' model (not the file's)."""
    model = load_model(ROBOTS / name)
    body, joint = model.bodies[-1].name, model.joints[model.actuated[0]].name
    changes = {f"{body}.mass": 1.5 * parameters(model)[f"{body}.mass"],
               f"{joint}.damping": 0.05, "gravity_x": model.gravity[0] + 0.2,
               "gravity_y": 0.95 * model.gravity[1] - 0.3}
    qs, _, inst = _run(fmus[name], model, HELD[name], seconds=0.5, **changes)
    inst.close()
    changed = _reference(with_parameters(model, changes), HELD[name], seconds=0.5)
    assert np.max(np.abs(qs - changed)) <= 1e-10
    assert np.max(np.abs(qs - _reference(model, HELD[name], seconds=0.5))) > 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_a_singular_start_is_refused_naming_the_kind(fmus, name) -> None:
    """A start whose measure falls below the threshold is refused, by kind: a threshold
    between the start's two measures refuses it by the lower one; above both, by the
    parallel one (checked first: the dynamics are not defined there)."""
    inst = Instance(fmus[name], "robot")
    inst.initialise()
    parallel, serial = inst.get("singularity_parallel", "singularity_serial")
    inst.close()
    cases = [(0.5 * (parallel + serial), "parallel" if parallel < serial else "serial"),
             (0.5 * (max(parallel, serial) + 1.0), "parallel")]
    for threshold, kind in cases:
        inst = Instance(fmus[name], "robot")
        inst.enter()
        inst.set(singularity_threshold=threshold)
        with pytest.raises(Exception):  # noqa: B017 - fmpy raises on fmi2Error
            inst.exit()
        assert "cannot initialise the plant" in inst.messages()
        assert f"reached a {kind} singularity" in inst.messages()
        assert f"< singularity_threshold = {threshold:g}" in inst.messages()
        inst.close()


@pytest.mark.parametrize("name", NAMES)
def test_the_pythonfmu_and_native_plants_agree(fmus, name, tmp_path) -> None:
    """Both back-ends of the same robot file, 2 s of the same held inputs at 1 ms through
    fmpy: every output at every communication point equal to 1e-10."""
    build = pytest.importorskip("fmu_src.robot_build")
    model = load_model(ROBOTS / name)
    python_fmu = build.build_python_robot_fmu(ROBOTS / name, "plant", tmp_path)
    outputs = [v.name for v in interface.plant_variables(model) if v.causality == "output"]
    instances = [Instance(fmu, "robot") for fmu in (python_fmu, fmus[name])]
    worst = 0.0
    for inst in instances:
        inst.initialise()
        inst.set(**dict(zip(interface.actuator_names(model), HELD[name], strict=True)))
    for k in range(2001):
        if k:
            for inst in instances:
                inst.step(1e-3)
        ours, theirs = (np.array(inst.get(*outputs)) for inst in instances)
        worst = max(worst, float(np.max(np.abs(ours - theirs) / np.maximum(1.0, np.abs(ours)))))
    for inst in instances:
        inst.close()
    assert worst <= 1e-10


def test_a_refused_step_leaves_the_state_at_its_start(tmp_path) -> None:
    """Driven into a parallel singularity, the C DAE refuses the step where PlanarDAE does
    (the same communication step, or the next one: the integrator probes the crossing down to
    its time resolution, where round-off decides), in PlanarDAE's words, and keeps the state
    of the step's start: the same outputs, and the same step refused again alike."""
    from fmu_src.native.robot_build import DaeLibrary
    from fmu_src.robot.errors import SingularConfiguration

    model = load_model(ROBOTS / "fivebar.xml")
    hard = (0.05, -0.1)
    refused = {}
    for label in ("c", "python"):
        dae = DaeLibrary(model, tmp_path) if label == "c" else PlanarDAE(model,
                                                                          refuse_serial=True)
        dae.initialise()
        for k in range(3000):
            before = dae.outputs()
            try:
                dae.step(hard, 1e-3)
            except SingularConfiguration as exc:
                refused[label] = (k, str(exc))
                break
        else:
            pytest.fail("the hard input never reached the singularity")
        assert dae.outputs() == before
        with pytest.raises(SingularConfiguration) as again:
            dae.step(hard, 1e-3)
        assert str(again.value) == refused[label][1]
        if label == "c":
            dae_c = dae
    (k_c, text_c), (k_py, text_py) = refused["c"], refused["python"]
    # the refused instance goes on as one replayed to the step's start (nothing of the
    # refused step kept): a short step without input, from both
    replay = DaeLibrary(model, tmp_path / "replay")
    replay.initialise()
    for _ in range(k_c):
        replay.step(hard, 1e-3)
    results = []
    for dae in (dae_c, replay):
        try:
            dae.step((0.0, 0.0), 1e-6)
            results.append(dae.outputs())
        except SingularConfiguration as exc:
            results.append(str(exc))
    assert results[0] == results[1]
    assert k_c > 100 and abs(k_c - k_py) <= 1
    for text in (text_c, text_py):
        assert "reached a parallel singularity (Phi_p singular)" in text


def _native_measure(tmp_path):
    """The C measures (rb_equilibrated_sigma_min, rb_jacobi_sigma_min) through ctypes."""
    import ctypes

    from fmu_src.native.robot_build import build_dae_library

    lib = ctypes.CDLL(str(build_dae_library(load_model(ROBOTS / "threerrr.xml"), tmp_path)))
    dbl = ctypes.POINTER(ctypes.c_double)
    fns = []
    for f in (lib.rb_equilibrated_sigma_min, lib.rb_jacobi_sigma_min):
        f.argtypes, f.restype = [dbl, ctypes.c_int, ctypes.c_int], ctypes.c_double
        fns.append(f)
    lib.rb_warm_sigma_min.argtypes = [dbl, ctypes.c_int, dbl]
    lib.rb_warm_sigma_min.restype = ctypes.c_double

    def call(f, a):
        a = np.ascontiguousarray(a, dtype=float)
        return f(a.ctypes.data_as(dbl), a.shape[0], a.shape[1])

    def warm(a, x):
        """(sigma_min, the vector to start from next); x: the last one (zeros: none)"""
        a = np.ascontiguousarray(a, dtype=float)
        x = np.array(x, dtype=float)
        return lib.rb_warm_sigma_min(a.ctypes.data_as(dbl), a.shape[0], x.ctypes.data_as(dbl)), x

    return [lambda a, f=f: call(f, a) for f in fns] + [warm]


def test_the_native_measure_matches_numpys_svd_to_round_off(tmp_path) -> None:
    """The plant's square measures come from the Gram matrix's eigenvalues and det (not an
    SVD): equal to numpy's SVD of the column-equilibrated matrix (the Python reference) to an
    absolute 1e-14 on random, near-singular (sigma_min down to 1e-12), exactly singular and
    doubly near-singular matrices of every size the robots use, and on tall ones (the
    one-sided Jacobi) -- i.e. a relative 1e-11 at the threshold 1e-3."""
    from fmu_src.robot.reduction import equilibrated_smallest_singular_value as reference

    gram, jacobi, warm = _native_measure(tmp_path)
    rng = np.random.default_rng(17)
    for n in range(1, 10):
        for trial in range(120):
            a = rng.standard_normal((n, n)) * rng.uniform(0.01, 100.0, n)  # unequal columns
            u, s, vt = np.linalg.svd(a)
            if trial % 4 == 1:
                s[-1] = 10.0 ** rng.uniform(-12, -1)
                a = (u * s) @ vt
            elif trial % 4 == 2 and n > 1:
                a[:, -1] = 2.0 * a[:, 0]  # exactly singular
            elif trial % 4 == 3 and n > 2:
                s[-2:] = (1e-3, 1e-7)  # two small: the Jacobi fallback
                a = (u * s) @ vt
            expected = reference(a)
            for f in (gram, jacobi, lambda a: warm(a, np.zeros(len(a)))[0]):
                assert abs(f(a) - expected) <= 1e-14, (n, trial, f(a), expected)
            tall = np.vstack([a, rng.standard_normal((2, n))])
            assert abs(gram(tall) - reference(tall)) <= 1e-14
    assert gram(np.zeros((3, 3))) == 0.0 and gram(np.eye(3)) == 1.0


def test_the_warm_measure_follows_a_moving_matrix_to_round_off(tmp_path) -> None:
    """The plant's measures at a communication point start their Rayleigh quotient iteration
    from the last point's singular vector: along slowly moving matrices of each size -- past
    a near-singularity, and where the two smallest singular values cross (the vector carried
    over then belongs to the second smallest: the certification must catch it) -- each value
    equals numpy's SVD of the column-equilibrated matrix to an absolute 1e-14."""
    from fmu_src.robot.reduction import equilibrated_smallest_singular_value as reference

    *_, warm = _native_measure(tmp_path)
    rng = np.random.default_rng(29)
    for n in range(3, 10):
        u = np.linalg.qr(rng.standard_normal((n, n)))[0]
        v = np.linalg.qr(rng.standard_normal((n, n)))[0]
        turn = np.linalg.qr(np.eye(n) + 0.01 * rng.standard_normal((n, n)))[0]
        x = np.zeros(n)
        for k in range(200):
            s = np.linspace(2.0, 0.6, n)
            s[-1] = 1e-9 + abs(0.3 * np.cos(k * np.pi / 100.0))  # down to 1e-9 at k = 50, 150
            s[-2] = 0.35 + 0.3 * np.sin(k * np.pi / 8.0)  # crosses s[-1] in big strides
            a = (u * s) @ v.T * rng.uniform(0.5, 2.0, n) if k == 0 else (u * s) @ v.T
            got, x = warm(a, x)
            assert abs(got - reference(a)) <= 1e-14, (n, k, got, reference(a))
            v = v @ turn


@pytest.mark.parametrize("name", ("fivebar.xml", "threerrr.xml"))
def test_the_stages_newton_guess_is_fifth_order_at_the_accepted_step(name) -> None:
    """The passive coordinates are carried through a Kutta-Merson step by the stage formula
    along the stages' own passive rates (PlanarDAE, mirrored by robot_plant.c), so the guess
    for the accepted step's Newton at t + h is off the closure by the method's local error,
    O(h^5): halving h divides the closure residual there by ~32 (by 4 from the start's rates
    alone, the earlier guess), and at the 1 ms step it is on the closure to Newton's
    tolerance already (Newton stops without an iteration)."""
    from fmu_src.robot.kinematics import closure
    from fmu_src.robot.reduction import NEWTON_TOLERANCE

    model = load_model(ROBOTS / name)
    dae = PlanarDAE(model)
    dae.initialise()
    for _ in range(50):  # get moving: the passive rates are not zero
        dae.step(list(HELD[name]), 1e-3)
    y, guess, na = dae._y, dae._passive, len(model.actuated)

    def residual(h: float) -> float:
        y_new, _, predicted = dae._merson_step(y, h, list(HELD[name]), dae.time, guess)
        q = np.zeros(model.nq)
        q[list(model.actuated)] = y_new[:na]
        q[list(model.passive)] = predicted
        return max(abs(float(v)) for v in closure(model, q))

    misses = [residual(h) for h in (128e-3, 64e-3, 32e-3)]
    ratios = [misses[i] / misses[i + 1] for i in range(len(misses) - 1)]
    assert all(24.0 < r < 64.0 for r in ratios), (misses, ratios)
    assert residual(1e-3) <= NEWTON_TOLERANCE * model.length_scale


def test_the_plants_generated_model_reads_its_inputs_without_null_tests(tmp_path) -> None:
    """robot_plant.c passes every input, so the plant's robot_model.c reads them directly
    (CasADi's `arg[i]? arg[i][k] : 0` would keep sin and cos of an angle in two calls); the
    controller's, whose caller leaves unused inputs null, keeps CasADi's reads."""
    from fmu_src.native.robot_build import KINDS, stage_sources

    model = load_model(ROBOTS / "threerrr.xml")
    stage_sources(model, KINDS["plant"], tmp_path / "plant")
    stage_sources(model, KINDS["controller"], tmp_path / "controller")
    plant = (tmp_path / "plant" / "robot_model.c").read_text()
    assert "? arg[" not in plant and "arg[0][0]" in plant
    assert "? arg[" in (tmp_path / "controller" / "robot_model.c").read_text()


def test_the_robot_fmus_carry_nothing_of_the_five_bars_model(tmp_path) -> None:
    """The generic native FMUs are the glue, the generic C and the generated code: no file of
    the hand-written five-bar model (five_bar.h, five_bar_parameters.h, five_bar.c) among
    their sources, for the plant and the controller."""
    import zipfile

    from fmu_src.native.robot_build import build_robot_native

    for kind in ("plant", "controller"):
        fmu = build_robot_native(ROBOTS / "threerrr.xml", kind, tmp_path / kind)
        with zipfile.ZipFile(fmu) as z:
            sources = [n for n in z.namelist() if n.startswith("sources/")]
        assert sources, kind
        assert not [n for n in sources if "five_bar" in n], (kind, sources)


@pytest.mark.parametrize("name", ["fivebar.xml", "threerrr.xml"])
def test_a_changed_parameter_takes_the_run_time_model_and_agrees_with_pythonfmu(
        fmus, name, tmp_path) -> None:
    """The native plant runs the model specialised to the built parameter values (p folded
    in as constants) only while every parameter has its built value: a changed mass, offset
    and damping take the run-time-p model, and every output of 0.5 s then equals the
    pythonfmu plant's with the same change to 1e-10; the file's values take the folded one."""
    from fmu_src.native.robot_build import DaeLibrary

    build = pytest.importorskip("fmu_src.robot_build")
    model = load_model(ROBOTS / name)
    known = parameters(model)
    body = model.bodies[-1].name
    changes = {f"{body}.mass": 1.3 * known[f"{body}.mass"],
               f"{body}.com_x": known[f"{body}.com_x"] + 0.01,
               f"{model.joints[model.actuated[0]].name}.damping": 0.02}
    dae = DaeLibrary(model, tmp_path / "dae")
    dae.initialise()
    assert dae._lib.rb_specialised(dae._state) == 1
    dae.initialise(param=list(parameters(with_parameters(model, changes)).values()))
    assert dae._lib.rb_specialised(dae._state) == 0
    python_fmu = build.build_python_robot_fmu(ROBOTS / name, "plant", tmp_path)
    outputs = [v.name for v in interface.plant_variables(model) if v.causality == "output"]
    instances = [Instance(fmu, "robot") for fmu in (python_fmu, fmus[name])]
    for inst in instances:
        inst.initialise(**changes)
        inst.set(**dict(zip(interface.actuator_names(model), HELD[name], strict=True)))
    worst = 0.0
    for k in range(501):
        if k:
            for inst in instances:
                inst.step(1e-3)
        ours, theirs = (np.array(inst.get(*outputs)) for inst in instances)
        worst = max(worst, float(np.max(np.abs(ours - theirs) / np.maximum(1.0, np.abs(ours)))))
    for inst in instances:
        inst.close()
    assert worst <= 1e-10
