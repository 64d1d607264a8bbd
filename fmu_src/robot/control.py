"""Computed torque for any robot model: the circle reference, the passive reconstruction and
the law of paper eq. 8 on the reduced model (issue 17; docs/robots.md, "Controller").

Pure functions over a RobotModel: every state the controller carries between calls (the last
reference solution, the last passive solution, the labels of the modes, the integral z) is
passed in and handed back, so the FMU slave owns it and a C mirror can hold the same numbers.
The native controller (helper robot-ctrl-native) reimplements this module and must agree to
1e-10; the algorithm is therefore stated exactly here.

Notation. n joints (file order), n_a actuated (actuator order), m = n - n_a restrictions,
L = model.length_scale. E(q) = (x_E, y_E, phi_E), the `end_effector` site and its body's angle
(kinematics.end_effector_pose); J_E its 3 x n Jacobian (end_effector_jacobian_from_frames).
The task has k = dof rows: (x, y) for 2 DOF, (x, y, phi) for 3 DOF (other DOF: refused).

1. Circle. a = rate t + phase; x_d = (cx + r cos a, cy + r sin a), x_d' = (-r w sin a,
   r w cos a), x_d'' = (-r w^2 cos a, -r w^2 sin a), w = rate; phi_d = phi_E at the start
   posture, held (x_d' and x_d'' zero in that row).

2. Start posture (reference_start). q_s = the keyframe's actuated coordinates with the passive
   ones polished onto Phi = 0 (reduction.newton_closure from the given passive guess). Its
   labels: s_A = sign det A(q_s), A = [Phi_q; J_T] (n x n, J_T = rows x, y of J_E, then
   L * (row phi) for 3 DOF), s_P = sign det Phi_p(q_s). s_P labels the assembly mode, s_A
   together with s_P the working mode (det A = +-det Phi_p det(J_T S)). The reference keeps
   both for all t ("working mode fixed at t = 0").

3. Task Newton (solve_task), unknowns all n coordinates, from a guess q0, for a target x_d:
   residual r(q) = [Phi(q); x_E - x_d; y_E - y_d; L (phi_E - phi_d) for 3 DOF] (n rows, all
   in m). For it = 0, 1, ..., 50: evaluate r; if max|r| <= 1e-14 L: converged. Else if r is
   not finite or (a step was taken and max|r| >= best): back off, t <- t / 2, q <- q + t d
   (d the last Newton step; fail when there was none or t < 1e-6), and re-evaluate. Else
   best <- max|r|, t <- 1, d = A(q)^-1 r (Gaussian elimination with partial pivoting,
   smalllinalg.solve; fail when A is singular), q <- q - d. Not converged after the loop:
   AssemblyError. Then the labels (s_A, s_P) at the solution must equal the start's, else
   SingularConfiguration ("changes working mode").

4. Reference at time t (reference_at), from the state (q_prev, started):
   - first call (started false): continuation from E(q_s) to x_d(t) in 10 equal steps of
     the target, x_k = E_T(q_s) + (k / 10) (x_d(t) - E_T(q_s)), k = 1..10, each solved by 3.
     from the previous one (the labels checked at every step), so that the working mode is
     the keyframe's and not whichever a long first Newton step lands in;
   - later calls: one solve (3.) from q_prev for x_d(t);
   - rates: A q' = [0 (m); x_d'] (phi row: 0; scaled by L as in A);
   - accelerations: A q'' = [-gamma; x_d'' - b_E] with gamma = closure_bias (at q, q') and
     b_E = the site's acceleration at q'' = 0 (point_bias_acceleration over motion(q, q'));
     the phi row is 0 (J_phi is constant);
   both linear systems by smalllinalg.solve. The new state is (q, started = true).

5. Passive reconstruction (reconstruct): q_p by reduction.newton_closure from the previous
   passive solution (damped Newton on Phi = 0, converged at max|Phi| <= 1e-14 L; the same
   back-off as 3.); then reduced_terms at (q, q_a'), and sign det Phi_p must equal the
   assembly label s_P fixed at initialisation (from the passive start guesses polished with
   the keyframe's actuated coordinates), else AssemblyError ("left the assembly mode").

6. The law (control_law), as today's five-bar controller (fmu_src/model/control.py):
   measurements must be finite; e_i = q_a,ref,i - q_a,i (hinges: math.remainder(., 2 pi), the
   shortest angle), e'_i = q_a,ref,i' - q_a,i'; u_PD = -(Kp e + Kv e') (row sums in j order:
   -(sum_j Kp_ij e_j) - (sum_j Kv_ij e'_j)); kiz = Ki z; acc = (q_a,ref'' + kiz) - u_PD;
   u = u_PD - kiz; tau_i = sum_j M~_ij acc_j + V~_i + G~_i + (F~ q_a')_i (reduced terms at the
   reconstructed q and the measured q_a'); ctrl_i = tau_i / gear_i; saturated = some
   ctrl_i >= ctrl_max_i or ctrl_i <= ctrl_min_i; ctrl_i clipped to [ctrl_min_i, ctrl_max_i].
   The integral z (per actuated joint) is the slave's: z <- z + h e at each step from the
   error at the step's start, not advanced when that evaluation saturated (anti-windup).

With a kernel (fmu_src/robot/kernel.py: the robot's generated Python, what the pythonfmu
controller runs), steps 3 to 5 evaluate generated functions of the same derivation as the
native controller's (codegen_python.task_functions, law_function): the same iterations,
tests, back-off and labels, but each Newton step A^-1 r, the rates and the accelerations
are CasADi's symbolic solves of the generated code instead of smalllinalg's elimination
(the same solutions to round-off; tests/test_robot_codegen_python.py holds them to the
scalar core to 1e-12), and the labels' determinants CasADi's expansions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import smalllinalg
from .errors import AssemblyError, RobotError, SingularConfiguration
from .kinematics import (
    closure_bias_from_frames,
    closure_from_frames,
    closure_jacobian_from_frames,
    end_effector_jacobian_from_frames,
    frames,
    motion,
    point_bias_acceleration,
    point_position,
)
from .model import RobotModel
from .reduction import (
    newton_closure,
    newton_closure_kernel,
    reduced_terms,
)

TASK_TOLERANCE = 1e-14  # max |residual| relative to the length scale L
TASK_MAX_ITERATIONS = 50
START_CONTINUATION_STEPS = 10
UNLIMITED = 1e300  # ctrl_min / ctrl_max of a motor without ctrlrange


@dataclass(frozen=True)
class Circle:
    """x_d(t) = centre + radius (cos(rate t + phase), sin(rate t + phase))."""

    center_x: float
    center_y: float
    radius: float
    rate: float
    phase: float

    def __post_init__(self) -> None:
        for name in ("center_x", "center_y", "radius", "rate", "phase"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise RobotError(f"reference parameter {name} = {value} is not finite")
        if self.radius < 0.0:
            raise RobotError(f"reference radius = {self.radius} m must not be negative")

    def point(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(x, y, x', y', x'', y'') at time t [m, m/s, m/s^2]."""
        a = self.rate * t + self.phase
        c, s = math.cos(a), math.sin(a)
        r, w = self.radius, self.rate
        return (self.center_x + r * c, self.center_y + r * s, -r * w * s, r * w * c,
                -r * w * w * c, -r * w * w * s)


# ---------------------------------------------------------------------- the task equations
def task_rows(model: RobotModel) -> int:
    """k, the number of task rows: 2 (x, y) for 2 DOF, 3 (x, y, phi) for 3 DOF."""
    if model.dof not in (2, 3):
        raise RobotError(
            f"robot {model.name} has {model.dof} degrees of freedom; the circle reference of "
            "the end effector needs 2 (x, y) or 3 (x, y and the held platform angle)")
    return model.dof


def _task_value(model: RobotModel, fr) -> list[float]:
    """E_T(q): (x_E, y_E) and, for 3 DOF, phi_E (unscaled)."""
    site = model.sites[model.end_effector]
    x, y = point_position(fr, site.body, site.pos)
    out = [x, y]
    if model.dof == 3:
        out.append(fr[0][site.body][2] if site.body >= 0 else 0.0)
    return out


def _task_matrix(model: RobotModel, fr) -> list[list[float]]:
    """A = [Phi_q; J_T] (n x n), the phi row scaled by L (all rows in m)."""
    rows = [list(r) for r in closure_jacobian_from_frames(model, fr)]
    je = end_effector_jacobian_from_frames(model, fr)
    rows += [list(je[0]), list(je[1])]
    if model.dof == 3:
        rows.append([model.length_scale * v for v in je[2]])
    return rows


def _sign(v: float) -> float:
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def mode_labels(model: RobotModel, q, kernel=None) -> tuple[float, float]:
    """(s_A, s_P) = (sign det [Phi_q; J_T], sign det Phi_p) at q: the working mode (with s_P)
    and the assembly mode; 0 marks a singular matrix. `kernel`: the generated model
    (fmu_src/robot/kernel.py) instead of the scalar core."""
    task_rows(model)
    if kernel is not None:
        return _labels_of(model, _kernel_task(model, kernel, q)[2])
    return _labels_of(model, _task_matrix(model, frames(model, q)))


def _labels_of(model: RobotModel, a) -> tuple[float, float]:
    """mode_labels from A = [Phi_q; J_T] (rows)."""
    n = model.nq
    det_a = smalllinalg.solve(a, [[0.0] for _ in range(n)])[1]
    phi_p = [[row[k] for k in model.passive] for row in a[: model.nc]]
    det_p = smalllinalg.solve(phi_p, [[0.0] for _ in phi_p])[1] if phi_p else 1.0
    return _sign(det_a), _sign(det_p)


def _kernel_task(model: RobotModel, kernel, q) -> tuple[list, list, list[list[float]]]:
    """(Phi, E_T, A) from the generated kinematics (rc_kin's terms): A's angle row scaled by
    L as _task_matrix's."""
    phi, e, a = kernel.kin(q)
    if model.dof == 3:
        a[-1] = [model.length_scale * v for v in a[-1]]
    return list(phi), list(e), a


def solve_task(model: RobotModel, q0, target, kernel=None) -> tuple[list[float], int]:
    """q with Phi(q) = 0 and E_T(q) = target (x, y[, phi]) by damped Newton from q0
    (module docstring, step 3). Returns (q, iterations); AssemblyError when it fails."""
    q, it, _ = _solve_task(model, q0, target, kernel)
    return q, it


def _solve_task_kernel(model: RobotModel, q0, target, kernel):
    """solve_task's Newton on the generated task_step (r and A^-1 r in one evaluation; the
    same iterations, back-off and test); where A is singular the residual alone
    (kin) decides, as solve_task stops there."""
    (step_fn, kin) = kernel.functions("task_step", "kin")
    p, scale = kernel.p, model.length_scale
    weights = [1.0, 1.0, scale][:task_rows(model)]
    target = [float(v) for v in target]
    s = [scale]
    q = [float(v) for v in q0]
    limit = TASK_TOLERANCE * scale
    best, step, t = math.inf, None, 1.0
    for it in range(TASK_MAX_ITERATIONS + 1):
        try:
            r, delta = step_fn(q, target, s, p)
        except ZeroDivisionError:  # A singular: the residual alone
            phi, value, _ = kin(q, p)
            r, delta = list(phi) + [w * (v - x) for w, v, x in
                                    zip(weights, value, target, strict=True)], None
        size = max(map(abs, r))
        if size <= limit:
            return q, it, None
        if not math.isfinite(size) or (step is not None and size >= best):
            if step is None or t < 1e-6:
                break
            t *= 0.5  # back off along the last direction
            for i, d in enumerate(step):
                q[i] += t * d
            continue
        if delta is None or not all(map(math.isfinite, delta)):
            break
        best, t, step = size, 1.0, delta
        for i, d in enumerate(step):
            q[i] -= d
    where = ", ".join(f"{v:.6g}" for v in target)
    raise AssemblyError(
        f"robot {model.name}: the inverse kinematics found no posture for the reference "
        f"({where}) near the previous one: residual {best:.3g} m after Newton; the circle "
        "may leave the workspace (shrink or move it)")


def _solve_task(model: RobotModel, q0, target, kernel=None):
    """(q, iterations, None): solve_task's work, on the kernel when given."""
    if kernel is not None:
        return _solve_task_kernel(model, q0, target, kernel)
    k = task_rows(model)
    scale = model.length_scale
    weights = [1.0, 1.0, scale][:k]
    q = [float(v) for v in q0]
    limit = TASK_TOLERANCE * scale
    best, step, t = math.inf, None, 1.0
    for it in range(TASK_MAX_ITERATIONS + 1):
        fr = frames(model, q)
        value = _task_value(model, fr)
        r = closure_from_frames(model, fr) + [w * (v - x) for w, v, x in
                                              zip(weights, value, target, strict=True)]
        size = max(abs(v) for v in r)
        if size <= limit:
            return q, it, None
        if not math.isfinite(size) or (step is not None and size >= best):
            if step is None or t < 1e-6:
                break
            t *= 0.5  # back off along the last direction
            for i, d in enumerate(step):
                q[i] += t * d
            continue
        best, t = size, 1.0
        step, det = smalllinalg.solve_vector(_task_matrix(model, fr), r)
        if det == 0.0 or not math.isfinite(det):
            break
        for i, d in enumerate(step):
            q[i] -= d
    where = ", ".join(f"{v:.6g}" for v in target)
    raise AssemblyError(
        f"robot {model.name}: the inverse kinematics found no posture for the reference "
        f"({where}) near the previous one: residual {best:.3g} m after Newton; the circle "
        "may leave the workspace (shrink or move it)")


# ---------------------------------------------------------------------- the reference
@dataclass(frozen=True)
class ReferenceState:
    """What the next reference solve starts from: the last solution and the mode labels."""

    q: tuple[float, ...]  # last solution (the start posture before the first call)
    labels: tuple[float, float]  # (s_A, s_P) of the start posture
    phi: float  # the held platform angle (0 for 2 DOF)
    started: bool = False


@dataclass(frozen=True)
class Reference:
    """The reference at one time: full q, q', q'' (file order), the task point, next state."""

    q: tuple[float, ...]
    qd: tuple[float, ...]
    qdd: tuple[float, ...]
    x: float
    y: float
    phi: float
    state: ReferenceState

    def actuated(self, model: RobotModel) -> tuple[list[float], list[float], list[float]]:
        """(q_a,ref, q_a,ref', q_a,ref'') in actuator order."""
        act = model.actuated
        return ([self.q[k] for k in act], [self.qd[k] for k in act],
                [self.qdd[k] for k in act])


def reference_start(model: RobotModel, q_start) -> ReferenceState:
    """The state before the first reference solve: the start posture q_start (full, on the
    closure) and its labels; refuses a start at a parallel or serial singularity."""
    task_rows(model)
    labels = mode_labels(model, q_start)
    if labels[1] == 0.0:
        raise SingularConfiguration(f"robot {model.name}: the start posture is at a parallel "
                                    "singularity (Phi_p singular)")
    if labels[0] == 0.0:
        raise SingularConfiguration(f"robot {model.name}: the start posture is at a serial "
                                    "singularity ([Phi_q; J_E] singular)")
    phi = _task_value(model, frames(model, q_start))[2] if model.dof == 3 else 0.0
    return ReferenceState(tuple(float(v) for v in q_start), labels, float(phi))


def _solve_in_mode(model: RobotModel, q0, target, labels, t: float, kernel=None,
                   motion_of=((0.0,) * 3, (0.0,) * 3)):
    """(q, (q', q'') or None): solve_task, refused when it changed a mode label. With a
    kernel, the labels come from the generated task_point at the solution, which also
    gives q' and q'' for the task rates and accelerations `motion_of` (step 4)."""
    q, _, _ = _solve_task(model, q0, target, kernel)
    rates = None
    if kernel is not None:
        k = task_rows(model)
        (point,) = kernel.functions("task_point")
        try:
            dets, qd, qdd = point(q, list(motion_of[0][:k]), list(motion_of[1][:k]),
                                  [model.length_scale], kernel.p)
        except ZeroDivisionError:
            raise SingularConfiguration(
                f"at t = {t:.6g} s the reference of robot {model.name} is at a singularity "
                "([Phi_q; J_E] singular)") from None
        here, rates = (_sign(dets[0]), _sign(dets[1])), (list(qd), list(qdd))
    else:
        here = mode_labels(model, q)
    if here != labels:
        kind = "assembly" if here[1] != labels[1] else "working"
        raise SingularConfiguration(
            f"at t = {t:.6g} s the reference of robot {model.name} changes {kind} mode (sign "
            f"of det {'Phi_p' if kind == 'assembly' else '[Phi_q; J_E]'} flipped): the circle "
            "crosses or comes too near a singularity; shrink or move it")
    return q, rates


def reference_at(model: RobotModel, circle: Circle, t: float,
                 state: ReferenceState, kernel=None) -> Reference:
    """The reference at time t from `state` (module docstring, step 4). `kernel`: the
    generated model (fmu_src/robot/kernel.py) instead of the scalar core."""
    k = task_rows(model)
    x, y, xd, yd, xdd, ydd = circle.point(t)
    target = [x, y, state.phi][:k]
    task_motion = ((xd, yd, 0.0), (xdd, ydd, 0.0))
    if state.started:
        q, rates = _solve_in_mode(model, state.q, target, state.labels, t, kernel,
                                  task_motion)
    else:
        q = list(state.q)
        first = (kernel.kin(q)[1] if kernel is not None
                 else _task_value(model, frames(model, q)))
        for s in range(1, START_CONTINUATION_STEPS + 1):
            f = s / START_CONTINUATION_STEPS
            step_target = [a + f * (b - a) for a, b in zip(first, target, strict=True)]
            q, rates = _solve_in_mode(model, q, step_target, state.labels, t, kernel,
                                      task_motion)
    if kernel is not None:  # q' and q'' from the generated task_point at q
        qd, qdd = rates
        return Reference(tuple(q), tuple(qd), tuple(qdd), x, y, state.phi,
                         ReferenceState(tuple(q), state.labels, state.phi, True))
    fr = frames(model, q)
    a = _task_matrix(model, fr)
    m = model.nc
    rhs = [0.0] * m + [xd, yd, 0.0][:k]
    qd, det = smalllinalg.solve_vector(a, rhs)
    if det == 0.0:
        raise SingularConfiguration(f"at t = {t:.6g} s the reference of robot {model.name} "
                                    "is at a singularity ([Phi_q; J_E] singular)")
    mo = motion(model, fr, qd)
    gamma = closure_bias_from_frames(model, fr, mo)
    site = model.sites[model.end_effector]
    bx, by = point_bias_acceleration(fr, mo, site.body, *point_position(fr, site.body,
                                                                          site.pos))
    rhs = [-g for g in gamma] + [xdd - bx, ydd - by, 0.0][:k]
    qdd, _ = smalllinalg.solve_vector(a, rhs)
    return Reference(tuple(q), tuple(qd), tuple(qdd), x, y, state.phi,
                     ReferenceState(tuple(q), state.labels, state.phi, True))


# ---------------------------------------------------------------------- the reconstruction
def assembly_label(model: RobotModel, q_a, guess_p) -> tuple[list[float], float]:
    """(q_p, s_P): the passive coordinates polished from `guess_p` at q_a and the sign of
    det Phi_p there, the assembly mode the reconstruction must then keep."""
    q, _, _ = newton_closure(model, q_a, guess_p)
    s_p = mode_labels(model, q)[1] if model.dof in (2, 3) else 1.0
    if s_p == 0.0:
        raise SingularConfiguration(f"robot {model.name}: the controller's start is at a "
                                    "parallel singularity (Phi_p singular)")
    return [q[k] for k in model.passive], s_p


def reconstruct(model: RobotModel, q_a, qd_a, guess_p, label: float, kernel=None):
    """(q, reduced terms) from the measured actuated coordinates (module docstring, step 5):
    reduced_terms' tuple (M~, V~, G~, F~ q_a', S, c, q', Phi_p, det Phi_p) at the
    reconstructed q (with a kernel, S and c are None). AssemblyError when Newton fails or
    the assembly mode changed."""
    try:
        if kernel is not None:
            q, terms = _kernel_reconstruct(model, kernel, [float(v) for v in q_a],
                                           [float(v) for v in qd_a],
                                           [float(v) for v in guess_p])
        else:
            q, fr, _ = newton_closure(model, q_a, guess_p)
            terms = reduced_terms(model, fr, q, [float(v) for v in qd_a])
    except AssemblyError as exc:
        raise AssemblyError(f"the passive coordinates cannot be reconstructed from the "
                            f"measured ones: {exc}") from None
    if _sign(terms[8]) != label:
        given = ", ".join(f"{model.joints[k].name} = {v:.6g}"
                          for k, v in zip(model.actuated, q_a, strict=True))
        raise AssemblyError(
            f"robot {model.name}: the passive reconstruction at the measured ({given}) left "
            "the assembly mode fixed at initialisation (det Phi_p changed sign): the robot "
            "crossed or jumped past a parallel singularity")
    return q, terms


def _kernel_reconstruct(model: RobotModel, kernel, q_a, qd_a, guess_p):
    """(q, terms): Newton on the generated closure (newton_closure_kernel: the guess, the last
    step's solution, is off by about h q_p', so Newton iterates: the cheap closure first),
    then the generated law function at the solution. terms: (M~, V~ + G~ + F~ q_a', 0, 0,
    None, None, None, None, det Phi_p), reduced_terms' places."""
    (law,) = kernel.functions("law")
    na = len(model.actuated)
    q, _ = newton_closure_kernel(model, kernel, q_a, guess_p)
    try:
        out = law(q, qd_a, kernel.p)
    except ZeroDivisionError:
        out = None
    if out is None or out[4][0] == 0.0 or not math.isfinite(out[4][0]):
        raise SingularConfiguration(
            f"robot {model.name}: Phi_p is singular at q = {q} (a parallel singularity): the "
            "passive rates are not determined there")
    _, _, mt, bias, (det,) = out
    zeros = [0.0] * na
    return q, ([list(mt[i::na]) for i in range(na)], bias, zeros, zeros, None, None, None,
               None, det)


# ---------------------------------------------------------------------- the law
@dataclass(frozen=True)
class LawOutput:
    ctrl: tuple[float, ...]  # the actuator inputs: tau / gear, clipped
    tau: tuple[float, ...]  # joint forces before clipping
    error: tuple[float, ...]
    error_rate: tuple[float, ...]
    u: tuple[float, ...]  # -(Kp e + Kv e' + Ki z)
    q: tuple[float, ...]  # reconstructed full q
    saturated: bool


def check_gains(name: str, gain, na: int) -> None:
    """A gain must be n_a x n_a finite numbers."""
    if len(gain) != na or any(len(row) != na for row in gain):
        raise RobotError(f"gain {name} must be {na} x {na} (actuator order)")
    for i, row in enumerate(gain):
        for j, v in enumerate(row):
            if not math.isfinite(v):
                raise RobotError(f"gain {name}[{i + 1},{j + 1}] = {v} is not finite; set a "
                                 "finite gain or run `fivebar design`")


def control_law(model: RobotModel, kp, kv, ki, q_a, qd_a, guess_p, label: float,
                ref_a, ref_rate_a, ref_acc_a, z, ctrl_min, ctrl_max,
                kernel=None) -> LawOutput:
    """Paper eq. 8 on the reduced model (module docstring, steps 5 and 6); `kernel`: the
    generated model instead of the scalar core."""
    act = model.actuated
    for j, v, w in zip(act, q_a, qd_a, strict=True):
        name = model.joints[j].name
        for what, value in ((name, v), (f"{name}_rate", w)):
            if not math.isfinite(value):
                raise RobotError(f"measurement {what} = {value} is not finite; check the "
                                 "plant")
    q, terms = reconstruct(model, q_a, qd_a, guess_p, label, kernel)
    mt, vt, gt, ft = terms[:4]
    na = len(act)
    e, ed = [], []
    for i, j in enumerate(act):
        d = ref_a[i] - q_a[i]
        e.append(math.remainder(d, 2.0 * math.pi) if model.joints[j].kind == "hinge" else d)
        ed.append(ref_rate_a[i] - qd_a[i])
    u_pd, kiz = [], []
    for i in range(na):
        sp, sv, si = 0.0, 0.0, 0.0
        for j in range(na):
            sp += kp[i][j] * e[j]
            sv += kv[i][j] * ed[j]
            si += ki[i][j] * z[j]
        u_pd.append(-sp - sv)
        kiz.append(si)
    acc = [(ref_acc_a[i] + kiz[i]) - u_pd[i] for i in range(na)]
    tau = []
    for i in range(na):
        s = 0.0
        for j in range(na):
            s += mt[i][j] * acc[j]
        tau.append(s + vt[i] + gt[i] + ft[i])
    ctrl, saturated = [], False
    for i, a in enumerate(model.actuators):
        c = tau[i] / a.gear
        lo, hi = ctrl_min[i], ctrl_max[i]
        if c >= hi or c <= lo:
            saturated = True
        ctrl.append(max(lo, min(hi, c)))
    return LawOutput(tuple(ctrl), tuple(tau), tuple(e), tuple(ed),
                     tuple(u_pd[i] - kiz[i] for i in range(na)), tuple(q), saturated)


def ctrl_limits(model: RobotModel) -> tuple[list[float], list[float]]:
    """(ctrl_min, ctrl_max) per actuator: ctrlrange, or -/+1e300 when unlimited."""
    lo = [a.ctrlrange[0] if a.ctrlrange else -UNLIMITED for a in model.actuators]
    hi = [a.ctrlrange[1] if a.ctrlrange else UNLIMITED for a in model.actuators]
    return lo, hi


def start_posture(model: RobotModel, passive_guess=None) -> list[float]:
    """The keyframe's actuated coordinates with the passive ones polished from
    `passive_guess` (default: the keyframe's) onto the closure."""
    q0 = model.qpos0
    act = [q0[k] for k in model.actuated]
    guess = [q0[k] for k in model.passive] if passive_guess is None else list(passive_guess)
    q, _, _ = newton_closure(model, act, guess)
    return q


__all__ = ["Circle", "LawOutput", "Reference", "ReferenceState", "assembly_label",
           "check_gains", "control_law", "ctrl_limits",
           "mode_labels", "reconstruct", "reference_at", "reference_start", "solve_task",
           "start_posture", "task_rows"]
