"""Parameter and configuration boxes of the robust design, and the polytope of the mismatch.

docs/robust.md: the error system with a wrong inertial model is e'' = G u + w (R4), with
G = I - Delta, Delta = I - M^-1 M^, w = Delta q~d'' + M^-1 (V - V^). This module bounds the
four entries of Delta (R7) and |w| (R8) over the parameter box Theta, the error box around
the reference and one period of the reference, and gives the 16 vertex matrices G_v, vertex
v's binary digits (entry 11 first, row-major) picking each entry's lower (0) or upper (1)
bound, as design/restrictions.py does for the restriction terms (eq. 13).
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, replace

import numpy as np

from fmu_src.model.control import torque_terms
from fmu_src.model.errors import ModelError
from fmu_src.model.kinematics import passive_angles
from fmu_src.model.parameters import INERTIAS, MASSES, FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active, path_times
from fmu_src.model.relative import spread_problem
from fmu_src.model.trajectory import WaypointPath

from .errors import SpecificationError

UNCERTAIN_NAMES = MASSES + INERTIAS  # M~, V~ are linear in them (R6)
ERROR_BOX = (0.05, 0.2)  # |e_k| <= rho [rad], |e'_k| <= rho_v [rad/s]: the box Omega
BOUND_INFLATION = 0.10  # intervals widened by 10 % of their width (+ 1e-6), wbar by 10 %
N_TIMES, N_ANGLE, N_RATE, N_THETA_INTERIOR = 48, 5, 5, 64  # the sampling grid (docs 3)
MIN_SINGULARITY = 0.05  # |sin(th12 - th22)| the box must keep (no singularity nearby)
MODES = ("left", "right", "up")  # working modes and assembly mode of the paper's posture

_SPEC = re.compile(r"^plant\.(\w+)=(?:±|\+-|\+/-)?\s*([0-9.eE+-]+)\s*%$")


@dataclass(frozen=True)
class ParameterBox:
    """theta_k = theta^_k (1 + d_k), |d_k| <= F_k for the named masses and inertias."""

    fractions: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        seen = set()
        for name, f in self.fractions:
            if name not in UNCERTAIN_NAMES:
                raise SpecificationError(
                    f"uncertain parameter plant.{name}: only the masses and inertias "
                    f"{', '.join(UNCERTAIN_NAMES)} can be uncertain (the model is linear in "
                    "them, docs/robust.md R6)")
            if name in seen:
                raise SpecificationError(f"uncertain parameter plant.{name} is given twice")
            seen.add(name)
            problem = spread_problem(f)  # the rule a study's "±P%" obeys too
            if problem:
                raise SpecificationError(f"uncertainty of plant.{name} = {problem}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, f in self.fractions if f > 0.0)

    @property
    def bounds(self) -> np.ndarray:
        return np.array([f for _, f in self.fractions if f > 0.0])

    @property
    def is_zero(self) -> bool:
        return not self.names

    def vertices(self) -> np.ndarray:
        """Relative errors d of the 2^n corners, (2^n, n), bit 0 (first name first) = -F."""
        f = self.bounds
        return np.array([[(1 if b else -1) * fk for b, fk in zip(bits, f, strict=True)]
                         for bits in itertools.product((0, 1), repeat=len(f))]).reshape(-1, len(f))

    def plant(self, nominal: FiveBarParameters, d: np.ndarray) -> FiveBarParameters:
        """The plant's parameters at relative errors d."""
        return replace(nominal, **{n: getattr(nominal, n) * (1.0 + dk)
                                   for n, dk in zip(self.names, d, strict=True)})

    def describe(self) -> dict[str, float]:
        return {f"plant.{n}": f for n, f in self.fractions}


def parse_uncertainty(tokens: list[str]) -> tuple[tuple[str, float], ...]:
    """'plant.NAME=±P%' (also '+-P%') -> ((NAME, P / 100), ...)."""
    out = []
    for text in tokens:
        match = _SPEC.match(text.strip())
        if match is None:
            raise SpecificationError(
                f"--uncertainty {text!r} is not of the form plant.NAME=±P% "
                "(e.g. --uncertainty plant.m12=±20%)")
        try:
            value = float(match.group(2)) / 100.0
        except ValueError:
            raise SpecificationError(f"--uncertainty {text!r}: {match.group(2)!r} is not a "
                                     "number") from None
        out.append((match.group(1), value))
    return tuple(out)


def mass_uncertainty(fraction: float) -> tuple[tuple[str, float], ...]:
    """--mass-uncertainty F: every mass and inertia ±F."""
    return tuple((n, float(fraction)) for n in UNCERTAIN_NAMES)


# ------------------------------------------------------------------------ the samples
@dataclass(frozen=True)
class ConfigurationSamples:
    """Per configuration c (reference time x angle error): M^, Mk, the rate-quadratics of
    V^ - V's basis (R6), the reference's q~d' and q~d''."""

    m_hat: np.ndarray  # (C, 2, 2)
    m_k: np.ndarray  # (C, n, 2, 2): dM/d(d_k)
    # (C, n, 2, 4): dh/d(d_k) = a r1^2 + b r1 r2 + c r2^2 + g, per component (g: gravity,
    # zero for the horizontal paper robot; friction does not depend on d and cancels)
    v_k: np.ndarray
    qd_dot: np.ndarray  # (C, 2)
    qd_ddot: np.ndarray  # (C, 2)
    singularity: float  # smallest |sin(th12 - th22)| met


def _terms(p: FiveBarParameters, sc, r1: float, r2: float) -> np.ndarray:
    """(M~11, M~12, M~22, h1, h2): the reduced model generated from the robot file
    (fmu_src/model/generated_torque.py, the controllers' own), h = V~ + G~ + F~ q~'."""
    return np.array(torque_terms(p, sc, (r1, r2)))


def sample_configurations(nominal: FiveBarParameters, reference: CircleReference,
                          box: ParameterBox, times: np.ndarray,
                          angle_errors: np.ndarray) -> ConfigurationSamples:
    """Evaluate the basis of (R6) at q~ = q~d(t) - e for every t and e given."""
    unit = [replace(nominal, **{n: 2.0 * getattr(nominal, n)}) for n in box.names]
    rows: dict[str, list] = {k: [] for k in ("mh", "mk", "vk", "qd", "qdd")}
    worst = 1.0
    # h is quadratic in the rates through V~ plus rate-free G~ (and F~, independent of d):
    # four rates separate the monomials r1^2, r1 r2, r2^2 and 1 of its d-derivative
    rates = ((1.0, 0.0), (0.0, 1.0), (1.0, 1.0), (0.0, 0.0))
    for t in times:
        qd, qd_dot, qd_ddot = desired_active(nominal, reference, float(t), *MODES[:2])
        for e in angle_errors:
            th11, th21 = qd[0] - e[0], qd[1] - e[1]
            try:
                th12, th22 = passive_angles(nominal, th11, th21, MODES[2])
            except ModelError as exc:
                raise SpecificationError(
                    f"the error box |e_k| <= {ERROR_BOX[0]} rad around the reference reaches "
                    f"a configuration the mechanism cannot assemble: {exc}") from None
            worst = min(worst, abs(math.sin(th12 - th22)))
            sc = (math.cos(th11), math.sin(th11), math.cos(th12), math.sin(th12),
                  math.cos(th21), math.sin(th21), math.cos(th22), math.sin(th22))
            base = [_terms(nominal, sc, *r) for r in rates]
            mk, vk = [], []
            for p in unit:  # linear in theta: the difference with theta_k doubled is dM/dd_k
                diff = [_terms(p, sc, *r) - b for r, b in zip(rates, base, strict=True)]
                m = diff[0][:3]
                mk.append([[m[0], m[1]], [m[1], m[2]]])
                g = diff[3][3:5]
                a, c = diff[0][3:5] - g, diff[1][3:5] - g
                b = diff[2][3:5] - g - a - c
                vk.append(np.stack([a, b, c, g], axis=-1))
            m = base[0][:3]
            rows["mh"].append([[m[0], m[1]], [m[1], m[2]]])
            rows["mk"].append(mk)
            rows["vk"].append(vk)
            rows["qd"].append(qd_dot)
            rows["qdd"].append(qd_ddot)
    n = len(box.names)
    return ConfigurationSamples(
        np.array(rows["mh"]), np.array(rows["mk"]).reshape(-1, n, 2, 2),
        np.array(rows["vk"]).reshape(-1, n, 2, 4), np.array(rows["qd"]),
        np.array(rows["qdd"]), worst)


def mismatch(s: ConfigurationSamples, d: np.ndarray, rate_errors: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Delta (C, T, 2, 2) and max over the rate errors of |w|_2 (C, T) for relative errors
    d (T, n): Delta = I - M^-1 M^ (R4), w = Delta q~d'' + M^-1 (V - V^)."""
    c, n = s.m_k.shape[:2]
    t = d.shape[0]
    # matmul, not einsum: the sums over k are small, the batch (C x T x R) is large
    m = s.m_hat[:, None] + np.matmul(d, s.m_k.reshape(c, n, 4)).reshape(c, t, 2, 2)  # R6
    m_inv = np.linalg.inv(m)
    delta = np.eye(2) - m_inv @ s.m_hat[:, None]
    base = (delta @ s.qd_ddot[:, None, :, None])[..., 0]  # (C, T, 2)
    r = s.qd_dot[:, None, :] - rate_errors[None]  # (C, R, 2): q~' = q~d' - e'
    mono = np.stack([r[..., 0] ** 2, r[..., 0] * r[..., 1], r[..., 1] ** 2,
                     np.ones_like(r[..., 0])], axis=1)
    vk = np.matmul(s.v_k.reshape(c, 2 * n, 4), mono)  # (C, 2n, R): dh/dd_k at each rate
    dv = np.matmul(d, vk.reshape(c, n, -1)).reshape(c, t, 2, -1)  # V - V^, (C, T, 2, R)
    w = base[..., None] + m_inv @ dv
    return delta, np.max(np.linalg.norm(w, axis=2), axis=-1)


def error_grid(n: int, half_width: float) -> np.ndarray:
    axis = np.linspace(-half_width, half_width, n)
    return np.array(list(itertools.product(axis, axis)))


@dataclass(frozen=True)
class MismatchPolytope:
    """Entry intervals of Delta (R7), the disturbance bound wbar (R8), and what they cover."""

    box: ParameterBox
    delta_bounds: np.ndarray  # (4, 2): [lo, hi] of Delta_11, Delta_12, Delta_21, Delta_22
    wbar: float
    error_box: tuple[float, float]
    singularity: float
    n_samples: int
    # the grid's own extremes, before BOUND_INFLATION (what the inflation must cover is the
    # gap between these and the functions' true extremes over the boxes)
    grid_delta_bounds: np.ndarray | None = None
    grid_wbar: float = 0.0

    @property
    def n_vertices(self) -> int:
        return 1 if self.box.is_zero else 16

    def vertex_bits(self, v: int) -> tuple[int, ...]:
        return tuple((v >> (3 - k)) & 1 for k in range(4))

    def vertex_deltas(self) -> list[np.ndarray]:
        if self.box.is_zero:
            return [np.zeros((2, 2))]
        return [np.array([self.delta_bounds[k, b] for k, b in
                          enumerate(self.vertex_bits(v))]).reshape(2, 2)
                for v in range(16)]

    def vertex_gains(self) -> list[np.ndarray]:
        """G_v = I - Delta_v, the input matrices of (R10), (R11)."""
        return [np.eye(2) - dv for dv in self.vertex_deltas()]

    def contains(self, delta: np.ndarray, w: np.ndarray) -> tuple[bool, str]:
        """Whether sampled Delta (..., 2, 2) and |w| (...) lie in the polytope, and if not
        what left it."""
        flat = delta.reshape(-1, 4)
        lo, hi = self.delta_bounds[:, 0], self.delta_bounds[:, 1]
        out = (flat < lo - 1e-12) | (flat > hi + 1e-12)
        if np.any(out):
            i, k = np.argwhere(out)[0]
            return False, (f"Delta_{k // 2 + 1}{k % 2 + 1} = {flat[i, k]:.6g} leaves "
                           f"[{lo[k]:.6g}, {hi[k]:.6g}]")
        if np.max(w) > self.wbar * (1.0 + 1e-12):
            return False, f"|w| = {np.max(w):.6g} exceeds wbar = {self.wbar:.6g}"
        return True, "inside"

    def describe(self) -> dict:
        return {"delta_bounds": self.delta_bounds.tolist(), "wbar": self.wbar,
                "grid_wbar": self.grid_wbar,
                "error_box": {"rho_rad": self.error_box[0], "rho_v_rad_per_s": self.error_box[1]},
                "min_singularity_measure": self.singularity, "n_samples": self.n_samples,
                "n_vertices": self.n_vertices, "inflation": BOUND_INFLATION}


def reference_times(reference: CircleReference | WaypointPath, n: int) -> np.ndarray:
    """n times over the reference: one period of a circle, a waypoint path's whole span."""
    if isinstance(reference, WaypointPath):  # the polytope follows the actual reference
        return np.array(path_times(reference, n))
    period = 2.0 * math.pi / abs(reference.angular_rate) if reference.angular_rate else 1.0
    return np.linspace(0.0, period, n, endpoint=False)


def mismatch_polytope(nominal: FiveBarParameters, reference: CircleReference,
                      box: ParameterBox, error_box: tuple[float, float] = ERROR_BOX,
                      seed: int = 0) -> MismatchPolytope:
    """Bound Delta's entries and |w| over Theta x Omega x the reference (docs/robust.md 3)."""
    if box.is_zero:
        return MismatchPolytope(box, np.zeros((4, 2)), 0.0, error_box, 1.0, 0)
    samples = sample_configurations(nominal, reference, box,
                                    reference_times(reference, N_TIMES),
                                    error_grid(N_ANGLE, error_box[0]))
    if samples.singularity < MIN_SINGULARITY:
        raise SpecificationError(
            f"the error box around the reference comes within |sin(th12 - th22)| = "
            f"{samples.singularity:.3g} of a parallel singularity (need >= {MIN_SINGULARITY})")
    rng = np.random.default_rng(seed)
    f = box.bounds
    d = np.vstack([box.vertices(), (2.0 * rng.random((N_THETA_INTERIOR, len(f))) - 1.0) * f])
    delta, w = mismatch(samples, d, error_grid(N_RATE, error_box[1]))
    flat = delta.reshape(-1, 4)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    pad = BOUND_INFLATION * (hi - lo) + 1e-6
    bounds = np.stack([lo - pad, hi + pad], axis=1)
    grid_wbar = float(np.max(w))
    return MismatchPolytope(box, bounds, grid_wbar * (1.0 + BOUND_INFLATION),
                            error_box, samples.singularity, int(delta.shape[0] * delta.shape[1]),
                            np.stack([lo, hi], axis=1), grid_wbar)


def random_mismatch(nominal: FiveBarParameters, reference: CircleReference,
                    box: ParameterBox, error_box: tuple[float, float], n: int, seed: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Delta and |w| at n random points of Theta x Omega x reference (the verification's
    fresh samples: another seed, off the grid)."""
    rng = np.random.default_rng(seed)
    times = rng.random(n) * reference_times(reference, 2)[1] * 2.0
    angles = (2.0 * rng.random((n, 2)) - 1.0) * error_box[0]
    rates = (2.0 * rng.random((n, 1, 2)) - 1.0) * error_box[1]
    d = (2.0 * rng.random((n, len(box.names))) - 1.0) * box.bounds
    deltas, ws = [], []
    for k in range(n):
        s = sample_configurations(nominal, reference, box, times[k:k + 1], angles[k:k + 1])
        delta, w = mismatch(s, d[k:k + 1], rates[k])
        deltas.append(delta[0, 0])
        ws.append(w[0, 0])
    return np.array(deltas), np.array(ws)
