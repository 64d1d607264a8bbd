"""Consistent start and the coordinate-partitioned integrator, generic over the robot.

As fmu_src/model/simulation.py does for the five-bar (docs/method.md section 2): the actuated
coordinates and rates (q_a, q_a') are the ODE state; at every evaluation the passive
coordinates come from Phi(q) = 0 by Newton (from the passive solution at the start of the
internal step, so that the assembly mode fixed at initialisation is followed by continuity),
their rates from Phi_q q' = 0, and q_a'' from the reduced model (eq. 7). The closure holds to
round-off at every point by construction. The assembly mode is labelled by the sign of
det Phi_p, which can only change through a parallel singularity: a Newton solve that lands on
another mode is caught. Kutta-Merson 4(3) with adaptive internal steps, the same scheme and
step control as the five-bar's plant.

The model is shared and immutable; a PlanarDAE is one instance's data (state, workspace).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import smalllinalg
from .dynamics import potential_energy_from_frames
from .errors import AssemblyError, RobotError, SingularConfiguration
from .interface import plant_output_names
from .kinematics import closure_from_frames, closure_jacobian, point_position
from .model import RobotModel
from .reduction import (
    ReducedState,
    equilibrated_smallest_singular_value,
    newton_closure,
    parallel_singularity_measure,
    passive_rates,
    reduce_state,
    serial_singularity_measure,
    split,
)

MAX_INTERNAL_STEPS = 100_000
TIME_RESOLUTION = 1e-12


@dataclass(frozen=True)
class Start:
    """A consistent initial state and what the polish did to the guesses."""

    q: tuple[float, ...]
    qd: tuple[float, ...]
    moved: tuple[float, ...]  # |q_p - guess| per passive coordinate
    iterations: int
    assembly_sign: float  # sign of det Phi_p: labels the assembly mode
    singularity: float  # parallel measure at the start


def consistent_start(model: RobotModel, qpos=None, qvel=None) -> Start:
    """The keyframe (or the given qpos/qvel) made consistent: actuated coordinates and rates
    kept, passive coordinates polished onto Phi = 0 by Newton from the given ones, passive
    rates from Phi_q q' = 0. AssemblyError when it cannot be assembled."""
    qpos = model.qpos0 if qpos is None else tuple(qpos)
    qvel = model.qvel0 if qvel is None else tuple(qvel)
    q_a, guess = split(model, qpos)
    qd_a, _ = split(model, qvel)
    q, _, it = newton_closure(model, q_a, guess)
    measure = parallel_singularity_measure(model, q)
    singular = SingularConfiguration(f"robot {model.name}: the start is at a parallel "
                                     "singularity (Phi_p singular)")
    if measure == 0.0:
        raise singular
    qd = list(q)
    for k, v in zip(model.actuated, qd_a, strict=True):
        qd[k] = v
    try:  # the measure is a rounded sigma_min: an exactly singular Phi_p may pass it
        rates = passive_rates(model, q, qd_a)
    except np.linalg.LinAlgError:
        raise singular from None
    for k, v in zip(model.passive, rates, strict=True):
        qd[k] = float(v)
    phi_p = np.array(closure_jacobian(model, q), dtype=float).reshape(model.nc, model.nq)
    phi_p = phi_p[:, list(model.passive)]
    return Start(
        q=tuple(q), qd=tuple(qd),
        moved=tuple(abs(q[k] - g) for k, g in zip(model.passive, guess, strict=True)),
        iterations=it, assembly_sign=float(np.sign(np.linalg.det(phi_p))),
        singularity=measure)


class PlanarDAE:
    """One simulated instance of a robot model: its state and its integrator."""

    def __init__(self, model: RobotModel, tolerance: float = 1e-10,
                 singularity_threshold: float = 1e-3, refuse_serial: bool = False) -> None:
        """`refuse_serial`: also refuse a communication point whose serial measure is below
        the threshold (the plant FMU's contract). The dynamics stay well defined there (only
        the end effector's map from the actuated joints loses rank), so a plain simulation
        may pass through one: a hanging robot swinging freely stretches its legs."""
        if not (tolerance > 0.0 and math.isfinite(tolerance)):
            raise RobotError(f"integrator tolerance = {tolerance} must be a positive number")
        if not (0.0 < singularity_threshold < 1.0):
            raise RobotError(f"singularity_threshold = {singularity_threshold} must lie in "
                             "(0, 1)")
        self.model = model
        self.tolerance = tolerance
        self.singularity_threshold = singularity_threshold
        self.refuse_serial = refuse_serial
        self.na = len(model.actuated)
        self.time = 0.0
        self._y = np.zeros(2 * self.na)
        self._passive: list[float] = []
        self._sign = 1.0
        self._h = 1e-3
        self._held = np.zeros(self.na)
        self._output_names = plant_output_names(model)
        self._at: dict[str, float] = {}  # the outputs at the current communication point
        self._gear = [a.gear for a in model.actuators]
        self.internal_steps = 0
        self.rejected_steps = 0

    def initialise(self, qpos=None, qvel=None, start_time: float = 0.0) -> Start:
        """Start from the keyframe (or the given full qpos/qvel), made consistent; refused
        (SingularConfiguration) below the singularity threshold, as a step would be."""
        start = consistent_start(self.model, qpos, qvel)
        q_a, q_p = split(self.model, start.q)
        qd_a, _ = split(self.model, start.qd)
        y = np.array(q_a + qd_a, dtype=float)
        self._sign = start.assembly_sign
        self._held = np.zeros(self.na)
        at = self._communication_point(y, q_p, float(start_time))
        self._y, self._passive, self.time, self._at = y, q_p, float(start_time), at
        return start

    # ------------------------------------------------------------------ dynamics
    def _evaluate(self, y, guess) -> tuple[ReducedState, list[float], list]:
        """(reduced state, passive solution, positions pass) at the actuated state y."""
        na = self.na
        q, fr, _ = newton_closure(self.model, y[:na], guess)
        red = reduce_state(self.model, fr, q, [float(v) for v in y[na:]])
        if red.det * self._sign <= 0.0:
            raise AssemblyError(
                f"robot {self.model.name}: the closure solve left the assembly mode fixed at "
                "the start (det Phi_p changed sign): the motion crossed or jumped past a "
                "parallel singularity")
        return red, [q[k] for k in self.model.passive], fr

    def _check(self, red: ReducedState, time: float) -> None:
        """Refuse a state whose parallel measure is below the threshold. |det| of the
        column-equilibrated Phi_p bounds the measure from below (sigma_min >= |det| /
        sqrt(m)^(m-1) for unit columns), so the SVD is only computed when that bound fails."""
        phi_p, det = red.phi_p, red.det
        m = len(phi_p)
        norms = 1.0
        for j in range(m):
            norms *= math.sqrt(sum(row[j] * row[j] for row in phi_p))
        if norms > 0.0 and abs(det) / norms >= self.singularity_threshold * m ** (0.5 * (m - 1)):
            return
        measure = equilibrated_smallest_singular_value(phi_p)
        if measure < self.singularity_threshold:
            raise SingularConfiguration(
                f"at t = {time:.6g} s robot {self.model.name} reached a parallel singularity "
                f"(Phi_p singular): measure {measure:.3g} < singularity_threshold = "
                f"{self.singularity_threshold:g}; the passive rates are not determined there. "
                "Reduce the inputs or change the trajectory so that it stays clear of it")

    def _communication_point(self, y, guess, time: float) -> dict[str, float]:
        """The outputs at a communication point (computed once, from the evaluation that
        checks it), after refusing a parallel singularity there, and a serial one when asked
        (refuse_serial: it leaves the dynamics well defined, so it is checked at the
        communication points only, not at every stage)."""
        red, _, fr = self._evaluate(y, guess)
        self._check(red, time)
        out = plant_outputs(self.model, fr, red, self._held, self._output_names)
        serial = out["singularity_serial"]
        if self.refuse_serial and serial < self.singularity_threshold:
            raise SingularConfiguration(
                f"at t = {time:.6g} s robot {self.model.name} reached a serial singularity "
                f"(a leg stretched or folded: the actuated Jacobian of the end effector loses "
                f"rank): measure {serial:.3g} < singularity_threshold = "
                f"{self.singularity_threshold:g}. Reduce the inputs or change the trajectory "
                "so that it stays clear of it")
        return out

    def _rhs(self, y: np.ndarray, u, guess, time: float) -> tuple[np.ndarray, ReducedState]:
        """(q_a', q_a'') at y and the reduced state they came from."""
        red, _, _ = self._evaluate(y, guess)
        self._check(red, time)
        rhs = [[w * g - a - b - c] for w, g, a, b, c in zip(u, self._gear, red.vt, red.gt,
                                                             red.ft, strict=True)]
        acc, det = smalllinalg.solve(red.mt, rhs)
        if det == 0.0:
            raise SingularConfiguration(f"robot {self.model.name}: the reduced mass matrix is "
                                        "singular (a body without inertia?)")
        out = np.empty(2 * self.na)
        out[: self.na] = y[self.na:]
        out[self.na:] = [row[0] for row in acc]
        return out, red

    def _merson_step(self, y, h, u, t, guess):
        """One Kutta-Merson 4(3) step: (y_new, error estimate relative to 1 + |y|, the
        passive coordinates predicted at t + h).

        Each later stage's Newton starts from the passive coordinates carried along by the
        same stage formula as the actuated ones, from the stages' own passive rates: a guess
        off by the stage's local error (O(h^2) at the second stage, O(h^3) from the third,
        O(h^5) at t + h) instead of O(h^2) along the start's rates alone, so fewer
        iterations to the same solution (robot_plant.c's merson_step the same)."""
        f = self._rhs
        passive = self.model.passive
        g0 = guess

        def rates(red):
            return [red.qd[k] for k in passive]

        k1, red = f(y, u, g0, t)
        r1 = rates(red)
        g = [p + (h / 3.0) * a for p, a in zip(g0, r1, strict=True)]
        k2, red = f(y + (h / 3.0) * k1, u, g, t + h / 3.0)
        r2 = rates(red)
        g = [p + (h / 6.0) * (a + b) for p, a, b in zip(g0, r1, r2, strict=True)]
        k3, red = f(y + (h / 6.0) * (k1 + k2), u, g, t + h / 3.0)
        r3 = rates(red)
        g = [p + (h / 8.0) * (a + 3.0 * c) for p, a, c in zip(g0, r1, r3, strict=True)]
        k4, red = f(y + (h / 8.0) * (k1 + 3.0 * k3), u, g, t + 0.5 * h)
        r4 = rates(red)
        g = [p + h * (0.5 * a - 1.5 * c + 2.0 * e)
             for p, a, c, e in zip(g0, r1, r3, r4, strict=True)]
        k5, red = f(y + h * (0.5 * k1 - 1.5 * k3 + 2.0 * k4), u, g, t + h)
        r5 = rates(red)
        whole = [p + (h / 6.0) * (a + 4.0 * e + b)
                 for p, a, e, b in zip(g0, r1, r4, r5, strict=True)]
        y_new = y + (h / 6.0) * (k1 + 4.0 * k4 + k5)
        err = float(np.max(np.abs((h / 30.0) * (2.0 * k1 - 9.0 * k3 + 8.0 * k4 - k5))
                           / (1.0 + np.abs(y))))
        return y_new, err, whole

    def step(self, u, step_size: float) -> None:
        """Advance by step_size [s] with the actuator inputs u held (zero-order hold).

        On failure the state is left at the start of the step and the error is raised."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.na,) or not np.all(np.isfinite(u)):
            raise RobotError(f"inputs {list(u)} must be {self.na} finite numbers (one per "
                             f"actuator: {', '.join(a.name for a in self.model.actuators)})")
        if not (step_size > 0.0 and math.isfinite(step_size)):
            raise RobotError(f"communication step {step_size} s must be positive and finite")
        u_list = [float(v) for v in u]
        t, y, h, guess = self.time, self._y, self._h, self._passive
        t_end = t + step_size
        tol = self.tolerance
        steps, stage_error = 0, None
        while t < t_end:
            remaining = t_end - t
            last = h >= remaining * (1.0 - 1e-9)
            h_try = remaining if last else h
            steps += 1
            if steps > MAX_INTERNAL_STEPS or h_try < TIME_RESOLUTION * max(1.0, abs(t)):
                if stage_error is not None:
                    raise stage_error
                raise RobotError(
                    f"at t = {t:.9g} s the integrator needed internal steps below "
                    f"{h_try:.3g} s ({steps} in this communication step) to meet tolerance "
                    f"{tol:g}; check the inputs or take a shorter communication step")
            try:
                y_new, err, predicted = self._merson_step(y, h_try, u_list, t, guess)
            except RobotError as exc:  # a trial stage left the assembly: retry smaller
                stage_error = exc
                h = 0.25 * h_try
                self.rejected_steps += 1
                continue
            if err <= tol:
                t = t_end if last else t + h_try
                y = y_new
                q_new = newton_closure(self.model, y[: self.na], predicted)[0]
                guess = [q_new[k] for k in self.model.passive]
                stage_error = None
                self.internal_steps += 1
                grow = 4.0 if err == 0.0 else min(4.0, 0.9 * (tol / err) ** 0.2)
                proposal = h_try * grow
                if last and h_try < h:
                    proposal = min(h, proposal) if grow < 1.0 else h
                h = proposal
            else:
                h = h_try * max(0.2, 0.9 * (tol / err) ** 0.2)
                self.rejected_steps += 1
        held, self._held = self._held, u
        try:
            at = self._communication_point(y, guess, t_end)
        except RobotError:
            self._held = held
            raise
        self._y, self._h, self.time, self._passive, self._at = y, h, t_end, guess, at

    # ------------------------------------------------------------------ state and outputs
    @property
    def q(self) -> np.ndarray:
        """Full joint coordinates (file order)."""
        q = np.zeros(self.model.nq)
        q[list(self.model.actuated)] = self._y[: self.na]
        q[list(self.model.passive)] = self._passive
        return q

    @property
    def qd(self) -> np.ndarray:
        """Full joint rates (passive ones from Phi_q q' = 0)."""
        names = self.model.joint_names
        return np.array([self._at[f"{n}_rate"] for n in names])

    def outputs(self) -> dict[str, float]:
        """The plant FMU's outputs at the current communication point, by name in value
        reference order (fmu_src/robot/interface.py): every joint's coordinate and
        `<joint>_rate`, the end effector (x_E, y_E, phi_E for >= 3 DOF), the closure and
        velocity residuals, the constraint forces (with the input held over the last step),
        kinetic and potential energy, the two singularity measures. Computed once per
        communication point (by initialise and step); this returns that dictionary, the same
        object until the next step (read it, do not change it)."""
        return self._at


def plant_outputs(model: RobotModel, fr, red: ReducedState, u, names) -> dict[str, float]:
    """The outputs (names: interface order) from one reduced state: no second dynamics pass.

    The constraint forces come from the reduced solution instead of a KKT solve: with
    q_a'' = M~^-1 (gear u - V~ - G~ - F~ q_a') and q'' = S q_a'' + c, the passive rows of
    M q'' + V + G + F q' - B u = Phi_q^T lambda (B has no passive rows) give
    lambda = Phi_p^-T (M q'' + V + G + F q')_p."""
    pas = model.passive
    q, qd = red.q, red.qd
    values = list(map(float, q)) + list(map(float, qd))
    site = model.sites[model.end_effector]
    values += list(point_position(fr, site.body, site.pos))
    if model.dof >= 3:
        values.append(float(fr[0][site.body][2]) if site.body >= 0 else 0.0)
    values += closure_from_frames(model, fr)
    values += [sum(a * b for a, b in zip(row, qd, strict=True)) for row in red.jac]
    gear = [a.gear for a in model.actuators]
    rhs = [[float(w) * g - a - b - c] for w, g, a, b, c in zip(u, gear, red.vt, red.gt,
                                                                red.ft, strict=True)]
    sol, det = smalllinalg.solve(red.mt, rhs)
    if det == 0.0:
        raise SingularConfiguration(f"robot {model.name}: the reduced mass matrix is singular")
    acc = [row[0] for row in sol]
    qdd = [ci + sum(a * b for a, b in zip(si, acc, strict=True))
           for ci, si in zip(red.c, red.s, strict=True)]
    mass = red.mass
    r_p = [sum(a * b for a, b in zip(mass[k], qdd, strict=True)) + red.bias[k]
           + model.joints[k].damping * qd[k] for k in pas]
    inv = red.phi_p_inv
    values += [sum(inv[r][i] * r_p[r] for r in range(len(pas))) for i in range(len(pas))]
    values.append(0.5 * sum(w * sum(a * b for a, b in zip(row, qd, strict=True))
                            for w, row in zip(qd, mass, strict=True)))
    values.append(potential_energy_from_frames(model, fr))
    values.append(equilibrated_smallest_singular_value(red.phi_p))
    values.append(serial_singularity_measure(model, q, fr, red.jac))
    return dict(zip(names, values, strict=True))
