/* The five-bar's computed-torque law (fmu_src/model/control.py) on dynamics generated from
 * fmu_src/robots/fivebar.xml (five_bar_torque_model.c, fmu_src/native/five_bar_torque.py):
 * the reduced model's M~ and h = V~ + G~ + F~ q_a' are not written by hand here. The passive
 * angles come from five_bar.c's closed form (held to the file's closure Newton by
 * tests/test_native_model.py). */
#ifndef FIVEBAR_FIVE_BAR_CONTROL_H
#define FIVEBAR_FIVE_BAR_CONTROL_H

#include "five_bar.h"

/* M~ (m11, m12, m22) and h (h1, h2) at the absolute angles' cosines and sines
 * sc = (c11, s11, c12, s12, c21, s21, c22, s22) and the actuated rates (w11, w21), from the
 * generated model: the version with p's values folded in while they are bit for bit the
 * built ones (FiveBarParameters' defaults), the run-time-p one else. */
FbStatus fb_torque_terms_sc(const FiveBarParams *p, const double sc[8], double w11,
                            double w21, double m[3], double h[2], char *why);
/* the same at the absolute angles q = (th11, th21, th12, th22) */
FbStatus fb_torque_terms(const FiveBarParams *p, const double q[4], double w11, double w21,
                         double m[3], double h[2], char *why);

/* control.py: computed torque; out = (tau1, tau2, e1, e2, ed1, ed2, u1, u2, th12, th22) */
#define FB_N_CONTROL 10
FbStatus fb_computed_torque(const FiveBarParams *p, const double kp[4], const double kv[4],
                            const double q[2], const double w[2], const double qd[2],
                            const double qd_dot[2], const double qd_ddot[2], int up,
                            double tau_max, double singularity_threshold,
                            double out[FB_N_CONTROL], char *why);

#endif
