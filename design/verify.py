"""Independent verification of a design, in numpy, after the solver (docs/method.md, "Soundness").

Nothing here reuses the cvxpy expressions: the LMIs are rebuilt from the returned numbers.
Checks, each reported with its value:
  - solver status: "optimal" only ("optimal_inaccurate" is a failure);
  - closed-loop eigenvalues of [[0, I], [-Kp, -Kv]]: Hurwitz with max Re <= -alpha;
  - every LMI re-evaluated: (14) and each grouped (15) at every vertex (Theorem 1), or the
    Lyapunov/ellipsoid/input LMIs (lyapunov method), margins >= half the requested margin;
  - the unreduced condition (17) at sampled interior points of the box, with the actual
    restriction terms (this also catches bounds that do not contain a term);
  - a simulation of e'' = -Kp e - Kv e' from the initial errors: the certificate's claim
    V(t) <= V(0) e^{-2 alpha t}, hence |x(t)| <= sqrt(cond P) e^{-alpha t} |x(0)|, and the
    input bound |u_k| <= u_max when one was asked.
A Finsler certificate may lean on a restriction that the reduced error does not obey; the
restriction-free condition He(P A_cl) + 2 alpha P < 0 says whether it does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import eigh, expm

from .restrictions import N_ERROR, Restrictions, outside_bounds


def error_system_matrices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B u for x = [e; e'], e'' = u with n actuated joints."""
    a = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), np.zeros((n, n))]])
    return a, np.vstack([np.zeros((n, n)), np.eye(n)])


A_OPEN, B_IN = error_system_matrices(2)  # the five-bar's (two active joints)
EIG_TOL = 1e-8  # eigenvalue round-off allowance, times (1 + alpha)
N_INTERIOR = 400  # random interior points of the box (plus its corners)

RESTRICTION_WARNING = (
    "this Finsler certificate uses the restriction R(q_bar) [e; e'] = 0, which may not hold "
    "for this error: in reduced coordinates the two active angles are independent, so the "
    "restriction is not implied by the mechanism (docs/method.md, Soundness)")


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    value: float | None
    detail: str


@dataclass
class Verification:
    checks: list[Check] = field(default_factory=list)
    eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=complex))
    margins: dict[str, float] = field(default_factory=dict)
    relies_on_restriction: bool = False
    restriction_free_margin: float | None = None  # -lam_max(He(P A_cl) + 2 alpha P)
    simulated_input_peak: float | None = None  # max |u_k| along the simulations
    finsler: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def min_margin(self) -> float:
        return min(self.margins.values()) if self.margins else float("nan")

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def explanation(self) -> str:
        """Which checks failed and why; for Finsler designs, the restriction caveat."""
        lines = [f"check '{c.name}' failed: {c.detail}" for c in self.failures()]
        if self.finsler and self.relies_on_restriction:
            lines.append(RESTRICTION_WARNING)
        return "; ".join(lines)

    def add(self, name: str, passed: bool, value: float | None, detail: str) -> None:
        self.checks.append(Check(name, bool(passed), None if value is None else float(value),
                                 detail))


# ------------------------------------------------------------------------ building blocks
def closed_loop(kp: np.ndarray, kv: np.ndarray) -> np.ndarray:
    """A_cl = [[0, I], [-Kp, -Kv]] of e'' = u, u = -Kp e - Kv e' (eq. 16); n x n gains."""
    n = kp.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)], [-kp, -kv]])


def he(x: np.ndarray) -> np.ndarray:
    return x + x.T


def lam_max(x: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (x + x.T))[-1])


def lam_min(x: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (x + x.T))[0])


def check_status(v: Verification, status: str | None) -> None:
    if status is None:  # a given certificate (--check-certificate): no solver ran
        return
    v.add("solver status", status == "optimal", None,
          f"solver status is {status!r}; only 'optimal' is accepted")


def check_eigenvalues(v: Verification, kp: np.ndarray, kv: np.ndarray, alpha: float) -> None:
    eig = np.linalg.eigvals(closed_loop(kp, kv))
    v.eigenvalues = eig[np.argsort(-eig.real)]
    worst = float(np.max(eig.real))
    tol = EIG_TOL * (1.0 + alpha)
    hurwitz = worst < -tol if alpha == 0.0 else worst <= -alpha + tol
    text = ", ".join(f"{z.real:.6g}{z.imag:+.6g}j" for z in v.eigenvalues)
    digits = 6  # enough digits that the printed comparison is the one made
    while digits < 17 and f"{worst:.{digits}g}" == f"{-alpha:.{digits}g}":
        digits += 2
    if alpha == 0.0:
        bound = f"{'<' if hurwitz else '>='} -{tol:.2g} (negative beyond round-off)"
    else:
        bound = (f"{'<=' if hurwitz else '>'} -alpha = {-alpha:.{digits}g} (+ {tol:.2g} "
                 "round-off allowance)")
    detail = (f"eigenvalues of [[0, I], [-Kp, -Kv]] are {text}; max Re = {worst:.{digits}g} "
              + bound)
    if worst >= 0.0:
        detail += " (not Hurwitz: the closed loop is unstable)"
    elif not hurwitz:
        detail += (f" (the gains decay at {-worst:.{digits}g} 1/s, not at the certified "
                   f"{alpha:.{digits}g})")
    v.add("closed-loop eigenvalues", hurwitz, worst, detail)


def check_margin(v: Verification, name: str, margin: float, required: float,
                 what: str) -> None:
    v.margins[name] = margin
    v.add(name, margin >= required, margin,
          f"{what}: margin {margin:.3g} (required >= {required:.3g})")


def _simulation_times(eig: np.ndarray) -> np.ndarray:
    slowest = max(-float(np.max(eig.real)), 1e-2)
    return np.linspace(0.0, min(max(10.0, 10.0 / slowest), 200.0), 2001)


def check_simulation(v: Verification, kp: np.ndarray, kv: np.ndarray, p: np.ndarray,
                     alpha: float, initial_errors: np.ndarray, u_max: float | None) -> None:
    """Simulate x' = A_cl x from +-x0 (exactly, by the matrix exponential of one step)."""
    a_cl = closed_loop(kp, kv)
    times = _simulation_times(np.linalg.eigvals(a_cl))
    step = expm(a_cl * (times[1] - times[0]))
    kappa = np.sqrt(np.linalg.cond(p))
    worst_ratio, u_peak = 0.0, 0.0
    n = kp.shape[0]
    for x0 in np.vstack([initial_errors, -initial_errors]):
        x = np.empty((len(times), 2 * n))
        x[0] = x0
        for k in range(1, len(times)):
            x[k] = step @ x[k - 1]
        # log of |x(t)| / (kappa e^{-alpha t} |x0|): no overflow for large alpha
        with np.errstate(divide="ignore"):
            log_ratio = (np.log(np.linalg.norm(x, axis=1)) + alpha * times
                         - np.log(kappa * np.linalg.norm(x0)))
        worst_ratio = max(worst_ratio, float(np.exp(min(np.max(log_ratio), 700.0))))
        u = -x[:, :n] @ kp.T - x[:, n:] @ kv.T
        u_peak = max(u_peak, float(np.max(np.abs(u))))
    v.add("simulated decay", worst_ratio <= 1.0 + 1e-9, worst_ratio,
          f"simulated |x(t)| reaches {worst_ratio:.4g} times the certified envelope "
          f"sqrt(cond P) e^(-{alpha:.4g} t) |x(0)| over {times[-1]:.3g} s")
    if u_max is not None:
        v.add("simulated input bound", u_peak <= u_max * (1.0 + 1e-9), u_peak,
              f"simulated max |u_k| = {u_peak:.6g} rad/s^2 from the initial errors, "
              f"bound u_max = {u_max:.6g}")
    v.simulated_input_peak = u_peak


def ellipsoid_peak_input(kp: np.ndarray, kv: np.ndarray, p: np.ndarray,
                         initial_errors: np.ndarray) -> float:
    """max |u_k| over the smallest level set {x' P x <= c} holding the initial errors:
    sqrt(c e_k' K P^-1 K' e_k), K = [Kp Kv]."""
    k = np.hstack([kp, kv])
    c = max(float(x0 @ p @ x0) for x0 in initial_errors)
    return float(np.sqrt(c * np.max(np.diag(k @ np.linalg.solve(p, k.T)))))


# ------------------------------------------------------------------------ Theorem 1
def _product_key(bits_i: tuple[int, ...], bits_j: tuple[int, ...]) -> tuple:
    """w_i w_j as a monomial: per coordinate, the unordered pair of weight indices."""
    return tuple(tuple(sorted(pair)) for pair in zip(bits_i, bits_j, strict=True))


def grouped_restriction_terms(restrictions: Restrictions, n_all: np.ndarray
                              ) -> list[np.ndarray]:
    """For every group g of vertex pairs with the same product w_i w_j (eq. 15), the mean
    (1/|g|) sum_{(i, j) in g} He(N_j R_i); a group's LMI is He(P A_cl) + 2 alpha P + this."""
    vr = restrictions.vertex_matrices()
    bits = [restrictions.vertex_bits(i) for i in range(restrictions.n_vertices)]
    sums: dict[tuple, np.ndarray] = {}
    counts: dict[tuple, int] = {}
    for i, bi in enumerate(bits):
        for j, bj in enumerate(bits):
            key = _product_key(bi, bj)
            term = he(n_all[j] @ vr[i]) if restrictions.m else np.zeros((4, 4))
            sums[key] = sums.get(key, 0.0) + term
            counts[key] = counts.get(key, 0) + 1
    return [s / counts[k] for k, s in sums.items()]


def lyapunov_matrix(values: dict[str, np.ndarray]) -> np.ndarray:
    """P = [[P1, P2], [P2, P2]] of eq. (14)."""
    p1, p2 = values["P1"], values["P2"]
    return np.block([[p1, p2], [p2, p2]])


def certified_decay_rate(values: dict[str, np.ndarray], restrictions: Restrictions,
                         margin: float) -> float:
    """Largest alpha for which (15) holds at every vertex with margin >= margin / 2 (the
    verification's requirement), for the given P1, P2, gains and N; -inf if (14) fails.

    Each group's LMI X_g + 2 alpha P <= -(margin/2) I is linear in alpha with P > 0, so its
    largest alpha is the smallest generalised eigenvalue of (-(X_g + margin/2 I), 2 P)."""
    p = lyapunov_matrix(values)
    if lam_min(p) < 0.5 * margin:
        return -np.inf
    pa = p @ closed_loop(values["Kp"], values["Kv"])
    shift = he(pa) + 0.5 * margin * np.eye(4)
    return min(float(eigh(-(shift + h), 2.0 * p, eigvals_only=True)[0])
               for h in grouped_restriction_terms(restrictions, values["N"]))


def verify_theorem1(values: dict[str, np.ndarray], restrictions: Restrictions, alpha: float,
                    status: str | None, margin: float, finsler: bool,
                    initial_errors: np.ndarray, u_max: float | None = None,
                    seed: int = 0) -> Verification:
    v = Verification(finsler=finsler)
    p2, kp, kv = values["P2"], values["Kp"], values["Kv"]
    n_all = values["N"]  # (2^p, 2n, m)
    p = lyapunov_matrix(values)
    pa = p @ closed_loop(kp, kv)  # = [[M1, P1 + M2], [M1, P2 + M2]] with M = -P2 K
    base = he(pa) + 2.0 * alpha * p
    check_status(v, status)
    check_eigenvalues(v, kp, kv, alpha)
    check_margin(v, "positivity (14)", lam_min(p), 0.5 * margin, "P = [[P1, P2], [P2, P2]] > 0")

    # (15): He(P A_cl) + 2 alpha P plus each group's mean of He(N_j R_i)
    groups = grouped_restriction_terms(restrictions, n_all)
    grouped = min(-lam_max(base + h) for h in groups)
    check_margin(v, "grouped LMIs (15) at every vertex", grouped, 0.5 * margin,
                 f"{len(groups)} grouped LMIs over {restrictions.n_vertices} vertices")

    # (17) at sampled points: N(q_bar) = sum_j w_j N_j, R(q_bar) with the true terms
    box = restrictions.box.intervals()
    rng = np.random.default_rng(seed)
    corners = np.array(np.meshgrid(*box, indexing="ij")).reshape(4, -1).T
    points = np.vstack([corners, box[:, 0] + rng.random((N_INTERIOR, 4)) * np.ptp(box, axis=1)])
    outside, mats = None, ([] if restrictions.m else [base])  # base: no restriction at all
    for q in points if restrictions.m else ():
        z = restrictions.term_values(q)
        if np.any(outside_bounds(z, restrictions.bounds)):
            outside = (q, z)
            break
        n_q = np.tensordot(restrictions.vertex_weights(q), n_all, axes=1)
        mats.append(base + he(n_q @ restrictions.evaluate(q)))
    worst = -float(np.max(np.linalg.eigvalsh(np.array(mats))[:, -1]))
    if outside is not None:
        v.add("unreduced condition (17) at interior points", False, None,
              f"restriction terms {np.round(outside[1], 6).tolist()} at q_bar = "
              f"{np.round(outside[0], 6).tolist()} leave their bounds: the polytope does not "
              "cover the box")
    else:
        check_margin(v, "unreduced condition (17) at interior points", worst, 0.0,
                     f"{len(points)} points of the box (corners and random)")

    free = -lam_max(base)
    v.restriction_free_margin = free
    v.relies_on_restriction = free <= 0.0
    if finsler:
        # The restriction is not implied by the mechanism (docs/method.md, Soundness): a P that
        # decreases only where it holds proves nothing about the error system, so the
        # certificate must also stand without it (which makes a decay rate or input bound
        # derived from P trustworthy), whatever the eigenvalues say about these gains.
        v.add("Lyapunov decrease without the restriction", not v.relies_on_restriction, free,
              f"He(P A_cl) + 2 alpha P has max eigenvalue {-free:.3g} "
              + (">= 0: V decreases only where the restriction holds"
                 if v.relies_on_restriction else "< 0"))
    if u_max is not None:
        rho, sigma = float(values["rho"]), float(values["sigma"])
        m = np.hstack([-p2 @ kp, -p2 @ kv])
        inp = min([lam_min(np.block([[rho * p2, m], [m.T, p]]))] +
                  [lam_min(np.block([[np.array([[sigma]]), np.eye(2)[k:k + 1]],
                                     [np.eye(2)[:, k:k + 1], p2]])) for k in range(N_ERROR)])
        check_margin(v, "input-bound LMIs (Remark 2)", inp, 0.5 * margin,
                     f"[[rho P2, M], [M', P]] >= 0, [[sigma, e_k'], [e_k, P2]] >= 0 with "
                     f"rho = {rho:.4g}, sigma = {sigma:.4g}")
        check_input_bound(v, kp, kv, p, initial_errors, u_max)
    check_simulation(v, kp, kv, p, alpha, initial_errors, u_max)
    return v


def check_input_bound(v: Verification, kp: np.ndarray, kv: np.ndarray, p: np.ndarray,
                      initial_errors: np.ndarray, u_max: float) -> None:
    """Remark 2 semantically: the initial errors in {x' P x <= 1}, |u_k| <= u_max on it."""
    level = max(float(x0 @ p @ x0) for x0 in initial_errors)
    v.add("ellipsoid contains the initial errors", level <= 1.0, level,
          f"max x0' P x0 = {level:.6g} (must be <= 1)")
    peak = ellipsoid_peak_input(kp, kv, p, initial_errors)
    v.add("input bound on the ellipsoid", peak <= u_max, peak,
          f"max |u_k| on the invariant ellipsoid = {peak:.6g} rad/s^2, u_max = {u_max:.6g}")


# ------------------------------------------------------------------------ lyapunov method
def verify_lyapunov(values: dict[str, np.ndarray], alpha: float, status: str, margin: float,
                    initial_errors: np.ndarray, u_max: float | None = None) -> Verification:
    """values: Kp, Kv and either Q, Y (synthesis, x' Q^-1 x) or P (gain check, x' P x)."""
    v = Verification(finsler=False)
    kp, kv = values["Kp"], values["Kv"]
    n = kp.shape[0]  # actuated joints (2 for the five-bar; any n for a robot file)
    a_open, b_in = error_system_matrices(n)
    a_cl = closed_loop(kp, kv)
    check_status(v, status)
    check_eigenvalues(v, kp, kv, alpha)
    if "Q" in values:
        q, y = values["Q"], values["Y"]
        check_margin(v, "positivity Q > 0", lam_min(q), 0.5 * margin, "Q = P^-1 > 0")
        check_margin(v, "decay LMI He(A Q + B Y) + 2 alpha Q < 0",
                     -lam_max(he(a_open @ q + b_in @ y) + 2.0 * alpha * q), 0.5 * margin,
                     "at the returned Q, Y")
        p = np.linalg.inv(q)
        ell = min(lam_min(np.block([[np.ones((1, 1)), x0[None, :]], [x0[:, None], q]]))
                  for x0 in initial_errors)
        check_margin(v, "ellipsoid LMIs", ell, 0.5 * margin, "[[1, x0'], [x0, Q]] > 0")
        gamma = float(values["gamma"])
        inp = min(lam_min(np.block([[np.array([[gamma]]), y[k:k + 1]], [y[k:k + 1].T, q]]))
                  for k in range(n))
        check_margin(v, "input LMIs", inp, 0.5 * margin, "[[gamma, e_k' Y], [Y' e_k, Q]] > 0")
        if u_max is not None:
            v.add("gamma <= u_max^2", gamma <= u_max**2, gamma,
                  f"certified peak input sqrt(gamma) = {np.sqrt(gamma):.6g}, u_max = {u_max:.6g}")
    else:
        p = values["P"]
        check_margin(v, "positivity P > 0", lam_min(p), 0.5 * margin, "P > 0")
    check_margin(v, "decay He(P A_cl) + 2 alpha P < 0",
                 -lam_max(he(p @ a_cl) + 2.0 * alpha * p), 0.0,
                 "recomputed with P = Q^-1 and the returned gains")
    if u_max is not None:
        check_input_bound(v, kp, kv, p, initial_errors, u_max)
    check_simulation(v, kp, kv, p, alpha, initial_errors, u_max)
    return v
