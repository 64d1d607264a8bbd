/* The retired hand-written plant's reduced dynamics (fmu_src/model/dynamics.py, line by
 * line) and the kinematics only it uses, for plant_model.c alone: the oracle and baseline
 * of the generic FiveBarPlant. */
#include <math.h>

#include "five_bar_dynamics.h"
#include "messages.h"

/* Python's x**2 calls libm's pow, which may differ from x * x in the last bit; a call
 * through a volatile pointer cannot be folded into x * x by any compiler or flag. */
static double (*volatile const libm_pow)(double, double) = pow;
static double py_square(double x) { return libm_pow(x, 2.0); }

/* ------------------------------------------------------------------ parameters.py */
void fb_chain_inertia(const FiveBarParams *p, ChainInertia *k) {
    k->alpha1 = p->m11 * py_square(p->r11) + p->Iz11 + p->m12 * py_square(p->l11);
    k->beta1 = p->m12 * p->l11 * p->r12;
    k->delta1 = p->m12 * py_square(p->r12) + p->Iz12;
    k->alpha2 = p->m21 * py_square(p->r21) + p->Iz21 + p->m22 * py_square(p->l21);
    k->beta2 = p->m22 * p->l21 * p->r22;
    k->delta2 = p->m22 * py_square(p->r22) + p->Iz22;
}

/* ------------------------------------------------------------------ kinematics.py
 * the plant's own: its closure Newton at the start, Phi_q q' and the unwrapped outputs
 * (no FMU of the product uses them; five_bar.c keeps the closed forms they call) */
static void closure_residual(const FiveBarParams *p, const double q[4], double *rx, double *ry) {
    double e[4];
    fb_chain_tips(p, q, e);
    *rx = e[0] - e[2];
    *ry = e[1] - e[3];
}

FbStatus fb_solve_passive_newton(const FiveBarParams *p, double th11, double th21,
                                 double guess12, double guess22, double *th12_out,
                                 double *th22_out, int *iterations, char *why) {
    const double tol = 1e-15;
    const int max_iter = 50;
    double th12 = guess12, th22 = guess22, rx, ry;
    double scale = p->l11 + p->l12 + p->l21 + p->l22;
    for (int it = 1; it <= max_iter; it++) {
        double q[4] = {th11, th21, th12, th22};
        closure_residual(p, q, &rx, &ry);
        double s12 = sin(th12), c12 = cos(th12), s22 = sin(th22), c22 = cos(th22);
        double det = p->l12 * p->l22 * sin(th12 - th22);
        if (fabs(det) < 1e-14 * p->l12 * p->l22) break;
        double d12 = (-p->l22 * c22 * rx - p->l22 * s22 * ry) / det;
        double d22 = (-p->l12 * c12 * rx - p->l12 * s12 * ry) / det;
        double norm = hypot(d12, d22); /* cap the step: Newton may jump between branches */
        if (norm > 0.5) {
            d12 = 0.5 * d12 / norm;
            d22 = 0.5 * d22 / norm;
        }
        th12 -= d12;
        th22 -= d22;
        if (hypot(rx, ry) <= tol * scale && norm < 1e-12) {
            *th12_out = th12;
            *th22_out = th22;
            *iterations = it;
            return FB_OK;
        }
    }
    double q[4] = {th11, th21, th12, th22};
    closure_residual(p, q, &rx, &ry);
    if (hypot(rx, ry) <= 1e-13 * scale) {
        *th12_out = th12;
        *th22_out = th22;
        *iterations = max_iter;
        return FB_OK;
    }
    format_message(why, MESSAGE_CAPACITY, MSG_NEWTON_FAILED, guess12, guess22, th11, th21,
                   hypot(rx, ry));
    return FB_UNREACHABLE;
}

void fb_velocity_residual(const FiveBarParams *p, const double q[4], const double w[4],
                          double v[2]) {
    v[0] = (-p->l11 * sin(q[0]) * w[0] + p->l21 * sin(q[1]) * w[1]
            - p->l12 * sin(q[2]) * w[2] + p->l22 * sin(q[3]) * w[3]);
    v[1] = (p->l11 * cos(q[0]) * w[0] - p->l21 * cos(q[1]) * w[1]
            + p->l12 * cos(q[2]) * w[2] - p->l22 * cos(q[3]) * w[3]);
}

double fb_wrap_near(double angle, double reference) {
    return reference + remainder(angle - reference, TWO_PI);
}

/* ------------------------------------------------------------------ dynamics.py */
FbStatus fb_reduced_terms_trig(const FiveBarParams *p, const ChainInertia *k, double s11,
                               double c11, double s21, double c21, double s12, double c12,
                               double s22, double c22, double w11, double w21,
                               double t[FB_N_TERMS], char *why) {
    double l11 = p->l11, l12 = p->l12, l21 = p->l21, l22 = p->l22;
    double det = l12 * l22 * (s12 * c22 - c12 * s22); /* det Phi_p = l12 l22 sin(th12 - th22) */
    if (det == 0.0) {
        format_message(why, MESSAGE_CAPACITY, "reduced model undefined: distal links are "
                                              "aligned");
        return FB_SINGULAR;
    }
    /* -Phi_p^{-1} = [[l22 c22, l22 s22], [l12 c12, l12 s12]] / det; G = -Phi_p^{-1} Phi_a */
    double i11 = l22 * c22 / det, i12 = l22 * s22 / det;
    double i21 = l12 * c12 / det, i22 = l12 * s12 / det;
    double g11 = i11 * (-l11 * s11) + i12 * (l11 * c11);
    double g12 = i11 * (l21 * s21) + i12 * (-l21 * c21);
    double g21 = i21 * (-l11 * s11) + i22 * (l11 * c11);
    double g22 = i21 * (l21 * s21) + i22 * (-l21 * c21);
    double w12 = g11 * w11 + g12 * w21;
    double w22 = g21 * w11 + g22 * w21;
    /* gamma = (d/dt Phi_q) q';  c = -Phi_p^{-1} gamma */
    double sq11 = w11 * w11, sq21 = w21 * w21, sq12 = w12 * w12, sq22 = w22 * w22;
    double gx = -(l11 * c11 * sq11 - l21 * c21 * sq21 + l12 * c12 * sq12 - l22 * c22 * sq22);
    double gy = -(l11 * s11 * sq11 - l21 * s21 * sq21 + l12 * s12 * sq12 - l22 * s22 * sq22);
    double cp1 = i11 * gx + i12 * gy;
    double cp2 = i21 * gx + i22 * gy;
    double a1 = k->alpha1, b1 = k->beta1, d1 = k->delta1;
    double a2 = k->alpha2, b2 = k->beta2, d2 = k->delta2;
    double bc1 = b1 * (c11 * c12 + s11 * s12); /* b1 cos(th11 - th12) */
    double bc2 = b2 * (c21 * c22 + s21 * s22);
    double bs1 = b1 * (s11 * c12 - c11 * s12); /* b1 sin(th11 - th12) */
    double bs2 = b2 * (s21 * c22 - c21 * s22);
    /* M~ = diag(a) + Db G + G^T Db + G^T diag(d) G (paper eq. 8) */
    double mt11 = a1 + 2.0 * bc1 * g11 + d1 * g11 * g11 + d2 * g21 * g21;
    double mt12 = bc1 * g12 + bc2 * g21 + d1 * g11 * g12 + d2 * g21 * g22;
    double mt22 = a2 + 2.0 * bc2 * g22 + d1 * g12 * g12 + d2 * g22 * g22;
    /* r = M [0; c] + V + F q' in active (ra) and passive (rp) rows; V~ = ra + G^T rp;
     * friction on each joint's own rate: the passive hinges' on w12 - w11, w22 - w21 */
    double f12 = p->friction12 * (w12 - w11);
    double f22 = p->friction22 * (w22 - w21);
    double ra1 = bc1 * cp1 + bs1 * sq12 + (p->friction11 * w11 - f12);
    double ra2 = bc2 * cp2 + bs2 * sq22 + (p->friction21 * w21 - f22);
    double rp1 = d1 * cp1 - bs1 * sq11 + f12;
    double rp2 = d2 * cp2 - bs2 * sq21 + f22;
    t[0] = mt11; t[1] = mt12; t[2] = mt22;
    t[3] = ra1 + g11 * rp1 + g21 * rp2;
    t[4] = ra2 + g12 * rp1 + g22 * rp2;
    t[5] = g11; t[6] = g12; t[7] = g21; t[8] = g22;
    t[9] = cp1; t[10] = cp2; t[11] = w12; t[12] = w22;
    return FB_OK;
}

FbStatus fb_reduced_terms(const FiveBarParams *p, const ChainInertia *k, const double q[4],
                          double w11, double w21, double terms[FB_N_TERMS], char *why) {
    return fb_reduced_terms_trig(p, k, sin(q[0]), cos(q[0]), sin(q[1]), cos(q[1]), sin(q[2]),
                                 cos(q[2]), sin(q[3]), cos(q[3]), w11, w21, terms, why);
}

void fb_reduced_accelerations(const double t[FB_N_TERMS], double tau1, double tau2,
                              double *a11, double *a21) {
    double r1 = tau1 - t[3], r2 = tau2 - t[4];
    double det = t[0] * t[2] - t[1] * t[1];
    *a11 = (t[2] * r1 - t[1] * r2) / det;
    *a21 = (t[0] * r2 - t[1] * r1) / det;
}

FbStatus fb_constraint_force(const FiveBarParams *p, const ChainInertia *k, const double q[4],
                             const double w[4], const double t[FB_N_TERMS], double a11,
                             double a21, double lambda[2], char *why) {
    double b1 = k->beta1, d1 = k->delta1, b2 = k->beta2, d2 = k->delta2;
    double a12 = t[5] * a11 + t[6] * a21 + t[9];
    double a22 = t[7] * a11 + t[8] * a21 + t[10];
    double r1 = b1 * cos(q[0] - q[2]) * a11 + d1 * a12 - b1 * sin(q[0] - q[2]) * py_square(w[0]);
    double r2 = b2 * cos(q[1] - q[3]) * a21 + d2 * a22 - b2 * sin(q[1] - q[3]) * py_square(w[1]);
    r1 += p->friction12 * (w[2] - w[0]); /* the passive hinges' friction on their own rates */
    r2 += p->friction22 * (w[3] - w[1]);
    /* Phi_p^T = [[-l12 s12, l12 c12], [l22 s22, -l22 c22]] */
    double m11 = -p->l12 * sin(q[2]), m12 = p->l12 * cos(q[2]);
    double m21 = p->l22 * sin(q[3]), m22 = -p->l22 * cos(q[3]);
    double det = m11 * m22 - m12 * m21;
    if (det == 0.0) {
        format_message(why, MESSAGE_CAPACITY, "constraint force undetermined: distal links are "
                                              "aligned");
        return FB_SINGULAR;
    }
    lambda[0] = (m22 * r1 - m12 * r2) / det;
    lambda[1] = (m11 * r2 - m21 * r1) / det;
    return FB_OK;
}

double fb_kinetic_energy(const ChainInertia *k, const double q[4], const double w[4]) {
    return (0.5 * k->alpha1 * w[0] * w[0] + k->beta1 * cos(q[0] - q[2]) * w[0] * w[2]
            + 0.5 * k->delta1 * w[2] * w[2]
            + 0.5 * k->alpha2 * w[1] * w[1] + k->beta2 * cos(q[1] - q[3]) * w[1] * w[3]
            + 0.5 * k->delta2 * w[3] * w[3]);
}
