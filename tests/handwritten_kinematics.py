"""The hand derivation of the five-bar's closure (paper eq. 20) and its derivatives, kept to
hold the generated code.

Until issue 17 these lived in fmu_src/model/kinematics.py. No product module runs them any more:
the plant's and controller's closure, Jacobian, d/dt(Phi_q) q', closure rates and singularity
measure come from the generated derivation of fmu_src/robots/fivebar.xml (generated_plant.py,
generated_torque.py, the native C). The product keeps only the five-bar's closed-form fast
paths (passive angles, chain IK, passive rates), held to the generic derivation by
tests/test_fivebar_fast_paths.py. These functions stay as an independent derivation by hand,
written straight from the geometry (two chains cut open at E, absolute angles), so agreement
with them holds the generated code and its coordinate map at any parameters.

Joint vector q = (th11, th21, th12, th22), absolute angles from the x axis; th11, th21 actuated,
th12, th22 passive (docs/method.md section 1). Scalar `math` code, as the product's was.
"""

from __future__ import annotations

import math

import numpy as np

from fmu_src.model.parameters import FiveBarParameters

ASSEMBLY_MODES = ("up", "down")  # "up": E left of elbow1->elbow2, sin(th22 - th12) > 0


def chain_tips(p: FiveBarParameters, q) -> tuple[float, float, float, float]:
    """Tips of the cut-open chains E1, E2 as (E1x, E1y, E2x, E2y); bases at (-+d/2, 0)."""
    th11, th21, th12, th22 = q
    half = 0.5 * p.base_distance
    a1x, a1y = -half + p.l11 * math.cos(th11), 0.0 + p.l11 * math.sin(th11)
    a2x, a2y = half + p.l21 * math.cos(th21), 0.0 + p.l21 * math.sin(th21)
    return (
        a1x + p.l12 * math.cos(th12),
        a1y + p.l12 * math.sin(th12),
        a2x + p.l22 * math.cos(th22),
        a2y + p.l22 * math.sin(th22),
    )


def closure_residual(p: FiveBarParameters, q) -> tuple[float, float]:
    """Phi(q) = E1 - E2 (paper eq. 20) [m]."""
    e1x, e1y, e2x, e2y = chain_tips(p, q)
    return e1x - e2x, e1y - e2y


def closure_jacobian(p: FiveBarParameters, q) -> np.ndarray:
    """Phi_q (2x4), columns ordered as q = (th11, th21, th12, th22)."""
    th11, th21, th12, th22 = q
    return np.array(
        [
            [-p.l11 * math.sin(th11), p.l21 * math.sin(th21),
             -p.l12 * math.sin(th12), p.l22 * math.sin(th22)],
            [p.l11 * math.cos(th11), -p.l21 * math.cos(th21),
             p.l12 * math.cos(th12), -p.l22 * math.cos(th22)],
        ]
    )


def closure_acceleration_term(p: FiveBarParameters, q, w) -> tuple[float, float]:
    """gamma = (d/dt Phi_q) q', the velocity-product part of the second derivative of Phi."""
    th11, th21, th12, th22 = q
    w11, w21, w12, w22 = w
    sq11, sq21, sq12, sq22 = w11 * w11, w21 * w21, w12 * w12, w22 * w22
    gx = -(p.l11 * math.cos(th11) * sq11 - p.l21 * math.cos(th21) * sq21
           + p.l12 * math.cos(th12) * sq12 - p.l22 * math.cos(th22) * sq22)
    gy = -(p.l11 * math.sin(th11) * sq11 - p.l21 * math.sin(th21) * sq21
           + p.l12 * math.sin(th12) * sq12 - p.l22 * math.sin(th22) * sq22)
    return gx, gy


def velocity_residual(p: FiveBarParameters, q, w) -> tuple[float, float]:
    """Phi_q q' [m/s], the product written out."""
    th11, th21, th12, th22 = q
    w11, w21, w12, w22 = w
    vx = (-p.l11 * math.sin(th11) * w11 + p.l21 * math.sin(th21) * w21
          - p.l12 * math.sin(th12) * w12 + p.l22 * math.sin(th22) * w22)
    vy = (p.l11 * math.cos(th11) * w11 - p.l21 * math.cos(th21) * w21
          + p.l12 * math.cos(th12) * w12 - p.l22 * math.cos(th22) * w22)
    return vx, vy


def singularity_measure(q) -> float:
    """|sin(th12 - th22)| = |det Phi_p| / (l12 l22): 0 at the parallel singularity, 1 at best."""
    return abs(math.sin(q[2] - q[3]))


def assembly_mode(q) -> str:
    """'up' when E is left of the vector elbow1 -> elbow2, i.e. sin(th22 - th12) > 0."""
    return "up" if math.sin(q[3] - q[2]) > 0.0 else "down"


def working_mode(p: FiveBarParameters, chain: int, q) -> str:
    """'left' when chain i's elbow is left of the vector base_i -> E (E = chain 1's tip)."""
    half = 0.5 * p.base_distance
    e1x, e1y, _, _ = chain_tips(p, q)
    if chain == 1:
        bx, ax, ay = -half, -half + p.l11 * math.cos(q[0]), p.l11 * math.sin(q[0])
    else:
        bx, ax, ay = half, half + p.l21 * math.cos(q[1]), p.l21 * math.sin(q[1])
    cross = (e1x - bx) * (ay - 0.0) - (e1y - 0.0) * (ax - bx)
    return "left" if cross > 0.0 else "right"
