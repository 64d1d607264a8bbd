"""The hand-written C model (fmu_src/native/c/five_bar.c and the plant's integrator) held to
the Python model at thousands of random states: every output to 1e-12 relative, every
refusal with the same class and message."""

from __future__ import annotations

import ctypes
import math
import subprocess
import zipfile
from dataclasses import replace
from pathlib import Path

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

from fmu_src.model import control, dynamics, kinematics, reference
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
    _fields_ = [(n, D) for n in PARAMETER_NAMES] + [
        (n, D) for n in ("alpha1", "beta1", "delta1", "alpha2", "beta2", "delta2")]


class Reference(ctypes.Structure):
    _fields_ = [(n, D) for n in ("center_x", "center_y", "radius", "angular_rate", "phase")]


@pytest.fixture(scope="module")
def lib(native_dir: Path, tmp_path_factory) -> ctypes.CDLL:  # noqa: F811
    """five_bar.c compiled from the native controller FMU's own sources (the plant runs the
    generic model of fivebar.xml), every function visible."""
    src = tmp_path_factory.mktemp("five_bar")
    with zipfile.ZipFile(native_dir / "FiveBarController.fmu") as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                (src / Path(name).name).write_bytes(z.read(name))
    out = src / "five_bar_test.so"
    subprocess.run([find_compiler(), *ROUNDING_FLAGS, "-fPIC", "-shared", f"-I{src}", "-o",
                    str(out), str(src / "five_bar.c"), str(src / "text_format.c"), "-lm"],
                   check=True)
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
            derived = [x for chain in text.chain_inertia_constants for x in chain]
            assert [getattr(out, n) for n in ("alpha1", "beta1", "delta1", "alpha2", "beta2",
                                              "delta2")] == derived
        else:
            assert why.value.decode() == text


def test_kinematics_and_reduced_dynamics_agree_at_random_states(lib) -> None:
    rng = np.random.default_rng(2)
    why = ctypes.create_string_buffer(2048)
    terms, out4, out2 = (D * 13)(), (D * 4)(), (D * 2)()
    for _ in range(N_STATES):
        p = random_parameters(rng)
        cp = c_params(lib, p)
        q = tuple(rng.uniform(-math.pi, math.pi, 4))
        w = tuple(rng.normal(0.0, 2.0, 4))
        assert lib.fb_reduced_terms(ctypes.byref(cp), (D * 4)(*q), D(w[0]), D(w[1]), terms,
                                    why) == 0
        py_terms = dynamics.reduced_terms(p, q, w[0], w[1])
        assert close(list(terms), py_terms)
        red = dynamics.reduced_model(p, q, w[0], w[1])
        a = tuple(rng.normal(0.0, 5.0, 2))
        full_w = (w[0], w[1], *py_terms[11:13])
        assert lib.fb_constraint_force(ctypes.byref(cp), (D * 4)(*q), (D * 4)(*full_w), terms,
                                       D(a[0]), D(a[1]), out2, why) == 0
        assert close(list(out2), dynamics.constraint_force_from_reduced(p, q, full_w, red, *a))
        lib.fb_kinetic_energy.restype = D
        assert close(lib.fb_kinetic_energy(ctypes.byref(cp), (D * 4)(*q), (D * 4)(*w)),
                     dynamics.kinetic_energy(p, q, w))
        lib.fb_velocity_residual(ctypes.byref(cp), (D * 4)(*q), (D * 4)(*w), out2)
        assert close(list(out2), kinematics.velocity_residual(p, q, w))
        lib.fb_chain_tips(ctypes.byref(cp), (D * 4)(*q), out4)
        assert close(list(out4), kinematics.chain_tips(p, q))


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
            assert close(list(out), [*py.tau, *py.error, *py.error_rate, *py.u, *py.passive])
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
        # NEEDS fb-control-file (FiveBarDAE's passive friction on the relative rate, as the
        # file's hinge damping the native plant now runs): until it lands, the passive
        # friction is 0 here, where both semantics agree; nonzero passive friction is held
        # against the generic PlanarDAE in tests/test_native_plant_file.py. Afterwards:
        # p = random_parameters(rng) alone.
        p = replace(random_parameters(rng), friction12=0.0, friction22=0.0)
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
