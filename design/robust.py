"""Robust synthesis: gains whose error is ultimately bounded for every plant in the box.

docs/robust.md, section 4. State x = [e; e'], x' = A x + B G u + B w (R5) with u = K x,
K = Y Q^-1 = -[Kp Kv] (the Lyapunov method's convention, design/lyapunov.py), G in the
polytope of G_v = I - Delta_v (R7) and |w| <= wbar (R8). For V = x' Q^-1 x:
  (R9)  Q > 0
  (R10) He(A Q + B G_v Y) + 2 alpha Q < 0                       every vertex v
  (R11) [[He(A Q + B G_v Y) + lam Q, wbar B], [wbar B', -lam I]] <= 0   every vertex v
  (R12) Q[e, e] <= gamma I, Q_kk <= rho^2, Q_(k+2)(k+2) <= rho_v^2
  (R14) [[c0, x0'], [x0, Q]] >= 0, [[U^2 / c0, e_k' Y], [Y' e_k, Q]] >= 0
minimising gamma (|e|_2 <= sqrt(gamma) on {V <= 1}); lam and c0 enter bilinearly and are
searched, each trial a solve of the compiled problem with new parameter values. With no
uncertainty the problem is the Lyapunov design's (R9, R10 at G = I, its ellipsoid and input
LMIs), minimising the certified peak input. A gain check fixes K and solves for P = Q^-1.

Norm-bounded Delta (a mismatch with `norm_bound` delta, design/robot_mismatch.py: three or more
actuated joints, whose entry-wise polytope has 2^(n^2) vertices): G = I - Delta with
||Delta||_2 <= delta, so B G u = B u + B p with p = -Delta u, |p| <= |q|, q = delta u: a
norm-bound linear differential inclusion (NLDI). (R10) and (R11) become one LMI each, the
S-procedure on |p|^2 <= delta^2 |u|^2 with multiplier 1/eps and the Schur complement of the
delta^2 Y' Y / eps term (Boyd, El Ghaoui, Feron, Balakrishnan, "Linear Matrix Inequalities in
System and Control Theory", SIAM 1994, section 5.1, quadratic stabilisability of an NLDI by
state feedback, Y = K Q; Khargonekar, Petersen, Zhou, IEEE TAC 35(3), 1990):
  (R10n) [[He(A Q + B Y) + 2 alpha Q + eps_d B B', delta Y'], [delta Y, -eps_d I]] < 0
  (R11n) [[He(A Q + B Y) + lam Q + eps_b B B', wbar B, delta Y'],
          [wbar B', -lam I, 0], [delta Y, 0, -eps_b I]] <= 0
eps_d, eps_b > 0 decision variables; (R9), (R12), (R14) unchanged. Every G of the ball
satisfies the vertex LMIs (R10), (R11) then, so a ball holding the polytope is at least as
conservative as the polytope (tests/test_robot_design_norm.py).

Structured Delta (a mismatch with `structured`, design/robot_mismatch.py): the entry box
itself, Delta = Delta_c + E Theta F, Theta = diag(theta_k), |theta_k| <= 1, one scalar per
entry (E's columns e_i, F's rows r_ij e_j', r_ij the half-widths). Then B G Y = B G_c Y -
B E Theta F Y with G_c = I - Delta_c, and for every diagonal S > 0 (which commutes with
Theta: a diagonal scaling D Theta D^-1 = Theta), -He(B E Theta F Y) <= B E S E' B' +
Y' F' S^-1 F Y; with the Schur complement:
  (R10s) [[He(A Q + B G_c Y) + 2 alpha Q + B E S_d E' B', Y' F'], [F Y, -S_d]] < 0
  (R11s) [[He(A Q + B G_c Y) + lam Q + B E S_b E' B', wbar B, Y' F'],
          [wbar B', -lam I, 0], [F Y, 0, -S_b]] <= 0
S_d, S_b diagonal (n^2 entries each). The norm-bounded form is the case G_c = I, E = I,
F = delta I, S = eps I (one multiplier: a full block admits no other). With Delta_c = 0 and
r_ij = max(|lo_ij|, |hi_ij|) the structured form is never more conservative than the ball
of radius || |Delta|_max ||_2: S_ij = eps r_ij v_j / (R v)_i, v the Perron vector of R' R,
gives B E S E' B' <= eps B B' and F' S^-1 F <= ||R||_2^2 / eps I (the Schur test). The form
posed here centres the box (Delta_c the midpoints, r_ij the half-widths), a smaller set but
not covered by that argument; tests/test_robot_design_structured.py holds its bound to the
ball's on the 3-RRR.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from .lyapunov import cross_joint, cross_joint_gain, decay_lmi, ellipsoid_lmis, he, input_lmis
from .solving import Attempt, Timings, compile_problem, solve_problem
from .uncertainty import MismatchPolytope
from .verify import A_OPEN, B_IN, error_system_matrices

# --integral: the state [z; e; e'] with z = int(e) dt, z' = e, u = -Ki z - Kp e - Kv e'
A_INTEGRAL = np.block([[np.zeros((2, 2)), np.eye(2), np.zeros((2, 2))],
                       [np.zeros((2, 4)), np.eye(2)], [np.zeros((2, 6))]])
B_INTEGRAL = np.vstack([np.zeros((4, 2)), np.eye(2)])


def error_system(integral: bool, n: int = 2) -> tuple[np.ndarray, np.ndarray, int]:
    """(A, B, index of e in the state): [e; e'] or, with integral action, [z; e; e'], for n
    actuated joints (2: the five-bar's matrices)."""
    if n == 2:
        return (A_INTEGRAL, B_INTEGRAL, 2) if integral else (A_OPEN, B_IN, 0)
    a, b = error_system_matrices(n)
    if not integral:
        return a, b, 0
    z = np.zeros((n, n))
    a_int = np.block([[z, np.eye(n), z], [np.zeros((2 * n, n)), a]])
    return a_int, np.vstack([z, b]), n


def split_gains(k: np.ndarray) -> dict[str, np.ndarray]:
    """u = K x = -[Ki] Kp Kv] x: the gain matrices of an n x 2n or n x 3n K."""
    n = k.shape[0]
    out = {"Kp": -k[:, -2 * n:-n], "Kv": -k[:, -n:]}
    if k.shape[1] == 3 * n:
        out["Ki"] = -k[:, :n]
    return out


def full_gain(values: dict[str, np.ndarray]) -> np.ndarray:
    """K = -[Ki Kp Kv] (or -[Kp Kv]) from the gains."""
    parts = ([values["Ki"]] if "Ki" in values else []) + [values["Kp"], values["Kv"]]
    return -np.hstack(parts)


DEFAULT_MAX_INPUT = 10.0  # rad/s^2: where the input-bound search starts (robust_search.py)
LAM_GRID = np.logspace(-2.0, 1.5, 8)  # dissipation rates tried first (1/s)
C0_GRID = np.logspace(0.0, 10.0, 11)  # initial-error levels tried first
GOLDEN_STEPS = 8


@dataclass(frozen=True)
class RobustOptions:
    diagonal: bool = False
    margin: float = 1e-6


@dataclass
class RobustProblem:
    problem: cp.Problem
    expressions: dict[str, cp.Expression]
    parameters: dict[str, cp.Parameter]
    polytope: MismatchPolytope
    u_max: float
    fixed_gains: tuple[np.ndarray, ...] | None = None  # (Kp, Kv[, Ki]) of a gain check
    timings: Timings = field(default_factory=Timings)
    solver: str = "CLARABEL"
    n_lmis: int = 0
    diagonal: bool = False
    trials: list[tuple[float, float, float]] = field(default_factory=list)  # lam, c0, gamma

    def compile(self, solver: str) -> None:
        self.solver = solver
        compile_problem(self.problem, solver, self.timings)

    def _trial(self, alpha: float, lam: float, c0: float) -> Attempt:
        par = self.parameters
        par["alpha"].value = alpha
        if "lam" in par:
            par["lam"].value = lam
        if "c0" in par:
            par["c0"].value = c0
            par["u2_over_c0"].value = self.u_max**2 / c0
        status, solver_time, iters = solve_problem(self.problem, self.solver, self.timings)
        values = self._values(lam, c0) if status == "optimal" else None
        attempt = Attempt(alpha, status, values, solver_time=solver_time, iterations=iters)
        self.trials.append((lam, c0, float(values["gamma"]) if values else math.inf))
        return attempt

    def solve(self, alpha: float, seeds: tuple[tuple[float, float], ...] = ()) -> Attempt:
        """The best trial over the searched lam (and c0) at decay rate alpha; seeds: (lam,
        c0) pairs tried as well (e.g. the best ones at a smaller input bound, still feasible
        at this one: a larger bound only relaxes (R14), so the result is never worse)."""
        if "lam" not in self.parameters:  # zero uncertainty: the Lyapunov design, one solve
            return self._trial(alpha, 0.0, 1.0)
        best: dict[tuple[float, float], Attempt] = {}
        for lam_s, c0_s in seeds:
            best[(lam_s, c0_s)] = self._trial(alpha, lam_s, c0_s)

        def cost(lam: float, c0: float) -> float:
            key = (lam, c0)
            if key not in best:
                best[key] = self._trial(alpha, lam, c0)
            a = best[key]
            return float(a.values["gamma"]) if a.feasible else math.inf

        lam, c0 = 1.0, 1.0
        if "c0" in self.parameters:
            c0 = _line_search(lambda c: cost(lam, c), C0_GRID)
        lam = _line_search(lambda x: cost(x, c0), LAM_GRID)
        if "c0" in self.parameters:
            c0 = _line_search(lambda c: cost(lam, c), C0_GRID, around=c0)
        feasible = [a for a in best.values() if a.feasible]
        if not feasible:
            return best[(lam, c0)]
        return min(feasible, key=lambda a: float(a.values["gamma"]))

    def _values(self, lam: float, c0: float) -> dict[str, np.ndarray]:
        v = {k: np.asarray(e.value, dtype=float) for k, e in self.expressions.items()}
        v["lam"], v["c0"] = np.array(lam), np.array(c0)
        if self.fixed_gains is not None:
            for name, g in zip(("Kp", "Kv", "Ki"), self.fixed_gains, strict=False):
                v[name] = np.array(g, dtype=float)
            v["P"] = 0.5 * (v["P"] + v["P"].T)
            v["Q"] = np.linalg.inv(v["P"])
        else:
            v["Q"] = 0.5 * (v["Q"] + v["Q"].T)
            k = np.linalg.solve(v["Q"], v["Y"].T).T  # K = Y Q^-1
            v.update(split_gains(k))
            if self.diagonal:
                v["Kp"], v["Kv"] = np.diag(np.diag(v["Kp"])), np.diag(np.diag(v["Kv"]))
            v["P"] = np.linalg.inv(v["Q"])
        if "gamma_u" in v:
            v["input_bound"] = np.sqrt(max(float(v["gamma_u"]), 0.0))
        # the bound stated is the one the returned numbers prove (the solver's gamma can be
        # below it by its tolerance): max |e|_2 on {x' Q^-1 x <= 1} with Q = P^-1
        n = v["Kp"].shape[0]
        i = n if "Ki" in v else 0  # e's place in the state
        reach = float(np.linalg.eigvalsh(np.linalg.inv(v["P"])[i:i + n, i:i + n])[-1])
        v["bound"] = np.sqrt(max(float(v["gamma"]), reach, 0.0))
        return v


def _line_search(cost, grid: np.ndarray, around: float | None = None) -> float:
    """Minimise cost over a log-spaced grid, then golden section on log x between the best
    point's neighbours (cost may be inf where infeasible). around: refine only near it."""
    if around is not None:
        grid = around * np.logspace(-1.0, 1.0, 3)
    logs = np.log(grid)
    values = [cost(float(x)) for x in grid]
    i = int(np.argmin(values))
    if not math.isfinite(values[i]):
        return float(grid[i])
    lo, hi = logs[max(i - 1, 0)], logs[min(i + 1, len(grid) - 1)]
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = cost(math.exp(a)), cost(math.exp(b))
    for _ in range(GOLDEN_STEPS):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = cost(math.exp(a))
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = cost(math.exp(b))
    candidates = [(values[i], logs[i]), (fa, a), (fb, b)]
    return float(math.exp(min(candidates)[1]))


def _bound_lmi(derivative: cp.Expression, lam_x: cp.Expression, coupling: np.ndarray,
               lam: cp.Parameter, margin: float) -> cp.Constraint:
    """(R11): [[derivative + lam X, coupling], [coupling', -lam I]] <= -margin I."""
    na = coupling.shape[1]
    n = coupling.shape[0] + na
    return cp.bmat([[derivative + lam_x, coupling], [coupling.T, -lam * np.eye(na)]]) \
        << -margin * np.eye(n)


def _box_lmis(q: cp.Expression, polytope: MismatchPolytope, gamma: cp.Expression,
              margin: float, i: int, na: int = 2) -> list[cp.Constraint]:
    """(R12): |e|_2^2 <= gamma on {x' Q^-1 x <= 1}, and that set inside the error box
    (e at state indices i .. i + na - 1; e' after it)."""
    rho, rho_v = polytope.error_box
    return [q[i:i + na, i:i + na] << gamma * np.eye(na)] \
        + [q[k, k] <= rho**2 - margin for k in range(i, i + na)] \
        + [q[k, k] <= rho_v**2 - margin for k in range(i + na, i + 2 * na)]


@dataclass(frozen=True)
class Inclusion:
    """Delta = Delta_c + E Theta F (module docstring): G_c = I - Delta_c, B E, F, and whether
    Theta is one full block (the norm ball: one multiplier) or diagonal (one per entry)."""

    gc: np.ndarray
    be: np.ndarray
    f: np.ndarray
    full_block: bool

    @property
    def size(self) -> int:
        return self.f.shape[0]


def inclusion(polytope, b: np.ndarray) -> Inclusion | None:
    """The norm-bounded or structured form's terms, or None for the polytope form."""
    na = b.shape[1]
    delta = getattr(polytope, "norm_bound", None)
    if delta is not None:
        return Inclusion(np.eye(na), b, delta * np.eye(na), True)
    if getattr(polytope, "structured", False):
        dc, e, f = polytope.entry_structure()
        return Inclusion(np.eye(na) - dc, b @ e, f, False)
    return None


def _multipliers(inc: Inclusion, name: str) -> tuple[cp.Variable, cp.Expression]:
    """The S-procedure's multipliers and S: eps I for a full block, diag(s) for entries."""
    if inc.full_block:
        eps = cp.Variable(nonneg=True, name=name)
        return eps, eps * np.eye(inc.size)
    s = cp.Variable(inc.size, nonneg=True, name=name)
    return s, cp.diag(s)


def _inclusion_decay_lmi(q: cp.Expression, y: cp.Expression, s: cp.Expression,
                         alpha: cp.Parameter, inc: Inclusion, a: np.ndarray, b: np.ndarray,
                         margin: float) -> cp.Constraint:
    """(R10n) / (R10s): [[He(A Q + B G_c Y) + 2 alpha Q + B E S E' B', Y' F'],
    [F Y, -S]] < 0."""
    n, r = a.shape[0], inc.size
    top = he(a @ q + b @ inc.gc @ y) + 2 * alpha * q + inc.be @ s @ inc.be.T
    fy = inc.f @ y
    return cp.bmat([[top, fy.T], [fy, -s]]) << -margin * np.eye(n + r)


def _inclusion_bound_lmi(q: cp.Expression, y: cp.Expression, s: cp.Expression,
                         lam: cp.Parameter, wbar: float, inc: Inclusion, a: np.ndarray,
                         b: np.ndarray, margin: float) -> cp.Constraint:
    """(R11n) / (R11s): the S-procedure on |w| <= wbar and on Delta (module docstring)."""
    n, na, r = a.shape[0], b.shape[1], inc.size
    top = he(a @ q + b @ inc.gc @ y) + lam * q + inc.be @ s @ inc.be.T
    fy = inc.f @ y
    return cp.bmat([[top, wbar * b, fy.T],
                    [wbar * b.T, -lam * np.eye(na), np.zeros((na, r))],
                    [fy, np.zeros((r, na)), -s]]) << -margin * np.eye(n + na + r)


def build_robust(polytope: MismatchPolytope, options: RobustOptions,
                 initial_errors: np.ndarray, u_max: float | None,
                 integral: bool = False) -> RobustProblem:
    """Synthesis (module docstring); integral: on the state [z; e; e'] (z(0) = 0). A
    polytope with a `norm_bound` delta (not None) is posed as the norm-bounded (R10n),
    (R11n), a structured one as (R10s), (R11s), instead of one LMI pair per vertex."""
    start = time.perf_counter()
    m = options.margin
    structured = getattr(polytope, "norm_bound", None) is not None \
        or getattr(polytope, "structured", False)
    gains = [np.eye(polytope.n)] if structured else polytope.vertex_gains()
    na = gains[0].shape[0]  # actuated joints (2: the five-bar)
    a, b, i = error_system(integral, na)
    inc = inclusion(polytope, b)
    n = a.shape[0]
    q = cp.Variable((n, n), symmetric=True, name="Q")
    y = cp.Variable((na, n), name="Y")
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    parameters = {"alpha": alpha}
    expressions = {"Q": q, "Y": y}
    constraints = [q >> m * np.eye(n)]
    if inc is not None:  # (R10n) / (R10s)
        eps_d, s_d = _multipliers(inc, "eps_decay")
        expressions["eps_decay"] = eps_d
        constraints.append(_inclusion_decay_lmi(q, y, s_d, alpha, inc, a, b, m))
    else:
        for g in gains:  # (R10): B G_v Y = B (G_v Y)
            constraints += decay_lmi(q, g @ y, alpha, m, a, b)
    x0 = np.asarray(initial_errors, dtype=float)
    if integral:  # the integral starts at 0
        x0 = np.hstack([np.zeros((len(x0), na)), x0])
    if polytope.box.is_zero:  # the Lyapunov design exactly (docs/robust.md, zero uncertainty)
        gamma_u = cp.Variable(nonneg=True, name="gamma_u")
        constraints += ellipsoid_lmis(q, x0, m) + input_lmis(q, y, gamma_u, m)
        if u_max is not None:
            constraints.append(gamma_u <= u_max**2)
        expressions["gamma_u"] = gamma_u
        expressions["gamma"] = gamma_u * 0.0  # no ultimate bound: the error converges
        objective = gamma_u
        n_lmis = 2 + len(x0) + na
    else:
        lam = cp.Parameter(nonneg=True, name="lam", value=1.0)
        c0 = cp.Parameter(nonneg=True, name="c0", value=1.0)
        u2c = cp.Parameter(nonneg=True, name="u2_over_c0", value=1.0)
        parameters.update(lam=lam, c0=c0, u2_over_c0=u2c)
        gamma = cp.Variable(nonneg=True, name="gamma")
        coupling = polytope.wbar * b
        if inc is not None:  # (R11n) / (R11s)
            eps_b, s_b = _multipliers(inc, "eps_bound")
            expressions["eps_bound"] = eps_b
            constraints.append(_inclusion_bound_lmi(q, y, s_b, lam, polytope.wbar, inc, a, b,
                                                    m))
        else:
            for g in gains:
                constraints.append(_bound_lmi(he(a @ q + b @ g @ y), lam * q, coupling, lam,
                                              m))
        constraints += _box_lmis(q, polytope, gamma, m, i, na)
        c0m = cp.reshape(c0, (1, 1), order="C")
        constraints += [cp.bmat([[c0m, x[None, :]], [x[:, None], q]]) >> m * np.eye(n + 1)
                        for x in x0]  # (R14)
        constraints += input_lmis(q, y, u2c, m)
        expressions["gamma"] = gamma
        objective = gamma
        n_lmis = 1 + 2 * len(gains) + 1 + len(x0) + na
    if options.diagonal and not integral:  # joints decoupled in Q and in Y = K Q
        constraints += [q[i, j] == 0 for i, j in cross_joint(na)]
        constraints += [y[r, k] == 0 for r, k in cross_joint_gain(na)]
    problem = cp.Problem(cp.Minimize(objective), constraints)
    result = RobustProblem(problem, expressions, parameters, polytope,
                           DEFAULT_MAX_INPUT if u_max is None else u_max, n_lmis=n_lmis,
                           diagonal=options.diagonal)
    result.timings.build += time.perf_counter() - start
    return result


def build_robust_check(kp: np.ndarray, kv: np.ndarray, polytope: MismatchPolytope,
                       options: RobustOptions, ki: np.ndarray | None = None) -> RobustProblem:
    """Gain check: P with (R10), (R11), (R12) for the fixed K = -[Kp Kv] (or -[Ki Kp Kv] on
    [z; e; e'], ki given) (Schur complements in P: [[gamma I, C], [C', P]] >= 0 with C
    selecting e, and [[rho^2, e_k'], [e_k, P]] >= 0)."""
    start = time.perf_counter()
    m = options.margin
    na = np.asarray(kp).shape[0]
    a, b, i = error_system(ki is not None, na)
    n = a.shape[0]
    p = cp.Variable((n, n), symmetric=True, name="P")
    gamma = cp.Variable(nonneg=True, name="gamma")
    alpha = cp.Parameter(nonneg=True, name="alpha", value=0.0)
    lam = cp.Parameter(nonneg=True, name="lam", value=1.0)
    fixed = tuple(np.asarray(g, dtype=float) for g in (kp, kv) + (() if ki is None else (ki,)))
    k = np.hstack(([fixed[2]] if ki is not None else []) + [fixed[0], fixed[1]])
    constraints = [p >> m * np.eye(n)]
    for g in polytope.vertex_gains():
        a_cl = a - b @ g @ k
        constraints.append(he(p @ a_cl) + 2 * alpha * p << -m * np.eye(n))  # (R10)
        constraints.append(_bound_lmi(he(p @ a_cl), lam * p, p @ (polytope.wbar * b),
                                      lam, m))
    # (R12) in the scaled variable P / s, s = 1 / rho^2: P itself is of order 1 / gamma
    # (1e4 here) against box entries of order rho^2, and Clarabel, given that spread, stops
    # at twice the optimal gamma; the LMIs above are homogeneous in P, so only these change
    rho, rho_v = polytope.error_box
    s = 1.0 / rho**2
    c = np.eye(n)[i:i + na]
    constraints.append(cp.bmat([[s * gamma * np.eye(na), c], [c.T, p / s]]) >> 0)
    for kk, r in ([(k, rho) for k in range(i, i + na)]
                  + [(k, rho_v) for k in range(i + na, i + 2 * na)]):
        unit = np.eye(n)[:, kk:kk + 1]
        constraints.append(cp.bmat([[np.array([[s * r**2]]), unit.T], [unit, p / s]]) >> 0)
    problem = cp.Problem(cp.Minimize(s * gamma), constraints)
    result = RobustProblem(problem, {"P": p, "gamma": gamma}, {"alpha": alpha, "lam": lam},
                           polytope, math.inf, fixed_gains=fixed,
                           n_lmis=1 + 2 * polytope.n_vertices + 5)
    result.timings.build += time.perf_counter() - start
    return result
