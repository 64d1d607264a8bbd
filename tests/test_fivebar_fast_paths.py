"""The five-bar's closed forms, its fast path, held to the generic derivation of
fmu_src/robots/fivebar.xml at asymmetric values (issue 17 keeps a closed form only so held).

Two asymmetric robots (unequal links, bases apart, other masses; set on the file through
fmu_src/model/file_parameters.py), three circles (other centres and radii, rates 1.7, -0.6
and 2.3 rad/s, phases 0.4, -2 and 1.1 rad), every working-mode pair the circle allows:
- the reference (fmu_src/model/reference.py desired_active and kinematics.
  chain_inverse_kinematics; five_bar.c's fb_desired_active, fb_chain_inverse_kinematics,
  fb_task_of_active) against the generic reference (task Newton from the previous solution,
  rates and accelerations from the differentiated closure): every joint's angle, the active
  rates and accelerations, the passive rates;
- the passive angles (kinematics.passive_directions / passive_angles and their C twins, both
  assembly modes) against Newton on the file's closure, the closed form's 'up' being one sign
  of det Phi_p throughout, and an unreachable pose one the file cannot assemble either;
- the passive rates (kinematics.passive_rates, fb_passive_rates) against the file's S(q).
All to 1e-10 (of max(1, |value|) for rates and accelerations).

MJCF's passive hinges are relative (theta12 = th12 - th11); the closed forms' angles absolute.
"""

from __future__ import annotations

import ctypes
import itertools
import math
import subprocess

import numpy as np
import pytest
from independent_model import P_ASYM, REF_ASYM

from fmu_src.model import kinematics as closed
from fmu_src.model import reference as closed_ref
from fmu_src.model.errors import ModelError, UnreachablePose
from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
from fmu_src.model.parameters import PARAMETER_NAMES, FiveBarParameters
from fmu_src.native.build import C_DIR, ROUNDING_FLAGS, find_compiler
from fmu_src.native.description import parameters_header
from fmu_src.robot import AssemblyError, load_model
from fmu_src.robot import control as generic
from fmu_src.robot.kinematics import end_effector_pose
from fmu_src.robot.model import with_parameters
from fmu_src.robot.reduction import newton_closure, projection, solve_passive

TOL = 1e-10
# chain 2 longer than chain 1 (P_ASYM the other way round), wider bases, heavier distal link 2
P_OTHER = FiveBarParameters(
    l11=0.09, l12=0.2, l21=0.12, l22=0.175, base_distance=0.055,
    m11=1.1, m12=0.6, m21=0.75, m22=1.4, Iz11=0.0019, Iz12=0.0031, Iz21=0.0028, Iz22=0.0009,
    r11=0.035, r12=0.11, r21=0.07, r22=0.06,
    friction11=0.0, friction21=0.006, friction12=0.002, friction22=0.0035)
ROBOTS = {"asym": P_ASYM, "other": P_OTHER}
CIRCLES = {
    "rate1.7": REF_ASYM,
    "rate-0.6": closed_ref.CircleReference(center_x=-0.01, center_y=0.21, radius=0.015,
                                           angular_rate=-0.6, phase=-2.0),
    "rate2.3": closed_ref.CircleReference(center_x=0.02, center_y=0.17, radius=0.02,
                                          angular_rate=2.3, phase=1.1),
}
CLEAR = 0.05  # |sin(th12 - th22)| the reference cases keep along the whole circle
# (robot, circle, working modes): all but the one pair whose posture comes within CLEAR of a
# parallel singularity on that circle (check_reference_reachable refuses it)
CASES = [(r, c, m) for r, c, m in itertools.product(
    ROBOTS, CIRCLES, itertools.product(("left", "right"), repeat=2))
    if (r, c, m) != ("asym", "rate-0.6", ("right", "right"))]
D = ctypes.c_double


class Params(ctypes.Structure):
    _fields_ = [(n, D) for n in PARAMETER_NAMES]  # five_bar.h's FiveBarParams


class Reference(ctypes.Structure):
    _fields_ = [(n, D) for n in ("center_x", "center_y", "radius", "angular_rate", "phase")]


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> ctypes.CDLL:
    """The product's five_bar.c (as the native FMUs compile it, with their rounding flags)."""
    work = tmp_path_factory.mktemp("five_bar_fast_paths")
    (work / "five_bar_parameters.h").write_text(parameters_header())
    out = work / "five_bar.so"
    subprocess.run([find_compiler(), *ROUNDING_FLAGS, "-fPIC", "-shared", f"-I{C_DIR}",
                    f"-I{work}", "-o", str(out), str(C_DIR / "five_bar.c"),
                    str(C_DIR / "text_format.c"), "-lm"], check=True)
    return ctypes.CDLL(str(out))


class Native:
    """five_bar.c's closed forms at one parameter set, called as the FMUs call them."""

    def __init__(self, lib: ctypes.CDLL, p: FiveBarParameters) -> None:
        self.lib, self.params, self.why = lib, Params(), ctypes.create_string_buffer(2048)
        values = (D * len(PARAMETER_NAMES))(*(getattr(p, n) for n in PARAMETER_NAMES))
        assert lib.fb_make_parameters(ctypes.byref(self.params), values, self.why) == 0

    def _ok(self, status: int) -> None:
        assert status == 0, self.why.value.decode()

    def passive_directions(self, th11: float, th21: float, up: bool) -> list[float]:
        out = (D * 4)()
        self._ok(self.lib.fb_passive_directions(
            ctypes.byref(self.params), D(math.sin(th11)), D(math.cos(th11)), D(math.sin(th21)),
            D(math.cos(th21)), int(up), out, self.why))
        return list(out)

    def passive_angles(self, th11: float, th21: float, up: bool) -> tuple[float, float]:
        th12, th22 = D(), D()
        self._ok(self.lib.fb_passive_angles(ctypes.byref(self.params), D(th11), D(th21),
                                            int(up), ctypes.byref(th12), ctypes.byref(th22),
                                            self.why))
        return th12.value, th22.value

    def passive_rates(self, q, w11: float, w21: float) -> tuple[float, float]:
        w12, w22 = D(), D()
        self._ok(self.lib.fb_passive_rates(ctypes.byref(self.params), (D * 4)(*q), D(w11),
                                           D(w21), ctypes.byref(w12), ctypes.byref(w22),
                                           self.why))
        return w12.value, w22.value

    def chain_ik(self, chain: int, x: float, y: float, left: bool) -> tuple[float, float]:
        th1, th2 = D(), D()
        self._ok(self.lib.fb_chain_inverse_kinematics(ctypes.byref(self.params), chain, D(x),
                                                      D(y), int(left), ctypes.byref(th1),
                                                      ctypes.byref(th2), self.why))
        return th1.value, th2.value

    def desired_active(self, ref, t: float, left1: bool, left2: bool) -> list[float]:
        cref = Reference(ref.center_x, ref.center_y, ref.radius, ref.angular_rate, ref.phase)
        qd, qd_dot, qd_ddot = (D * 2)(), (D * 2)(), (D * 2)()
        self._ok(self.lib.fb_desired_active(ctypes.byref(self.params), ctypes.byref(cref),
                                            D(t), int(left1), int(left2), qd, qd_dot, qd_ddot,
                                            self.why))
        return [*qd, *qd_dot, *qd_ddot]

    def task_of_active(self, a: list[float], up: bool) -> list[float]:
        out = (D * 6)()
        self._ok(self.lib.fb_task_of_active(ctypes.byref(self.params), (D * 2)(*a[:2]),
                                            (D * 2)(*a[2:4]), (D * 2)(*a[4:]), int(up), out,
                                            self.why))
        return list(out)


def file_model(p: FiveBarParameters):
    """fivebar.xml with p's values through the table (the generic derivation's input)."""
    return with_parameters(load_model(FIVEBAR_FILE), file_parameters(p))


def to_file(model, q_abs) -> list[float]:
    """(th11, th21, th12, th22) absolute -> the file's joint order, passive hinges relative."""
    th = {"theta11": q_abs[0], "theta21": q_abs[1], "theta12": q_abs[2] - q_abs[0],
          "theta22": q_abs[3] - q_abs[1]}
    return [th[name] for name in model.joint_names]


def to_absolute(model, values) -> tuple[float, float, float, float]:
    """The file's q (or q') -> (th11, th21, th12, th22) absolute (or their rates)."""
    v = dict(zip(model.joint_names, values, strict=True))
    return (v["theta11"], v["theta21"], v["theta11"] + v["theta12"],
            v["theta21"] + v["theta22"])


def angle_gap(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


def assert_close(ours, theirs, what: str) -> None:
    ours, theirs = np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float)
    gap = np.abs(ours - theirs) / np.maximum(1.0, np.abs(theirs))
    assert np.all(gap <= TOL), (what, ours, theirs, float(np.max(gap)))


def start_off_the_circle(p, model, ref, modes, assembly: str) -> list[float]:
    """The file's posture 0.05 rad (each active angle, the first sign pair that assembles)
    off the closed form's at t = 0, in its assembly mode: the generic reference must find the
    circle itself."""
    (th11, th21), _, _ = closed_ref.desired_active(p, ref, 0.0, *modes)
    for d1, d2 in ((0.05, -0.05), (-0.05, 0.05), (0.05, 0.05), (-0.05, -0.05)):
        q_a = (th11 + d1, th21 + d2)
        try:
            th12, th22 = closed.passive_angles(p, *q_a, assembly)
        except UnreachablePose:
            continue
        return newton_closure(model, q_a, (th12 - q_a[0], th22 - q_a[1]))[0]
    raise AssertionError("no assembled start near the circle")


@pytest.mark.parametrize(("robot", "circle", "modes"), CASES,
                         ids=[f"{r}-{c}-{m[0]}-{m[1]}" for r, c, m in CASES])
def test_the_closed_form_reference_is_the_files_generic_reference(lib, robot, circle,
                                                                  modes) -> None:
    """Over 1.1 revolutions: desired_active's angles, rates and accelerations, the chains'
    passive angles from chain_inverse_kinematics and their rates from passive_rates, in
    Python and in five_bar.c, equal the generic reference of the file started in the closed
    form's posture (0.05 rad off, its continuation reaching the circle), which keeps that
    posture's working and assembly modes by construction."""
    p, ref = ROBOTS[robot], CIRCLES[circle]
    left = tuple(m == "left" for m in modes)
    assembly = closed_ref.check_reference_reachable(p, ref, *modes, singularity_threshold=CLEAR)
    up = assembly == "up"
    model, native = file_model(p), Native(lib, p)
    circ = generic.Circle(ref.center_x, ref.center_y, ref.radius, ref.angular_rate, ref.phase)
    state = generic.reference_start(model, start_off_the_circle(p, model, ref, modes, assembly))
    period = 2.0 * math.pi / abs(ref.angular_rate)
    for t in np.linspace(0.0, 1.1 * period, 67):
        t = float(t)
        g = generic.reference_at(model, circ, t, state)
        state = g.state
        q_g, w_g = to_absolute(model, g.q), to_absolute(model, g.qd)
        a_g = to_absolute(model, g.qdd)
        qd, qd_dot, qd_ddot = closed_ref.desired_active(p, ref, t, *modes)
        x, y = ref.point(t)[:2]
        chains = [closed.chain_inverse_kinematics(p, i + 1, x, y, modes[i]) for i in (0, 1)]
        q = (qd[0], qd[1], chains[0][1], chains[1][1])
        for k in range(4):
            assert angle_gap(q[k], q_g[k]) <= TOL, (t, k, q, q_g)
        assert chains[0][0] == qd[0] and chains[1][0] == qd[1]
        assert_close([*qd_dot, *qd_ddot], [*w_g[:2], *a_g[:2]], ("python", t))
        assert_close(closed.passive_rates(p, q, *qd_dot), w_g[2:], ("passive rates", t))
        # five_bar.c's twins: the same reference, its task outputs the file's end effector
        c = native.desired_active(ref, t, *left)
        for k in range(2):
            assert angle_gap(c[k], q_g[k]) <= TOL, (t, k, c, q_g)
        assert_close(c[2:], [*w_g[:2], *a_g[:2]], ("five_bar.c", t))
        c_chains = [native.chain_ik(i + 1, x, y, left[i]) for i in (0, 1)]
        assert angle_gap(c_chains[0][1], q_g[2]) <= TOL and angle_gap(c_chains[1][1],
                                                                      q_g[3]) <= TOL
        assert_close(native.passive_rates(q, *qd_dot), w_g[2:], ("fb_passive_rates", t))
        ex, ey, _ = end_effector_pose(model, g.q)
        assert_close(native.task_of_active(c, up), [ex, ey, *ref.point(t)[2:]],
                     ("fb_task_of_active", t))


def random_postures(p: FiveBarParameters, seed: int, count: int):
    """Random active angles over the whole circle (many unreachable) with random rates."""
    rng = np.random.default_rng(seed)
    return [(*rng.uniform(-math.pi, math.pi, 2), *rng.normal(0.0, 2.0, 2)) for _ in
            range(count)]


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_the_closed_form_passive_angles_are_the_files_closure_newton(lib, robot) -> None:
    """Both assembly modes at random active angles: passive_directions and passive_angles
    (Python and five_bar.c) equal Newton on the file's closure from a guess 0.1 rad off; the
    closed form's 'up' is one sign of the file's det Phi_p and 'down' the other at every
    state; where the closed form finds no assembly, the file's Newton finds none either."""
    p = ROBOTS[robot]
    model, native = file_model(p), Native(lib, p)
    rng = np.random.default_rng(21)
    labels: dict[str, set[float]] = {"up": set(), "down": set()}
    compared = unreachable = 0
    for th11, th21, _, _ in random_postures(p, 20, 400):
        for mode in ("up", "down"):
            try:
                c12, s12, c22, s22 = closed.passive_directions(
                    p, math.sin(th11), math.cos(th11), math.sin(th21), math.cos(th21),
                    mode == "up")
            except UnreachablePose:
                unreachable += 1
                with pytest.raises(AssemblyError):
                    solve_passive(model, (th11, th21), (0.0, 0.0))
                continue
            th12, th22 = closed.passive_angles(p, th11, th21, mode)
            assert (th12, th22) == (math.atan2(s12, c12), math.atan2(s22, c22))
            if abs(math.sin(th12 - th22)) < 0.05:
                continue  # Newton from 0.1 rad off may cross to the other mode there
            guess = (th12 - th11 + rng.choice([-0.1, 0.1]), th22 - th21 + rng.choice([-0.1, 0.1]))
            q_file, _, _ = newton_closure(model, (th11, th21), guess)
            q = to_absolute(model, q_file)
            assert angle_gap(th12, q[2]) <= TOL and angle_gap(th22, q[3]) <= TOL
            assert_close([c12, s12, c22, s22], [math.cos(q[2]), math.sin(q[2]),
                                                math.cos(q[3]), math.sin(q[3])], "directions")
            assert_close(native.passive_directions(th11, th21, mode == "up"),
                         [c12, s12, c22, s22], "fb_passive_directions")
            c = native.passive_angles(th11, th21, mode == "up")
            assert angle_gap(c[0], q[2]) <= TOL and angle_gap(c[1], q[3]) <= TOL
            labels[mode].add(generic.mode_labels(model, q_file)[1])
            compared += 1
    assert compared > 500 and unreachable > 10  # both branches exercised
    assert len(labels["up"]) == len(labels["down"]) == 1 and labels["up"] != labels["down"]


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_the_closed_form_passive_rates_are_the_files_projection(lib, robot) -> None:
    """passive_rates and fb_passive_rates at random assembled states (both modes) equal the
    passive rows of the file's S(q) = [I; -Phi_p^-1 Phi_a] applied to the active rates."""
    p = ROBOTS[robot]
    model, native = file_model(p), Native(lib, p)
    assert [model.joints[i].name for i in model.actuated] == ["theta11", "theta21"]
    compared = 0
    for k, (th11, th21, w11, w21) in enumerate(random_postures(p, 22, 300)):
        try:
            th12, th22 = closed.passive_angles(p, th11, th21, "up" if k % 2 else "down")
        except ModelError:
            continue
        if abs(math.sin(th12 - th22)) < 0.05:
            continue
        q = (th11, th21, th12, th22)
        # S's columns in actuator order (theta11, theta21); its rows the file's joints
        w = to_absolute(model, projection(model, to_file(model, q)) @ np.array([w11, w21]))
        assert_close(closed.passive_rates(p, q, w11, w21), w[2:], "passive_rates")
        assert_close(native.passive_rates(q, w11, w21), w[2:], "fb_passive_rates")
        compared += 1
    assert compared > 100


def test_the_cases_cover_every_working_mode_pair() -> None:
    """The reference cases are not thinned to the easy ones: every robot on every circle in
    all four working-mode pairs, but the one the closed form itself refuses as too near a
    parallel singularity."""
    assert len(CASES) == len(ROBOTS) * len(CIRCLES) * 4 - 1
    with pytest.raises(ModelError, match="parallel singularity"):
        closed_ref.check_reference_reachable(P_ASYM, CIRCLES["rate-0.6"], "right", "right",
                                             singularity_threshold=CLEAR)

