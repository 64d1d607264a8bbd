"""The robust design for a robot file: design/robust.py's LMIs (R9)-(R14) on the robot's
mismatch (design/robot_mismatch.py), verified by design/robust_verify.py's verify_robust
(the five-bar's function, for n joints) with the robot's fresh samples.

The LMIs are the five-bar's (docs/robust.md section 4) with n x n blocks: V = x' Q^-1 x
decays at alpha for every G = I - Delta, {V <= 1} is invariant and attracting under
|w| <= wbar with |e|_2 <= sqrt(gamma) on it (minimised over the searched lam, c0), and
|u_k| <= U on the invariant ellipsoid holding the start error. Delta is the entry-wise
polytope (one LMI pair per vertex, 2^(n^2) vertices) up to MAX_VERTICES, and above it
(three or more actuated joints) the norm ball ||Delta||_2 <= delta (design/robust.py's
(R10n), (R11n)); `form="norm"` asks for the ball at any n (to compare it with the polytope),
`form="structured"` the entry box with one multiplier per entry ((R10s), (R11s)).
The closed-loop runs that check the certified bound through the master are
design/robot_runs.py's (design/robot_design.py calls them when given a vertex runner).
"""

from __future__ import annotations

from .errors import SpecificationError
from .robot_mismatch import RobotMismatch, random_mismatch
from .robot_reference import Circle
from .robust_verify import Sampler

MAX_VERTICES = 16  # polytope vertices (2^(n^2)): two actuated joints; above: norm-bounded
N_FRESH = 100  # fresh random samples of the boxes (each a closure solve per model: slow)
FRESH_SEED = 12345
FORMS = ("auto", "polytope", "norm", "structured")


def robot_sampler(model, mismatch: RobotMismatch, circle: Circle, count: int = N_FRESH,
                  seed: int = FRESH_SEED) -> Sampler:
    """The verification's fresh samples: `count` random plants of the parameter box at random
    points of the error box and one reference period."""
    return lambda: random_mismatch(model, mismatch.box, circle, mismatch.error_box, count,
                                   seed)


def check_form(n: int, form: str) -> None:
    """SpecificationError for an unknown form, or the polytope asked for n joints whose
    2^(n^2) vertices are above MAX_VERTICES (before any sampling)."""
    if form not in FORMS:
        raise SpecificationError(f"robust form {form!r}: use one of {', '.join(FORMS)}")
    e = n * n
    if form == "polytope" and 2 ** e > MAX_VERTICES:
        raise SpecificationError(
            f"robust design: the {n} x {n} Delta has {e} entries, a polytope of 2^{e} = "
            f"{2 ** e} vertices ({2 ** (e + 1)} LMIs), above the limit {MAX_VERTICES}; use "
            "the norm-bounded form (form \"norm\" or \"auto\")")


def choose_form(mismatch: RobotMismatch, form: str = "auto") -> RobotMismatch:
    """The polytope when it has at most MAX_VERTICES vertices (auto) or when asked, else the
    norm-bounded form (auto above the limit, or asked), or the structured one when asked
    (check_form refuses the polytope above the limit). The structured form is not auto's:
    on the 3-RRR it certifies the ball's bound to 1e-4 (docs/robust.md section 10)."""
    check_form(mismatch.n, form)
    if mismatch.box.is_zero:
        return mismatch
    if form == "structured":
        return mismatch.structured_form()
    if form == "norm" or (form == "auto" and mismatch.polytope_vertices > MAX_VERTICES):
        return mismatch.norm_bounded()
    return mismatch
