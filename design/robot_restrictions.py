"""Theorem 1's restrictions derived from a robot file's closure (paper eqs. 10-13), exactly.

Which factorisation, and why. The explicit mean-value form the paper cites is
R1(q, q_d) = int_0^1 Phi_q(q + s e) ds, e = q_d - q: Phi(q_d) - Phi(q) = R1 e holds for every
q, q_d by the fundamental theorem of calculus along the segment. For a hinge-only planar robot
every closure row is a sum of rotated constant vectors, Phi(q) = const + sum_g R(theta_g(q)) W_g,
with theta_g = s_g . q + c_g the absolute angle of a body (s_g the signs of the hinges between
it and the ground, W_g its link vectors, two rows per connect). The integral is then closed
form: int_0^1 R'(theta + s D) ds = (R(theta_d) - R(theta)) / D = sinc(D/2) R'(theta_bar),
D = s_g . e, theta_bar = (theta + theta_d)/2, R' = dR/dtheta; per coordinate this is the
identity sin a - sin b = 2 cos((a+b)/2) sin((a-b)/2) (and its cosine twin). We implement the
closed form, not quadrature: it is the exact integral (round-off only, tested to 1e-12), and it
separates R1 into two scalar functions per body angle times constant matrices,

    R1(q_bar) = sum_g sigma_g(q_bar) E_sigma_g + kappa_g(q_bar) E_kappa_g,
    sigma_g = sinc(D_g/2) sin(theta_bar_g),  kappa_g = sinc(D_g/2) cos(theta_bar_g),

which is the polytopic form of eqs. 11-13 (design/restrictions.py `Restrictions`): each
bounded term z in [z0, z1] over the box, 2^p vertices, 3^p grouped LMIs (design/theorem1.py).
q_bar = (q, q_d) in the joint coordinates of the file (2 n entries); q and q_d both range over
the workspace box independently, so theta_g and theta_g,d range over the same interval and each
term's bounds are a two-variable problem (grid and local refinement, as the five-bar's).

The two error systems of section III:
- "all": e = q_d - q in all n joint coordinates (choice 1). The restriction R1 e = 0 is *true*
  for the mechanism whenever q and q_d both satisfy the closure.
- "reduced": e = q~_d - q~ in the actuated coordinates (choice 2), the paper's example: the
  actuated columns of R1 written in absolute body angles, i.e. Phi(q_d) - Phi(q) with the
  passive bodies' absolute angles held. On the five-bar this is exactly design/restrictions.py's
  "exact" restriction. It is not implied by the mechanism (the actuated errors are independent):
  the verification, not the certificate, decides (docs/method.md, Soundness). It needs every
  actuated joint to be a hinge on a body fixed to the ground (its absolute angle is then its
  joint coordinate, up to sign and offset).
Slides (a displacement times a rotation) are refused: their terms are not of this form.
The velocity rows (R2, R3 of eq. 10) are not generated: they would add four more bounded terms
per body angle (rates and sin/cos of the desired angle), and the count below already refuses
the position rows of most robots in choice 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from fmu_src.robot import RobotError, RobotModel, load_model

from .errors import SpecificationError
from .restrictions import BoundedTerm, Restrictions, restriction_matrix

CHOICES = ("all", "reduced")
# The grouped LMIs of eq. (15) number 3^p. Measured on the shared 2-core machine: the
# five-bar's 81 compile in 0.3 s, the 3-RRR's reduced 729 (size 6) in 2.4 s (4.4 s per
# solve); the five-bar's choice-all 6561 (size 8) had not finished compiling after 25 min
# (1.1 GB): refuse rather than hang.
LMI_LIMIT = 2000
UNRANGED_HINGE = (-math.pi, math.pi)  # a hinge without `range`: one whole turn


# ------------------------------------------------------------------------------ the box
@dataclass(frozen=True)
class RobotBox:
    """The workspace box of the joint coordinates [rad]: q and q_d both lie in it (the compact
    set Omega of Theorem 1). lo == hi fixes a joint (its terms become constants)."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    source: tuple[str, ...]  # per joint: "range", "--box" or "no range: one turn"

    def intervals(self) -> np.ndarray:
        """(2n, 2) array of [lo, hi] for q_bar = (q, q_d)."""
        one = np.column_stack([self.lo, self.hi])
        return np.vstack([one, one])

    def describe(self) -> str:
        return ", ".join(f"{n} in [{a:.6g}, {b:.6g}]" for n, a, b in
                         zip(self.names, self.lo, self.hi, strict=True))


def robot_box(model: RobotModel, box: dict[str, tuple[float, float]] | None = None
              ) -> RobotBox:
    """The box: `box` entries (joint name -> (lo, hi) rad) override the file's `range`s;
    a hinge with neither gets one whole turn [-pi, pi]."""
    given = dict(box or {})
    unknown = sorted(set(given) - set(model.joint_names))
    if unknown:
        raise SpecificationError(
            f"box: no joint named {', '.join(unknown)} in robot {model.name}; its joints are "
            f"{', '.join(model.joint_names)}")
    lo, hi, source = [], [], []
    for j in model.joints:
        if j.name in given:
            try:
                a, b = (float(v) for v in given[j.name])
            except (TypeError, ValueError):
                raise SpecificationError(f"box {j.name} = {given[j.name]!r} must be two "
                                         "numbers (lo, hi) in rad") from None
            where = "--box"
        elif j.range is not None:
            a, b = j.range
            where = "range"
        else:
            a, b = UNRANGED_HINGE
            where = "no range: one turn"
        if not (math.isfinite(a) and math.isfinite(b)) or a > b:
            raise SpecificationError(
                f"box {j.name} = [{a}, {b}] rad must be finite with lo <= hi")
        lo.append(a)
        hi.append(b)
        source.append(where)
    return RobotBox(model.joint_names, tuple(lo), tuple(hi), tuple(source))


def check_box_contains_start(model: RobotModel, box: RobotBox) -> None:
    """The certificate speaks only about q, q_d in the box: the robot's start must be in it."""
    from fmu_src.robot.simulation import consistent_start

    q0 = consistent_start(model).q
    for name, v, a, b in zip(box.names, q0, box.lo, box.hi, strict=True):
        if not a - 1e-12 <= v <= b + 1e-12:
            raise SpecificationError(
                f"the box {name} in [{a:.6g}, {b:.6g}] rad does not contain the robot's start "
                f"{name} = {v:.6g} rad (the keyframe, assembled); widen the box")


# ------------------------------------------------------------------ the closure as data
@dataclass(frozen=True)
class AngleGroup:
    """One body angle theta(q) = s . q + c and its link vectors: Phi holds
    sum over closures i of R(theta) W[i] in rows (2i, 2i + 1)."""

    s: np.ndarray  # (n,) d theta / dq
    c: float  # [rad]
    w: np.ndarray  # (m/2, 2) [m]
    bodies: tuple[str, ...]


def _point_terms(model: RobotModel, body: int, local
                 ) -> list[tuple[np.ndarray, float, tuple, str]]:
    """A point fixed in `body` as sum R(s . q + c) v, each term with the name of the body
    whose frame angle it turns with (the positions pass of fmu_src/robot/kinematics.frames,
    kept symbolic in the angles)."""
    n = model.nq
    if body < 0:
        return [(np.zeros(n), 0.0, tuple(local), "world")]
    path = []
    b = body
    while b >= 0:
        path.append(b)
        b = model.bodies[b].parent
    s, c, out, frame = np.zeros(n), 0.0, [], "world"
    for b in reversed(path):
        bd = model.bodies[b]
        out.append((s.copy(), c, bd.pos, frame))
        c += bd.angle
        for k in bd.joints:
            j = model.joints[k]
            if j.kind != "hinge":
                raise SpecificationError(
                    f"Theorem 1 for robot {model.name}: joint {j.name} is a slide; the exact "
                    "restrictions are derived for hinge-only robots (a slide's displacement "
                    "times a rotation is not a sin/cos term); use --method lyapunov")
            anchored = j.pos != (0.0, 0.0)
            if anchored:
                out.append((s.copy(), c, j.pos, frame))
            s[k] += j.axis[0]
            c -= j.axis[0] * j.ref
            frame = bd.name
            if anchored:
                out.append((s.copy(), c, (-j.pos[0], -j.pos[1]), frame))
        frame = bd.name
    out.append((s.copy(), c, tuple(local), frame))
    return out


def _rotate(v, angle: float) -> np.ndarray:
    ca, sa = math.cos(angle), math.sin(angle)
    return np.array([ca * v[0] - sa * v[1], sa * v[0] + ca * v[1]])


def angle_groups(model: RobotModel) -> tuple[np.ndarray, list[AngleGroup]]:
    """Phi(q) = const + sum_g R(theta_g(q)) W_g: (const (m,), groups). Terms sharing a linear
    part s are merged (R(s.q + c') v = R(s.q + c) R(c' - c) v); vanishing groups dropped."""
    m2 = len(model.closures)
    const = np.zeros(2 * m2)
    found: dict[tuple, dict] = {}
    for i, (i1, i2) in enumerate(model.closures):
        for sign, si in ((1.0, i1), (-1.0, i2)):
            site = model.sites[si]
            for s, c, v, name in _point_terms(model, site.body, site.pos):
                if not np.any(s):
                    const[2 * i:2 * i + 2] += sign * _rotate(v, c)
                    continue
                key = tuple(float(x) for x in s)
                g = found.setdefault(key, {"s": s, "c": c, "w": np.zeros((m2, 2)),
                                           "bodies": []})
                g["w"][i] += sign * _rotate(v, c - g["c"])
                if name not in g["bodies"]:
                    g["bodies"].append(name)
    scale = model.length_scale
    groups = [AngleGroup(g["s"], g["c"], g["w"], tuple(g["bodies"])) for g in found.values()
              if np.max(np.abs(g["w"])) > 1e-15 * scale]
    return const, groups


def closure_from_groups(const: np.ndarray, groups: list[AngleGroup], q) -> np.ndarray:
    """Phi(q) from the groups (a check of `angle_groups` against the kinematics)."""
    q = np.asarray(q, dtype=float)
    phi = const.copy()
    for g in groups:
        th = g.s @ q + g.c
        for i, w in enumerate(g.w):
            phi[2 * i:2 * i + 2] += _rotate(w, th)
    return phi


def absolute_angle_map(model: RobotModel) -> np.ndarray:
    """A with psi = A q (+ constants): psi_k the absolute angle of joint k's frame after it
    turns (the paper's coordinates); lower triangular in tree order, +-1 on the diagonal."""
    n = model.nq
    a = np.zeros((n, n))
    for b, body in enumerate(model.bodies):
        chain = model.ancestors[b]
        for pos, k in enumerate(chain):
            if k in body.joints:
                for j in chain[:pos + 1]:
                    a[k, j] = model.joints[j].axis[0]
    return a


# ------------------------------------------------------------------------ the terms
def _sincu(x):
    """sin(x)/x, 1 at 0."""
    return np.sinc(np.asarray(x) / np.pi)


def _term_func(s: np.ndarray, c: float, n: int, trig) -> Callable[[np.ndarray], np.ndarray]:
    def z(qbar: np.ndarray) -> np.ndarray:
        qbar = np.asarray(qbar, dtype=float)
        th = qbar[..., :n] @ s + c
        thd = qbar[..., n:2 * n] @ s + c
        return _sincu(0.5 * (thd - th)) * trig(0.5 * (th + thd))
    return z


def _pair_range(f2: Callable[[np.ndarray, np.ndarray], np.ndarray], lo: float, hi: float,
                grid: int = 201) -> tuple[float, float]:
    """min, max of f2(theta, theta_d) over [lo, hi]^2: a dense grid, then L-BFGS-B from the
    best grid points (the same method as design/restrictions.term_range)."""
    axis = np.linspace(lo, hi, grid)
    a, b = np.meshgrid(axis, axis, indexing="ij")
    z = f2(a, b)
    out = []
    for sign, index in ((1.0, np.argmin(z)), (-1.0, np.argmax(z))):
        i, j = np.unravel_index(index, z.shape)
        res = minimize(lambda x, s=sign: s * float(f2(x[0], x[1])), [axis[i], axis[j]],
                       method="L-BFGS-B", bounds=[(lo, hi), (lo, hi)])
        out.append(sign * min(sign * float(z[i, j]), float(res.fun)))
    return out[0], out[1]


@dataclass(frozen=True)
class RobotRestrictions:
    """The restrictions of one error-system choice, and what the report needs."""

    model: RobotModel
    choice: str
    box: RobotBox
    restrictions: Restrictions  # eq. (13)'s data: constant, terms, bounds (q_bar = (q, q_d))
    coordinates: tuple[str, ...]  # names of the entries of e
    groups: tuple[AngleGroup, ...]
    folded: tuple[str, ...]  # terms constant over the box (folded into the constant)

    @property
    def p(self) -> int:
        return self.restrictions.p

    @property
    def n(self) -> int:
        return len(self.coordinates)

    def r1(self, qbar: np.ndarray) -> np.ndarray:
        """R1(q_bar) (m x n): Phi(q_d) - Phi(q) = R1 e, e in this choice's coordinates."""
        return self.restrictions.evaluate(qbar)[:, :self.n]


def lmi_count(p: int) -> int:
    """Grouped LMIs of eq. (15): one per distinct product w_i w_j, 3^p."""
    return 3 ** p


def robot_restrictions(model: RobotModel, choice: str = "all",
                       box: RobotBox | dict | None = None) -> RobotRestrictions:
    """R1 of eq. (10) for the chosen error system, bounded over the box (eqs. 11-13)."""
    if choice not in CHOICES:
        raise SpecificationError(f"choice {choice!r} must be one of {CHOICES}")
    if not isinstance(box, RobotBox):
        box = robot_box(model, box)
    n = model.nq
    const, groups = angle_groups(model)
    m = len(const)
    if choice == "all":
        columns = np.eye(n)
        coords = model.joint_names
    else:
        for k in model.actuated:
            j = model.joints[k]
            body = model.bodies[j.body]
            if j.kind != "hinge" or body.parent >= 0 or body.joints[0] != k:
                raise SpecificationError(
                    f"Theorem 1 'reduced' for robot {model.name}: actuated joint {j.name} is "
                    "not the first hinge of a body fixed to the ground, so its absolute angle "
                    "is not its joint coordinate; use choice 'all'")
        # e_q = A^-1 e_psi with e_psi = (sign_k e_k on the actuated, 0 on the passive)
        a_inv = np.linalg.inv(absolute_angle_map(model))
        columns = a_inv[:, list(model.actuated)] * np.array(
            [model.joints[k].axis[0] for k in model.actuated])
        coords = tuple(model.joints[k].name for k in model.actuated)
    ne = columns.shape[1]
    intervals = np.column_stack([box.lo, box.hi])
    terms, bounds, folded = [], [], []
    constant = np.zeros((m, 2 * ne))
    for g in groups:
        gain = g.s @ columns  # d theta / d e in this choice's coordinates
        if not np.any(np.abs(gain) > 1e-12):
            continue  # the held passive bodies: no column in the reduced restriction
        a_sigma = np.column_stack([-g.w[:, 0], -g.w[:, 1]]).ravel()
        a_kappa = np.column_stack([-g.w[:, 1], g.w[:, 0]]).ravel()
        lo = g.c + float(np.sum(np.minimum(g.s * intervals[:, 0], g.s * intervals[:, 1])))
        hi = g.c + float(np.sum(np.maximum(g.s * intervals[:, 0], g.s * intervals[:, 1])))
        label = "theta(" + "+".join(g.bodies) + ")" if len(g.bodies) > 1 else \
            f"theta({g.bodies[0]})"
        angle = " + ".join(f"{'-' if v < 0 else ''}{model.joints[k].name}"
                           for k, v in enumerate(g.s) if v) + (f" + {g.c:.6g}" if g.c else "")
        for kind, trig, vec in (("sigma", np.sin, a_sigma), ("kappa", np.cos, a_kappa)):
            if not np.any(vec):
                continue
            coefficient = restriction_matrix(np.outer(vec, gain))
            func = _term_func(g.s, g.c, n, trig)
            name = f"{kind}[{label}]"
            if hi == lo:  # fixed by the box: a constant entry, not a bounded term
                value = float(func(np.concatenate([box.lo, box.lo])))
                constant += value * coefficient
                folded.append(name)
                continue
            fn = "sin" if kind == "sigma" else "cos"
            expr = (f"sinc((th_d - th)/2) {fn}((th + th_d)/2), th = {angle} "
                    f"(bodies {', '.join(g.bodies)})")
            terms.append(BoundedTerm(name, expr, func, coefficient,
                                     tuple(int(k) for k in np.flatnonzero(g.s))))
            bounds.append(_pair_range(lambda t, td, f=trig: _sincu(0.5 * (td - t))
                                      * f(0.5 * (t + td)), lo, hi))
    restrictions = Restrictions(f"robot-{choice}", constant, tuple(terms),
                                np.array(bounds, dtype=float).reshape(len(terms), 2), box)
    return RobotRestrictions(model, choice, box, restrictions, tuple(coords), tuple(groups),
                             tuple(folded))


def load_robot(robot_xml) -> RobotModel:
    """The robot file's model; a bad file is a one-line SpecificationError."""
    try:
        return load_model(robot_xml)
    except (RobotError, OSError) as exc:
        raise SpecificationError(str(exc)) from None


# ------------------------------------------------------------------------ the count guard
# how the ways out of the count guard are spelled: theorem1_robot's keywords for library
# callers (the default), `fivebar design --robot`'s flags for the command line, which rewords
# the refusal with TooManyLmis.spelled(CLI_WAYS): each reader is told what they can type
LIBRARY_WAYS = {"box": "box={joint: (lo, lo)}", "finsler": "finsler=False",
                "limit": "limit="}
CLI_WAYS = {"box": "--joint-box JOINT:LO:LO", "finsler": "--no-finsler",
            "limit": "--lmi-limit N"}


class TooManyLmis(SpecificationError):
    """3^p grouped LMIs above the limit: refused before anything is built. str() names the
    library's keywords; spelled(CLI_WAYS) the same one line with the command line's flags."""

    def __init__(self, head: str, other: str = "", count: int = 0, limit: int = 0) -> None:
        self.head, self.other, self.count, self.limit = head, other, count, limit
        super().__init__(self.spelled(LIBRARY_WAYS))

    def spelled(self, ways: dict[str, str]) -> str:
        return (f"{self.head}; use fewer terms: {self.other}a box that fixes joints "
                f"({ways['box']}: lo = hi, their terms become constants), no Finsler "
                f"multipliers ({ways['finsler']}: N = 0, one LMI), or raise the limit "
                f"({ways['limit']}) if you can afford it")


def count_line(rr: RobotRestrictions, finsler: bool = True) -> str:
    """One line: the bounded terms, vertices and grouped LMIs, before solving."""
    p = rr.p
    lmis = lmi_count(p) if finsler else 1
    what = "all joint coordinates" if rr.choice == "all" else "the actuated coordinates"
    return (f"Theorem 1 for {rr.model.name}, error in {what} (n = {rr.n}: "
            f"{', '.join(rr.coordinates)}): {rr.restrictions.m} restrictions, {p} bounded "
            f"terms, {2 ** p} vertices, {lmis} grouped LMIs of size {2 * rr.n}"
            + ("" if finsler else " (N = 0: the 3^p groups are one LMI)"))


def guard_count(rr: RobotRestrictions, limit: int = LMI_LIMIT, finsler: bool = True,
                alternative: RobotRestrictions | None = None) -> int:
    """The LMI count, or TooManyLmis with the count, the reason and the way out."""
    count = lmi_count(rr.p) if finsler else 1
    if count <= limit:
        return count
    other = ""
    if alternative is not None and alternative.p < rr.p:
        other = (f"choice '{alternative.choice}' ({alternative.p} terms, "
                 f"{lmi_count(alternative.p)} LMIs), ")
    raise TooManyLmis(
        f"Theorem 1 for {rr.model.name} ({rr.choice}): {rr.p} bounded terms give 3^{rr.p} = "
        f"{count} grouped LMIs, above the limit {limit} (eq. 15 poses one LMI of size "
        f"{2 * rr.n} per group and the groups grow as 3^p: the five-bar's 6561 did not "
        "finish compiling in 25 min)", other, count, limit)
