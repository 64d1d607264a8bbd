/* The five-bar's computed-torque law on the generated reduced model (see five_bar_control.h).
 */
#include "five_bar_control.h"

#include <math.h>
#include <string.h>

#include "five_bar_torque_model.h"
#include "messages.h"

FbStatus fb_torque_terms_sc(const FiveBarParams *p, const double sc[8], double w11,
                            double w21, double m[3], double h[2], char *why) {
#define FB_VALUE(name, unit) p->name,
    const double values[FB_N_PARAMETERS] = {FB_PARAMETERS(FB_VALUE)};
#undef FB_VALUE
    static const double built[FB_N_PARAMETERS] = FBG_BUILT_VALUES;
    const double rates[2] = {w11, w21};
    double mass[4], work[FBG_SZ_W];
    long long int iwork[FBG_SZ_IW];
    const double *arg[FBG_SZ_ARG] = {rates, values, sc};
    double *res[FBG_SZ_RES] = {mass, h};
    /* bit for bit (memcmp): -0.0 is not 0.0 to the folded constants' signs */
    if (memcmp(values, built, sizeof values) == 0)
        fbg_torque_terms_built(arg, res, iwork, work, 0);
    else
        fbg_torque_terms(arg, res, iwork, work, 0);
    m[0] = mass[0]; /* column-major: (0, 0), (1, 0), (0, 1), (1, 1) */
    m[1] = mass[2];
    m[2] = mass[3];
    /* Phi_p^-1 is inside: aligned distal links give no finite terms */
    if (!(isfinite(m[0]) && isfinite(m[1]) && isfinite(m[2]) && isfinite(h[0])
          && isfinite(h[1]))) {
        format_message(why, MESSAGE_CAPACITY, "reduced model undefined: distal links are "
                                              "aligned");
        return FB_SINGULAR;
    }
    return FB_OK;
}

FbStatus fb_torque_terms(const FiveBarParams *p, const double q[4], double w11, double w21,
                         double m[3], double h[2], char *why) {
    const double sc[8] = {cos(q[0]), sin(q[0]), cos(q[2]), sin(q[2]),
                          cos(q[1]), sin(q[1]), cos(q[3]), sin(q[3])};
    return fb_torque_terms_sc(p, sc, w11, w21, m, h, why);
}

FbStatus fb_computed_torque(const FiveBarParams *p, const double kp[4], const double kv[4],
                            const double q[2], const double w[2], const double qd[2],
                            const double qd_dot[2], const double qd_ddot[2], int up,
                            double tau_max, double singularity_threshold,
                            double out[FB_N_CONTROL], char *why) {
    static const char *const names[4] = {"theta11", "theta21", "omega11", "omega21"};
    const double measured[4] = {q[0], q[1], w[0], w[1]};
    for (int i = 0; i < 4; i++) {
        if (!isfinite(measured[i])) {
            format_message(why, MESSAGE_CAPACITY, MSG_MEASUREMENT_NOT_FINITE, names[i],
                           measured[i]);
            return FB_MODEL_ERROR;
        }
    }
    /* fb_passive_angles, keeping the sines and cosines for the dynamics: those of the
     * measured angles and the distal links' directions (c12, s12, c22, s22) */
    double s11 = sin(q[0]), c11 = cos(q[0]), s21 = sin(q[1]), c21 = cos(q[1]), dir[4];
    double m[3], h[2];
    FbStatus status = fb_passive_directions(p, s11, c11, s21, c21, up, dir, why);
    if (status != FB_OK) return status;
    double th12 = atan2(dir[1], dir[0]), th22 = atan2(dir[3], dir[2]);
    double measure = fabs(sin(th12 - th22));
    if (measure < singularity_threshold) {
        format_message(why, MESSAGE_CAPACITY, MSG_MEASURED_SINGULAR, q[0], q[1], measure);
        return FB_SINGULAR;
    }
    const double sc[8] = {c11, s11, dir[0], dir[1], c21, s21, dir[2], dir[3]};
    status = fb_torque_terms_sc(p, sc, w[0], w[1], m, h, why);
    if (status != FB_OK) return status;
    /* the shortest angular difference: a reference crossing pi is no 2 pi jump */
    double e1 = remainder(qd[0] - q[0], TWO_PI);
    double e2 = remainder(qd[1] - q[1], TWO_PI);
    double ed1 = qd_dot[0] - w[0], ed2 = qd_dot[1] - w[1];
    double u1 = -(kp[0] * e1 + kp[1] * e2) - (kv[0] * ed1 + kv[1] * ed2);
    double u2 = -(kp[2] * e1 + kp[3] * e2) - (kv[2] * ed1 + kv[3] * ed2);
    double a1 = qd_ddot[0] - u1, a2 = qd_ddot[1] - u2;
    double tau1 = m[0] * a1 + m[1] * a2 + h[0];
    double tau2 = m[1] * a1 + m[2] * a2 + h[1];
    if (tau_max > 0.0) {
        tau1 = py_max(-tau_max, py_min(tau_max, tau1));
        tau2 = py_max(-tau_max, py_min(tau_max, tau2));
    }
    out[0] = tau1; out[1] = tau2; out[2] = e1; out[3] = e2; out[4] = ed1; out[5] = ed2;
    out[6] = u1; out[7] = u2; out[8] = th12; out[9] = th22;
    return FB_OK;
}
