"""Time integration of the five-bar DAE with the closure held to round-off.

Method (docs/method.md section 2): coordinate partitioning. The active angles and rates
(th11, th21, w11, w21) are integrated as an ODE whose right-hand side solves the constrained
dynamics (the reduced model M~ q_a'' = tau - h, identical to the index-1 solve); the passive
angles and rates are recomputed from the closure Phi = 0 and from Phi_q q' = 0 at every
evaluation, in the assembly mode fixed at initialisation. The closure therefore holds to
round-off at every communication point by construction, with no drift to project away.

The dynamics are not written by hand for the five-bar: M~ and h = V~ + G~ + F~ q_a' are the
controller's generated_torque.torque_terms, and every output beyond the state (passive
rates, lambda, kinetic energy, E, the residuals) is generated_plant.plant_outputs, both
traced from fmu_src/robots/fivebar.xml's derivation (fmu_src/native/five_bar_torque.py and
five_bar_plant_outputs.py), the one the native FiveBarPlant runs. The passive angles come from
the closed form (kinematics.passive_directions, the five-bar's fast path), whose sines and
cosines are the generated functions' input sc. As in control.py, the version with the
defaults folded in runs while the 21 parameters are bit for bit the defaults.

The integrator is Kutta-Merson 4(3) with adaptive internal steps (error per step below
`tolerance`), so any communication step the master asks for is integrated accurately.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import generated_plant, generated_torque
from .control import generated_values
from .errors import ModelError, SingularConfiguration, UnreachablePose
from .kinematics import (
    elbows,
    passive_angles,
    passive_directions,
    solve_passive_newton,
    wrap_near,
)
from .parameters import PARAMETER_NAMES, FiveBarParameters

for _module in (generated_torque, generated_plant):  # generated for another table: stale
    if _module.PARAMETER_NAMES != PARAMETER_NAMES or _module.BUILT != generated_torque.BUILT:
        raise ImportError(f"{_module.__name__} is stale (its parameter names or built values "
                          "are not FiveBarParameters'): regenerate it with `python -m "
                          "fmu_src.native.five_bar_torque --python`")

MAX_INTERNAL_STEPS = 100_000  # per communication step: beyond this the step is refused
# internal steps shorter than this (relative to max(1 s, |t|)) are below what float64 time
# can resolve and are refused; a communication step shorter than it is refused up front
TIME_RESOLUTION = 1e-12
# Bounds that no mechanism reaches, used only to explain a refused step: above them the
# cause is the input (or a parameter), not the dynamics
MAX_PHYSICAL_TORQUE = 1e9  # N.m
MAX_PHYSICAL_ACCELERATION = 1e9  # rad/s^2
# "near a singularity": |sin(theta12 - theta22)| below this (about 3 degrees from aligned)
NEAR_SINGULARITY = 0.05

OUTPUT_NAMES = (
    "theta11", "theta21", "theta12", "theta22",
    "omega11", "omega21", "omega12", "omega22",
    "x_E", "y_E", "constraint_x", "constraint_y", "constraint_vx", "constraint_vy",
    "lambda_x", "lambda_y", "kinetic_energy", "singularity_measure",
)


@dataclass(frozen=True)
class InitialisationReport:
    """What consistent initialisation did to the user's start guesses."""

    mode: str
    theta12: float
    theta22: float
    moved12: float  # |theta12 - guess| [rad]
    moved22: float
    omega12: float
    omega22: float
    newton_iterations: int

    def message(self) -> str:
        return (
            f"consistent start: assembly mode '{self.mode}' (sin(theta22 - theta12) "
            f"{'>' if self.mode == 'up' else '<'} 0); passive angles theta12 = "
            f"{self.theta12:.12g} rad (guess moved by {self.moved12:.3g} rad), theta22 = "
            f"{self.theta22:.12g} rad (moved by {self.moved22:.3g} rad) after "
            f"{self.newton_iterations} Newton iterations from the nearest closed-form "
            f"assembly; passive rates omega12 = "
            f"{self.omega12:.6g}, omega22 = {self.omega22:.6g} rad/s from Phi_q q' = 0"
        )


class FiveBarDAE:
    """The plant's state and its integrator; the FMU slave is a thin wrapper around it."""

    def __init__(
        self,
        params: FiveBarParameters,
        tolerance: float = 1e-10,
        singularity_threshold: float = 1e-3,
    ) -> None:
        if not (tolerance > 0.0 and math.isfinite(tolerance)):
            raise ModelError(f"integrator tolerance = {tolerance} must be a positive number")
        if not (1e-6 <= singularity_threshold < 1.0):
            # below ~1e-6 the passive rates blow up before the check fires and the
            # integrator grinds to a halt instead of failing
            raise ModelError(
                f"singularity_threshold = {singularity_threshold} must lie in [1e-6, 1)"
            )
        self.params = params
        # the generated functions for these parameters (FiveBarParameters is frozen)
        self._values, built = generated_values(params)
        self._torque_terms = (generated_torque.torque_terms_built if built
                              else generated_torque.torque_terms)
        self._plant_outputs = (generated_plant.plant_outputs_built if built
                               else generated_plant.plant_outputs)
        self.tolerance = tolerance
        self.singularity_threshold = singularity_threshold
        self.time = 0.0
        self._y = (0.0, 0.0, 0.0, 0.0)
        self._mode_up = True
        self._passive = (0.0, 0.0)  # last passive angles, for continuous (unwrapped) output
        self._h = 1e-3  # internal step carried across communication steps
        self._held_tau = (0.0, 0.0)
        self._outputs: dict[str, float] | None = None
        self._terms_at_state: tuple[float, ...] | None = None
        self.internal_steps = 0
        self.rejected_steps = 0

    # ---------------------------------------------------------------- initialisation
    def initialise(
        self, theta11: float, theta21: float, omega11: float, omega21: float,
        guess12: float, guess22: float, start_time: float = 0.0,
    ) -> InitialisationReport:
        """Consistent start: the assembly nearest the guesses, polished by Newton on the closure;
        passive rates from Phi_q q' = 0."""
        values = dict(theta11_start=theta11, theta21_start=theta21, omega11_start=omega11,
                      omega21_start=omega21, theta12_start=guess12, theta22_start=guess22)
        for name, value in values.items():
            if not math.isfinite(value):
                raise ModelError(f"start value {name} = {value} is not finite")
        p = self.params
        # the assembly nearest the guesses (both closed-form assemblies, wrapped distance),
        # then Newton on the closure from it: round-off residual, and never the far
        # assembly that plain Newton from a poor guess can land on
        candidates = []
        for mode in ("up", "down"):
            try:
                candidates.append(passive_angles(p, theta11, theta21, mode))
            except UnreachablePose:
                continue
        if not candidates:
            passive_angles(p, theta11, theta21, "up")  # raises, naming the distances
        near12, near22 = min(
            candidates,
            key=lambda c: abs(math.remainder(c[0] - guess12, 2 * math.pi))
            + abs(math.remainder(c[1] - guess22, 2 * math.pi)),
        )
        th12, th22, iterations = solve_passive_newton(
            p, theta11, theta21, wrap_near(near12, guess12), wrap_near(near22, guess22))
        th12, th22 = wrap_near(th12, guess12), wrap_near(th22, guess22)
        q = (theta11, theta21, th12, th22)
        self._check_singularity(q, start_time)
        sc = tuple(f(a) for a in (theta11, th12, theta21, th22) for f in (math.cos, math.sin))
        # Phi_q q' = 0 through the generated S (the rates do not depend on the torque)
        (w12, w22), *_ = self._plant_outputs((omega11, omega21), self._values, sc, (0.0, 0.0))
        self._mode_up = math.sin(th22 - th12) > 0.0
        self._y = (float(theta11), float(theta21), float(omega11), float(omega21))
        self._passive = (th12, th22)
        self.time = float(start_time)
        self._outputs = None
        self._terms_at_state = None
        return InitialisationReport(
            mode="up" if self._mode_up else "down", theta12=th12, theta22=th22,
            moved12=abs(th12 - guess12), moved22=abs(th22 - guess22),
            omega12=w12, omega22=w22, newton_iterations=iterations,
        )

    @property
    def mode(self) -> str:
        return "up" if self._mode_up else "down"

    # ---------------------------------------------------------------- dynamics
    def _check_singularity(self, q, time: float) -> None:
        measure = abs(math.sin(q[2] - q[3]))
        if measure < self.singularity_threshold:
            p = self.params
            a1x, a1y, a2x, a2y = elbows(p, q[0], q[1])
            a_gap = math.hypot(a2x - a1x, a2y - a1y)
            what = (
                "the branch point (both chains fold onto each other: elbows "
                f"{a_gap:.3g} m apart)" if a_gap < 0.05 * min(p.l11, p.l21)
                else "a parallel singularity (distal links aligned)"
            )
            raise SingularConfiguration(
                f"at t = {time:.6g} s the mechanism reached {what}: |sin(theta12 - theta22)| = "
                f"{measure:.3g} < singularity_threshold = {self.singularity_threshold:g}; "
                "passive rates are not determined there. Reduce the torques or change the "
                "trajectory so that it stays clear of it"
            )

    def _table(self, th11: float, th21: float, time: float) -> tuple[float, ...]:
        """sc = (c11, s11, c12, s12, c21, s21, c22, s22) of the absolute angles, the passive
        ones from the closed form in the fixed assembly mode; refuses a singular posture."""
        s11, c11, s21, c21 = math.sin(th11), math.cos(th11), math.sin(th21), math.cos(th21)
        c12, s12, c22, s22 = passive_directions(self.params, s11, c11, s21, c21,
                                                self._mode_up)
        if abs(s12 * c22 - c12 * s22) < self.singularity_threshold:  # |sin(th12 - th22)|
            self._check_singularity(
                (th11, th21, math.atan2(s12, c12), math.atan2(s22, c22)), time)
        return c11, s11, c12, s12, c21, s21, c22, s22

    def _terms(self, th11: float, th21: float, w11: float, w21: float, time: float):
        """(M~11, M~12, M~22, h1, h2) at an active state (generated_torque's derivation).

        The one path by which the integrator and the outputs evaluate the dynamics, so that
        reusing the outputs' evaluation as the next step's first stage changes no bit.
        """
        (m11, _, m12, m22), (h1, h2) = self._torque_terms(
            (w11, w21), self._values, self._table(th11, th21, time))
        return m11, m12, m22, h1, h2

    def _rhs(self, th11: float, th21: float, w11: float, w21: float,
             tau1: float, tau2: float, time: float) -> tuple[float, float, float, float]:
        """(th11', th21', w11', w21') of the coordinate-partitioned ODE."""
        m11, m12, m22, v1, v2 = self._terms(th11, th21, w11, w21, time)
        r1, r2 = tau1 - v1, tau2 - v2
        det = m11 * m22 - m12 * m12
        return w11, w21, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def _merson_step(self, y, h: float, tau1: float, tau2: float, t: float, terms0=None):
        """One Kutta-Merson 4(3) step: (y_new, error estimate).

        The state is (th11, th21, w11, w21) and the angles' derivatives are the rates, so
        those components are written out instead of looping over four entries. `terms0`,
        when given, are the terms M~, h at y (from the outputs): the first stage then costs
        a 2x2 solve instead of an evaluation of the dynamics.
        """
        f = self._rhs
        a0, b0, c0, d0 = y
        if terms0 is None:
            _, _, k1c, k1d = f(a0, b0, c0, d0, tau1, tau2, t)
        else:
            m11, m12, m22, v1, v2 = terms0
            r1, r2 = tau1 - v1, tau2 - v2
            det = m11 * m22 - m12 * m12
            k1c, k1d = (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det
        k1a, k1b = c0, d0
        r = h / 3.0
        k2a, k2b = c0 + r * k1c, d0 + r * k1d
        _, _, k2c, k2d = f(a0 + r * k1a, b0 + r * k1b, k2a, k2b, tau1, tau2, t + r)
        r = h / 6.0
        k3a, k3b = c0 + r * (k1c + k2c), d0 + r * (k1d + k2d)
        _, _, k3c, k3d = f(a0 + r * (k1a + k2a), b0 + r * (k1b + k2b), k3a, k3b,
                           tau1, tau2, t + h / 3.0)
        r = h / 8.0
        k4a, k4b = c0 + r * (k1c + 3.0 * k3c), d0 + r * (k1d + 3.0 * k3d)
        _, _, k4c, k4d = f(a0 + r * (k1a + 3.0 * k3a), b0 + r * (k1b + 3.0 * k3b), k4a, k4b,
                           tau1, tau2, t + 0.5 * h)
        k5a = c0 + h * (0.5 * k1c - 1.5 * k3c + 2.0 * k4c)
        k5b = d0 + h * (0.5 * k1d - 1.5 * k3d + 2.0 * k4d)
        _, _, k5c, k5d = f(a0 + h * (0.5 * k1a - 1.5 * k3a + 2.0 * k4a),
                           b0 + h * (0.5 * k1b - 1.5 * k3b + 2.0 * k4b), k5a, k5b,
                           tau1, tau2, t + h)
        r = h / 6.0
        y_new = (a0 + r * (k1a + 4.0 * k4a + k5a), b0 + r * (k1b + 4.0 * k4b + k5b),
                 c0 + r * (k1c + 4.0 * k4c + k5c), d0 + r * (k1d + 4.0 * k4d + k5d))
        r = h / 30.0
        err = max(  # Merson's estimate, relative to 1 + |y|
            abs(r * (2.0 * k1a - 9.0 * k3a + 8.0 * k4a - k5a)) / (1.0 + abs(a0)),
            abs(r * (2.0 * k1b - 9.0 * k3b + 8.0 * k4b - k5b)) / (1.0 + abs(b0)),
            abs(r * (2.0 * k1c - 9.0 * k3c + 8.0 * k4c - k5c)) / (1.0 + abs(c0)),
            abs(r * (2.0 * k1d - 9.0 * k3d + 8.0 * k4d - k5d)) / (1.0 + abs(d0)),
        )
        return y_new, err

    def step(self, tau1: float, tau2: float, step_size: float) -> None:
        """Advance by step_size [s] with the torques held constant (zero-order hold).

        On failure the state is left at the start of the step and the error is raised.
        """
        for name, value in (("tau1", tau1), ("tau2", tau2)):
            if not math.isfinite(value):
                raise ModelError(
                    f"input {name} = {value} N.m is not finite at t = {self.time:.6g} s; "
                    "check the controller's output"
                )
        if not (step_size > 0.0 and math.isfinite(step_size)):
            raise ModelError(f"communication step {step_size} s must be positive and finite")
        resolution = TIME_RESOLUTION * max(1.0, abs(self.time))
        if step_size < resolution:
            raise ModelError(
                f"communication step {step_size:.3g} s at t = {self.time:.9g} s is below the "
                f"integrator's time resolution there ({resolution:.3g} s = "
                f"{TIME_RESOLUTION:g} x max(1 s, |t|)); take a communication step of at least "
                f"{resolution:.3g} s")
        t, y, h = self.time, self._y, self._h
        terms0 = self._terms_at_state  # valid for y until the first internal step is taken
        t_end = t + step_size
        tol = self.tolerance
        steps, stage_error = 0, None
        while t < t_end:
            remaining = t_end - t
            # the step that reaches t_end is clipped (a sliver of round-off is absorbed into
            # it); the carried step size h is only ever changed by the error control
            last = h >= remaining * (1.0 - 1e-9)
            h_try = remaining if last else h
            h_min = TIME_RESOLUTION * max(1.0, abs(t))
            steps += 1
            if steps > MAX_INTERNAL_STEPS or h_try < h_min:
                if stage_error is not None:  # the trial stages kept leaving the assembly
                    raise stage_error
                raise self._refused_step(y, t, tau1, tau2, h_try, steps, step_size)
            try:
                y_new, err = self._merson_step(y, h_try, tau1, tau2, t, terms0)
            except ModelError as exc:
                # a trial stage left the assembly: retry smaller before concluding
                stage_error = exc
                h = 0.25 * h_try
                self.rejected_steps += 1
                continue
            if err <= tol:
                t = t_end if last else t + h_try
                y = y_new
                terms0, stage_error = None, None
                self.internal_steps += 1
                grow = 4.0 if err == 0.0 else min(4.0, 0.9 * (tol / err) ** 0.2)
                proposal = h_try * grow
                if last and h_try < h:  # a clipped step says little about the carried one
                    proposal = min(h, proposal) if grow < 1.0 else h
                h = proposal
            else:
                h = h_try * max(0.2, 0.9 * (tol / err) ** 0.2)
                self.rejected_steps += 1
        q = self._full_angles(y)
        self._check_singularity(q, t)
        self._y, self._h, self.time = y, h, t_end
        self._held_tau = (tau1, tau2)
        self._passive = (q[2], q[3])
        self._outputs = None
        self._terms_at_state = None

    def _refused_step(self, y, t: float, tau1: float, tau2: float, h_try: float,
                      steps: int, step_size: float) -> ModelError:
        """Why the error control gave up, said as it is: a torque or an acceleration beyond
        any physical range, a singularity (only near one), a communication step too long
        for the internal step count, or dynamics too fast for the tolerance."""
        q = self._full_angles(y)
        measure = abs(math.sin(q[2] - q[3]))
        tol = self.tolerance
        grind = (f"the integrator needed internal steps below {h_try:.3g} s ({steps} in this "
                 f"communication step) to meet tolerance {tol:g}")
        try:
            acc = self._rhs(*y, tau1, tau2, t)[2:]
            peak = max(abs(a) for a in acc) if all(math.isfinite(a) for a in acc) else math.inf
        except ModelError:  # the assembly is lost at the state itself: a singularity
            peak = math.nan
        torque = max(abs(tau1), abs(tau2))
        if torque > MAX_PHYSICAL_TORQUE:
            return ModelError(
                f"at t = {t:.9g} s the input torque (tau1 = {tau1:.3g} N.m, tau2 = "
                f"{tau2:.3g} N.m) is beyond any physical range (above "
                f"{MAX_PHYSICAL_TORQUE:g} N.m): {grind}. Check the torques sent to the plant "
                "(the controller's gains, its tau_max)")
        if measure < NEAR_SINGULARITY or math.isnan(peak):
            near = (f"below {NEAR_SINGULARITY:g}" if measure < NEAR_SINGULARITY
                    else "and the assembly is lost at this state")
            return SingularConfiguration(
                f"at t = {t:.9g} s {grind}: the motion is at a singularity of the dynamics "
                f"(|sin(theta12 - theta22)| = {measure:.3g}, {near}); "
                "reduce the torques or change the trajectory so that it stays clear of it")
        if peak > MAX_PHYSICAL_ACCELERATION:
            size = f"{peak:.3g} rad/s^2" if math.isfinite(peak) else "non-finite values"
            return ModelError(
                f"at t = {t:.9g} s the torques tau1 = {tau1:.3g} N.m, tau2 = {tau2:.3g} N.m "
                f"give joint accelerations of {size}, beyond any physical range "
                f"(above {MAX_PHYSICAL_ACCELERATION:g} rad/s^2): {grind}. Check the torques "
                "and the plant's masses and inertias")
        if steps > MAX_INTERNAL_STEPS:
            return ModelError(
                f"at t = {t:.9g} s the communication step of {step_size:.3g} s needs more than "
                f"{MAX_INTERNAL_STEPS} internal steps (of about {h_try:.3g} s) to meet "
                f"tolerance {tol:g}; take a shorter communication step")
        return ModelError(
            f"at t = {t:.9g} s {grind}, clear of any singularity (|sin(theta12 - theta22)| = "
            f"{measure:.3g}) with joint accelerations of {peak:.3g} rad/s^2: the motion "
            "changes faster than the tolerance can follow; loosen tolerance or check the "
            "inputs")

    def _full_angles(self, y) -> tuple[float, float, float, float]:
        th12, th22 = passive_angles(self.params, y[0], y[1], self.mode)
        return y[0], y[1], wrap_near(th12, self._passive[0]), wrap_near(th22, self._passive[1])

    # ---------------------------------------------------------------- outputs
    @property
    def state(self) -> tuple[float, float, float, float]:
        """(theta11, theta21, omega11, omega21)."""
        return self._y

    def outputs(self) -> dict[str, float]:
        """Every plant output at the current communication point (cached until the next step).

        lambda is the constraint force with the torque held over the step that ended here
        (the left limit), so that no output depends on the current input.
        """
        if self._outputs is None:
            th11, th21, w11, w21 = self._y
            sc = self._table(th11, th21, self.time)
            w = (w11, w21)
            (m11, _, m12, m22), (h1, h2) = self._torque_terms(w, self._values, sc)
            self._terms_at_state = (m11, m12, m22, h1, h2)
            (w12, w22), lam, (energy,), (ex, ey), phi, vphi = self._plant_outputs(
                w, self._values, sc, self._held_tau)
            th12 = wrap_near(math.atan2(sc[3], sc[2]), self._passive[0])
            th22 = wrap_near(math.atan2(sc[7], sc[6]), self._passive[1])
            self._outputs = dict(zip(OUTPUT_NAMES, (
                th11, th21, th12, th22, w11, w21, w12, w22, ex, ey, phi[0], phi[1],
                vphi[0], vphi[1], lam[0], lam[1], energy,
                # |det Phi_p| with unit columns (the native plant's measure)
                abs(math.sin(th12 - th22)),
            ), strict=True))
        return self._outputs
