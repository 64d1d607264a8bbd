"""The robust design for a robot file: design/robust.py's LMIs (R9)-(R14) on the robot's
mismatch polytope (design/robot_mismatch.py), and their independent verification in numpy.

The LMIs are the five-bar's (docs/robust.md section 4) with n x n blocks: V = x' Q^-1 x
decays at alpha at every vertex G_v = I - Delta_v, {V <= 1} is invariant and attracting
under |w| <= wbar with |e|_2 <= sqrt(gamma) on it (minimised over the searched lam, c0), and
|u_k| <= U on the invariant ellipsoid holding the start error. Verified here, nothing reused
from cvxpy: the eigenvalues at every vertex, (R9)-(R12) and (R14) recomputed in the P form,
fresh random samples of the boxes inside the polytope and (R10), (R11) at their true G, the
nominal linear error system simulated. Not here (docs/design.md, "Design for any robot"): the
five-bar's closed-loop runs at every vertex of the parameter box through the master.
"""

from __future__ import annotations

import numpy as np

from .robot_mismatch import RobotMismatch, random_mismatch
from .robot_reference import Circle
from .robust import error_system
from .robust_verify import REL_TOL, bound_lmi, closed_loops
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

MAX_VERTICES = 16  # polytope vertices (2^(n^2)): two actuated joints
N_FRESH = 100  # fresh random samples of the boxes
FRESH_SEED = 12345


def verify_robot_robust(values: dict[str, np.ndarray], mismatch: RobotMismatch, alpha: float,
                        status: str, margin: float, initial_errors: np.ndarray,
                        u_max: float | None, model, circle: Circle) -> Verification:
    v = Verification(finsler=False)
    kp, kv, p = values["Kp"], values["Kv"], values["P"]
    n = kp.shape[0]
    lam, c0, bound = float(values["lam"]), float(values["c0"]), float(values["bound"])
    b = error_system(False, n)[1]
    gains = mismatch.vertex_gains()
    check_status(v, status)
    loops = closed_loops(kp, kv, gains)
    worst = max(float(np.max(np.linalg.eigvals(a).real)) for a in loops)
    nominal = np.linalg.eigvals(closed_loops(kp, kv, [np.eye(n)])[0])
    v.eigenvalues = nominal[np.argsort(-nominal.real)]
    tol = EIG_TOL * (1.0 + alpha)
    v.add("closed-loop eigenvalues at every vertex", worst <= -alpha + tol and worst < 0.0,
          worst, f"max Re of the eigenvalues of A - B G_v K over the {len(gains)} vertices is "
                 f"{worst:.6g}, required <= -alpha = {-alpha:.6g}")
    check_margin(v, "positivity (R9)", lam_min(p), 0.0, "P = Q^-1 > 0")
    check_margin(v, "decay (R10) at every vertex",
                 min(-lam_max(he(p @ a) + 2.0 * alpha * p) for a in loops), 0.0,
                 f"He(P A_cl,v) + 2 alpha P < 0 at the {len(gains)} vertices")
    q = np.linalg.inv(p)
    if not mismatch.box.is_zero:
        check_margin(v, "ultimate bound (R11) at every vertex",
                     min(-lam_max(bound_lmi(p, a, lam, mismatch.wbar, b)) for a in loops),
                     -REL_TOL * lam_max(p), f"lam = {lam:.6g}, wbar = {mismatch.wbar:.6g}")
        reach = lam_max(q[:n, :n])
        v.add("error bound (R12)", np.sqrt(reach) <= bound, np.sqrt(reach),
              f"max |e|_2 on {{x' P x <= 1}} = {np.sqrt(reach):.6g}, certified {bound:.6g}")
        rho, rho_v = mismatch.error_box
        ratio = max(max(np.sqrt(q[k, k]) / rho for k in range(n)),
                    max(np.sqrt(q[k, k]) / rho_v for k in range(n, 2 * n)))
        v.add("ultimate set inside the error box (R12)", ratio <= 1.0, ratio,
              f"largest |x_k| on {{x' P x <= 1}} is {ratio:.4g} of the box's half-width")
        deltas, ws = random_mismatch(model, mismatch.box, circle, mismatch.error_box, N_FRESH,
                                     FRESH_SEED)
        inside, what = mismatch.contains(deltas, ws)
        v.add("polytope covers fresh samples (R7, R8)", inside, float(np.max(ws)),
              f"{N_FRESH} random points of the parameter box, the error box and the "
              f"reference: {what}")
        fresh = closed_loops(kp, kv, [np.eye(n) - d for d in deltas])
        check_margin(v, "(R10), (R11) at the fresh samples' true G",
                     min(min(-lam_max(he(p @ a) + 2.0 * alpha * p) for a in fresh),
                         min(-lam_max(bound_lmi(p, a, lam, mismatch.wbar, b)) for a in fresh)),
                     -REL_TOL * lam_max(p), f"{N_FRESH} points")
    level = max(float(x @ p @ x) for x in initial_errors)
    c = level if mismatch.box.is_zero else max(level, 1.0)
    k = np.hstack([kp, kv])
    peak = float(np.sqrt(c * np.max(np.diag(k @ q @ k.T))))
    values["certified_input"] = np.array(peak)
    if not mismatch.box.is_zero:
        v.add("initial errors in {V <= c0} (R14)", level <= c0 * (1.0 + REL_TOL), level,
              f"max x0' P x0 = {level:.6g}, c0 = {c0:.6g}")
    if u_max is not None:
        v.add("input bound (R14)", peak <= u_max * (1.0 + 1e-6), peak,
              f"max |u_k| on the invariant ellipsoid holding the start error = {peak:.6g} "
              f"rad/s^2, u_max = {u_max:.6g}")
    check_simulation(v, kp, kv, p, alpha, initial_errors, None)
    return v
