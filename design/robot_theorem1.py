"""Theorem 1 for any robot file: restrictions from its closure, the count guard, the LMIs of
design/theorem1.py for n coordinates, and the independent verification, generalised.

`theorem1_robot(robot_xml, box, choice, limit)` says the count before solving, refuses above
the limit (TooManyLmis, a SpecificationError: exit 2), solves, verifies in numpy and returns
the gains with a report, or raises DesignRejected (exit 3) when the verification fails.
`assess_relaxation` answers, per robot and box, whether Finsler's relaxation is vacuous,
unsound or useful there (docs/design.md, "Theorem 1 for the 3-RRR").

The verification is the five-bar's (design/verify.py) for n coordinates: the solver status;
the eigenvalues of [[0, I], [-Kp, -Kv]]; (14) and every grouped (15) re-evaluated from the
returned numbers; the unreduced condition (17) at random points of the box with the true
terms (which also catches bounds that miss a term); for Finsler designs the Lyapunov decrease
without the restriction; a simulation of the linear error system. Choice "all" adds what the
robot really obeys: with motors on the actuated joints only, the computed torque of eq. (2) is
applied through S^T, and linearised about a configuration the actuated error obeys
e_a'' = -M~^-1 S^T M (Kp S e_a + Kv S e_a'); its frozen eigenvalues must be Hurwitz at the
robot's start and at sampled assembled configurations of the box.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from fmu_src.robot.dynamics import mass_matrix
from fmu_src.robot.errors import RobotError
from fmu_src.robot.reduction import projection, solve_passive, split
from fmu_src.robot.simulation import consistent_start

from .errors import DesignRejected, InfeasibleSpecification, SpecificationError
from .restrictions import outside_bounds
from .robot_restrictions import (
    LMI_LIMIT,
    RobotRestrictions,
    count_line,
    guard_count,
    lmi_count,
    load_robot,
    robot_restrictions,
)
from .solving import Attempt, Timings, bisect_decay
from .theorem1 import Theorem1Options, build_theorem1
from .verify import (
    EIG_TOL,
    RESTRICTION_WARNING,
    Verification,
    check_margin,
    check_status,
    grouped_restriction_terms,
    he,
    lam_max,
    lam_min,
)

N_INTERIOR = 400  # random points of the box for (17), plus the start
N_CONFIGURATIONS = 40  # assembled configurations for the induced reduced loop (choice all)
DECAY_LIMIT = 1e3


# ------------------------------------------------------------------------ verification
def closed_loop(kp: np.ndarray, kv: np.ndarray) -> np.ndarray:
    """A_cl = [[0, I], [-Kp, -Kv]] for e of any size n."""
    n = kp.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n)], [-kp, -kv]])


def _check_eigenvalues(v: Verification, a_cl: np.ndarray, alpha: float, name: str,
                       what: str) -> float:
    eig = np.linalg.eigvals(a_cl)
    worst = float(np.max(eig.real))
    tol = EIG_TOL * (1.0 + alpha)
    ok = worst < -tol if alpha == 0.0 else worst <= -alpha + tol
    v.add(name, ok, worst, f"{what}: max Re eigenvalue {worst:.6g} (required "
          + (f"< -{tol:.2g})" if alpha == 0.0 else f"<= -alpha = {-alpha:.6g})")
          + ("; not Hurwitz: the closed loop is unstable" if worst >= 0.0 else ""))
    return worst


def _simulate(v: Verification, a_cl: np.ndarray, p: np.ndarray, alpha: float) -> None:
    """x' = A_cl x from +-e_k (unit position errors): |x(t)| <= sqrt(cond P) e^-at |x0|."""
    n2 = a_cl.shape[0]
    slowest = max(-float(np.max(np.linalg.eigvals(a_cl).real)), 1e-2)
    times = np.linspace(0.0, min(max(10.0, 10.0 / slowest), 200.0), 2001)
    step = expm(a_cl * (times[1] - times[0]))
    kappa = np.sqrt(np.linalg.cond(p))
    worst = 0.0
    for k in range(n2 // 2):
        for sign in (1.0, -1.0):
            x = np.zeros(n2)
            x[k] = sign
            peak = 0.0
            for i, t in enumerate(times):
                if i:
                    x = step @ x
                with np.errstate(over="ignore"):
                    peak = max(peak, float(np.linalg.norm(x) * np.exp(min(alpha * t, 700.0))))
            worst = max(worst, peak / kappa)
    v.add("simulated decay", worst <= 1.0 + 1e-9, worst,
          f"simulated |x(t)| reaches {worst:.4g} times the certified envelope "
          f"sqrt(cond P) e^(-{alpha:.4g} t) |x(0)| over {times[-1]:.3g} s")


def _assembled_configurations(rr: RobotRestrictions, count: int, seed: int) -> list[np.ndarray]:
    """The start and assemblies at random actuated coordinates of the box (Newton from the
    start's passive coordinates, the same assembly mode), kept when inside the box."""
    model = rr.model
    q0 = np.array(consistent_start(model).q)
    out = [q0]
    rng = np.random.default_rng(seed)
    qa0, qp0 = split(model, list(q0))
    lo, hi = np.array(rr.box.lo), np.array(rr.box.hi)
    act = list(model.actuated)
    for _ in range(4 * count):
        if len(out) > count:
            break
        qa = lo[act] + rng.random(len(act)) * (hi[act] - lo[act])
        qa = np.asarray(qa0) + 0.5 * (qa - np.asarray(qa0))  # stay near the start's mode
        try:
            qp, _ = solve_passive(model, list(qa), qp0)
        except RobotError:
            continue
        q = np.array(q0)
        q[act] = qa
        q[list(model.passive)] = qp
        if np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12):
            out.append(q)
    return out


def check_induced_loop(v: Verification, rr: RobotRestrictions, kp: np.ndarray,
                       kv: np.ndarray, seed: int = 0) -> None:
    """Choice all: the n x n gains act on the robot through S^T (motors on the actuated joints
    only); linearised, e_a'' = -M~^-1 S^T M (Kp S e_a + Kv S e_a') must be stable."""
    model = rr.model
    worst, at = -np.inf, None
    configs = _assembled_configurations(rr, N_CONFIGURATIONS, seed)
    for q in configs:
        s = projection(model, list(q))
        m = np.array(mass_matrix(model, list(q)), dtype=float)
        mt = s.T @ m @ s
        kpr = np.linalg.solve(mt, s.T @ m @ kp @ s)
        kvr = np.linalg.solve(mt, s.T @ m @ kv @ s)
        w = float(np.max(np.linalg.eigvals(closed_loop(kpr, kvr)).real))
        if w > worst:
            worst, at = w, q
    ok = worst < -EIG_TOL
    v.add("induced reduced closed loop (motors on the actuated joints)", ok, worst,
          f"e_a'' = -M~^-1 S^T M (Kp S e_a + Kv S e_a') at {len(configs)} assembled "
          f"configurations: largest Re eigenvalue {worst:.6g}"
          + ("" if ok else f" at q = {np.round(at, 4).tolist()} (unstable on the robot)"))


def verify_robot_theorem1(values: dict[str, np.ndarray], rr: RobotRestrictions, alpha: float,
                          status: str | None, margin: float, finsler: bool,
                          seed: int = 0) -> Verification:
    """The five-bar's verification (design/verify.verify_theorem1) for n coordinates."""
    restrictions = rr.restrictions
    v = Verification(finsler=finsler)
    kp, kv = values["Kp"], values["Kv"]
    n = kp.shape[0]
    p = np.block([[values["P1"], values["P2"]], [values["P2"], values["P2"]]])
    a_cl = closed_loop(kp, kv)
    base = he(p @ a_cl) + 2.0 * alpha * p
    check_status(v, status)
    v.eigenvalues = np.linalg.eigvals(a_cl)
    _check_eigenvalues(v, a_cl, alpha, "closed-loop eigenvalues",
                       f"[[0, I], [-Kp, -Kv]] ({2 * n} x {2 * n})")
    check_margin(v, "positivity (14)", lam_min(p), 0.5 * margin, "P = [[P1, P2], [P2, P2]] > 0")
    n_all = values["N"]
    groups = grouped_restriction_terms(restrictions, n_all)
    check_margin(v, "grouped LMIs (15) at every vertex",
                 min(-lam_max(base + h) for h in groups), 0.5 * margin,
                 f"{len(groups)} grouped LMIs over {restrictions.n_vertices} vertices")
    box = restrictions.box.intervals()
    rng = np.random.default_rng(seed)
    q0 = np.array(consistent_start(rr.model).q)
    points = np.vstack([np.concatenate([q0, q0]),
                        box[:, 0] + rng.random((N_INTERIOR, len(box))) * np.ptp(box, axis=1)])
    worst, outside = np.inf, None
    for q in points:
        z = restrictions.term_values(q)
        if np.any(outside_bounds(z, restrictions.bounds)):
            outside = (q, z)
            break
        n_q = np.tensordot(restrictions.vertex_weights(q), n_all, axes=1)
        worst = min(worst, -lam_max(base + he(n_q @ restrictions.evaluate(q))))
    if outside is not None:
        v.add("unreduced condition (17) at interior points", False, None,
              f"restriction terms {np.round(outside[1], 6).tolist()} leave their bounds: the "
              "polytope does not cover the box")
    else:
        check_margin(v, "unreduced condition (17) at interior points", worst, 0.0,
                     f"{len(points)} points of the box (the start and random)")
    free = -lam_max(base)
    v.restriction_free_margin = free
    v.relies_on_restriction = free <= 0.0
    if finsler:
        v.add("Lyapunov decrease without the restriction", not v.relies_on_restriction, free,
              f"He(P A_cl) + 2 alpha P has max eigenvalue {-free:.3g} "
              + (">= 0: V decreases only where the restriction holds"
                 if v.relies_on_restriction else "< 0"))
        if v.relies_on_restriction:
            v.warnings.append(RESTRICTION_WARNING)
    _simulate(v, a_cl, p, alpha)
    if rr.choice == "all":
        check_induced_loop(v, rr, kp, kv, seed)
    return v


# ------------------------------------------------------------------------ the design
@dataclass
class RobotTheorem1Result:
    robot: str
    choice: str
    coordinates: tuple[str, ...]
    Kp: np.ndarray
    Kv: np.ndarray
    decay_rate: float
    n_terms: int
    n_vertices: int
    n_lmis: int
    count_line: str
    verification: Verification
    restrictions: RobotRestrictions
    attempt: Attempt
    timings: Timings = field(default_factory=Timings)

    def as_record(self) -> dict:
        """JSON-ready: what was certified, on which box, with which terms, and the checks."""
        r = self.restrictions.restrictions
        return {
            "method": "theorem1", "robot": self.robot, "choice": self.choice,
            "coordinates": list(self.coordinates), "Kp": self.Kp.tolist(),
            "Kv": self.Kv.tolist(), "decay_rate": self.decay_rate,
            "n_terms": self.n_terms, "n_vertices": self.n_vertices, "n_lmis": self.n_lmis,
            "box": {n: [a, b] for n, a, b in zip(self.restrictions.box.names,
                                                 self.restrictions.box.lo,
                                                 self.restrictions.box.hi, strict=True)},
            "terms": [{"name": t.name, "expression": t.expression, "bounds": list(map(float, b))}
                      for t, b in zip(r.terms, r.bounds, strict=True)],
            "verification": [{"check": c.name, "passed": c.passed, "value": c.value,
                              "detail": c.detail} for c in self.verification.checks],
            "timings": self.timings.as_dict(),
        }

    def report(self) -> str:
        lines = [self.count_line,
                 f"box: {self.restrictions.box.describe()}",
                 f"certified decay rate alpha = {self.decay_rate:.6g} 1/s "
                 f"(passes the verification)",
                 "Kp = " + json.dumps(np.round(self.Kp, 6).tolist()),
                 "Kv = " + json.dumps(np.round(self.Kv, 6).tolist())]
        for c in self.verification.checks:
            lines.append(f"  {'ok  ' if c.passed else 'FAIL'} {c.name}: {c.detail}")
        t = self.timings.as_dict()
        lines.append(f"time: build {t['build_s']:.2f} s, compile {t['compile_s']:.2f} s, "
                     f"{t['n_solves']} solves {t['solve_s']:.2f} s, verify "
                     f"{t['verify_s']:.2f} s")
        return "\n".join(lines)


def prepare(robot_xml, box=None, choice: str = "all", limit: int = LMI_LIMIT,
            finsler: bool = True, say: Callable[[str], None] | None = print
            ) -> RobotRestrictions:
    """Restrictions, the count said, and the guard: nothing is built above the limit."""
    from .robot_restrictions import check_box_contains_start

    model = load_robot(robot_xml)
    rr = robot_restrictions(model, choice, box)
    check_box_contains_start(model, rr.box)
    if say is not None:
        say(count_line(rr, finsler))
    alternative = None
    if choice == "all":
        try:
            alternative = robot_restrictions(model, "reduced", rr.box)
        except SpecificationError:
            alternative = None
    guard_count(rr, limit, finsler, alternative)
    return rr


def theorem1_robot(robot_xml, box=None, choice: str = "all", limit: int = LMI_LIMIT, *,
                   finsler: bool = True, diagonal: bool = False,
                   decay_rate: float | None = None,
                   gains: tuple[np.ndarray, np.ndarray] | None = None,
                   margin: float = 1e-6, solver: str = "CLARABEL",
                   say: Callable[[str], None] | None = print) -> RobotTheorem1Result:
    """Theorem 1 for the robot file: gains (n x n, n = the choice's coordinates) and a report.

    box: {joint: (lo, hi)} over the file's ranges (None: the ranges; a hinge without one gets
    [-pi, pi]). decay_rate None: the largest rate whose certificate passes the verification
    (bisection); gains: certify these instead of designing. Raises TooManyLmis above `limit`,
    InfeasibleSpecification, or DesignRejected when the verification fails."""
    rr = prepare(robot_xml, box, choice, limit, finsler, say)
    timings = Timings()
    options = Theorem1Options(finsler=finsler, diagonal=diagonal, margin=margin)
    fixed = None if gains is None else tuple(np.asarray(g, dtype=float) for g in gains)
    if fixed is not None and fixed[0].shape != (rr.n, rr.n):
        raise SpecificationError(f"gains must be {rr.n} x {rr.n} ({', '.join(rr.coordinates)})"
                                 f", got {fixed[0].shape}")
    problem = build_theorem1(rr.restrictions, options, fixed_gains=fixed)
    timings.build += problem.timings.build
    problem.timings = timings
    problem.compile(solver)
    use_n = finsler and rr.restrictions.m > 0

    def verify(attempt: Attempt) -> Verification:
        start = time.perf_counter()
        try:
            return verify_robot_theorem1(attempt.values, rr, attempt.alpha, attempt.status,
                                         margin, use_n)
        finally:
            timings.verify += time.perf_counter() - start

    if decay_rate is None:
        checked: dict[float, Verification] = {}

        def verified_at(alpha: float) -> Attempt:
            attempt = problem.solve(alpha)
            if attempt.feasible:
                checked[alpha] = verify(attempt)
                if not checked[alpha].passed:
                    return Attempt(alpha, "optimal, but rejected by the verification")
            return attempt

        best, _ = bisect_decay(problem.solve, hi=1.0, limit=DECAY_LIMIT)
        if best is None:
            raise InfeasibleSpecification("--decay-rate", 0.0, None,
                                          f"Theorem 1 for {rr.model.name} ({choice})")
        verification = verify(best)
        if not verification.passed:
            lower, _ = bisect_decay(verified_at, hi=best.alpha, limit=best.alpha)
            if lower is not None:
                best, verification = lower, checked[lower.alpha]
        attempt = best
    else:
        attempt = problem.solve(decay_rate)
        if not attempt.feasible:
            raise InfeasibleSpecification("--decay-rate", decay_rate, None,
                                          f"Theorem 1 for {rr.model.name} ({choice}); "
                                          f"solver status {attempt.status}")
        verification = verify(attempt)
    values = attempt.values
    result = RobotTheorem1Result(
        rr.model.name, choice, rr.coordinates, values["Kp"], values["Kv"], attempt.alpha,
        rr.p, rr.restrictions.n_vertices, lmi_count(rr.p) if use_n else 1,
        count_line(rr, finsler), verification, rr, attempt, timings)
    if not verification.passed:
        raise DesignRejected(
            f"Theorem 1 for {rr.model.name} ({choice}) rejected by the independent "
            f"verification at alpha = {attempt.alpha:.6g}: "
            + "; ".join(f"check '{c.name}' failed: {c.detail}"
                        for c in verification.failures())
            + ("; " + RESTRICTION_WARNING if verification.relies_on_restriction and use_n
               else ""), result)
    return result


# ------------------------------------------------------------------------ the assessment
UNSTABLE_PROBE = (-1.0, 2.5)  # Kp = -I, Kv = 2.5 I: e'' = e - 2.5 e' is unstable


@dataclass
class Assessment:
    robot: str
    choice: str
    n_terms: int
    n_lmis: int
    box: str
    zero_in_polytope: bool  # every term's interval holds 0: R = 0 is a vertex combination
    alpha_without: float | None  # N = 0, verified
    alpha_finsler_solver: float | None  # the solver's largest with Finsler (unverified)
    alpha_finsler_verified: float | None
    unstable_certified: bool  # the Finsler LMIs accept Kp = -I, Kv = 2.5 I at alpha = 0
    verdict: str
    seconds: float

    def lines(self) -> list[str]:
        def fmt(x):
            return "none" if x is None else f"{x:.6g}"
        return [f"{self.robot} ({self.choice}): {self.n_terms} bounded terms, {self.n_lmis} "
                f"grouped LMIs; box {self.box}",
                f"  every term's interval contains 0: {self.zero_in_polytope}",
                f"  largest verified decay rate without Finsler (N = 0): "
                f"{fmt(self.alpha_without)}",
                f"  with Finsler: solver {fmt(self.alpha_finsler_solver)}, verified "
                f"{fmt(self.alpha_finsler_verified)}",
                f"  Finsler LMIs accept the unstable Kp = -I, Kv = 2.5 I: "
                f"{self.unstable_certified}",
                f"  verdict: {self.verdict} ({self.seconds:.1f} s)"]


def _largest(rr: RobotRestrictions, finsler: bool, verified: bool) -> float | None:
    problem = build_theorem1(rr.restrictions, Theorem1Options(finsler=finsler))
    problem.compile("CLARABEL")
    use_n = finsler and rr.restrictions.m > 0

    def attempt_at(alpha: float) -> Attempt:
        attempt = problem.solve(alpha)
        if verified and attempt.feasible:
            if not verify_robot_theorem1(attempt.values, rr, alpha, attempt.status, 1e-6,
                                         use_n).passed:
                return Attempt(alpha, "rejected by the verification")
        return attempt

    best, _ = bisect_decay(attempt_at, hi=1.0, limit=DECAY_LIMIT, rel_tol=1e-2)
    return None if best is None else best.alpha


def assess_relaxation(robot_xml, box=None, choice: str = "reduced", limit: int = LMI_LIMIT,
                      say: Callable[[str], None] | None = print) -> Assessment:
    """Vacuous (the Finsler LMIs certify no more than N = 0: R = 0 lies in the polytope, or
    the same largest decay rate), unsound (they certify what the verification rejects: an
    unstable probe, or a rate above the verified one) or useful (a larger verified rate)."""
    start = time.perf_counter()
    rr = prepare(robot_xml, box, choice, limit, True, say)
    b = rr.restrictions.bounds
    zero = bool(np.all((b[:, 0] <= 0.0) & (b[:, 1] >= 0.0)))
    free = _largest(rr, False, True)
    solver = _largest(rr, True, False)
    verified = _largest(rr, True, True)
    n = rr.n
    probe = build_theorem1(rr.restrictions, Theorem1Options(),
                           fixed_gains=(UNSTABLE_PROBE[0] * np.eye(n),
                                        UNSTABLE_PROBE[1] * np.eye(n)))
    probe.compile("CLARABEL")
    unstable = probe.solve(0.0).feasible
    tol = 0.02 * max(free or 0.0, 1e-3)  # the bisections' 1 % tolerance, twice
    if unstable or (solver is not None and (verified is None or solver > verified + tol)):
        verdict = ("unsound: the Finsler LMIs certify gains or rates that the independent "
                   "verification rejects")
    elif zero or verified is None or free is None or verified <= free + tol:
        verdict = ("vacuous: the relaxation certifies nothing beyond N = 0"
                   + (" (R = 0 lies in the polytope)" if zero else ""))
    else:
        verdict = "useful: a larger decay rate that passes the verification"
    return Assessment(rr.model.name, choice, rr.p, lmi_count(rr.p), rr.box.describe(), zero,
                      free, solver, verified, unstable, verdict, time.perf_counter() - start)


# ------------------------------------------------------------------------ command line
def parse_box(items: list[str], flag: str = "--box",
              joints: tuple[str, ...] | None = None) -> dict[str, tuple[float, float]]:
    """JOINT:LO:HI [rad] items as theorem1_robot's box; one SpecificationError naming `flag`
    per bad item (the module's --box and `fivebar design --joint-box` share it). joints: the
    robot's joint names, to refuse an unknown one by naming them (robot_box does too, but
    without the flag)."""
    import math

    out: dict[str, tuple[float, float]] = {}
    for item in items:
        try:
            name, lo, hi = item.split(":")
            interval = (float(lo), float(hi))
        except ValueError:
            raise SpecificationError(f"{flag} {item!r}: give JOINT:LO:HI in rad") from None
        if joints is not None and name not in joints:
            raise SpecificationError(f"{flag} {item!r}: no joint named {name!r}; the robot's "
                                     f"joints are {', '.join(joints)}")
        if name in out:
            raise SpecificationError(f"{flag} {item!r}: joint {name} is given twice; give "
                                     "each joint once")
        if not all(math.isfinite(v) for v in interval):
            raise SpecificationError(f"{flag} {item!r}: LO and HI must be finite numbers "
                                     "[rad]")
        if interval[0] > interval[1]:
            raise SpecificationError(f"{flag} {item!r}: LO {interval[0]:g} > HI "
                                     f"{interval[1]:g}; give LO <= HI (LO = HI fixes the "
                                     "joint)")
        out[name] = interval
    return out


def main(argv: list[str] | None = None) -> int:
    """python -m design.robot_theorem1 ROBOT.xml [--choice all|reduced] [--box J:LO:HI ...]
    [--limit N] [--assess]: the figures of docs/design.md, "Theorem 1 for the 3-RRR"."""
    from .errors import DesignError

    ap = argparse.ArgumentParser(prog="python -m design.robot_theorem1")
    ap.add_argument("robot")
    ap.add_argument("--choice", default="reduced", choices=("all", "reduced"))
    ap.add_argument("--box", nargs="*", default=[], metavar="JOINT:LO:HI")
    ap.add_argument("--limit", type=int, default=LMI_LIMIT)
    ap.add_argument("--no-finsler", action="store_true")
    ap.add_argument("--assess", action="store_true",
                    help="vacuous, unsound or useful (four bisections and a probe)")
    args = ap.parse_args(argv)
    try:
        box = parse_box(args.box)
        if args.assess:
            print("\n".join(assess_relaxation(args.robot, box, args.choice, args.limit).lines()))
            return 0
        result = theorem1_robot(args.robot, box, args.choice, args.limit,
                                finsler=not args.no_finsler)
        print(result.report().split("\n", 1)[1])  # the count was said before solving
    except DesignRejected as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except DesignError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
