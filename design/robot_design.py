"""Design the outer-loop gains of any robot file (issue 17): `design_robot(path, method)`.

The controller of every robot is computed torque on the reduced model (paper eq. 8), so with
the controller's model equal to the plant the actuated error obeys e'' = u, u = -Kp e - Kv e'
(eq. 9), with n = len(model.actuated) joints: the five-bar's error system with n x n gains.
The Lyapunov method (design/lyapunov.py) then certifies, for x = [e; e']:
  - the decay rate alpha: V = x' Q^-1 x, V' <= -2 alpha V;
  - that the start error x0 (the reference at t = 0 against the keyframe,
    design/robot_reference.py) lies in the invariant ellipsoid {x' Q^-1 x <= 1};
  - |u_k| <= sqrt(gamma) on that ellipsoid for every actuator k (minimised), and
    sqrt(gamma) <= U when an input bound is asked or the motors have a ctrlrange.
Torque limits: tau = M~ (q_a,ref'' - u) + V~ + G~ + F~ q_a', so |tau_k| <= T_k holds along
the reference when |u_j| <= U_k = (T_k - max |tau_ref,k|) / max sum_j |M~_kj| (the maxima over
one period of the reference, at zero error; T_k = gear_k min |ctrlrange_k|). That is a
design rule, not a certificate: M~ is taken on the reference, not on the whole ellipsoid; the
closed-loop simulation measures the torques (tests/test_robot_design.py).
Every design is verified independently in numpy (design/verify.py's verify_lyapunov:
eigenvalues, every LMI re-evaluated, the linear error system simulated from x0).

Robust (method "robust"): design/robust.py's LMIs on the robot's mismatch polytope
(design/robot_mismatch.py; the uncertainty named by the robot's own parameters), verified in
numpy (design/robust_verify.py with design/robot_robust.py's samples): the entry-wise
polytope of Delta for two actuated joints, the norm ball ||Delta||_2 <= delta for more (the
polytope's 2^(n^2) vertices: 512 for three joints). Then, given a `vertex_runner` (the command
line gives cosim/pipeline/robust_vertices.py's), the certified bound is checked by
co-simulation at the nominal plant and the parameter box's vertices or sampled extremes
(design/robot_runs.py), as the five-bar's robust design checks its bound.

Every method's gains are checked against the motors' ctrlrange along the reference: the
nominal closed loop's controls (design/robot_torque.py: refused when they clip on the
settle window, reported when the transient clips), and the co-simulated plants' controls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fmu_src.robot.errors import RobotError
from fmu_src.robot.interface import model_identifier
from fmu_src.robot.model import RobotModel, load_model
from fmu_src.robot.reduction import reduced_dynamics

from .errors import DesignRejected, FmuError, InfeasibleSpecification, SpecificationError
from .lyapunov import LyapunovOptions, build_lyapunov
from .robot_fmu_writer import check_robot_controller, write_robot_gains
from .robot_mismatch import RobotMismatch, RobotParameterBox, mismatch_bounds
from .robot_reference import Circle, JointReference, start_error
from .robot_robust import check_form, choose_form, robot_sampler
from .robot_runs import RobotRunner, run_and_check, runs_record, runs_report
from .robot_torque import ControlRange, check_nominal_controls, nominal_controls
from .robust import RobustOptions, build_robust
from .robust_verify import verify_robust
from .solving import Attempt
from .verify import Verification, ellipsoid_peak_input, verify_lyapunov
from .vertex_runs import VertexRun

ROBOT_METHODS = ("lyapunov", "robust")  # theorem1 for robot files: not here
N_REFERENCE_SAMPLES = 256  # points of one reference period for the torque rule (also
# close enough in time for the inverse kinematics to follow by Newton)
BISECTION_STEPS = 12  # for the best decay rate an infeasible request is told
DECAY_LADDER = 1.25  # the decay rate's factor while the hold floor is above max_error
MAX_DECAY_RATE = 30.0  # 1/s; above ~40 the solver's certificates start failing the check
DEFAULT_MAX_ERROR = 5e-5  # rad: half the acceptance's 1e-4 (max |e| from 10 s, 1 ms steps)


@dataclass(frozen=True)
class RobotDesignOptions:
    decay_rate: float = 1.5  # alpha [1/s]: V' <= -2 alpha V
    max_input: float | None = None  # U [rad/s^2] per actuator; None: from the ctrlranges
    torque_limits: bool = True  # derive U from the motors' ctrlrange (when they have one)
    diagonal: bool = False  # decoupled Kp, Kv
    margin: float = 1e-6  # strict LMIs as <= -margin I
    solver: str = "CLARABEL"
    circle: Circle | None = None  # None: the file's reference_circle or the contract default
    step: float = 1e-3  # the run's communication step [s]: the controller's hold
    max_error: float | None = DEFAULT_MAX_ERROR  # bound on the predicted hold floor [rad]
    # robust: relative uncertainties of the robot's parameters, ((name, fraction), ...)
    uncertainty: tuple[tuple[str, float], ...] = ()
    # robust: Delta as the entry-wise polytope or the norm ball ||Delta||_2 <= delta; "auto":
    # the polytope up to design/robot_robust.py's MAX_VERTICES (two joints), else the ball
    robust_form: str = "auto"
    # robust: integral action u = -Kp e - Kv e' - Ki z, z = int(e) (design/robust.py R15)
    integral: bool = False


@dataclass
class TorqueRule:
    """U from the ctrlranges (module docstring), per actuator."""

    limits: np.ndarray  # T_k [N m or N]
    reference_peak: np.ndarray  # max over the period of |tau_ref,k|
    mass_row_sum: np.ndarray  # max over the period of sum_j |M~_kj|
    u_max: float

    def record(self) -> dict:
        return {"torque_limits": self.limits.tolist(),
                "reference_peak_torque": self.reference_peak.tolist(),
                "max_mass_row_sum": self.mass_row_sum.tolist(), "max_input": self.u_max}


@dataclass
class RobotDesignResult:
    robot: str  # model name
    path: str
    actuators: tuple[str, ...]
    joints: tuple[str, ...]  # the actuated joints, actuator order
    Kp: np.ndarray  # noqa: N815 (the paper's names)
    Kv: np.ndarray  # noqa: N815
    Ki: np.ndarray  # noqa: N815 (zero: the Lyapunov method designs no integral action)
    decay_rate: float
    input_bound: float  # sqrt(gamma): certified max |u_k| on the invariant ellipsoid
    max_input: float | None  # the bound asked (or derived from the torque limits)
    start_error: np.ndarray  # x0 = [e(0); e'(0)]
    circle: Circle
    verification: Verification
    values: dict[str, np.ndarray] = field(default_factory=dict)
    torque_rule: TorqueRule | None = None
    requested_decay_rate: float = math.nan
    step: float = 1e-3
    predicted_floor: float = math.nan  # hold_floor of the gains at `step`
    max_error: float | None = None
    method: str = "lyapunov"
    bound: float | None = None  # robust: certified ultimate max |e|_2 [rad]
    mismatch: dict | None = None  # robust: the polytope's description
    robust_mismatch: RobotMismatch | None = None  # robust: the bounds the LMIs were posed on
    # the nominal closed loop's controls along the reference against ctrlrange
    controls: list[ControlRange] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # robust: the co-simulated plants (design/robot_runs.py); None: not co-simulated
    runs: list[VertexRun] | None = None
    measured: dict | None = None  # their record (design/robot_runs.py runs_record)
    measured_lines: list[str] = field(default_factory=list)  # and their report

    @property
    def n(self) -> int:
        return len(self.actuators)

    def record(self) -> dict:
        """The design record (resources/design.json of the controller FMU)."""
        c = self.circle
        return {
            "robot": self.robot, "file": self.path, "method": self.method,
            "certified_bound": self.bound, "mismatch": self.mismatch,
            "actuators": list(self.actuators), "joints": list(self.joints),
            "Kp": self.Kp.tolist(), "Kv": self.Kv.tolist(), "Ki": self.Ki.tolist(),
            "decay_rate": self.decay_rate, "requested_decay_rate": self.requested_decay_rate,
            "communication_step": self.step, "predicted_hold_floor": self.predicted_floor,
            "max_error": self.max_error, "input_bound": self.input_bound,
            "max_input": self.max_input, "start_error": self.start_error.tolist(),
            "reference_circle": [c.center_x, c.center_y, c.radius, c.rate, c.phase],
            "torque_rule": None if self.torque_rule is None else self.torque_rule.record(),
            "nominal_controls": [c.record() for c in self.controls],
            "warnings": list(self.warnings),
            "measured": self.measured,
            "verification": {"passed": self.verification.passed,
                             "min_margin": self.verification.min_margin,
                             "checks": [{"name": k.name, "passed": k.passed, "value": k.value}
                                        for k in self.verification.checks]},
        }

    def report(self) -> str:
        """A short human-readable summary."""
        lines = [f"robot {self.robot} ({self.path}): {self.method} design for {self.n} "
                 f"actuated joints ({', '.join(self.joints)})",
                 f"  start error e(0) = {np.round(self.start_error[:self.n], 6).tolist()} rad, "
                 f"e'(0) = {np.round(self.start_error[self.n:], 6).tolist()} rad/s",
                 f"  certified decay rate {self.decay_rate:.6g} 1/s, max |u_k| on the "
                 f"invariant ellipsoid {self.input_bound:.6g} rad/s^2"
                 + ("" if self.max_input is None else f" (bound {self.max_input:.6g})")]
        if self.bound is not None:
            lines.append(f"  certified ultimate bound max |e|_2 <= {self.bound:.4g} rad for "
                         f"every plant of {dict(self.mismatch['parameters'])}")
            mm = self.mismatch
            lines.append(
                f"  Delta structured: its {len(mm['delta_bounds'])} entry intervals, one "
                f"multiplier each (the polytope would have {mm['polytope_vertices']} "
                f"vertices), |w| <= {mm['wbar']:.4g} rad/s^2" if mm["form"] == "structured" else
                f"  Delta as the polytope of {mm['polytope_vertices']} vertices" if
                mm["norm_bound"] is None else
                f"  Delta norm-bounded, ||Delta||_2 <= {mm['norm_bound']:.4g} (sampled max "
                f"{mm['grid_norm']:.4g}; the polytope would have {mm['polytope_vertices']} "
                f"vertices), |w| <= {mm['wbar']:.4g} rad/s^2")
        if self.decay_rate != self.requested_decay_rate:
            lines.append(f"  decay rate raised from {self.requested_decay_rate:.6g} so that the "
                         f"predicted hold floor ({self.step:g} s steps) "
                         f"{self.predicted_floor:.3g} rad <= {self.max_error:.3g}")
        else:
            lines.append(f"  predicted hold floor ({self.step:g} s steps) "
                         f"{self.predicted_floor:.3g} rad")
        if self.torque_rule is not None:
            t = self.torque_rule
            lines.append(f"  torque limits {t.limits.tolist()}: reference needs "
                         f"{np.round(t.reference_peak, 6).tolist()}, so U = {t.u_max:.6g}")
        gains = (("Kp", self.Kp), ("Kv", self.Kv)) + ((("Ki", self.Ki),) if np.any(self.Ki)
                                                        else ())
        for name, g in gains:
            lines.append(f"  {name} = {np.array2string(g, precision=6)}".replace("\n", " "))
        if self.controls:
            lines.append("  nominal closed loop along the reference (controls from the start "
                         "error to 20 s):")
            lines += [f"    {c.text()}" for c in self.controls]
        if self.runs is not None:
            lines += self.measured_lines
        elif self.method == "robust" and self.bound is not None:
            lines.append("  not co-simulated (no vertex runner given: `fivebar design --robot` "
                         "co-simulates)")
        verdict = "passed" if self.verification.passed else "FAILED"
        lines.append(f"  independent verification: {verdict} "
                     f"(min margin {self.verification.min_margin:.3g})")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# ---------------------------------------------------------------------- inputs
def _load(robot_xml) -> RobotModel:
    path = Path(robot_xml)
    if not path.is_file():
        raise SpecificationError(f"robot file {path} does not exist or is not a file; give an "
                                 "MJCF file (e.g. fmu_src/robots/fivebar.xml)")
    try:
        return load_model(path)
    except RobotError as exc:  # one line naming file, element and line
        raise SpecificationError(f"robot file: {exc}") from None


def _check_options(model: RobotModel, options: RobotDesignOptions) -> None:
    if not (math.isfinite(options.decay_rate) and options.decay_rate >= 0.0):
        raise SpecificationError(f"decay rate = {options.decay_rate} must be a finite number "
                                 ">= 0 [1/s]")
    if options.max_input is not None and not (math.isfinite(options.max_input)
                                              and options.max_input > 0.0):
        raise SpecificationError(f"max input = {options.max_input} must be a positive finite "
                                 "number [rad/s^2]")
    if not (math.isfinite(options.step) and options.step > 0.0):
        raise SpecificationError(f"communication step = {options.step} must be positive [s]")
    if options.max_error is not None and not (math.isfinite(options.max_error)
                                              and options.max_error > 0.0):
        raise SpecificationError(f"max error = {options.max_error} must be a positive finite "
                                 "number [rad], or None")
    if not (math.isfinite(options.margin) and options.margin > 0.0):
        raise SpecificationError(f"margin = {options.margin} must be positive")
    if len(model.actuated) < 1:
        raise SpecificationError(f"robot {model.name} has no actuators to design gains for")


@dataclass
class ReferenceProfile:
    """The reference's joint forces and reduced mass matrix over one period (at zero
    error): tau_ref = M~ q_a,ref'' + V~ + G~ + F~ q_a,ref'."""

    times: np.ndarray  # (N,) [s], N samples of one period (the last one excluded)
    period: float
    tau: np.ndarray  # (N, n)
    mass: np.ndarray  # (N, n, n)


def reference_profile(model: RobotModel, reference: JointReference) -> ReferenceProfile:
    rate = abs(reference.circle.rate)
    period = 2.0 * math.pi / rate if rate > 0.0 else 1.0
    act = list(model.actuated)
    times = np.linspace(0.0, period, N_REFERENCE_SAMPLES + 1)[:-1]
    tau, mass = [], []
    for t in times:
        q, qd, qdd = reference(float(t))
        red = reduced_dynamics(model, q, qd[act])
        tau.append(red.M @ qdd[act] + red.V + red.G + red.F @ qd[act])
        mass.append(red.M)
    return ReferenceProfile(times, period, np.array(tau), np.array(mass))


def torque_rule(model: RobotModel, profile: ReferenceProfile) -> TorqueRule | None:
    """U from the motors' ctrlranges over one period of the reference (module docstring);
    None when no motor has a ctrlrange. SpecificationError when the reference alone needs
    more torque than a limit."""
    if not any(a.ctrlrange is not None for a in model.actuators):
        return None
    limits = np.array([abs(a.gear) * min(abs(a.ctrlrange[0]), abs(a.ctrlrange[1]))
                       if a.ctrlrange is not None else math.inf for a in model.actuators])
    peak = np.max(np.abs(profile.tau), axis=0)
    rows = np.max(np.abs(profile.mass).sum(axis=2), axis=0)
    spare = limits - peak
    short = [k for k in range(len(limits)) if spare[k] <= 0.0]
    if short:
        k = short[0]
        raise SpecificationError(
            f"robot {model.name}: the reference alone needs |{model.actuators[k].name}| up to "
            f"{peak[k]:.4g}, above its limit {limits[k]:.4g} (gear x ctrlrange); give a "
            "slower or smaller reference circle or a wider ctrlrange")
    return TorqueRule(limits, peak, rows, float(np.min(spare / rows)))


def hold_disturbance(profile: ReferenceProfile, step: float) -> np.ndarray:
    """w(t) = (h/2) M~^-1 tau_ref'(t) (N, n): the mean acceleration error that holding the
    computed torque over a communication step h puts on e'' = u (the torque is right at the
    step's start and lags the reference's by tau_ref' (t - t_k) over it); tau_ref' by
    periodic central differences over the samples."""
    dt = profile.times[1] - profile.times[0]
    dtau = (np.roll(profile.tau, -1, axis=0) - np.roll(profile.tau, 1, axis=0)) / (2 * dt)
    return 0.5 * step * np.linalg.solve(profile.mass, dtau[:, :, None])[:, :, 0]


def hold_floor(kp: np.ndarray, w: np.ndarray) -> float:
    """max_t |Kp^-1 w(t)|_inf: the quasi-static error e'' + Kv e' + Kp e = -w settles to, w
    varying slowly against the closed loop (the circle's rate against the decay rate)."""
    return float(np.max(np.abs(np.linalg.solve(kp, w.T))))


# ---------------------------------------------------------------------- solving
def _solve_verified(model: RobotModel, options: RobotDesignOptions, x0: np.ndarray,
                    u_max: float | None, alpha: float) -> tuple[Attempt, Verification | None]:
    problem = build_lyapunov(LyapunovOptions(options.diagonal, options.margin), x0[None, :],
                             u_max)
    problem.compile(options.solver)
    attempt = problem.solve(alpha)
    if not attempt.feasible:
        return attempt, None
    return attempt, verify_lyapunov(attempt.values, alpha, attempt.status, options.margin,
                                    x0[None, :], u_max)


def _best_decay_rate(model, options, x0, u_max, hi: float) -> float | None:
    """Largest verified decay rate below hi (bisection), for the infeasible message."""
    problem = build_lyapunov(LyapunovOptions(options.diagonal, options.margin), x0[None, :],
                             u_max)
    problem.compile(options.solver)
    lo, best = 0.0, None
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        a = problem.solve(mid)
        ok = a.feasible and verify_lyapunov(a.values, mid, a.status, options.margin,
                                            x0[None, :], u_max).passed
        if ok:
            lo, best = mid, mid
        else:
            hi = mid
    return best


def design_robot(robot_xml, method: str = "lyapunov",
                 options: RobotDesignOptions | None = None,
                 controller=None, vertex_runner: RobotRunner | None = None
                 ) -> RobotDesignResult:
    """Gains Kp, Kv (n x n, actuator order; Ki = 0) for the robot in `robot_xml`, verified;
    with `controller` (the robot's `<Model>Controller.fmu`) checked before solving and the
    gains, the reference circle and the record written into it after the verification
    (design/robot_fmu_writer.py). vertex_runner (robust, with an uncertainty): called with
    the robot file before the solve; the co-simulations of design/robot_runs.py check the
    certified bound (without it they are not run, and the report says so).

    The decay rate is options.decay_rate, raised by factors of 1.25 (up to MAX_DECAY_RATE)
    until the predicted hold floor (hold_floor) is <= options.max_error, when given.

    Raises SpecificationError (bad file, a method not available for robots, bad options, an
    unreachable reference, a torque limit the reference already exceeds),
    InfeasibleSpecification (no certificate at the asked decay rate, or no decay rate meets
    max_error; names the best value found) or DesignRejected (the independent verification
    failed, a co-simulation included): all DesignErrors, the CLI's exit 2 (3 for
    DesignRejected); SpecificationError too when the designed closed loop's controls clip
    at ctrlrange on the settle window (design/robot_torque.py)."""
    options = options or RobotDesignOptions()
    if method not in ROBOT_METHODS:
        raise SpecificationError(
            f"--method {method} is not available for a robot file (--robot); use "
            f"{' or '.join(ROBOT_METHODS)} (docs/design.md, 'Design for any robot')")
    model = _load(robot_xml)
    _check_options(model, options)
    if controller is not None:
        _check_controller(model, Path(controller))
    try:
        reference = JointReference(model, options.circle)
        x0 = start_error(model, reference.circle)
        profile = reference_profile(model, reference)
    except RobotError as exc:
        raise SpecificationError(f"robot {model.name}: the reference cannot be followed: "
                                 f"{exc}") from None
    rule = torque_rule(model, profile) if (options.torque_limits
                                           and options.max_input is None) else None
    u_max = options.max_input if rule is None else rule.u_max
    w = hold_disturbance(profile, options.step)
    if method == "robust":
        result = _design_robust(model, options, reference.circle, x0, u_max, w, rule,
                                vertex_runner)
        if controller is not None:
            _write(controller, result)
        return result
    if options.uncertainty:
        raise SpecificationError("an uncertainty needs method robust (the Lyapunov method "
                                 "assumes the controller's model is the plant)")
    if options.integral:
        raise SpecificationError("integral action needs method robust (the Lyapunov method "
                                 "designs Kp, Kv)")
    alpha = float(options.decay_rate)
    best_floor = math.inf
    while True:
        attempt, verification = _solve_verified(model, options, x0, u_max, alpha)
        if verification is None:
            detail = (f"start error {np.round(x0, 4).tolist()}" + (
                "" if u_max is None else f", max input {u_max:.4g} rad/s^2"))
            if alpha == options.decay_rate:
                raise InfeasibleSpecification(
                    "decay rate", alpha, _best_decay_rate(model, options, x0, u_max, alpha),
                    detail)
            raise InfeasibleSpecification(
                "max error", options.max_error, best_floor,
                f"the predicted hold floor at {options.step:g} s steps; decay rate {alpha:g} "
                f"is infeasible with {detail}: allow a larger error, a larger input or a "
                "shorter communication step", best_is="smallest")
        if not verification.passed:
            raise DesignRejected(f"robot {model.name}: the design at decay rate {alpha:g} "
                                 "failed the independent verification: "
                                 f"{verification.explanation()}")
        floor = hold_floor(attempt.values["Kp"], w)
        best_floor = min(best_floor, floor)
        if options.max_error is None or floor <= options.max_error:
            break
        if alpha * DECAY_LADDER > MAX_DECAY_RATE:
            raise InfeasibleSpecification(
                "max error", options.max_error, best_floor,
                f"the predicted hold floor at {options.step:g} s steps, up to decay rate "
                f"{alpha:g}; allow a larger error or take a shorter communication step",
                best_is="smallest")
        alpha = max(alpha, 0.1) * DECAY_LADDER
    v = attempt.values
    n = len(model.actuated)
    result = RobotDesignResult(
        robot=model.name, path=str(model.path),
        actuators=tuple(a.name for a in model.actuators),
        joints=tuple(model.joints[k].name for k in model.actuated),
        Kp=v["Kp"], Kv=v["Kv"], Ki=np.zeros((n, n)), decay_rate=alpha,
        input_bound=float(v["input_bound"]), max_input=u_max, start_error=x0,
        circle=reference.circle, verification=verification, values=v, torque_rule=rule,
        requested_decay_rate=float(options.decay_rate), step=options.step,
        predicted_floor=floor, max_error=options.max_error)
    _check_controls(model, result)
    if controller is not None:
        _write(controller, result)
    return result


def _check_controls(model: RobotModel, result: RobotDesignResult) -> None:
    """The nominal closed loop's controls against ctrlrange (design/robot_torque.py)."""
    result.controls = nominal_controls(model, result.circle, result.Kp, result.Kv,
                                       result.Ki, result.start_error)
    result.warnings += check_nominal_controls(model, result.controls)


def _design_robust(model: RobotModel, options: RobotDesignOptions, circle: Circle,
                   x0: np.ndarray, u_max: float | None, w: np.ndarray,
                   rule: TorqueRule | None, vertex_runner: RobotRunner | None = None
                   ) -> RobotDesignResult:
    """design/robust.py's synthesis on the robot's mismatch polytope, verified in numpy,
    then by co-simulation when a vertex_runner is given."""
    box = RobotParameterBox(tuple((str(n), float(f)) for n, f in options.uncertainty))
    box.check(model)
    n = len(model.actuated)
    try:
        check_form(n, options.robust_form)
    except SpecificationError as exc:
        raise SpecificationError(f"robot {model.name}: {exc}") from None
    # the FMUs first: a build that cannot be made is said before the sampling and solving
    run_vertices = None if vertex_runner is None or box.is_zero else vertex_runner(model.path)
    mismatch = choose_form(mismatch_bounds(model, box, circle), options.robust_form)
    alpha = float(options.decay_rate)
    problem = build_robust(mismatch, RobustOptions(options.diagonal, options.margin),
                           x0[None, :], u_max, integral=options.integral)
    problem.compile(options.solver)
    attempt = problem.solve(alpha)
    if not attempt.feasible:
        raise InfeasibleSpecification(
            "decay rate", alpha, None,
            f"robust ({mismatch.describe()['form']}), wbar = {mismatch.wbar:.4g}"
            + ("" if mismatch.norm_bound is None else f", delta = {mismatch.norm_bound:.4g}")
            + f", start error {np.round(x0, 4).tolist()}; "
            "lower the decay rate or the uncertainty")
    v = attempt.values
    verification = verify_robust(v, mismatch, alpha, attempt.status, options.margin,
                                 x0[None, :], u_max, robot_sampler(model, mismatch, circle),
                                 report_input=True)
    if not verification.passed:
        raise DesignRejected(f"robot {model.name}: the robust design failed the independent "
                             f"verification: {verification.explanation()}")
    result = RobotDesignResult(
        robot=model.name, path=str(model.path),
        actuators=tuple(a.name for a in model.actuators),
        joints=tuple(model.joints[k].name for k in model.actuated),
        Kp=v["Kp"], Kv=v["Kv"], Ki=v.get("Ki", np.zeros((n, n))), decay_rate=alpha,
        input_bound=float(v["certified_input"]), max_input=u_max, start_error=x0,
        circle=circle, verification=verification, values=v, torque_rule=rule,
        requested_decay_rate=alpha, step=options.step,
        predicted_floor=hold_floor(v["Kp"], w), max_error=None, method="robust",
        bound=None if box.is_zero else float(v["bound"]), mismatch=mismatch.describe(),
        robust_mismatch=mismatch)
    _check_controls(model, result)  # cheap, before the co-simulations
    if run_vertices is not None:
        result.runs, plants = run_and_check(run_vertices, model, mismatch, circle, v,
                                            result.bound, verification)
        fmus = getattr(run_vertices, "backend", "the given runner's")
        result.measured = runs_record(result.runs, plants, fmus, result.bound, model)
        result.measured_lines = runs_report(result.runs, plants, fmus, result.bound, model)
        if not verification.passed:
            raise DesignRejected(f"robot {model.name}: the robust design failed the "
                                 "co-simulation of its certified bound: "
                                 f"{verification.explanation()}")
    return result


def _write(controller, result: RobotDesignResult) -> None:
    """The gains, the circle they were designed on and the record into the controller FMU."""
    c = result.circle
    write_robot_gains(controller, result.Kp, result.Kv, result.Ki, result.record(),
                      circle=(c.center_x, c.center_y, c.radius, c.rate, c.phase))


def _check_controller(model: RobotModel, fmu: Path) -> None:
    """The controller FMU must be this robot's (model name and gain size) and writable."""
    from .fmu_writer import _read_model_description

    _, root = _read_model_description(fmu)
    expected = model_identifier(model, "controller")
    name = root.get("modelName")
    if name is not None and name != expected:
        raise FmuError(f"{fmu} is the controller of model {name}, not of robot {model.name} "
                       f"({expected}); pass the controller built from {model.path} "
                       f"(`fivebar build --robot {model.path}`)")
    check_robot_controller(fmu, len(model.actuated))


def peak_input_on_ellipsoid(result: RobotDesignResult) -> float:
    """max |u_k| on the smallest level set of x' Q^-1 x holding x0 (<= input_bound)."""
    return ellipsoid_peak_input(result.Kp, result.Kv, np.linalg.inv(result.values["Q"]),
                                result.start_error[None, :])
