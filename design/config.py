"""What a design run is asked to do: plain, validated data (no behaviour beyond checks)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference
from fmu_src.model.trajectory import WaypointPath

from .errors import SpecificationError

METHODS = ("theorem1", "lyapunov", "robust")
RESTRICTION_KINDS = ("paper", "exact", "none")
SOLVERS = ("CLARABEL", "SCS")

Matrix = tuple[tuple[float, float], tuple[float, float]]
# the torque limit the robust design keeps when the robot declares none (issue 12's
# acceptance figure and benchmarks/robust_study.py: the demo's actuators saturate there)
DEFAULT_MAX_TORQUE = 0.1  # N.m
PAPER_INITIAL_ACTIVE = (2.3, 1.1)  # th11(0), th21(0) [rad], rates 0 (paper section IV)

# q_bar = (th11, th21, th11_d, th21_d): actual and desired active angles (paper eq. 10)
QBAR_NAMES = ("th11", "th21", "th11_d", "th21_d")


def _interval(name: str, value: tuple[float, float]) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SpecificationError(f"box interval {name} = {value!r} must be two numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SpecificationError(
            f"box interval {name} = [{lo}, {hi}] rad is not finite; give finite bounds")
    if not lo < hi:
        raise SpecificationError(
            f"box interval {name} = [{lo}, {hi}] rad is empty; the lower bound must be below "
            "the upper bound")
    return lo, hi


@dataclass(frozen=True)
class Box:
    """Intervals of the active angles [rad]; they bound both the actual and the desired angle
    (the compact set Omega of Theorem 1). Default: the paper's [0, pi] for both joints."""

    th11: tuple[float, float] = (0.0, math.pi)
    th21: tuple[float, float] = (0.0, math.pi)

    def __post_init__(self) -> None:
        object.__setattr__(self, "th11", _interval("th11", self.th11))
        object.__setattr__(self, "th21", _interval("th21", self.th21))

    def intervals(self) -> np.ndarray:
        """(4, 2) array of [lo, hi] for q_bar = (th11, th21, th11_d, th21_d)."""
        return np.array([self.th11, self.th21, self.th11, self.th21])


def _finite(name: str, value: float, unit: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise SpecificationError(f"{name} = {value} is not finite; give a finite value in {unit}")
    return value


@dataclass(frozen=True)
class DesignConfig:
    """A design (or gain-check) request. Defaults: Theorem 1 on the paper's box with its Taylor
    restriction, decay rate 0.5 1/s, no input bound, Clarabel."""

    method: str = "theorem1"
    restrictions: str = "paper"
    finsler: bool = True  # False: all N_j = 0 (Remark 1)
    diagonal: bool = False  # diagonal Kp, Kv
    decay_rate: float = 0.5  # alpha [1/s] in V' <= -2 alpha V (Remark 2)
    max_decay: bool = False  # bisect for the largest certifiable alpha instead
    max_input: float | None = None  # u_max [rad/s^2]: |u_k| <= u_max on the invariant ellipsoid
    initial_errors: tuple[tuple[float, float, float, float], ...] = ()  # () = paper scenario's
    box: Box = field(default_factory=Box)
    term_bounds: tuple[tuple[float, float], ...] | None = None  # None: computed over the box
    # (Kp, Kv) or, robust only, (Kp, Kv, Ki): certify these, do not design
    check_gains: tuple[Matrix, ...] | None = None
    check_certificate: str | None = None  # name of a given certificate being checked (record)
    solver: str = "CLARABEL"
    margin: float = 1e-6  # strict LMIs are posed as <= -margin I
    params: FiveBarParameters = field(default_factory=FiveBarParameters)
    reference: CircleReference | WaypointPath = field(default_factory=CircleReference)
    initial_active: tuple[float, float] = PAPER_INITIAL_ACTIVE
    # robust (docs/robust.md): ((NAME, F), ...) relative errors of the plant's masses and
    # inertias; cosimulate=False skips the co-simulation at the vertices (tests of the LMIs)
    uncertainty: tuple[tuple[str, float], ...] = ()
    cosimulate: bool = True
    integral: bool = False  # robust: u = -Kp e - Kv e' - Ki int(e), state [z; e; e']
    # robust: the actuators' |tau_k| limit [N.m] that chooses the input bound (None: the
    # default DEFAULT_MAX_TORQUE, unless max_input is given); where it came from, for the
    # report: "--max-torque" or "the controller FMU's tau_max"
    max_torque: float | None = None
    max_torque_source: str = "--max-torque"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise SpecificationError(f"method {self.method!r} must be one of {METHODS}")
        if self.restrictions not in RESTRICTION_KINDS:
            raise SpecificationError(
                f"restrictions {self.restrictions!r} must be one of {RESTRICTION_KINDS}")
        solver = str(self.solver).upper()
        if solver not in SOLVERS:
            raise SpecificationError(f"solver {self.solver!r} must be one of {SOLVERS}")
        object.__setattr__(self, "solver", solver)
        alpha = _finite("decay rate", self.decay_rate, "1/s")
        if alpha < 0.0:
            raise SpecificationError(f"decay rate = {alpha} 1/s must not be negative")
        object.__setattr__(self, "decay_rate", alpha)
        if self.max_input is not None:
            u = _finite("max input", self.max_input, "rad/s^2")
            if u <= 0.0:
                raise SpecificationError(f"max input = {u} rad/s^2 must be positive")
            object.__setattr__(self, "max_input", u)
        margin = _finite("margin", self.margin, "(LMI units)")
        if margin <= 0.0:
            raise SpecificationError(f"margin = {margin} must be positive (strict LMIs)")
        errors = tuple(tuple(_finite("initial error", v, "rad, rad/s") for v in e)
                       for e in self.initial_errors)
        if any(len(e) != 4 for e in errors):
            raise SpecificationError("each initial error must be (e1, e2, e1', e2')")
        object.__setattr__(self, "initial_errors", errors)
        if self.uncertainty:
            from .uncertainty import ParameterBox

            ParameterBox(self.uncertainty)  # names and fractions checked before anything runs
        if self.integral and (self.method != "robust" or self.check_gains is not None
                              or self.diagonal):
            raise SpecificationError(
                "--integral designs Ki with --method robust only (not with --diagonal; to "
                "check given integral gains, give Ki to --check-gains without --integral)")
        if self.max_torque is not None:
            tau = _finite("max torque", self.max_torque, "N.m")
            if tau <= 0.0:
                raise SpecificationError(f"--max-torque {tau:g} N.m must be positive")
            object.__setattr__(self, "max_torque", tau)
            if self.method != "robust" or self.check_gains is not None:
                raise SpecificationError(
                    "--max-torque chooses the input bound of a robust design (--method "
                    "robust, not --check-gains): drop it, or design with --method robust")
        if self.uncertainty and self.method != "robust":
            raise SpecificationError(
                f"an uncertainty box is only used by --method robust, not {self.method} "
                "(which certifies the nominal model)")
        if self.check_gains is not None and self.max_input is not None:
            # a checked certificate says nothing about the inputs: refuse rather than
            # accept (and write) gains whose input bound nobody checked
            raise SpecificationError(
                "--check-gains certifies decay rates only; it does not check --max-input for "
                "given gains: drop --max-input, or design gains with it")
        if self.check_gains is not None:
            gains = [np.asarray(m, dtype=float) for m in self.check_gains]
            if len(gains) not in (2, 3) or any(g.shape != (2, 2) or not np.all(np.isfinite(g))
                                                for g in gains):
                raise SpecificationError(
                    "gains to check must be finite 2x2 matrices Kp, Kv (and Ki)")
            if len(gains) == 3 and self.method != "robust":
                raise SpecificationError(
                    f"--check-gains with Ki certifies integral action with --method robust "
                    f"(the error system [int(e); e; e'], docs/robust.md section 5), not "
                    f"{self.method}: add --uncertainty or --mass-uncertainty, or --method "
                    "robust")


def default_initial_errors(config: DesignConfig) -> np.ndarray:
    """The initial-error set's vertices, rows (e1, e2, e1', e2'); by default the one of the
    paper's scenario: e(0) = q~d(0) - q~(0), e'(0) = q~d'(0) (the robot starts at rest)."""
    if config.initial_errors:
        return np.array(config.initial_errors, dtype=float)
    from fmu_src.model.reference import desired_active

    qd, qd_dot, _ = desired_active(config.params, config.reference, 0.0)
    q0 = config.initial_active
    return np.array([[qd[0] - q0[0], qd[1] - q0[1], qd_dot[0], qd_dot[1]]])
