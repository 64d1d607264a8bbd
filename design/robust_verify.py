"""Independent verification of a robust design (docs/robust.md; design/verify.py's rules).

Nothing reuses the cvxpy expressions: everything is rebuilt in numpy from the returned
gains, P = Q^-1, lam, c0, gamma and the polytope. Checks:
  - solver status "optimal";
  - closed-loop eigenvalues of A - B G_v K at every vertex: max Re <= -alpha;
  - (R9)-(R12), (R14) re-evaluated at every vertex, in the P form (the solver's were in Q);
  - fresh random points of Theta x Omega x reference (another seed than the bounds'): the
    true Delta inside its intervals, |w| <= wbar, and (R10), (R11) with the true G;
  - norm-bounded form (design/robust.py's (R10n), (R11n)): those two LMIs recomputed in the P
    form with the returned multipliers, the eigenvalues and (R10), (R11) at N_BALL matrices
    of the sphere ||Delta||_2 = delta, and the fresh samples' true ||Delta||_2 <= delta;
  - the nominal linear error system simulated from the initial errors (verify.py);
  - then (api) the nonlinear closed loop at every vertex of Theta: max |e|_2 on the settle
    window within the certified bound and the error inside the box (the runs:
    cosim/pipeline/robust_vertices.py, given to the design as its vertex runner).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference

from .robust import Inclusion, error_system, full_gain, inclusion
from .uncertainty import MismatchPolytope, random_mismatch
from .verify import (
    EIG_TOL,
    Verification,
    check_margin,
    check_simulation,
    check_status,
    he,
    lam_max,
    lam_min,
)
from .vertex_runs import VertexRun

N_FRESH = 400  # fresh random points of the boxes
FRESH_SEED = 12345
REL_TOL = 1e-9  # round-off allowance on the recomputed bounds
N_BALL = 200  # samples of the sphere ||Delta||_2 = delta (the norm-bounded form)
BALL_SEED = 2468
# fresh samples: (Delta (k, n, n), |w| (k,)) at random points of the boxes and the reference
Sampler = Callable[[], tuple[np.ndarray, np.ndarray]]


def closed_loops(kp: np.ndarray, kv: np.ndarray, gains: list[np.ndarray],
                 ki: np.ndarray | None = None) -> list[np.ndarray]:
    """A - B G K, K = [Kp Kv] (u = -K x), or on [z; e; e'] with K = [Ki Kp Kv], for each G
    (n x n gains: n actuated joints)."""
    a, b, _ = error_system(ki is not None, np.asarray(kp).shape[0])
    k = np.hstack(([ki] if ki is not None else []) + [kp, kv])
    return [a - b @ g @ k for g in gains]


def bound_lmi(p: np.ndarray, a_cl: np.ndarray, lam: float, wbar: float,
              b: np.ndarray | None = None) -> np.ndarray:
    """(R11) in the P form: [[He(P A_cl) + lam P, wbar P B], [wbar B' P, -lam I]] (b: the
    error system's input matrix; default the five-bar's, [e; e'] or [z; e; e'])."""
    b = error_system(a_cl.shape[0] == 6)[1] if b is None else b
    c = wbar * p @ b
    return np.block([[he(p @ a_cl) + lam * p, c], [c.T, -lam * np.eye(b.shape[1])]])


def vertex_name(run: VertexRun) -> str:
    return ", ".join(f"{n}={v:.6g}" for n, v in run.plant.items()) or "the nominal plant"


def fivebar_sampler(nominal: FiveBarParameters, reference: CircleReference,
                    polytope: MismatchPolytope, count: int = N_FRESH,
                    seed: int = FRESH_SEED) -> Sampler:
    """The five-bar's fresh samples: `count` random points of Theta x Omega x reference."""
    return lambda: random_mismatch(nominal, reference, polytope.box, polytope.error_box,
                                   count, seed)


def ball_deltas(n: int, delta: float, count: int = N_BALL, seed: int = BALL_SEED
                ) -> list[np.ndarray]:
    """`count` n x n matrices on the sphere ||Delta||_2 = delta (the norm-bounded form's
    worst case is on it): U diag(s) V' with U, V random orthogonal, s_1 = 1 and the other
    singular values uniform in [-1, 1]; +-delta I first."""
    rng = np.random.default_rng(seed)
    out = [delta * np.eye(n), -delta * np.eye(n)]
    while len(out) < count:
        u = np.linalg.qr(rng.standard_normal((n, n)))[0]
        w = np.linalg.qr(rng.standard_normal((n, n)))[0]
        s = np.concatenate([[1.0], 2.0 * rng.random(n - 1) - 1.0])
        out.append(delta * u @ np.diag(s) @ w.T)
    return out


def inclusion_decay_lmi(p: np.ndarray, a_c: np.ndarray, inc: Inclusion, k: np.ndarray,
                        alpha: float, s: np.ndarray) -> np.ndarray:
    """(R10n) / (R10s) in the P form, the -S block eliminated (Schur complement, equivalent
    as S > 0): He(P A_c) + 2 alpha P + P B E S E' B' P + K' F' S^-1 F K <= 0, A_c = A + B G_c K
    (the norm ball: G_c = I, E = I, F = delta I, S = eps I). This form is at the scale of P,
    where the block form's eigenvalues near -eps (1e-4) would hide a violation below the
    round-off allowance."""
    pbe, fk = p @ inc.be, inc.f @ k
    return he(p @ a_c) + 2.0 * alpha * p + (pbe * s) @ pbe.T + fk.T @ (fk / s[:, None])


def inclusion_bound_lmi(p: np.ndarray, a_c: np.ndarray, b: np.ndarray, inc: Inclusion,
                        k: np.ndarray, lam: float, wbar: float, s: np.ndarray) -> np.ndarray:
    """(R11n) / (R11s) in the P form, its -lam I and -S blocks eliminated (Schur complement):
    He(P A_c) + lam P + P B E S E' B' P + (wbar^2 / lam) P B B' P + K' F' S^-1 F K <= 0."""
    pbe, pb, fk = p @ inc.be, p @ b, inc.f @ k
    return (he(p @ a_c) + lam * p + (pbe * s) @ pbe.T + wbar**2 / lam * pb @ pb.T
            + fk.T @ (fk / s[:, None]))


def _multipliers(values: dict[str, np.ndarray], name: str, inc: Inclusion) -> np.ndarray:
    """The returned S-procedure multipliers as the diagonal of S (eps for a full block)."""
    return np.broadcast_to(np.asarray(values[name], dtype=float), (inc.size,)).copy()


def verify_robust(values: dict[str, np.ndarray], polytope, alpha: float, status: str,
                  margin: float, initial_errors: np.ndarray, u_max: float | None,
                  sampler: Sampler, report_input: bool = False) -> Verification:
    """The robust design's independent verification (module docstring) for n actuated
    joints: `polytope` a MismatchPolytope (the five-bar) or a robot's RobotMismatch, in the
    polytope form or, with a `norm_bound`, the norm-bounded one; `sampler()` the fresh
    samples (Delta (k, n, n), |w| (k,)). values["certified_input"] is set when an input bound
    is asked, the box is zero or report_input."""
    v = Verification(finsler=False)
    kp, kv, p, ki = values["Kp"], values["Kv"], values["P"], values.get("Ki")
    n = kp.shape[0]
    lam, c0, bound = float(values["lam"]), float(values["c0"]), float(values["bound"])
    a_open, b, i = error_system(ki is not None, n)  # i: e's place in the state
    if ki is not None:  # the integral starts at 0
        initial_errors = np.hstack([np.zeros((len(initial_errors), n)), initial_errors])
    delta = getattr(polytope, "norm_bound", None)
    inc = inclusion(polytope, b)
    if delta is None:  # the polytope, or the structured form's entry box: every vertex
        gains, where = polytope.vertex_gains(), "every vertex"
        sets = f"the {len(gains)} vertices"
    else:  # the ball ||Delta||_2 <= delta: the LMIs at its sphere's samples
        gains, where = [np.eye(n) - d for d in ball_deltas(n, delta)], "the Delta ball"
        sets = f"{len(gains)} Delta with ||Delta||_2 = delta = {delta:.6g}"
    check_status(v, status)
    loops = closed_loops(kp, kv, gains, ki)
    eig = [np.linalg.eigvals(a) for a in loops]
    worst = max(float(np.max(e.real)) for e in eig)
    nominal_eig = np.linalg.eigvals(closed_loops(kp, kv, [np.eye(n)], ki)[0])
    v.eigenvalues = nominal_eig[np.argsort(-nominal_eig.real)]
    which = int(np.argmax([np.max(e.real) for e in eig]))
    tol = EIG_TOL * (1.0 + alpha)
    if delta is None:
        v.add("closed-loop eigenvalues at every vertex", worst <= -alpha + tol and worst < 0.0,
              worst, f"max Re of the eigenvalues of A - B G_v K over the {len(gains)} "
                     f"vertices is {worst:.6g} (vertex {which}), required <= -alpha = "
                     f"{-alpha:.6g}")
    else:
        v.add("closed-loop eigenvalues on the Delta ball", worst <= -alpha + tol
              and worst < 0.0, worst, f"max Re of the eigenvalues of A - B (I - Delta) K over "
              f"{sets} is {worst:.6g} (sample {which}), required <= -alpha = {-alpha:.6g}")
    check_margin(v, "positivity (R9)", lam_min(p), 0.0, "P = Q^-1 > 0")
    check_margin(v, f"decay (R10) at {where}",
                 min(-lam_max(he(p @ a) + 2.0 * alpha * p) for a in loops), 0.0,
                 f"He(P A_cl,v) + 2 alpha P < 0 at {sets}")
    q = np.linalg.inv(p)
    kx = -full_gain({g: values[g] for g in ("Kp", "Kv", "Ki") if g in values})  # u = -kx x
    form, tag = ("norm-bounded", "n") if delta is not None else ("structured", "s")
    if inc is not None:
        a_c = a_open - b @ inc.gc @ kx  # the closed loop at Delta_c (A + B G_c K)
        s_d = _multipliers(values, "eps_decay", inc)
        what = f"delta = {delta:.6g}" if delta is not None else f"{inc.size} entry blocks"
        check_margin(v, f"{form} decay (R10{tag})",
                     -lam_max(inclusion_decay_lmi(p, a_c, inc, -kx, alpha, s_d)),
                     -REL_TOL * lam_max(p),
                     f"{what}, multipliers {float(np.min(s_d)):.6g} .. {float(np.max(s_d)):.6g}")
    if not polytope.box.is_zero:
        if inc is not None:
            s_b = _multipliers(values, "eps_bound", inc)
            check_margin(v, f"{form} ultimate bound (R11{tag})",
                         -lam_max(inclusion_bound_lmi(p, a_c, b, inc, -kx, lam, polytope.wbar,
                                                      s_b)),
                         -REL_TOL * lam_max(p),
                         f"lam = {lam:.6g}, wbar = {polytope.wbar:.6g}, {what}, multipliers "
                         f"{float(np.min(s_b)):.6g} .. {float(np.max(s_b)):.6g}")
        check_margin(v, f"ultimate bound (R11) at {where}",
                     min(-lam_max(bound_lmi(p, a, lam, polytope.wbar, b)) for a in loops),
                     -REL_TOL * lam_max(p), f"lam = {lam:.6g}, wbar = {polytope.wbar:.6g}")
        reach = lam_max(q[i:i + n, i:i + n])
        v.add("error bound (R12)", np.sqrt(reach) <= bound, np.sqrt(reach),
              f"max |e|_2 on {{x' P x <= 1}} = {np.sqrt(reach):.6g} rad, certified "
              f"{bound:.6g}")
        rho, rho_v = polytope.error_box
        box_ratio = max(max(np.sqrt(q[k, k]) / rho for k in range(i, i + n)),
                        max(np.sqrt(q[k, k]) / rho_v for k in range(i + n, i + 2 * n)))
        v.add("ultimate set inside the error box (R12)", box_ratio <= 1.0, box_ratio,
              f"largest |x_k| on {{x' P x <= 1}} is {box_ratio:.4g} of the box's half-width")
        deltas, ws = sampler()
        inside, what = polytope.contains(deltas, ws)
        v.add("polytope covers fresh samples (R7, R8)", inside, float(np.max(ws)),
              f"{len(ws)} random points of the parameter box, the error box and the "
              f"reference: {what}")
        fresh = closed_loops(kp, kv, [np.eye(n) - d for d in deltas], ki)
        check_margin(v, "(R10), (R11) at the fresh samples' true G",
                     min(min(-lam_max(he(p @ a) + 2.0 * alpha * p) for a in fresh),
                         min(-lam_max(bound_lmi(p, a, lam, polytope.wbar, b)) for a in fresh)),
                     -REL_TOL * lam_max(p), f"{len(ws)} points")
    if u_max is not None or polytope.box.is_zero or report_input:
        level = max(float(x @ p @ x) for x in initial_errors)
        # the smallest invariant level set holding x0: {V <= level} without a disturbance,
        # {V <= max(level, 1)} with one (R13: only levels >= 1 are invariant)
        c = level if polytope.box.is_zero else max(level, 1.0)
        peak = float(np.sqrt(c * np.max(np.diag(kx @ q @ kx.T))))
        values["certified_input"] = np.array(peak)
        if not polytope.box.is_zero:
            v.add("initial errors in {V <= c0} (R14)", level <= c0 * (1.0 + REL_TOL), level,
                  f"max x0' P x0 = {level:.6g}, c0 = {c0:.6g}")
        if u_max is not None:
            v.add("input bound (R14)", peak <= u_max * (1.0 + 1e-6), peak,
                  f"max |u_k| on the invariant ellipsoid holding the initial errors = "
                  f"{peak:.6g} rad/s^2, u_max = {u_max:.6g}")
    if ki is None:  # verify.py's simulation is of [e; e']; the co-simulation covers both
        check_simulation(v, kp, kv, p, alpha, initial_errors, None)
    return v


def check_vertex_runs(v: Verification, runs: list[VertexRun], bound: float | None,
                      polytope: MismatchPolytope, tau_max: float | None = None) -> None:
    """The nonlinear closed loop at every vertex: no failure, the plant instance holding the
    vertex's parameters (the controller the nominal ones), error in the box on the window,
    max |e|_2 within the certified bound (None: nothing certified to compare), and with a
    torque limit tau_max no clipped torque on the window (the certificate assumes none)."""
    rho, rho_v = polytope.error_box
    for i, r in enumerate(runs):
        name = f"vertex {i} ({vertex_name(r)})"
        if r.failure is not None:
            v.add("co-simulation at every vertex", False, None,
                  f"{name}: the run failed: {r.failure}")
            return
        if r.received is not None:
            wrong = [f"plant.{n} = {r.received[f'plant.{n}']:.9g} (vertex {x:.9g})"
                     for n, x in r.plant.items() if r.received[f"plant.{n}"] != x]
            wrong += [f"controller.{n} = {r.received[f'controller.{n}']:.9g} (nominal "
                      f"{x / (1.0 + dk):.9g})"
                      for (n, x), dk in zip(r.plant.items(), r.d, strict=True)
                      if not math.isclose(r.received[f"controller.{n}"], x / (1.0 + dk),
                                          rel_tol=1e-12)]
            if wrong:
                v.add("co-simulation at every vertex", False, None,
                      f"{name}: the instances report {', '.join(wrong)}: the run did not "
                      "co-simulate this vertex")
                return
        if tau_max is not None and r.settle_peak_torque >= tau_max:
            v.add("co-simulation at every vertex", False, r.settle_peak_torque,
                  f"{name}: on [{r.window[0]:g}, {r.window[1]:g}] s the torque reaches the "
                  f"limit tau_max = {tau_max:g} N.m (clipped): the certificate assumes no "
                  "saturation there")
            return
        if not polytope.box.is_zero and (r.max_error_component > rho
                                         or r.max_error_rate > rho_v):
            v.add("co-simulation at every vertex", False, r.max_error_component,
                  f"{name}: on [{r.window[0]:g}, {r.window[1]:g}] s the error leaves the box "
                  f"(max |e_k| {r.max_error_component:.3g} rad vs {rho}, max |e'_k| "
                  f"{r.max_error_rate:.3g} rad/s vs {rho_v}): the certificate does not apply")
            return
        if bound is not None and r.max_error > bound:
            v.add("co-simulation at every vertex", False, r.max_error,
                  f"{name}: measured max |e|_2 = {r.max_error:.6g} rad on "
                  f"[{r.window[0]:g}, {r.window[1]:g}] s exceeds the certified bound "
                  f"{bound:.6g} rad")
            return
    worst = max(runs, key=lambda r: r.max_error)
    v.add("co-simulation at every vertex", True, worst.max_error,
          f"{len(runs)} plants: worst max |e|_2 = {worst.max_error:.6g} rad on "
          f"[{worst.window[0]:g}, {worst.window[1]:g}] s at {vertex_name(worst)}"
          + (f", certified {bound:.6g}" if bound is not None else "")
          + (f"; the controller clipping at tau_max = {tau_max:g} N.m, peak |tau| on the "
             f"window {max(r.settle_peak_torque for r in runs):.4g} N.m"
             if tau_max is not None else ""))
