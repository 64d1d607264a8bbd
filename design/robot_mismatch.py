"""The model mismatch of a robot file over a parameter box and the workspace around the
reference: the robot-file half of the robust design (docs/robust.md for the five-bar).

With the controller's nominal model (hats) and the plant's perturbed one (`with_parameters`),
computed torque tau = M^ (q_a,ref'' - u) + h^, h = V~ + G~ + F~ q_a', on M q_a'' + h = tau gives
    e'' = G u + w,   G = M^-1 M^ = I - Delta,   w = Delta q_a,ref'' + M^-1 (h - h^)
(docs/robust.md's R4 with gravity and friction: V~, G~, F~ all enter w). Each named
parameter varies relatively, theta_k = theta^_k (1 + d_k), |d_k| <= F_k; the names are the
robot's own (`fmu_src.robot.model.parameters`: `payload.mass`, `a1.damping`, `link12.Izz`,
...). Unlike the five-bar path the mismatch is not assumed linear in the parameters: every
sampled plant is a model of its own (its passive coordinates solved on its own closure), so
lengths, centres of mass, damping and gravity can be uncertain too.

Sampled (numerical, not interval arithmetic, as the five-bar's polytope): N_TIMES times of
one reference period x the angle-error grid (3 points per actuated joint on [-rho, rho]) x the
rate errors (the corners of [-rho_v, rho_v]^n and 0) x the parameter box's 2^p vertices and
N_INTERIOR random interior points; the entry intervals of Delta and max |w|_2 widened by
BOUND_INFLATION as design/uncertainty.py does.

Norm-bounded form (`norm_bounded()`, design/robust.py's (R10n), (R11n)): ||Delta||_2 <= delta
with delta = max((1 + NORM_INFLATION) x the sampled max ||Delta||_2, || |Delta|_max ||_2),
|Delta|_max the entry-wise largest |bound| of the inflated intervals. The second term is at
least ||Delta||_2 for every Delta of the entry box (the spectral norm is monotone in the
entries' absolute values, Perron-Frobenius), so the ball holds the polytope: the norm-bounded
certificate is never less conservative than the polytope's, and needs 2 LMIs, not 2^(n^2 + 1).

Structured form (`structured_form()`, design/robust.py's (R10s), (R11s)): the entry box
itself, Delta = Delta_c + E diag(theta) F with the intervals' centres Delta_c, one scalar
|theta_k| <= 1 per entry scaled by its half-width (`entry_structure`), and one S-procedure
multiplier per entry (a diagonal scaling): 2 LMIs of size 2n + n^2 (3n + n^2 with w), n^2
multipliers each; it takes only the sampled extremes, not a ball around them.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, replace

import numpy as np

from fmu_src.robot.errors import RobotError
from fmu_src.robot.model import RobotModel, parameters, with_parameters
from fmu_src.robot.reduction import newton_closure, reduced_dynamics

from .errors import SpecificationError
from .robot_reference import Circle, JointReference
from .uncertainty import BOUND_INFLATION, ERROR_BOX

_SPEC = re.compile(r"^(?:plant\.)?([\w.]+)=(?:±|\+-|\+/-)?\s*([0-9.eE+-]+)\s*%$")
NORM_INFLATION = BOUND_INFLATION  # the sampled max ||Delta||_2 widened as the entries are
N_TIMES = 24  # reference times over one period
N_INTERIOR = 8  # random interior points of the parameter box
MAX_PARAMETERS = 8  # 2^8 vertices of the parameter box: more is refused with the reason


def parse_robot_uncertainty(tokens: list[str]) -> tuple[tuple[str, float], ...]:
    """'NAME=±P%' (also 'plant.NAME=...', '+-P%'), NAME a robot parameter such as
    payload.mass -> ((NAME, P / 100), ...) (the names are checked against the model later)."""
    out = []
    for text in tokens:
        match = _SPEC.match(text.strip())
        try:
            value = float(match.group(2)) / 100.0 if match else math.nan
        except ValueError:
            value = math.nan
        if match is None or not math.isfinite(value):
            raise SpecificationError(
                f"--uncertainty {text!r} is not of the form NAME=±P% with NAME a parameter of "
                "the robot (e.g. --uncertainty payload.mass=±20%)")
        out.append((match.group(1), value))
    return tuple(out)


@dataclass(frozen=True)
class RobotParameterBox:
    """theta_k = theta^_k (1 + d_k), |d_k| <= F_k for the named parameters of a robot."""

    fractions: tuple[tuple[str, float], ...]

    def check(self, model: RobotModel) -> None:
        known = parameters(model)
        seen = set()
        for name, f in self.fractions:
            if name not in known:
                close = [k for k in known if k.split(".")[0] == name.split(".")[0]] or \
                    list(known)[:8]
                raise SpecificationError(
                    f"uncertain parameter {name}: robot {model.name} has no such parameter; "
                    f"its names are <body>.mass, <body>.Izz, <joint>.damping, ... (e.g. "
                    f"{', '.join(close[:8])})")
            if name in seen:
                raise SpecificationError(f"uncertain parameter {name} is given twice")
            seen.add(name)
            if not (math.isfinite(f) and 0.0 <= f < 1.0):
                raise SpecificationError(f"uncertainty of {name} = {f!r} must be a fraction in "
                                         "[0, 1) (e.g. 0.2 for ±20 %)")
            if f > 0.0 and known[name] == 0.0:
                raise SpecificationError(f"uncertain parameter {name} is 0 in the nominal "
                                         "model: a relative uncertainty leaves it 0; choose a "
                                         "non-zero parameter")
        if len(self.names) > MAX_PARAMETERS:
            raise SpecificationError(
                f"{len(self.names)} uncertain parameters give 2^{len(self.names)} vertices of "
                f"the parameter box; at most {MAX_PARAMETERS}: group them or fix some")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, f in self.fractions if f > 0.0)

    @property
    def is_zero(self) -> bool:
        return not self.names

    @property
    def bounds(self) -> np.ndarray:
        return np.array([f for _, f in self.fractions if f > 0.0])

    def vertices(self) -> np.ndarray:
        f = self.bounds
        return np.array([[(1 if b else -1) * fk for b, fk in zip(bits, f, strict=True)]
                         for bits in itertools.product((0, 1), repeat=len(f))]
                        ).reshape(-1, len(f))

    def plant(self, model: RobotModel, d: np.ndarray) -> RobotModel:
        """The plant model at relative errors d."""
        known = parameters(model)
        return with_parameters(model, {n: known[n] * (1.0 + dk)
                                       for n, dk in zip(self.names, d, strict=True)})


@dataclass(frozen=True)
class RobotMismatch:
    """Entry intervals of Delta (row-major, (n*n, 2)) and the disturbance bound wbar."""

    box: RobotParameterBox
    delta_bounds: np.ndarray
    wbar: float
    error_box: tuple[float, float]
    n_samples: int
    grid_delta_bounds: np.ndarray
    grid_wbar: float
    grid_norm: float = 0.0  # the samples' max ||Delta||_2
    norm_bound: float | None = None  # delta of the norm-bounded form; None: the polytope
    # the parameter points (rows of d) at which the grid found each Delta entry's smallest
    # and largest value, ||Delta||_2's and |w|'s largest (distinct rows, first found first):
    # where the co-simulations of design/robot_runs.py look beyond the box's vertices
    extreme_points: np.ndarray | None = None
    # the structured form (design/robust.py (R10s), (R11s)): the entry box itself,
    # Delta = Delta_c + E diag(theta) F, one |theta_k| <= 1 per entry, diagonal multipliers
    structured: bool = False

    @property
    def n(self) -> int:
        return math.isqrt(self.delta_bounds.shape[0])

    @property
    def n_vertices(self) -> int:
        """Vertices of the Delta polytope (eq. 13's rewriting of each entry): 2^(n^2); the
        norm-bounded form has one LMI pair."""
        if self.box.is_zero or self.norm_bound is not None or self.structured:
            return 1
        return 2 ** self.delta_bounds.shape[0]

    @property
    def polytope_vertices(self) -> int:
        """2^(n^2), whichever form is used (what the polytope would need)."""
        return 1 if self.box.is_zero else 2 ** self.delta_bounds.shape[0]

    def entry_box_norm(self) -> float:
        """|| |Delta|_max ||_2 >= ||Delta||_2 over the whole entry box (module docstring)."""
        n = self.n
        peak = np.max(np.abs(self.delta_bounds), axis=1).reshape(n, n)
        return float(np.linalg.norm(peak, 2))

    def norm_bounded(self) -> RobotMismatch:
        """The same mismatch in the norm-bounded form ||Delta||_2 <= delta (module docstring)."""
        if self.box.is_zero:
            return self
        delta = max((1.0 + NORM_INFLATION) * self.grid_norm, self.entry_box_norm())
        return replace(self, norm_bound=delta)

    def structured_form(self) -> RobotMismatch:
        """The same mismatch in the structured form (module docstring)."""
        if self.box.is_zero:
            return self
        return replace(self, structured=True, norm_bound=None)

    def entry_structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Delta_c, E, F) with the entry box = {Delta_c + E diag(theta) F : |theta_k| <= 1}:
        Delta_c the intervals' centres (n x n), and for entry k = (i, j) (row-major) E's
        column k = e_i (n x n^2), F's row k = r_ij e_j' (n^2 x n), r_ij the half-width."""
        n = self.n
        lo, hi = self.delta_bounds[:, 0], self.delta_bounds[:, 1]
        e, f = np.zeros((n, n * n)), np.zeros((n * n, n))
        for k in range(n * n):
            e[k // n, k] = 1.0
            f[k, k % n] = 0.5 * (hi[k] - lo[k])
        return (0.5 * (lo + hi)).reshape(n, n), e, f

    def vertex_deltas(self) -> list[np.ndarray]:
        """Vertex v's binary digits (entry 11 first, row-major) pick each entry's lower (0)
        or upper (1) bound, as design/uncertainty.py's MismatchPolytope does."""
        n, e = self.n, self.delta_bounds.shape[0]
        if self.box.is_zero:
            return [np.zeros((n, n))]
        return [np.array([self.delta_bounds[k, (v >> (e - 1 - k)) & 1] for k in range(e)]
                         ).reshape(n, n) for v in range(2 ** e)]

    def vertex_gains(self) -> list[np.ndarray]:
        """G_v = I - Delta_v: the input matrices of the robust LMIs (design/robust.py)."""
        return [np.eye(self.n) - d for d in self.vertex_deltas()]

    def contains(self, delta: np.ndarray, w: np.ndarray) -> tuple[bool, str]:
        """Whether sampled Delta (k, n, n) and |w| (k,) lie in the polytope (in the ball
        ||Delta||_2 <= delta in the norm-bounded form)."""
        if self.norm_bound is not None and len(delta):
            norms = np.linalg.norm(delta, 2, axis=(1, 2))
            if np.max(norms) > self.norm_bound * (1.0 + 1e-12):
                return False, (f"||Delta||_2 = {np.max(norms):.6g} exceeds delta = "
                               f"{self.norm_bound:.6g}")
        flat = delta.reshape(len(delta), -1)
        lo, hi = self.delta_bounds[:, 0], self.delta_bounds[:, 1]
        out = (flat < lo - 1e-12) | (flat > hi + 1e-12)
        if self.norm_bound is None and np.any(out):
            i, k = np.argwhere(out)[0]
            return False, (f"Delta_{k // self.n + 1}{k % self.n + 1} = {flat[i, k]:.6g} "
                           f"leaves [{lo[k]:.6g}, {hi[k]:.6g}]")
        if len(w) and np.max(w) > self.wbar * (1.0 + 1e-12):
            return False, f"|w| = {np.max(w):.6g} exceeds wbar = {self.wbar:.6g}"
        return True, "inside"

    def describe(self) -> dict:
        return {"parameters": dict(self.box.fractions), "delta_bounds":
                self.delta_bounds.tolist(), "wbar": self.wbar, "grid_wbar": self.grid_wbar,
                "error_box": list(self.error_box), "n_samples": self.n_samples,
                "n_vertices": self.n_vertices, "inflation": BOUND_INFLATION,
                "form": ("structured" if self.structured else
                         "polytope" if self.norm_bound is None else "norm-bounded"),
                "norm_bound": self.norm_bound, "grid_norm": self.grid_norm,
                "polytope_vertices": self.polytope_vertices}


def _terms(model: RobotModel, q, qd_a) -> tuple[np.ndarray, np.ndarray]:
    red = reduced_dynamics(model, q, qd_a)
    return red.M, red.V + red.G + red.F @ np.asarray(qd_a, dtype=float)


def _mismatch(hat: tuple, true: tuple, qdd_ref_a) -> tuple[np.ndarray, np.ndarray]:
    (m_hat, h_hat), (m_true, h_true) = hat, true
    delta = np.eye(len(h_hat)) - np.linalg.solve(m_true, m_hat)
    w = delta @ np.asarray(qdd_ref_a, dtype=float) + np.linalg.solve(m_true, h_true - h_hat)
    return delta, w


def mismatch_at(nominal: RobotModel, plant: RobotModel, q_a, qd_a, qdd_ref_a, guess_p
                ) -> tuple[np.ndarray, np.ndarray]:
    """(Delta, w) at the actuated state (q_a, q_a') with the reference acceleration
    q_a,ref''; the passive coordinates of each model on its own closure from guess_p."""
    q_hat = newton_closure(nominal, q_a, guess_p)[0]
    q_true = newton_closure(plant, q_a, guess_p)[0]
    return _mismatch(_terms(nominal, q_hat, qd_a), _terms(plant, q_true, qd_a), qdd_ref_a)


def mismatch_bounds(model: RobotModel, box: RobotParameterBox, circle: Circle | None = None,
                    error_box: tuple[float, float] = ERROR_BOX, seed: int = 0
                    ) -> RobotMismatch:
    """Bound Delta's entries and |w| over the parameter box x the error box x one period of
    the reference (module docstring)."""
    box.check(model)
    n = len(model.actuated)
    if not box.names:
        zero = np.zeros((n * n, 2))
        return RobotMismatch(box, zero, 0.0, error_box, 0, zero, 0.0)
    rho, rho_v = error_box
    reference = JointReference(model, circle)
    rate = abs(reference.circle.rate)
    period = 2.0 * math.pi / rate if rate > 0.0 else 1.0
    angles = np.array(list(itertools.product(np.linspace(-rho, rho, 3), repeat=n)))
    rates = np.vstack([np.zeros(n), np.array(list(itertools.product((-rho_v, rho_v),
                                                                    repeat=n)))])
    rng = np.random.default_rng(seed)
    f = box.bounds
    ds = np.vstack([box.vertices(), (2.0 * rng.random((N_INTERIOR, len(f))) - 1.0) * f])
    plants = [box.plant(model, d) for d in ds]
    act, pas = list(model.actuated), list(model.passive)
    deltas, ws = [], []
    try:
        for k in range(4 * N_TIMES):  # steps small enough for the reference's Newton
            q, qd, qdd = reference(k * period / (4 * N_TIMES))
            if k % 4:  # every 4th time is sampled
                continue
            for e in angles:  # each model's passive coordinates once per configuration
                q_a = q[act] - e
                q_hat = newton_closure(model, q_a, q[pas])[0]
                q_true = [newton_closure(p, q_a, q[pas])[0] for p in plants]
                for er in rates:
                    qd_a = qd[act] - er
                    hat = _terms(model, q_hat, qd_a)
                    for plant, qt in zip(plants, q_true, strict=True):
                        d, w = _mismatch(hat, _terms(plant, qt, qd_a), qdd[act])
                        deltas.append(d.ravel())
                        ws.append(float(np.linalg.norm(w)))
    except RobotError as exc:
        raise SpecificationError(
            f"robot {model.name}: the error box |e_k| <= {rho} around the reference or the "
            f"parameter box reaches a configuration that cannot be assembled or is singular: "
            f"{exc}; give a smaller error box or uncertainty") from None
    flat = np.array(deltas)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    pad = BOUND_INFLATION * (hi - lo) + 1e-6
    grid_wbar = float(max(ws))
    norms = np.linalg.norm(flat.reshape(-1, n, n), 2, axis=(1, 2))
    grid_norm = float(np.max(norms))
    # the plant is the innermost loop above: sample i is plant i % len(plants)
    at = [*flat.argmin(axis=0), *flat.argmax(axis=0), int(np.argmax(norms)), int(np.argmax(ws))]
    extremes = np.unique(ds[[i % len(plants) for i in at]], axis=0, return_index=True)
    return RobotMismatch(box, np.stack([lo - pad, hi + pad], axis=1),
                         grid_wbar * (1.0 + BOUND_INFLATION), error_box, len(ws),
                         np.stack([lo, hi], axis=1), grid_wbar, grid_norm,
                         extreme_points=extremes[0][np.argsort(extremes[1])])


def random_mismatch(model: RobotModel, box: RobotParameterBox, circle: Circle | None,
                    error_box: tuple[float, float], count: int, seed: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Delta (count, n, n) and |w| (count,) at random points of the parameter box x the error
    box x one period (the verification's fresh samples: another seed, off the grid)."""
    rng = np.random.default_rng(seed)
    n = len(model.actuated)
    reference = JointReference(model, circle)
    rate = abs(reference.circle.rate)
    period = 2.0 * math.pi / rate if rate > 0.0 else 1.0
    times = np.sort(rng.random(count)) * period
    act, pas = list(model.actuated), list(model.passive)
    deltas, ws = [], []
    t_now, fine = 0.0, period / (4 * N_TIMES)
    for t in times:
        while t - t_now > fine:  # the reference's Newton follows in small steps
            t_now += fine
            reference(t_now)
        q, qd, qdd = reference(float(t))
        t_now = float(t)
        e = (2.0 * rng.random(n) - 1.0) * error_box[0]
        er = (2.0 * rng.random(n) - 1.0) * error_box[1]
        d = (2.0 * rng.random(len(box.names)) - 1.0) * box.bounds
        delta, w = mismatch_at(model, box.plant(model, d), q[act] - e, qd[act] - er, qdd[act],
                               q[pas])
        deltas.append(delta)
        ws.append(float(np.linalg.norm(w)))
    return np.array(deltas), np.array(ws)
