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
    NEWTON_TOLERANCE,
    ReducedState,
    equilibrated_smallest_singular_value,
    newton_closure,
    newton_closure_kernel,
    parallel_singularity_measure,
    passive_rates,
    reduce_state,
    serial_singularity_measure,
    split,
    unit_column_measures,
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
                 singularity_threshold: float = 1e-3, refuse_serial: bool = False,
                 kernel=None) -> None:
        """`refuse_serial`: also refuse a communication point whose serial measure is below
        the threshold (the plant FMU's contract). The dynamics stay well defined there (only
        the end effector's map from the actuated joints loses rank), so a plain simulation
        may pass through one: a hanging robot swinging freely stretches its legs.
        `kernel`: the generated Python of the model (fmu_src/robot/kernel.Kernel bound to
        this model), evaluated instead of the scalar core (the reference) when given."""
        if not (tolerance > 0.0 and math.isfinite(tolerance)):
            raise RobotError(f"integrator tolerance = {tolerance} must be a positive number")
        if not (0.0 < singularity_threshold < 1.0):
            raise RobotError(f"singularity_threshold = {singularity_threshold} must lie in "
                             "(0, 1)")
        if kernel is not None and kernel.model is not model:
            raise RobotError("the kernel is bound to another model than the DAE's")
        self.model = model
        self.kernel = kernel
        if kernel is not None:  # the generated functions themselves (no wrapper per call)
            self._stage, self._point = kernel.functions("stage", "point")
        self._act, self._pas, self._nq = model.actuated, model.passive, model.nq
        self._parallel_bound = singularity_threshold * model.nc ** (0.5 * (model.nc - 1))
        self._newton_limit = NEWTON_TOLERANCE * model.length_scale
        # per evaluation slot (0: the communication point, 1-5: the stages): was the last
        # guess there on the closure already (_solve_at's route)
        self._guess_on_closure = [True] * 6
        self.tolerance = tolerance
        self.singularity_threshold = singularity_threshold
        self.refuse_serial = refuse_serial
        self.na = len(model.actuated)
        self.time = 0.0
        self._y: list[float] = [0.0] * (2 * self.na)
        self._passive: list[float] = []
        self._sign = 1.0
        self._h = 1e-3
        self._held: list[float] = [0.0] * self.na
        self._output_names = plant_output_names(model)
        self._at: dict[str, float] = {}  # the outputs at the current communication point
        self._red_at = None  # the evaluation there: the next step's first stage
        self._gear = [a.gear for a in model.actuators]
        self.internal_steps = 0
        self.rejected_steps = 0

    def initialise(self, qpos=None, qvel=None, start_time: float = 0.0) -> Start:
        """Start from the keyframe (or the given full qpos/qvel), made consistent; refused
        (SingularConfiguration) below the singularity threshold, as a step would be."""
        start = consistent_start(self.model, qpos, qvel)
        q_a, q_p = split(self.model, start.q)
        qd_a, _ = split(self.model, start.qd)
        y = [float(v) for v in q_a + qd_a]
        self._sign = start.assembly_sign
        self._held = [0.0] * self.na
        at, red, q_p = self._communication_point(y, q_p, float(start_time))
        self._y, self._passive, self.time, self._at = y, q_p, float(start_time), at
        self._red_at = red
        return start

    # ------------------------------------------------------------------ dynamics
    def _evaluate(self, y, guess) -> tuple:
        """(reduced state, passive solution, positions pass) at the actuated state y (the
        scalar core's; the kernel's path is _solve_at)."""
        na = self.na
        q, fr, _ = newton_closure(self.model, y[:na], guess)
        red = reduce_state(self.model, fr, q, [float(v) for v in y[na:]])
        self._check_mode(red.det)
        return red, [q[k] for k in self.model.passive], fr

    def _check_mode(self, det: float) -> None:
        if det * self._sign <= 0.0:
            raise AssemblyError(
                f"robot {self.model.name}: the closure solve left the assembly mode fixed at "
                "the start (det Phi_p changed sign): the motion crossed or jumped past a "
                "parallel singularity")

    def _check(self, red, time: float) -> None:
        """Refuse a state whose parallel measure is below the threshold (_check_parallel)."""
        phi_p = red.phi_p
        norms = 1.0
        for j in range(len(phi_p)):
            norms *= math.sqrt(sum(row[j] * row[j] for row in phi_p))
        self._check_parallel(red.det, norms, lambda: phi_p, time)

    def _check_parallel(self, det: float, norms: float, phi_p, time: float) -> None:
        """Refuse a state whose parallel measure is below the threshold. |det| of the
        column-equilibrated Phi_p (|det Phi_p| / the product of its column norms) bounds
        the measure from below (sigma_min >= |det| / sqrt(m)^(m-1) for unit columns), so the
        SVD (of phi_p(), Phi_p's rows) is only computed when that bound fails."""
        m = self.model.nc
        if norms > 0.0 and abs(det) / norms >= self.singularity_threshold * m ** (0.5 * (m - 1)):
            return
        measure = equilibrated_smallest_singular_value(phi_p())
        if measure < self.singularity_threshold:
            raise SingularConfiguration(
                f"at t = {time:.6g} s robot {self.model.name} reached a parallel singularity "
                f"(Phi_p singular): measure {measure:.3g} < singularity_threshold = "
                f"{self.singularity_threshold:g}; the passive rates are not determined there. "
                "Reduce the inputs or change the trajectory so that it stays clear of it")

    def _communication_point(self, y, guess, time: float) -> tuple[dict[str, float], object,
                                                                    list[float]]:
        """The outputs at a communication point (computed once, from the evaluation that
        checks it), that evaluation (the scalar core's) and the passive solution, after
        refusing a parallel singularity there, and a
        serial one when asked (refuse_serial: it leaves the dynamics well defined, so it is
        checked at the communication points only, not at every stage)."""
        if self.kernel is not None:
            (out, guess), red = self._kernel_point(y, guess, time), None
        else:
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
        return out, red, guess

    def _rhs(self, y, u, guess, time: float, red=None, slot: int = 1
             ) -> tuple[list, list, list]:
        """(q_a', q_a'') at y, the full q' and q there (`red`: the reduced state already
        evaluated and checked at y from the same guess, the scalar core's; `slot`: which
        stage, 1 to 5, for the kernel's choice of route in _solve_at)."""
        if self.kernel is not None:
            return self._kernel_rhs(y, u, guess, time, None, slot)
        if red is None:
            red, _, _ = self._evaluate(y, guess)
            self._check(red, time)
        rhs = [w * g - a - b - c for w, g, a, b, c in zip(u, self._gear, red.vt, red.gt,
                                                           red.ft, strict=True)]
        acc, det = smalllinalg.solve_vector(red.mt, rhs)
        if det == 0.0:
            raise SingularConfiguration(f"robot {self.model.name}: the reduced mass matrix is "
                                        "singular (a body without inertia?)")
        return y[self.na:] + acc, red.qd, red.q

    # ------------------------------------------------------------------ the generated path
    def _kernel_phi_p(self, q):
        """Phi_p's rows at q, evaluated only when called (the rare SVD of _check_parallel)."""
        def rows():
            m, flat = self.model.nc, self.kernel.closure(q)[1]
            return [list(flat[i::m]) for i in range(m)]
        return rows

    def _kernel_checks(self, q, det: float, norms: float, time: float) -> None:
        """The assembly label and the parallel check (_check_mode, _check_parallel) with the
        cheap test first: the usual point passes on two comparisons."""
        if det * self._sign > 0.0 and norms > 0.0 and abs(det) / norms >= self._parallel_bound:
            return
        if det == 0.0 or not math.isfinite(det):
            raise SingularConfiguration(
                f"robot {self.model.name}: Phi_p is singular at q = {q} (a parallel "
                "singularity): the passive rates are not determined there")
        self._check_mode(det)
        self._check_parallel(det, norms, self._kernel_phi_p(q), time)

    def _solve_at(self, y, guess, evaluate, u, slot: int) -> tuple[list[float], tuple]:
        """(q on the closure from the passive guess, evaluate(q, q_a', u, p)), `evaluate`
        the generated stage or point function (Phi and Phi_p its first outputs).

        Two routes to the same q: Newton (newton_closure_kernel) and then `evaluate`; or
        `evaluate` at the guess, kept when Newton would stop there without an iteration
        (max|Phi| within its tolerance), else Newton continued from that evaluation and
        `evaluate` again at its solution. The second saves the closure evaluation where the
        guess is on the closure already (the stage formula's guesses are off by the stage's
        local error: at 1 ms the later stages and the communication point are) and wastes
        an evaluation elsewhere (the second stage, off by O(h^2)), so each stage (`slot`)
        takes the route that its last solve would have wanted."""
        na, p = self.na, self.kernel.p
        qd_a = y[na:]
        if not self._guess_on_closure[slot]:
            q, it = newton_closure_kernel(self.model, self.kernel, y[:na], guess)
            self._guess_on_closure[slot] = it == 0
            return q, self._evaluated(evaluate, q, qd_a, u)
        q = [0.0] * self._nq
        for k, v in zip(self._act, y, strict=False):  # y: q_a then q_a'
            q[k] = v
        for k, v in zip(self._pas, guess, strict=True):
            q[k] = v
        try:
            out = evaluate(q, qd_a, u, p)
        except ZeroDivisionError:  # singular at the guess: Newton first, then again
            out = None
        if out is not None and max(map(abs, out[0])) <= self._newton_limit:
            return q, out
        self._guess_on_closure[slot] = False
        first = None if out is None else (out[0], out[1])
        q, _ = newton_closure_kernel(self.model, self.kernel, y[:na], guess, first=first)
        return q, self._evaluated(evaluate, q, qd_a, u)

    def _evaluated(self, evaluate, q, qd_a, u) -> tuple:
        try:
            return evaluate(q, qd_a, u, self.kernel.p)
        except ZeroDivisionError:
            raise SingularConfiguration(
                f"robot {self.model.name}: Phi_p is singular at q = {q} (a parallel "
                "singularity): the passive rates are not determined there") from None

    def _kernel_rhs(self, y, u, guess, time: float, red=None, slot: int = 1
                    ) -> tuple[list, tuple, list]:
        """_rhs on the generated stage function: the closure's solution, then q_a'', q',
        det Phi_p and its column norms in one evaluation (_solve_at)."""
        q, (_, _, acc, qd, (det,), (norms,)) = self._solve_at(y, guess, self._stage, u, slot)
        self._kernel_checks(q, det, norms, time)
        if not all(map(math.isfinite, acc)):
            raise SingularConfiguration(f"robot {self.model.name}: the reduced mass matrix is "
                                        "singular (a body without inertia?)")
        return y[self.na:] + list(acc), qd, q

    def _kernel_point(self, y, guess, time: float) -> tuple[dict[str, float], list[float]]:
        """The outputs at a communication point from the generated point function (one
        evaluation, _solve_at) and both singular values, and the passive solution."""
        model = self.model
        q, (phi, pp, qd, pose, phi_qd, lam, (kinetic, potential), (det,), (norms,),
            serial) = self._solve_at(y, guess, self._point, self._held, 0)
        self._kernel_checks(q, det, norms, time)
        m, n = model.nc, model.nq
        values = q + list(qd) + [pose[0], pose[1]]
        if model.dof >= 3:
            values.append(pose[2])
        values += phi
        values += phi_qd
        values += lam
        values += [kinetic, potential]
        # the angle row of the serial matrix in m: scaled by the robot's size
        values += unit_column_measures(
            [(pp, m, 1.0), (serial, len(serial) // n,
                            model.length_scale if model.dof >= 3 else 1.0)])
        return dict(zip(self._output_names, values, strict=True)), [q[k] for k in model.passive]

    def _merson_step(self, y, h, u, t, guess, red0=None):
        """One Kutta-Merson 4(3) step: (y_new, error estimate relative to 1 + |y|, the
        passive coordinates predicted at t + h). `red0`: the evaluation at (y, guess) when
        already made (the communication point's), the first stage's.

        Each later stage's Newton starts from the passive coordinates carried along by the
        same stage formula as the actuated ones, from the stages' own passive rates: a guess
        off by the stage's local error (O(h^2) at the second stage, O(h^3) from the third,
        O(h^5) at t + h) instead of O(h^2) along the start's rates alone, so fewer
        iterations to the same solution (robot_plant.c's merson_step the same). Lists, not
        numpy: on a state of four or six numbers numpy's per-call cost is the step's."""
        f = self._rhs if self.kernel is None else self._kernel_rhs
        passive = self.model.passive
        g0 = guess

        def rates(qd):
            return [qd[k] for k in passive]

        k1, qd, q1 = f(y, u, g0, t, red0, 1)
        g0 = [q1[k] for k in passive]  # the guess polished onto the closure by stage 1
        r1 = rates(qd)
        a = h / 3.0
        g = [p + a * v for p, v in zip(g0, r1, strict=True)]
        k2, qd, _ = f([p + a * v for p, v in zip(y, k1, strict=True)], u, g, t + a, None, 2)
        r2 = rates(qd)
        a = h / 6.0
        g = [p + a * (v + w) for p, v, w in zip(g0, r1, r2, strict=True)]
        k3, qd, _ = f([p + a * (v + w) for p, v, w in zip(y, k1, k2, strict=True)], u, g,
                      t + h / 3.0, None, 3)
        r3 = rates(qd)
        a = h / 8.0
        g = [p + a * (v + 3.0 * w) for p, v, w in zip(g0, r1, r3, strict=True)]
        k4, qd, _ = f([p + a * (v + 3.0 * w) for p, v, w in zip(y, k1, k3, strict=True)], u,
                      g, t + 0.5 * h, None, 4)
        r4 = rates(qd)
        g = [p + h * (0.5 * v - 1.5 * w + 2.0 * x)
             for p, v, w, x in zip(g0, r1, r3, r4, strict=True)]
        k5, qd, _ = f([p + h * (0.5 * v - 1.5 * w + 2.0 * x)
                     for p, v, w, x in zip(y, k1, k3, k4, strict=True)], u, g, t + h, None, 5)
        r5 = rates(qd)
        a = h / 6.0
        whole = [p + a * (v + 4.0 * x + z) for p, v, x, z in zip(g0, r1, r4, r5, strict=True)]
        y_new = [p + a * (v + 4.0 * x + z) for p, v, x, z in zip(y, k1, k4, k5, strict=True)]
        a = h / 30.0
        err = max(abs(a * (2.0 * v - 9.0 * w + 8.0 * x - z)) / (1.0 + abs(p))
                  for p, v, w, x, z in zip(y, k1, k3, k4, k5, strict=True))
        return y_new, err, whole

    def step(self, u, step_size: float) -> None:
        """Advance by step_size [s] with the actuator inputs u held (zero-order hold).

        On failure the state is left at the start of the step and the error is raised."""
        try:
            u_list = [float(v) for v in u]
        except (TypeError, ValueError):
            u_list = None
        if u_list is None or len(u_list) != self.na or not all(map(math.isfinite, u_list)):
            raise RobotError(f"inputs {list(u)} must be {self.na} finite numbers (one per "
                             f"actuator: {', '.join(a.name for a in self.model.actuators)})")
        if not (step_size > 0.0 and math.isfinite(step_size)):
            raise RobotError(f"communication step {step_size} s must be positive and finite")
        t, y, h, guess = self.time, self._y, self._h, self._passive
        red0 = self._red_at  # the evaluation at (y, guess): valid until a step is taken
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
                y_new, err, predicted = self._merson_step(y, h_try, u_list, t, guess, red0)
            except RobotError as exc:  # a trial stage left the assembly: retry smaller
                stage_error = exc
                h = 0.25 * h_try
                self.rejected_steps += 1
                continue
            if err <= tol:
                t = t_end if last else t + h_try
                y = y_new
                if self.kernel is None:
                    q_new = newton_closure(self.model, y[: self.na], predicted)[0]
                    guess = [q_new[k] for k in self.model.passive]
                else:  # the next evaluation polishes it (_solve_at: the same Newton)
                    guess = predicted
                red0 = stage_error = None
                self.internal_steps += 1
                grow = 4.0 if err == 0.0 else min(4.0, 0.9 * (tol / err) ** 0.2)
                proposal = h_try * grow
                if last and h_try < h:
                    proposal = min(h, proposal) if grow < 1.0 else h
                h = proposal
            else:
                h = h_try * max(0.2, 0.9 * (tol / err) ** 0.2)
                self.rejected_steps += 1
        held, self._held = self._held, u_list
        try:
            at, red, guess = self._communication_point(y, guess, t_end)
        except RobotError:
            self._held = held
            raise
        self._y, self._h, self.time, self._passive, self._at = y, h, t_end, guess, at
        self._red_at = red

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

