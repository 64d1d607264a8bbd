"""The native five-bar model held to the Python model and to the derivation of
fmu_src/robots/fivebar.xml at thousands of random states.

- five_bar.c (the closed-form kinematics and the reference; no dynamics) against
  fmu_src/model: every output to 1e-12 relative, every refusal with the same class and
  message;
- the controller's dynamics are generated from fivebar.xml (five_bar_torque_model.c):
  M~ and h = V~ + G~ + F~ q_a' equal the Python derivation (fmu_src/robot, parameters through
  file_parameters) to 1e-12 of the terms' scale, and the torque equals control.py's to 1e-12
  of its terms' scale (|M~| |a| + |h|: the sum may cancel), the other outputs as before;
- the closed forms (passive angles, inverse kinematics, the reference's rates and
  accelerations, the task of the joint-space reference) against the file's closure Newton
  and task Newton at asymmetric parameters, rates and phases (the five-bar's fast path,
  which issue 17 allows only held to the generic one)."""

from __future__ import annotations

import ctypes
import math
import subprocess
import zipfile
from pathlib import Path

import handwritten_dynamics as dynamics
import handwritten_kinematics as hand_kin
import numpy as np
import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from native_helpers import native_dir  # noqa: F401  (fixture)

from fmu_src.model import control, kinematics, reference
from fmu_src.model.errors import ModelError, SingularConfiguration, UnreachablePose
from fmu_src.model.parameters import PARAMETER_NAMES, FiveBarParameters
from fmu_src.model.simulation import OUTPUT_NAMES, FiveBarDAE
from fmu_src.native.build import ROUNDING_FLAGS, find_compiler

RTOL = 1e-12
N_STATES = 3000
STATUS = {0: None, 1: ModelError, 2: UnreachablePose, 3: SingularConfiguration}
SUBCLASSES = (UnreachablePose, SingularConfiguration)
D = ctypes.c_double
DP = ctypes.POINTER(ctypes.c_double)


class Params(ctypes.Structure):
    _fields_ = [(n, D) for n in PARAMETER_NAMES]  # five_bar.h's FiveBarParams: nothing derived


class Reference(ctypes.Structure):
    _fields_ = [(n, D) for n in ("center_x", "center_y", "radius", "angular_rate", "phase")]


# five_bar.c (kinematics, reference), the controller's law and its dynamics generated from
# fivebar.xml
MODEL_SOURCES = ("five_bar.c", "text_format.c", "five_bar_control.c", "five_bar_torque_model.c")
# the retired plant's closure Newton and velocity residual (no longer in any FMU), held to
# the Python model with the rest
RETIRED_DIR = Path(__file__).resolve().parents[1] / "benchmarks" / "c" / "handwritten_plant"


@pytest.fixture(scope="module")
def lib(native_dir: Path, tmp_path_factory) -> ctypes.CDLL:  # noqa: F811
    """five_bar.c compiled from the native controller FMU's own sources (the plant runs the
    generic model of fivebar.xml) with the retired plant's five_bar_dynamics.c, every
    function visible."""
    src = tmp_path_factory.mktemp("five_bar")
    with zipfile.ZipFile(native_dir / "FiveBarController.fmu") as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                (src / Path(name).name).write_bytes(z.read(name))
    out = src / "five_bar_test.so"
    subprocess.run([find_compiler(), *ROUNDING_FLAGS, "-fPIC", "-shared", f"-I{src}",
                    f"-I{RETIRED_DIR}", "-o", str(out), *(str(src / f) for f in MODEL_SOURCES),
                    str(RETIRED_DIR / "five_bar_dynamics.c"), "-lm"], check=True)
    return ctypes.CDLL(str(out))


def random_parameters(rng: np.random.Generator) -> FiveBarParameters:
    u = rng.uniform
    return FiveBarParameters(
        l11=u(0.08, 0.13), l12=u(0.15, 0.22), l21=u(0.08, 0.13), l22=u(0.15, 0.22),
        m11=u(0.5, 1.5), m12=u(0.5, 1.5), m21=u(0.5, 1.5), m22=u(0.5, 1.5),
        Iz11=u(1e-3, 4e-3), Iz12=u(1e-3, 4e-3), Iz21=u(1e-3, 4e-3), Iz22=u(1e-3, 4e-3),
        r11=u(0.02, 0.1), r12=u(0.02, 0.1), r21=u(0.02, 0.1), r22=u(0.02, 0.1),
        base_distance=u(0.0, 0.05) * (rng.random() < 0.5),
        friction11=u(0, 0.02), friction21=u(0, 0.02), friction12=u(0, 0.02),
        friction22=u(0, 0.02))


def c_params(lib, p: FiveBarParameters) -> Params:
    out, why = Params(), ctypes.create_string_buffer(2048)
    values = (D * len(PARAMETER_NAMES))(*(getattr(p, n) for n in PARAMETER_NAMES))
    assert lib.fb_make_parameters(ctypes.byref(out), values, why) == 0, why.value
    return out


def close(c, py) -> bool:
    c, py = np.asarray(c, dtype=float), np.asarray(py, dtype=float)
    return bool(np.all((c == py) | (np.abs(c - py) <= RTOL * np.abs(py))))


def same_kind(status: int, kind) -> bool:
    """The C status is the Python exception's class (FB_MODEL_ERROR: ModelError or
    InvalidParameter; FB_UNREACHABLE: UnreachablePose; FB_SINGULAR: SingularConfiguration)."""
    if status == 1:
        return kind is not None and issubclass(kind, ModelError) and not issubclass(
            kind, SUBCLASSES)
    return STATUS[status] is kind


def outcome(function, *args):
    """(exception class or None, message or result) of a Python model call."""
    try:
        return None, function(*args)
    except ModelError as exc:
        return type(exc), str(exc)


def slave_outcome(slave, function, *args):
    """(refused, result) of an FMI entry point of a pythonfmu slave, which never raises: it
    refuses by logging at status Error (fmu_src/fmi_glue.py)."""
    before = len(slave.log_queue)
    result = function(*args)
    return any(m.status == 3 for m in slave.log_queue[before:]), result


def test_parameters_and_their_checks_agree(lib) -> None:
    rng = np.random.default_rng(1)
    why = ctypes.create_string_buffer(2048)
    for _ in range(N_STATES):
        values = {n: rng.uniform(0.01, 1.0) for n in PARAMETER_NAMES}
        bad = rng.choice(PARAMETER_NAMES, size=rng.integers(0, 3))
        for n in bad:
            values[n] = rng.choice([-rng.uniform(0, 1), 0.0, math.nan, math.inf, -0.0])
        kind, text = outcome(lambda v: FiveBarParameters(**v), values)
        out = Params()
        status = lib.fb_make_parameters(
            ctypes.byref(out), (D * 21)(*(values[n] for n in PARAMETER_NAMES)), why)
        assert same_kind(status, kind), (status, kind)
        if kind is None:
            assert [getattr(out, n) for n in PARAMETER_NAMES] == [values[n] for n in
                                                                  PARAMETER_NAMES]
        else:
            assert why.value.decode() == text


def test_kinematics_agree_at_random_states(lib) -> None:
    rng = np.random.default_rng(2)
    out4, out2 = (D * 4)(), (D * 2)()
    for _ in range(N_STATES):
        p = random_parameters(rng)
        cp = c_params(lib, p)
        q = tuple(rng.uniform(-math.pi, math.pi, 4))
        w = tuple(rng.normal(0.0, 2.0, 4))
        lib.fb_velocity_residual(ctypes.byref(cp), (D * 4)(*q), (D * 4)(*w), out2)
        assert close(list(out2), hand_kin.velocity_residual(p, q, w))
        lib.fb_chain_tips(ctypes.byref(cp), (D * 4)(*q), out4)
        assert close(list(out4), hand_kin.chain_tips(p, q))


def test_assembly_and_newton_agree_including_refusals(lib) -> None:
    rng = np.random.default_rng(3)
    why = ctypes.create_string_buffer(2048)
    th12, th22, iterations = D(), D(), ctypes.c_int()
    refused = 0
    for _ in range(N_STATES):
        p = random_parameters(rng)
        cp = c_params(lib, p)
        th11, th21 = rng.uniform(-math.pi, math.pi, 2)
        for up in (1, 0):
            kind, result = outcome(kinematics.passive_angles, p, th11, th21,
                                   "up" if up else "down")
            status = lib.fb_passive_angles(ctypes.byref(cp), D(th11), D(th21), up,
                                           ctypes.byref(th12), ctypes.byref(th22), why)
            assert same_kind(status, kind), (status, kind)
            if kind is None:
                assert close([th12.value, th22.value], result)
            else:
                refused += 1
                assert why.value.decode() == result
        g12, g22 = rng.uniform(-math.pi, math.pi, 2)
        kind, result = outcome(kinematics.solve_passive_newton, p, th11, th21, g12, g22)
        status = lib.fb_solve_passive_newton(ctypes.byref(cp), D(th11), D(th21), D(g12),
                                             D(g22), ctypes.byref(th12), ctypes.byref(th22),
                                             ctypes.byref(iterations), why)
        assert same_kind(status, kind), (status, kind)
        if kind is None:
            assert close([th12.value, th22.value], result[:2]) and iterations.value == result[2]
        else:
            assert why.value.decode() == result
    assert refused > 100  # the random states do exercise the refusals


def random_reference(rng) -> reference.CircleReference:
    return reference.CircleReference(
        center_x=rng.uniform(-0.03, 0.03), center_y=rng.uniform(0.12, 0.26),
        radius=rng.uniform(0.0, 0.05), angular_rate=rng.uniform(-2.0, 2.0),
        phase=rng.uniform(-math.pi, math.pi))


def c_reference(lib, ref) -> Reference:
    out, why = Reference(), ctypes.create_string_buffer(2048)
    values = (D * 5)(ref.center_x, ref.center_y, ref.radius, ref.angular_rate, ref.phase)
    assert lib.fb_make_reference(ctypes.byref(out), values, why) == 0
    return out


def test_reference_and_control_law_agree_at_random_states(lib) -> None:
    rng = np.random.default_rng(4)
    why = ctypes.create_string_buffer(2048)
    qd, qd_dot, qd_ddot, out = (D * 2)(), (D * 2)(), (D * 2)(), (D * 10)()
    for k in range(N_STATES):
        p, ref = random_parameters(rng), random_reference(rng)
        cp, cref = c_params(lib, p), c_reference(lib, ref)
        t = rng.uniform(0.0, 20.0)
        modes = tuple(rng.integers(0, 2, 2))
        names = tuple("left" if m else "right" for m in modes)
        kind, result = outcome(reference.desired_active, p, ref, t, *names)
        status = lib.fb_desired_active(ctypes.byref(cp), ctypes.byref(cref), D(t), int(modes[0]),
                                       int(modes[1]), qd, qd_dot, qd_ddot, why)
        assert same_kind(status, kind), (status, kind)
        if kind is not None:
            assert why.value.decode() == result
            continue
        assert close([*qd, *qd_dot, *qd_ddot], [x for v in result for x in v])
        gains = rng.normal(0.0, 3.0, (2, 4))
        g = control.Gains(Kp=tuple(map(tuple, gains[0].reshape(2, 2))),
                          Kv=tuple(map(tuple, gains[1].reshape(2, 2))))
        # measurements near the reference, sometimes far from it (unassemblable)
        q = tuple(np.array(result[0]) + rng.normal(0.0, 0.05 if k % 4 else 1.0, 2))
        w = tuple(rng.normal(0.0, 1.0, 2))
        up = int(rng.integers(0, 2))
        tau_max = rng.choice([0.0, rng.uniform(0.0, 0.05)])
        kind, py = outcome(control.computed_torque, p, g, q, w, *result,
                           "up" if up else "down", tau_max)
        status = lib.fb_computed_torque(
            ctypes.byref(cp), (D * 4)(*gains[0]), (D * 4)(*gains[1]), (D * 2)(*q), (D * 2)(*w),
            qd, qd_dot, qd_ddot, up, D(tau_max), D(1e-3), out, why)
        assert same_kind(status, kind), (status, kind)
        if kind is None:
            assert close(list(out)[2:], [*py.error, *py.error_rate, *py.u, *py.passive])
            # the dynamics are the file's derivation, not the Python mirror's operations
            th = (q[0], q[1], *py.passive)
            t = dynamics.reduced_terms(p, th, w[0], w[1])
            a = np.array(result[2]) - np.array(py.u)
            scale = np.abs(np.array([[t[0], t[1]], [t[1], t[2]]])) @ np.abs(a) + np.abs(t[3:5])
            assert np.all(np.abs(np.array(out[:2]) - py.tau) <= 1e-12 * scale)
        else:
            assert why.value.decode() == py


def test_reference_reachability_check_agrees(lib) -> None:
    rng = np.random.default_rng(5)
    why, up = ctypes.create_string_buffer(2048), ctypes.c_int()
    verdicts = set()
    for _ in range(60):
        p, ref = random_parameters(rng), random_reference(rng)
        cp, cref = c_params(lib, p), c_reference(lib, ref)
        modes = tuple(int(m) for m in rng.integers(0, 2, 2))
        kind, result = outcome(reference.check_reference_reachable, p, ref,
                               *("left" if m else "right" for m in modes))
        status = lib.fb_check_reference_reachable(ctypes.byref(cp), ctypes.byref(cref),
                                                  modes[0], modes[1], D(1e-3),
                                                  ctypes.byref(up), why)
        assert same_kind(status, kind), (status, kind)
        verdicts.add(kind)
        if kind is None:
            assert ("up" if up.value else "down") == result
        else:
            assert why.value.decode() == result
    assert len(verdicts) >= 2


# ------------------------------------------------------------------ the integrator, via the FMU
class Slave:
    """One native plant instance, reset between cases (the FMU is extracted once)."""

    def __init__(self, fmu: Path, tmp: Path) -> None:
        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp)),
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName="random")
        self.slave.instantiate(loggingOn=False)

    def start(self, values: dict[str, float]) -> None:
        self.slave.reset()
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.setReal([self.vr[n] for n in values], list(values.values()))
        self.slave.exitInitializationMode()

    def get(self, names) -> list[float]:
        return self.slave.getReal([self.vr[n] for n in names])


def test_the_plant_integrator_agrees_with_the_python_dae(native_dir: Path, tmp_path) -> None:  # noqa: F811
    """Random geometry, start, torques and communication steps: every output after each of
    a few steps equals FiveBarDAE's; a refused step is refused by both."""
    rng = np.random.default_rng(6)
    plant = Slave(native_dir / "FiveBarPlant.fmu", tmp_path)
    compared = failed = 0
    worst = np.zeros(len(OUTPUT_NAMES))  # |native - python| / max(1, |python|) per output
    while compared < 600:
        p = random_parameters(rng)
        start = dict(theta11_start=rng.uniform(1.6, 3.0), theta21_start=rng.uniform(0.1, 1.5),
                     omega11_start=rng.normal(0, 0.5), omega21_start=rng.normal(0, 0.5),
                     theta12_start=rng.uniform(0.5, 1.5), theta22_start=rng.uniform(1.5, 2.5))
        dae = FiveBarDAE(p)
        try:
            dae.initialise(*start.values())
        except ModelError:
            continue
        plant.start({**p.as_dict(), **start})
        for _ in range(3):
            tau = rng.normal(0.0, 0.05, 2)
            h = rng.choice([1e-3, rng.uniform(1e-4, 5e-2)])
            plant.slave.setReal([plant.vr["tau1"], plant.vr["tau2"]], list(tau))
            t0 = dae.time
            kind, _ = outcome(dae.step, tau[0], tau[1], h)
            status = plant.slave.fmi2DoStep(plant.slave.component, D(t0), D(h), 1)
            if kind is not None:
                assert status == 2  # fmi2Discard
                failed += 1
                break
            assert status == 0
            got, want = np.array(plant.get(OUTPUT_NAMES)), np.array(list(dae.outputs().values()))
            worst = np.maximum(worst, np.abs(got - want) / np.maximum(1.0, np.abs(want)))
            compared += 1
    assert compared >= 600
    # the native plant is the generic model of fivebar.xml (its closure by Newton to 1e-14 of
    # the robot's size, the hand-written one's in closed form): equal to round-off, no longer
    # operation for operation (measured: 2.2e-13 at most, lambda_y; the residuals 8e-15 m)
    assert np.all(worst <= 1e-11), dict(zip(OUTPUT_NAMES, worst, strict=True))


# ------------------------------------------------------------------ the controller, via the FMU
@pytest.mark.slow
def test_the_controller_fmu_agrees_with_the_python_slave_at_random_states(
        native_dir: Path, tmp_path) -> None:  # noqa: F811
    """Random geometry, reference, gains, saturation, modes, measurements and times: the
    native controller's 14 outputs equal the pythonfmu slave's (run in-process), and a set-up
    or measurement it refuses is refused by both with the same message."""
    from fmu_src.controller_slave import FiveBarController

    rng = np.random.default_rng(7)
    fmu = native_dir / "FiveBarController.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    output_vrs = (ctypes.c_uint * len(outputs))(*(vr[n] for n in outputs))
    native = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp_path)),
                       modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    log: list[str] = []

    def record(component, instance, status, category, message) -> None:  # noqa: ARG001
        log.append(message.decode())

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(record)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    native.instantiate(callbacks=callbacks, loggingOn=True)
    compared = refused = 0
    for _ in range(1000):
        p = random_parameters(rng) if rng.random() < 0.7 else FiveBarParameters()
        reals = {**p.as_dict(), "center_x": rng.uniform(-0.02, 0.02),
                 "center_y": rng.uniform(0.16, 0.22), "radius": rng.uniform(0.0, 0.03),
                 "angular_rate": rng.uniform(-2, 2), "phase": rng.uniform(-3, 3),
                 "tau_max": rng.choice([0.0, rng.uniform(0.0, 0.05)])}
        reals.update({f"{m}[{i},{j}]": rng.normal(0, 3) for m in ("Kp", "Kv") for i in (1, 2)
                      for j in (1, 2)})
        strings = {"assembly_mode": str(rng.choice(["up", "down"])),
                   "working_mode1": str(rng.choice(["left", "right"])),
                   "working_mode2": str(rng.choice(["left", "right"]))}
        python = FiveBarController(instance_name="x", resources=None)
        python.enter_initialization_mode()
        native.reset()
        native.setupExperiment(startTime=0.0)
        native.enterInitializationMode()
        for name, value in reals.items():
            python.set_real([vr[name]], [float(value)])
        native.setReal([vr[n] for n in reals], [float(v) for v in reals.values()])
        for name, value in strings.items():
            python.set_string([vr[name]], [value])
        native.setString([vr[n] for n in strings], list(strings.values()))
        log.clear()
        said_no, _ = slave_outcome(python, python.exit_initialization_mode)
        status = native.dll.fmi2ExitInitializationMode(ctypes.c_void_p(native.component))
        if said_no:
            assert status == 3 and log == [m.msg for m in python.log_queue if m.status == 3]
            refused += 1
            continue
        assert status == 0
        t = 0.0
        for _ in range(2):
            measured = {"theta11": rng.uniform(1.5, 3.0), "theta21": rng.uniform(0.0, 1.5),
                        "omega11": rng.normal(0, 1), "omega21": rng.normal(0, 1)}
            python.set_real([vr[n] for n in measured], list(measured.values()))
            native.setReal([vr[n] for n in measured], list(measured.values()))
            log.clear()
            said_no, values = slave_outcome(python, python.get_real,
                                            [vr[n] for n in outputs])
            out = (D * len(outputs))()
            status = native.dll.fmi2GetReal(ctypes.c_void_p(native.component), output_vrs,
                                            len(outputs), out)
            if said_no:
                assert status == 3 and log[-1] == python.log_queue[-1].msg
                refused += 1
                break
            assert status == 0 and close(list(out), values)
            compared += 1
            h = rng.uniform(1e-3, 2.0)
            python.do_step(t, h)
            native.doStep(t, h)
            t += h
    assert compared > 800 and refused > 50


# ------------------------------------------------------------------ against fivebar.xml
# d q_abs / d q_file: the file's passive hinges are relative (theta12 = th12 - th11), its
# order (theta11, theta12, theta21, theta22); the hand-written model's absolute
TO_ABSOLUTE = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [1, 1, 0, 0], [0, 0, 1, 1]], dtype=float)
TERMS_TOLERANCE = 1e-12  # of the terms' scale (generated C against the Python derivation)


def file_model(p: FiveBarParameters):
    """fivebar.xml with p's values through the table (the derivation the C is generated
    from)."""
    from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
    from fmu_src.robot import load_model
    from fmu_src.robot.model import with_parameters

    return with_parameters(load_model(FIVEBAR_FILE), file_parameters(p))


def c_torque_terms(lib, cp, q, w) -> tuple[np.ndarray, np.ndarray]:
    m, h, why = (D * 3)(), (D * 2)(), ctypes.create_string_buffer(2048)
    assert lib.fb_torque_terms(ctypes.byref(cp), (D * 4)(*q), D(w[0]), D(w[1]), m, h,
                               why) == 0, why.value
    return np.array([[m[0], m[1]], [m[1], m[2]]]), np.array(list(h))


def call_generated(lib, name: str, q, w, values) -> list[float]:
    """One of the generated CasADi functions called directly: (M~ column-major, h)."""
    fn = getattr(lib, name)
    mass, h = (D * 4)(), (D * 2)()
    sc = [f(q[k]) for k in (0, 2, 1, 3) for f in (math.cos, math.sin)]
    args = (DP * 3)(ctypes.cast((D * 2)(*w), DP), ctypes.cast((D * 21)(*values), DP),
                    ctypes.cast((D * 8)(*sc), DP))
    res = (DP * 2)(ctypes.cast(mass, DP), ctypes.cast(h, DP))
    fn(args, res, (ctypes.c_longlong * 8)(), (D * 4096)(), 0)
    return [*mass, *h]


def test_the_controllers_dynamics_are_the_files_derivation(lib) -> None:
    """The generated M~ and h = V~ + G~ + F~ q_a' at random parameters (run-time p; friction
    on all four joints) and at the defaults (the built version) equal fmu_src/robot's
    reduced_dynamics of fivebar.xml with the table's parameters to 1e-12 of their scale."""
    from fmu_src.robot.reduction import reduced_dynamics

    rng = np.random.default_rng(11)
    compared = 0
    for k in range(300):
        p = random_parameters(rng) if k % 3 else FiveBarParameters()
        th11, th21 = rng.uniform(-math.pi, math.pi, 2)
        try:
            th12, th22 = kinematics.passive_angles(p, th11, th21, "up" if k % 2 else "down")
        except ModelError:
            continue
        if abs(math.sin(th12 - th22)) < 1e-2:
            continue
        q, w = (th11, th21, th12, th22), tuple(rng.normal(0.0, 2.0, 2))
        mass, h = c_torque_terms(lib, c_params(lib, p), q, w)
        red = reduced_dynamics(file_model(p), np.linalg.solve(TO_ABSOLUTE, q), w)
        theirs = red.V + red.G + red.F @ red.qd_a
        assert np.all(np.abs(mass - red.M) <= TERMS_TOLERANCE * np.max(np.abs(red.M)))
        assert np.all(np.abs(h - theirs) <= TERMS_TOLERANCE * max(
            float(np.max(np.abs(theirs))), float(np.max(np.abs(red.M))) * max(map(abs, w)) ** 2))
        compared += 1
    assert compared > 200


def test_the_built_version_runs_exactly_at_the_built_parameters(lib, native_dir) -> None:  # noqa: F811
    """fb_torque_terms takes the version with the parameters folded in while every value is
    bit for bit the default one, the run-time-p version otherwise (a study's
    `--set controller.m11=...` takes effect); the two agree to round-off."""
    from fmu_src.native.five_bar_torque import built_values

    defaults = FiveBarParameters()
    values = [getattr(defaults, n) for n in PARAMETER_NAMES]
    # the built values are the FMU's start values: an FMU left at its defaults runs them
    fmu = read_model_description(str(native_dir / "FiveBarController.fmu"))
    starts = {v.name: float(v.start) for v in fmu.modelVariables if v.name in PARAMETER_NAMES}
    assert built_values() == values == [starts[n] for n in PARAMETER_NAMES]
    q = (2.3, 1.1, *kinematics.passive_angles(defaults, 2.3, 1.1, "up"))
    w = (0.4, -0.7)
    mass, h = c_torque_terms(lib, c_params(lib, defaults), q, w)
    ours = [mass[0, 0], mass[1, 0], mass[0, 1], mass[1, 1], *h]
    built = call_generated(lib, "fbg_torque_terms_built", q, w, values)
    run_time = call_generated(lib, "fbg_torque_terms", q, w, values)
    assert ours[0] == built[0] and ours[2:] == built[2:]
    assert np.allclose(built, run_time, rtol=1e-14, atol=1e-17)
    changed = FiveBarParameters(m11=1.3, friction12=0.01)
    q = (2.3, 1.1, *kinematics.passive_angles(changed, 2.3, 1.1, "up"))
    mass, h = c_torque_terms(lib, c_params(lib, changed), q, w)
    values = [getattr(changed, n) for n in PARAMETER_NAMES]
    run_time = call_generated(lib, "fbg_torque_terms", q, w, values)
    assert [mass[0, 0], mass[0, 1], mass[1, 1], *h] == [run_time[k] for k in (0, 2, 3, 4, 5)]
    t = dynamics.reduced_terms(changed, q, *w)
    assert np.allclose([mass[0, 0], mass[0, 1], mass[1, 1], *h], t[:5], rtol=1e-12)


def assembled(model, q_a, guess_abs) -> tuple[float, float]:
    """The file's closure Newton at the actuated angles from absolute passive guesses;
    the passive angles back in the absolute convention."""
    from fmu_src.robot.reduction import solve_passive

    q_p, _ = solve_passive(model, q_a, (guess_abs[0] - q_a[0], guess_abs[1] - q_a[1]))
    return q_a[0] + q_p[0], q_a[1] + q_p[1]


def test_the_closed_form_passive_angles_are_the_files_closure_newton(lib) -> None:
    """fb_passive_angles (both assembly modes) equals Newton on fivebar.xml's closure from a
    guess 0.1 rad off, at random asymmetric parameters with bases apart."""
    rng = np.random.default_rng(12)
    th12, th22, why = D(), D(), ctypes.create_string_buffer(2048)
    compared = 0
    while compared < 200:
        p = random_parameters(rng)
        th11, th21 = rng.uniform(-math.pi, math.pi, 2)
        up = int(rng.integers(0, 2))
        if lib.fb_passive_angles(ctypes.byref(c_params(lib, p)), D(th11), D(th21), up,
                                 ctypes.byref(th12), ctypes.byref(th22), why) != 0:
            continue
        if abs(math.sin(th12.value - th22.value)) < 0.05:
            continue
        guess = (th12.value + rng.choice([-0.1, 0.1]), th22.value + rng.choice([-0.1, 0.1]))
        newton = assembled(file_model(p), (th11, th21), guess)
        assert abs(math.remainder(newton[0] - th12.value, 2 * math.pi)) < 1e-13
        assert abs(math.remainder(newton[1] - th22.value, 2 * math.pi)) < 1e-13
        compared += 1


def test_the_closed_form_reference_is_the_files_task_newton(lib) -> None:
    """fb_desired_active (the chains' inverse kinematics and its derivatives, working modes
    left/right) along asymmetric circles with rates 1.7 and -0.6 rad/s and phases 0.4 and
    -2 rad equals the generic reference of fivebar.xml (task Newton from the previous
    solution, rates and accelerations from the differentiated closure) at the asymmetric
    parameters: angles to 1e-12 rad, rates and accelerations to 1e-10 relative; and
    fb_task_of_active (the joint-space reference's task outputs) the file's end effector."""
    from independent_model import P_ASYM, REF_ASYM

    from fmu_src.robot import control as rc
    from fmu_src.robot import kinematics as rk
    from fmu_src.robot.reduction import merge, newton_closure

    model = file_model(P_ASYM)
    cp = c_params(lib, P_ASYM)
    qd, qd_dot, qd_ddot, task = (D * 2)(), (D * 2)(), (D * 2)(), (D * 6)()
    why = ctypes.create_string_buffer(2048)
    other = reference.CircleReference(center_x=-0.01, center_y=0.21, radius=0.015,
                                      angular_rate=-0.6, phase=-2.0)
    for ref in (REF_ASYM, other):
        cref = c_reference(lib, ref)
        circle = rc.Circle(ref.center_x, ref.center_y, ref.radius, ref.angular_rate, ref.phase)
        assert lib.fb_desired_active(ctypes.byref(cp), ctypes.byref(cref), D(0.0), 1, 0, qd,
                                     qd_dot, qd_ddot, why) == 0, why.value
        # the generic reference starts 0.05 rad off the closed form's t = 0 posture (its
        # continuation reaches the circle itself), in the closed form's assembly mode
        q_a = (qd[0] + 0.05, qd[1] - 0.05)
        th12, th22 = kinematics.passive_angles(P_ASYM, *q_a, "up")
        q_start, _, _ = newton_closure(model, q_a, (th12 - q_a[0], th22 - q_a[1]))
        state = rc.reference_start(model, q_start)
        for t in np.linspace(0.0, 6.0, 25):
            assert lib.fb_desired_active(ctypes.byref(cp), ctypes.byref(cref), D(t), 1, 0, qd,
                                         qd_dot, qd_ddot, why) == 0, why.value
            generic = rc.reference_at(model, circle, float(t), state)
            state = generic.state
            q_ref, w_ref, a_ref = generic.actuated(model)
            assert np.allclose(list(qd), q_ref, rtol=0, atol=1e-12)
            assert np.allclose(list(qd_dot), w_ref, rtol=1e-10, atol=1e-14)
            assert np.allclose(list(qd_ddot), a_ref, rtol=1e-10, atol=1e-14)
            # the joint-space reference's task outputs at these active angles
            assert lib.fb_task_of_active(ctypes.byref(cp), qd, qd_dot, qd_ddot, 1, task,
                                         why) == 0, why.value
            q = merge(model, list(qd), [generic.q[k] for k in model.passive])
            x, y, _ = rk.end_effector_pose(model, q)
            point = circle.point(float(t))
            assert np.allclose(list(task), [x, y, *point[2:]], rtol=1e-10, atol=1e-13)


def source_files_of(fmu: Path) -> list[str]:
    """<SourceFiles> of an FMU's modelDescription.xml."""
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return [f.get("name") for f in root.iter("File")]


def test_no_hand_written_dynamics_in_the_fmus(native_dir: Path) -> None:  # noqa: F811
    """The controller compiles its dynamics generated from fivebar.xml, the plant the generic
    model of fivebar.xml, and no FMU compiles the hand-written dynamics (five_bar_dynamics.c,
    kept as the retired plant's, benchmarks/c/handwritten_plant/)."""
    from fmu_src.build import KINDS
    from fmu_src.native.build import build_native_fmu

    trajectory = build_native_fmu(next(k for k in KINDS if k.kind == "trajectory"),
                                  native_dir / "trajectory")
    controller = source_files_of(native_dir / "FiveBarController.fmu")
    assert "five_bar_torque_model.c" in controller and "five_bar_control.c" in controller
    plant = source_files_of(native_dir / "FiveBarPlant.fmu")
    assert "robot_model.c" in plant and "five_bar.c" not in plant
    for files in (controller, source_files_of(trajectory), plant):
        assert "five_bar_dynamics.c" not in files


def test_native_and_python_controllers_close_the_same_loop_with_friction(
        native_dir: Path, tmp_path) -> None:  # noqa: F811
    """2 s of closed loop at 1 ms on the asymmetric five-bar with friction on all four joints
    (plant FiveBarDAE, the controller's model the plant's: the run-time-p path), the paper's
    gains, an asymmetric circle (rate 1.7 rad/s, phase 0.4): the native controller FMU and
    the pythonfmu slave give the same torques and joint angles to 1e-10."""
    from independent_model import P_ASYM, REF_ASYM, START_ASYM

    from fmu_src.controller_slave import FiveBarController

    fmu = native_dir / "FiveBarController.fmu"
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    reals = {**P_ASYM.as_dict(), "center_x": REF_ASYM.center_x,
             "center_y": REF_ASYM.center_y, "radius": REF_ASYM.radius,
             "angular_rate": REF_ASYM.angular_rate, "phase": REF_ASYM.phase,
             **{f"Kp[{i},{j}]": control.PAPER_KP[i - 1][j - 1] for i in (1, 2) for j in (1, 2)},
             **{f"Kv[{i},{j}]": control.PAPER_KV[i - 1][j - 1] for i in (1, 2) for j in (1, 2)}}
    native = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp_path)),
                       modelIdentifier=md.coSimulation.modelIdentifier, instanceName="n")
    native.instantiate(loggingOn=False)
    native.setupExperiment(startTime=0.0)
    native.enterInitializationMode()
    native.setReal([vr[n] for n in reals], list(reals.values()))
    native.exitInitializationMode()
    python = FiveBarController(instance_name="p", resources=None)
    python.enter_initialization_mode()
    python.set_real([vr[n] for n in reals], list(reals.values()))
    python.exit_initialization_mode()
    measured = [vr[n] for n in ("theta11", "theta21", "omega11", "omega21")]
    torques = [vr["tau1"], vr["tau2"]]
    plants = (FiveBarDAE(P_ASYM), FiveBarDAE(P_ASYM))
    for plant in plants:
        plant.initialise(*START_ASYM)
    worst_tau = worst_q = 0.0
    h = 1e-3
    for k in range(2000):
        t = k * h
        taus = []
        for plant, set_, get in ((plants[0], native.setReal, native.getReal),
                                 (plants[1], python.set_real, python.get_real)):
            o = plant.outputs()
            set_(measured, [o["theta11"], o["theta21"], o["omega11"], o["omega21"]])
            taus.append(get(torques))
        worst_tau = max(worst_tau, *(abs(a - b) for a, b in zip(*taus, strict=True)))
        for plant, tau in zip(plants, taus, strict=True):
            plant.step(tau[0], tau[1], h)
        native.doStep(t, h)
        python.do_step(t, h)
        worst_q = max(worst_q, *(abs(a - b) for a, b in
                                 zip(plants[0].state, plants[1].state, strict=True)))
    native.terminate()
    native.freeInstance()
    assert worst_tau < 1e-10 and worst_q < 1e-10, (worst_tau, worst_q)
    # it tracked: the loop is a closed one, not two plants at rest
    assert abs(plants[0].outputs()["theta11"] - START_ASYM[0]) > 0.05
    print(f"max |tau_native - tau_python| {worst_tau:.2g} N m, max |q - q| {worst_q:.2g} rad")
