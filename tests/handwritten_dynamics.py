"""The five-bar's hand-written dynamics (paper eq. 19), kept as a test oracle.

Until issue 17 this was fmu_src/model/dynamics.py, the pythonfmu FiveBarPlant's model and the
controller's. Both now run the generated derivation of fmu_src/robots/fivebar.xml
(fmu_src/model/generated_torque.py, generated_plant.py); no product imports this module. It
is kept because it is an independent derivation by hand of the same mechanics (the chains'
kinetic energy in the absolute angles, Lagrange, the reduction of eq. 7 written out in
scalars), so agreement with it to round-off holds the generated code, its coordinate map and
its parameter table, at any parameters, where a generated-versus-generated comparison would
not catch a wrong derivation.

Two formulations of the same mechanics, kept side by side on purpose:
- the full DAE M q'' + V + F q' = B tau + Phi_q^T lambda, Phi = 0 (docs/method.md section 2),
  solved at acceleration level with numpy; it is the reference and gives lambda;
- the reduced model M~ q~'' + V~ = tau in the active angles q~ = (th11, th21)
  (paper eqs. 7-8, docs/method.md section 3), in scalars. The tests check that both give the
  same active accelerations.

Friction (viscous, N.m.s/rad) acts on each joint's own rate, as a real joint's and MJCF's
hinge `damping` do: joint 11 (21) on th11' (th21') against the base; joint 12 (22), the
passive hinge between the two links of a chain, on the relative rate w12 - w11 (w22 - w21),
its torque -f12 (w12 - w11) on link 12 and the reaction +f12 (w12 - w11) on link 11. In the
absolute angles q that is F q' = [f11 w11 - f12 (w12 - w11), f21 w21 - f22 (w22 - w21),
f12 (w12 - w11), f22 (w22 - w21)]. No gravity (the paper's plane is horizontal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmu_src.model.errors import SingularConfiguration
from fmu_src.model.parameters import FiveBarParameters


def chain_inertia_constants(p: FiveBarParameters) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """((alpha1, beta1, delta1), (alpha2, beta2, delta2)) of docs/method.md section 1:
    T_i = 1/2 alpha_i w_i1^2 + beta_i C_i w_i1 w_i2 + 1/2 delta_i w_i2^2."""
    return (
        (p.m11 * p.r11**2 + p.Iz11 + p.m12 * p.l11**2, p.m12 * p.l11 * p.r12,
         p.m12 * p.r12**2 + p.Iz12),
        (p.m21 * p.r21**2 + p.Iz21 + p.m22 * p.l21**2, p.m22 * p.l21 * p.r22,
         p.m22 * p.r22**2 + p.Iz22),
    )


def chain_mass_matrices(p: FiveBarParameters, q) -> np.ndarray:
    """Mass matrix M(q) (4x4) of the two cut-open chains, q = (th11, th21, th12, th22)."""
    (a1, b1, d1), (a2, b2, d2) = chain_inertia_constants(p)
    c1 = b1 * math.cos(q[0] - q[2])
    c2 = b2 * math.cos(q[1] - q[3])
    return np.array(
        [[a1, 0.0, c1, 0.0], [0.0, a2, 0.0, c2], [c1, 0.0, d1, 0.0], [0.0, c2, 0.0, d2]]
    )


def chain_velocity_terms(p: FiveBarParameters, q, w) -> np.ndarray:
    """V(q, q') of eq. 19: [b1 S1 w12^2, b2 S2 w22^2, -b1 S1 w11^2, -b2 S2 w21^2]."""
    (_, b1, _), (_, b2, _) = chain_inertia_constants(p)
    s1 = b1 * math.sin(q[0] - q[2])
    s2 = b2 * math.sin(q[1] - q[3])
    return np.array([s1 * w[2] ** 2, s2 * w[3] ** 2, -s1 * w[0] ** 2, -s2 * w[1] ** 2])


def friction_forces(p: FiveBarParameters, w) -> np.ndarray:
    """Viscous joint friction F q' in the absolute angles: each joint on its own (relative)
    rate, the passive joints' reaction on the proximal links (module docstring)."""
    f12 = p.friction12 * (w[2] - w[0])  # joint 12's torque on link 12 is -f12
    f22 = p.friction22 * (w[3] - w[1])
    return np.array([p.friction11 * w[0] - f12, p.friction21 * w[1] - f22, f12, f22])


def kinetic_energy(p: FiveBarParameters, q, w) -> float:
    """T = sum_i 1/2 alpha_i w_i1^2 + beta_i C_i w_i1 w_i2 + 1/2 delta_i w_i2^2 [J]."""
    (a1, b1, d1), (a2, b2, d2) = chain_inertia_constants(p)
    w11, w21, w12, w22 = w
    return (
        0.5 * a1 * w11 * w11 + b1 * math.cos(q[0] - q[2]) * w11 * w12 + 0.5 * d1 * w12 * w12
        + 0.5 * a2 * w21 * w21 + b2 * math.cos(q[1] - q[3]) * w21 * w22 + 0.5 * d2 * w22 * w22
    )


def constrained_accelerations(
    p: FiveBarParameters, q, w, tau
) -> tuple[np.ndarray, np.ndarray]:
    """Index-1 solve of the DAE: (q'' (4,), lambda (2,)).

    [[M, -Phi_q^T], [Phi_q, 0]] [q''; lambda] = [B tau - V - F q'; -gamma]
    (docs/method.md section 2).
    lambda is the force [N] that chain 2 exerts on chain 1 at E (chain 2 feels -lambda).
    """
    from handwritten_kinematics import closure_acceleration_term, closure_jacobian

    m = chain_mass_matrices(p, q)
    jac = closure_jacobian(p, q)
    kkt = np.zeros((6, 6))
    kkt[:4, :4] = m
    kkt[:4, 4:] = -jac.T
    kkt[4:, :4] = jac
    rhs = np.zeros(6)
    rhs[:2] = tau
    rhs[:4] -= chain_velocity_terms(p, q, w) + friction_forces(p, w)
    rhs[4:] = [-g for g in closure_acceleration_term(p, q, w)]
    sol = np.linalg.solve(kkt, rhs)
    return sol[:4], sol[4:]


@dataclass(slots=True)  # not frozen: built on every output evaluation, and frozen init is slow
class ReducedModel:
    """M~ (2x2, symmetric) and V~ (2,) of M~ q~'' + V~ = tau, with the projection data.

    G = -Phi_p^{-1} Phi_a maps active to passive rates (S = [I; G]); c is the passive
    acceleration at zero active acceleration (S' q~'). V~ includes viscous friction (F~).
    """

    m11: float
    m12: float
    m22: float
    v1: float
    v2: float
    g: tuple[float, float, float, float]  # G row-major
    c: tuple[float, float]
    passive_rates: tuple[float, float]

    @property
    def mass(self) -> np.ndarray:
        return np.array([[self.m11, self.m12], [self.m12, self.m22]])

    @property
    def velocity(self) -> np.ndarray:
        return np.array([self.v1, self.v2])

    def accelerations(self, tau1: float, tau2: float) -> tuple[float, float]:
        """Active accelerations M~^{-1} (tau - V~)."""
        r1, r2 = tau1 - self.v1, tau2 - self.v2
        det = self.m11 * self.m22 - self.m12 * self.m12
        return (self.m22 * r1 - self.m12 * r2) / det, (self.m11 * r2 - self.m12 * r1) / det

    def passive_accelerations(self, a11: float, a21: float) -> tuple[float, float]:
        g = self.g
        return g[0] * a11 + g[1] * a21 + self.c[0], g[2] * a11 + g[3] * a21 + self.c[1]


def reduced_model(p: FiveBarParameters, q, w11: float, w21: float) -> ReducedModel:
    """Reduced dynamics on the active angles (paper eqs. 7-8, docs/method.md section 3).

    M~ = S^T M S and V~ = S^T (M S' q~' + V + F q') with S = [I; -Phi_p^{-1} Phi_a].
    Raises SingularConfiguration where Phi_p is singular (distal links aligned).
    """
    t = reduced_terms(p, q, w11, w21)
    return ReducedModel(
        m11=t[0], m12=t[1], m22=t[2], v1=t[3], v2=t[4],
        g=t[5:9], c=t[9:11], passive_rates=t[11:13],
    )


def reduced_terms(p: FiveBarParameters, q, w11: float, w21: float) -> tuple[float, ...]:
    """reduced_model as a flat tuple (M~11, M~12, M~22, V~1, V~2, G11, G12, G21, G22, c1, c2,
    w12, w22)."""
    th11, th21, th12, th22 = q
    return reduced_terms_trig(
        p, math.sin(th11), math.cos(th11), math.sin(th21), math.cos(th21),
        math.sin(th12), math.cos(th12), math.sin(th22), math.cos(th22), w11, w21)


def reduced_terms_trig(
    p: FiveBarParameters, s11: float, c11: float, s21: float, c21: float,
    s12: float, c12: float, s22: float, c22: float, w11: float, w21: float,
) -> tuple[float, ...]:
    """reduced_terms from the sines and cosines of the joint angles: the integrator's hot
    path, free of object construction and of trigonometric calls."""
    l11, l12, l21, l22 = p.l11, p.l12, p.l21, p.l22
    det = l12 * l22 * (s12 * c22 - c12 * s22)  # det Phi_p = l12 l22 sin(th12 - th22)
    if det == 0.0:
        raise SingularConfiguration("reduced model undefined: distal links are aligned")
    # Phi_p^{-1} = [[-l22 c22, -l22 s22], [-l12 c12, -l12 s12]] / det;  G = -Phi_p^{-1} Phi_a
    # Phi_a = [[-l11 s11, l21 s21], [l11 c11, -l21 c21]]
    i11, i12 = l22 * c22 / det, l22 * s22 / det  # = -Phi_p^{-1}
    i21, i22 = l12 * c12 / det, l12 * s12 / det
    g11 = i11 * (-l11 * s11) + i12 * (l11 * c11)
    g12 = i11 * (l21 * s21) + i12 * (-l21 * c21)
    g21 = i21 * (-l11 * s11) + i22 * (l11 * c11)
    g22 = i21 * (l21 * s21) + i22 * (-l21 * c21)
    w12 = g11 * w11 + g12 * w21
    w22 = g21 * w11 + g22 * w21
    # gamma = (d/dt Phi_q) q';  c = -Phi_p^{-1} gamma
    sq11, sq21, sq12, sq22 = w11 * w11, w21 * w21, w12 * w12, w22 * w22
    gx = -(l11 * c11 * sq11 - l21 * c21 * sq21 + l12 * c12 * sq12 - l22 * c22 * sq22)
    gy = -(l11 * s11 * sq11 - l21 * s21 * sq21 + l12 * s12 * sq12 - l22 * s22 * sq22)
    cp1 = i11 * gx + i12 * gy
    cp2 = i21 * gx + i22 * gy
    (a1, b1, d1), (a2, b2, d2) = chain_inertia_constants(p)
    bc1 = b1 * (c11 * c12 + s11 * s12)  # b1 cos(th11 - th12)
    bc2 = b2 * (c21 * c22 + s21 * s22)
    bs1 = b1 * (s11 * c12 - c11 * s12)  # b1 sin(th11 - th12)
    bs2 = b2 * (s21 * c22 - c21 * s22)
    # M~ = diag(a) + Db G + G^T Db + G^T diag(d) G, Db = diag(b1 C1, b2 C2)
    mt11 = a1 + 2.0 * bc1 * g11 + d1 * g11 * g11 + d2 * g21 * g21
    mt12 = bc1 * g12 + bc2 * g21 + d1 * g11 * g12 + d2 * g21 * g22
    mt22 = a2 + 2.0 * bc2 * g22 + d1 * g12 * g12 + d2 * g22 * g22
    # r = M [0; c] + V + F q', split in active (ra) and passive (rp) rows; V~ = ra + G^T rp.
    # Friction on each joint's own rate: the passive hinges' on w12 - w11 (friction_forces)
    f12 = p.friction12 * (w12 - w11)
    f22 = p.friction22 * (w22 - w21)
    ra1 = bc1 * cp1 + bs1 * sq12 + (p.friction11 * w11 - f12)
    ra2 = bc2 * cp2 + bs2 * sq22 + (p.friction21 * w21 - f22)
    rp1 = d1 * cp1 - bs1 * sq11 + f12
    rp2 = d2 * cp2 - bs2 * sq21 + f22
    return (
        mt11, mt12, mt22, ra1 + g11 * rp1 + g21 * rp2, ra2 + g12 * rp1 + g22 * rp2,
        g11, g12, g21, g22, cp1, cp2, w12, w22,
    )


def constraint_force_from_reduced(
    p: FiveBarParameters, q, w, red: ReducedModel, a11: float, a21: float
) -> tuple[float, float]:
    """lambda from the passive rows: Phi_p^T lambda = (M q'')_p + V_p + F_p w_p."""
    (_, b1, d1), (_, b2, d2) = chain_inertia_constants(p)
    th11, th21, th12, th22 = q
    a12, a22 = red.passive_accelerations(a11, a21)
    r1 = b1 * math.cos(th11 - th12) * a11 + d1 * a12 - b1 * math.sin(th11 - th12) * w[0] ** 2
    r2 = b2 * math.cos(th21 - th22) * a21 + d2 * a22 - b2 * math.sin(th21 - th22) * w[1] ** 2
    r1 += p.friction12 * (w[2] - w[0])  # the passive hinges' friction on their own rates
    r2 += p.friction22 * (w[3] - w[1])
    # Phi_p^T = [[-l12 s12, l12 c12], [l22 s22, -l22 c22]]
    m11, m12 = -p.l12 * math.sin(th12), p.l12 * math.cos(th12)
    m21, m22 = p.l22 * math.sin(th22), -p.l22 * math.cos(th22)
    det = m11 * m22 - m12 * m21
    if det == 0.0:
        raise SingularConfiguration("constraint force undetermined: distal links are aligned")
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m21 * r1) / det
