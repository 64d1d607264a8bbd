/* The retired hand-written plant's reduced dynamics (fmu_src/model/dynamics.py's mirror,
 * five_bar_dynamics.c) and the kinematics only it uses: the oracle of tests/test_native_plant_file.py and the benchmarks'
 * baseline, no longer in any FMU (the plant is the generic plant of fivebar.xml). */
#ifndef FIVEBAR_FIVE_BAR_DYNAMICS_H
#define FIVEBAR_FIVE_BAR_DYNAMICS_H

#include "five_bar.h"

/* kinematics.py's, used by the retired plant alone: Newton on the closure from guesses
 * (th12, th22, iterations), the velocity residual Phi_q q', an angle wrapped near another */
FbStatus fb_solve_passive_newton(const FiveBarParams *p, double th11, double th21,
                                 double guess12, double guess22, double *th12, double *th22,
                                 int *iterations, char *why);
void fb_velocity_residual(const FiveBarParams *p, const double q[4], const double w[4],
                          double v[2]);
double fb_wrap_near(double angle, double reference);

/* parameters.py's chain_inertia_constants, T_i = 1/2 alpha_i w_i1^2 + beta_i cos(th_i1 - th_i2)
 * w_i1 w_i2 + 1/2 delta_i w_i2^2 (docs/method.md section 1): the hand-written dynamics' own
 * constants, derived here from the parameters, not by the product's fb_make_parameters */
typedef struct {
    double alpha1, beta1, delta1, alpha2, beta2, delta2;
} ChainInertia;
void fb_chain_inertia(const FiveBarParams *p, ChainInertia *k);

/* dynamics.py:
 * reduced_terms_trig as (M~11, M~12, M~22, V~1, V~2, G11, G12, G21, G22, c1, c2, w12, w22),
 * the constraint force and the kinetic energy */
#define FB_N_TERMS 13
FbStatus fb_reduced_terms_trig(const FiveBarParams *p, const ChainInertia *k, double s11,
                               double c11, double s21, double c21, double s12, double c12,
                               double s22, double c22, double w11, double w21,
                               double terms[FB_N_TERMS], char *why);
FbStatus fb_reduced_terms(const FiveBarParams *p, const ChainInertia *k, const double q[4],
                          double w11, double w21, double terms[FB_N_TERMS], char *why);
void fb_reduced_accelerations(const double terms[FB_N_TERMS], double tau1, double tau2,
                              double *a11, double *a21);
FbStatus fb_constraint_force(const FiveBarParams *p, const ChainInertia *k, const double q[4],
                             const double w[4], const double terms[FB_N_TERMS], double a11,
                             double a21, double lambda[2], char *why);
double fb_kinetic_energy(const ChainInertia *k, const double q[4], const double w[4]);

#endif
