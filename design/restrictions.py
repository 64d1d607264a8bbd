"""Algebraic restrictions as data, and their sector-nonlinearity rewriting (paper eqs. 10-13).

The restrictions of eq. (10), stacked as R(q_bar) [e; e'] = 0 with
R = [[R1, 0], [R2, R3]] (m x 2n), are described as an affine function of bounded scalar terms:

    R(q_bar) = C + sum_i z_i(q_bar) E_i,     z_i(q_bar) in [z_i0, z_i1] on the box,

so that (eqs. 11-12) each z_i = w_0^i z_i0 + w_1^i z_i1 with convex weights, and R is the
convex sum of the 2^p vertex matrices R_i obtained by setting every z to one of its bounds
(eq. 13; exact on the box, not an approximation). Vertex bit 0 is the lower bound; vertex
index v has bits (i_1, ..., i_p) read as the binary digits of v, i_1 first (paper's R_{0100}).

Provided for the five-bar, in the active coordinates q~ = (th11, th21) of the reduced error:
the paper's Taylor-truncated R1 (section IV), the exact sum-to-product factorisation of the
same active-angle expression, and none. Neither restriction is implied by the mechanism in
reduced coordinates (docs/method.md, "Soundness"); verify.py checks every design without them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from fmu_src.model.errors import ModelError
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active, path_times
from fmu_src.model.trajectory import WaypointPath

from .config import QBAR_NAMES, Box
from .errors import SpecificationError

N_ERROR = 2  # dimension of e (two active joints); the state is [e; e'] in R^4
# One rule for "a term value lies within its bounds", used both to accept given bounds
# (the computed range must lie within them) and by the verification (every sampled value
# must): a round-off allowance, nothing more.
TERM_BOUND_TOL = 1e-12


def outside_bounds(z: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Which of the values z (..., p) leave their bounds (p, 2), by more than round-off."""
    return (z < bounds[:, 0] - TERM_BOUND_TOL) | (z > bounds[:, 1] + TERM_BOUND_TOL)


@dataclass(frozen=True)
class BoundedTerm:
    """A non-constant entry z(q_bar) of R and the matrix E it multiplies."""

    name: str
    expression: str  # human-readable formula, for the design record
    func: Callable[[np.ndarray], np.ndarray]  # z on q_bar rows (..., 4), vectorised
    coefficient: np.ndarray  # E, shape (m, 2n)
    depends_on: tuple[int, ...]  # indices into q_bar the term depends on


@dataclass(frozen=True)
class Restrictions:
    """R(q_bar) = constant + sum_i z_i(q_bar) E_i on a box, with bounds [z_i0, z_i1]."""

    kind: str
    constant: np.ndarray  # C, shape (m, 2n); m = 0 means no restriction
    terms: tuple[BoundedTerm, ...]
    bounds: np.ndarray  # (p, 2): [z_i0, z_i1]
    box: Box

    @property
    def p(self) -> int:
        return len(self.terms)

    @property
    def m(self) -> int:
        return self.constant.shape[0]

    @property
    def n_vertices(self) -> int:
        return 2**self.p

    def matrix(self, z: np.ndarray) -> np.ndarray:
        """R for given values of the terms."""
        r = self.constant.copy()
        for zi, term in zip(z, self.terms, strict=True):
            r = r + zi * term.coefficient
        return r

    def term_values(self, qbar: np.ndarray) -> np.ndarray:
        """z_i(q_bar), shape (..., p)."""
        qbar = np.asarray(qbar, dtype=float)
        return np.stack([t.func(qbar) for t in self.terms], axis=-1) if self.terms else \
            np.zeros(qbar.shape[:-1] + (0,))

    def evaluate(self, qbar: np.ndarray) -> np.ndarray:
        """R(q_bar) at one point."""
        return self.matrix(self.term_values(qbar))

    def vertex_bits(self, v: int) -> tuple[int, ...]:
        return tuple((v >> (self.p - 1 - k)) & 1 for k in range(self.p))

    def vertex_matrices(self) -> list[np.ndarray]:
        """R_i for i = 0 .. 2^p - 1 (eq. 13): z_k at its lower bound where bit k is 0."""
        return [self.matrix(np.array([self.bounds[k, b] for k, b in
                                      enumerate(self.vertex_bits(v))]))
                for v in range(self.n_vertices)]

    def weights(self, qbar: np.ndarray) -> np.ndarray:
        """Convex weights (w_0^i, w_1^i) of eq. (11), shape (p, 2); z must lie in its bounds."""
        z = self.term_values(qbar)
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        width = hi - lo
        safe = np.where(width > 0.0, width, 1.0)
        w1 = np.where(width > 0.0, (z - lo) / safe, 0.0)  # weight of the upper bound
        return np.stack([1.0 - w1, w1], axis=-1)

    def vertex_weights(self, qbar: np.ndarray) -> np.ndarray:
        """w_i(q_bar) = w_{i_1}^1 ... w_{i_p}^p for every vertex i, shape (2^p,)."""
        w = self.weights(qbar)
        out = np.ones(1)
        for k in range(self.p):  # bit k is the next binary digit of the vertex index
            out = np.outer(out, w[k]).ravel()
        return out


# ------------------------------------------------------------------------------ bounds
def term_range(term: BoundedTerm, box: Box, grid: int = 201) -> tuple[float, float]:
    """min and max of z over the box: a dense grid on the coordinates z depends on, then a
    bounded local refinement (L-BFGS-B) from the best grid points."""
    intervals = box.intervals()
    centre = intervals.mean(axis=1)
    dims = term.depends_on
    axes = [np.linspace(*intervals[d], grid) for d in dims]
    mesh = np.meshgrid(*axes, indexing="ij")
    qbar = np.broadcast_to(centre, mesh[0].shape + (4,)).copy()
    for d, values in zip(dims, mesh, strict=True):
        qbar[..., d] = values
    z = term.func(qbar)

    def at(x: np.ndarray) -> float:
        point = centre.copy()
        point[list(dims)] = x
        return float(term.func(point))

    sub_bounds = [tuple(intervals[d]) for d in dims]
    extremes = []
    for sign, index in ((1.0, np.argmin(z)), (-1.0, np.argmax(z))):
        start = np.array([m[np.unravel_index(index, z.shape)] for m in mesh])
        res = minimize(lambda x, s=sign: s * at(x), start, method="L-BFGS-B", bounds=sub_bounds)
        grid_best = sign * float(z.flat[index])
        extremes.append(sign * min(grid_best, float(res.fun)))
    return extremes[0], extremes[1]


def _checked_bounds(terms: tuple[BoundedTerm, ...], box: Box,
                    given: tuple[tuple[float, float], ...] | None) -> np.ndarray:
    computed = np.array([term_range(t, box) for t in terms]).reshape(len(terms), 2)
    if given is None:
        return computed
    given_arr = np.asarray(given, dtype=float)
    if given_arr.shape != (len(terms), 2):
        raise SpecificationError(
            f"term bounds: expected {len(terms)} pairs (lo, hi), one per bounded term "
            f"({', '.join(t.name for t in terms)}), got shape {given_arr.shape}")
    for t, (lo, hi) in zip(terms, given_arr, strict=True):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise SpecificationError(
                f"bounds of {t.name} = [{lo}, {hi}] are not finite; give finite numbers or "
                "omit them to compute them over the box")
    for t, (lo, hi), (clo, chi) in zip(terms, given_arr, computed, strict=True):
        if lo > hi:
            raise SpecificationError(f"bounds of {t.name} = [{lo}, {hi}] are reversed")
        if np.any(outside_bounds(np.array([[clo], [chi]]), np.array([[lo, hi]]))):
            raise SpecificationError(
                f"bounds of {t.name} = [{float(lo)!r}, {float(hi)!r}] do not contain its "
                f"range [{float(clo)!r}, {float(chi)!r}] over the box (allowance "
                f"{TERM_BOUND_TOL:g}), so the polytope (eq. 13) would not represent the "
                "restriction; widen them or let them be computed")
    return given_arr


def restriction_matrix(r1: np.ndarray, r2: np.ndarray | None = None,
                       r3: np.ndarray | None = None) -> np.ndarray:
    """The stacked R = [[R1, 0], [R2, R3]] of eq. (10) (rows of R2, R3 optional)."""
    r1 = np.atleast_2d(np.asarray(r1, dtype=float))
    top = np.hstack([r1, np.zeros_like(r1)])
    if r2 is None and r3 is None:
        return top
    r2 = np.zeros_like(r3) if r2 is None else np.atleast_2d(np.asarray(r2, dtype=float))
    r3 = np.zeros_like(r2) if r3 is None else np.atleast_2d(np.asarray(r3, dtype=float))
    return np.vstack([top, np.hstack([r2, r3])])


# --------------------------------------------------------------- five-bar restrictions
def _unit(row: int, col: int) -> np.ndarray:
    """E for an entry of R1 (2 x 2): the paper's example has no R2, R3 rows."""
    r1 = np.zeros((2, N_ERROR))
    r1[row, col] = 1.0
    return restriction_matrix(r1)


def _sincu(x: np.ndarray) -> np.ndarray:
    """sin(x)/x, 1 at 0."""
    return np.sinc(np.asarray(x) / np.pi)


def paper_terms(p: FiveBarParameters) -> tuple[BoundedTerm, ...]:
    """The paper's Taylor-truncated R1 (section IV), from l11 (cos th11d - cos th11) -
    l21 (cos th21d - cos th21) = 0 and the same with sin, with cos x ~ 1 - x^2/2 and
    sin x ~ x - x^3/6 (so the cos/sin differences factor as (a + b)(a - b) and
    (a - b)(a^2 + ab + b^2)). R2 = R3 = 0: the paper gives no velocity restriction."""
    l11, l21 = p.l11, p.l21

    def z1(q):
        return -l11 / 2.0 * (q[..., 0] + q[..., 2])

    def z2(q):
        return l21 / 2.0 * (q[..., 1] + q[..., 3])

    def z3(q):
        a, b = q[..., 0], q[..., 2]
        return -l11 / 6.0 * (a * a + a * b + b * b - 6.0)

    def z4(q):
        a, b = q[..., 1], q[..., 3]
        return l21 / 6.0 * (a * a + a * b + b * b - 6.0)

    return (
        BoundedTerm("z1", "-l11/2 (th11 + th11_d)", z1, _unit(0, 0), (0, 2)),
        BoundedTerm("z2", "l21/2 (th21 + th21_d)", z2, _unit(0, 1), (1, 3)),
        BoundedTerm("z3", "-l11/6 (th11^2 + th11 th11_d + th11_d^2 - 6)", z3, _unit(1, 0),
                    (0, 2)),
        BoundedTerm("z4", "l21/6 (th21^2 + th21 th21_d + th21_d^2 - 6)", z4, _unit(1, 1),
                    (1, 3)),
    )


def exact_terms(p: FiveBarParameters) -> tuple[BoundedTerm, ...]:
    """The same active-angle expression factorised exactly (sum-to-product), with e = a - b:
    cos a - cos b = -sin((a + b)/2) sinc(e/2) e,  sin a - sin b = cos((a + b)/2) sinc(e/2) e,
    where sinc(x) = sin(x)/x (a = th_d, b = th)."""
    l11, l21 = p.l11, p.l21

    def half_sum(q, k):
        return 0.5 * (q[..., k] + q[..., k + 2])

    def half_err(q, k):
        return 0.5 * (q[..., k + 2] - q[..., k])

    def z1(q):
        return -l11 * np.sin(half_sum(q, 0)) * _sincu(half_err(q, 0))

    def z2(q):
        return l21 * np.sin(half_sum(q, 1)) * _sincu(half_err(q, 1))

    def z3(q):
        return l11 * np.cos(half_sum(q, 0)) * _sincu(half_err(q, 0))

    def z4(q):
        return -l21 * np.cos(half_sum(q, 1)) * _sincu(half_err(q, 1))

    return (
        BoundedTerm("z1", "-l11 sin((th11 + th11_d)/2) sinc((th11_d - th11)/2)", z1,
                    _unit(0, 0), (0, 2)),
        BoundedTerm("z2", "l21 sin((th21 + th21_d)/2) sinc((th21_d - th21)/2)", z2,
                    _unit(0, 1), (1, 3)),
        BoundedTerm("z3", "l11 cos((th11 + th11_d)/2) sinc((th11_d - th11)/2)", z3,
                    _unit(1, 0), (0, 2)),
        BoundedTerm("z4", "-l21 cos((th21 + th21_d)/2) sinc((th21_d - th21)/2)", z4,
                    _unit(1, 1), (1, 3)),
    )


def five_bar_restrictions(kind: str, p: FiveBarParameters, box: Box,
                          bounds: tuple[tuple[float, float], ...] | None = None
                          ) -> Restrictions:
    """Restrictions of the given kind ('paper', 'exact', 'none') on the box."""
    if kind == "none":
        return Restrictions("none", np.zeros((0, 2 * N_ERROR)), (), np.zeros((0, 2)), box)
    terms = {"paper": paper_terms, "exact": exact_terms}[kind](p)
    constant = np.zeros((2, 2 * N_ERROR))  # every entry of R1 is a bounded term
    return Restrictions(kind, constant, terms, _checked_bounds(terms, box, bounds), box)


# ------------------------------------------------------------------ the box and the task
def check_box_covers(box: Box, p: FiveBarParameters, reference: CircleReference | WaypointPath,
                     initial_active: tuple[float, float], samples: int = 720) -> None:
    """The certificate only speaks about q_bar in the box: it must contain the desired
    trajectory (one revolution of a circle, the whole of a waypoint path) and the initial
    state."""
    if isinstance(reference, WaypointPath):  # the whole path, not a circle's revolution
        times = path_times(reference, samples + 1)
    else:
        times = np.linspace(0.0, 2.0 * math.pi / max(abs(reference.angular_rate), 1e-12),
                            samples + 1)
    try:
        traj = np.array([desired_active(p, reference, t)[0] for t in times])
    except ModelError as exc:
        raise SpecificationError(f"the desired trajectory cannot be computed: {exc}") from None
    for k, name in enumerate(QBAR_NAMES[:2]):
        lo, hi = getattr(box, name)
        dmin, dmax = traj[:, k].min(), traj[:, k].max()
        if dmin < lo or dmax > hi:
            raise SpecificationError(
                f"the box {name} in [{lo:.6g}, {hi:.6g}] rad does not contain the desired "
                f"trajectory ({name}_d ranges over [{dmin:.6g}, {dmax:.6g}] rad); widen --box")
        q0 = initial_active[k]
        if not lo <= q0 <= hi:
            raise SpecificationError(
                f"the box {name} in [{lo:.6g}, {hi:.6g}] rad does not contain the initial "
                f"state {name}(0) = {q0:.6g} rad; widen --box")
