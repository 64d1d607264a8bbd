/* <Model>Plant: any planar parallel robot's DAE, coordinate-partitioned and integrated by
 * Kutta-Merson 4(3) (see robot_plant.h).
 *
 * A mirror of fmu_src/robot/simulation.py (PlanarDAE) and reduction.py (newton_closure, the
 * measures), step for step: the same damped Newton from the same guesses (the passive
 * coordinates carried by the stage formula along the stages' rates) with the same rule, the
 * same internal steps and step control, the same assembly check (sign of det Phi_p), the
 * same singularity checks and messages. The model's terms are the CasADi-generated
 * functions of fmu_src/robot/codegen.py (robot_model.c), which take the parameters at run
 * time (or have the built values folded in, while the parameters are those) and the sines
 * and cosines of the frames' angles (cached here, see trig); the linear algebra here is
 * smalllinalg.solve's elimination and, for the measures, Rayleigh quotient iteration from
 * the last communication point's singular vector, the Gram matrix's eigenvalues with det
 * where it cannot certify its result, a one-sided Jacobi SVD for tall matrices: not numpy's
 * SVD, equal to it to round-off.
 *
 * Compiled with -DROBOT_PLANT_DAE_ONLY it is the DAE alone (no FMI callbacks), for a C host;
 * with RB_CONTRACT (robot_config.h) likewise, for contract_plant.c's callbacks.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#define ROBOT_CONFIG_TABLES
#include "robot_plant.h"
#if defined(ROBOT_PLANT_DAE_ONLY) || RB_CONTRACT
#define RB_NO_CALLBACKS_ 1
#else
#include "fmi2_glue.h"
#include "messages.h"
#include "step_check.h"
#endif

/* the constants of fmu_src/robot/simulation.py and reduction.py */
#define MAX_INTERNAL_STEPS 100000
#define TIME_RESOLUTION 1e-12
#define NEWTON_TOLERANCE 1e-14 /* closure residual, relative to the model's length scale */
#define NEWTON_MAX_ITERATIONS 50
#define RB_NK (RB_NQ + RB_NC) /* the largest matrix side (the serial measure's rows) */

/* the generated model (robot_model.c; column-major dense outputs) */
typedef long long int casadi_int_t;
int rb_angles(const double **arg, double **res, casadi_int_t *iw, double *w, int mem);
int rb_closure(const double **arg, double **res, casadi_int_t *iw, double *w, int mem);
int rb_reduced(const double **arg, double **res, casadi_int_t *iw, double *w, int mem);
int rb_outputs_terms(const double **arg, double **res, casadi_int_t *iw, double *w, int mem);
/* the same three with the built parameter values folded in (codegen.specialised) */
int rb_closure_built(const double **arg, double **res, casadi_int_t *iw, double *w, int mem);
int rb_reduced_built(const double **arg, double **res, casadi_int_t *iw, double *w, int mem);
int rb_outputs_terms_built(const double **arg, double **res, casadi_int_t *iw, double *w,
                           int mem);

static inline double py_min_(double a, double b) { return b < a ? b : a; }
static inline double py_max_(double a, double b) { return b > a ? b : a; }

/* ------------------------------------------------------------------ linear algebra */
/* smalllinalg.solve: A X = B (A n x n, B n x k, both row-major) by Gaussian elimination with
 * partial pivoting, its pivots and det operation for operation (the back substitution by
 * reciprocals); returns det A (0.0: singular, X untouched) */
static inline __attribute__((always_inline)) double solve(int n, const double *a,
                                                           const double *b, int k, double *x) {
    double m[RB_NK * (RB_NK + RB_NK)], inverse[RB_NK];
    int width = n + k;
    for (int r = 0; r < n; r++) {
        for (int j = 0; j < n; j++) m[r * width + j] = a[r * n + j];
        for (int j = 0; j < k; j++) m[r * width + n + j] = b[r * k + j];
    }
    double det = 1.0;
    for (int c = 0; c < n; c++) {
        int p = c;
        double best = fabs(m[c * width + c]);
        for (int r = c + 1; r < n; r++) {
            double v = fabs(m[r * width + c]);
            if (v > best) { p = r; best = v; }
        }
        double pivot = m[p * width + c];
        if (pivot == 0.0) return 0.0;
        if (p != c) {
            for (int j = 0; j < width; j++) {
                double t = m[c * width + j];
                m[c * width + j] = m[p * width + j];
                m[p * width + j] = t;
            }
            det = -det;
        }
        det *= pivot;
        double inv = 1.0 / pivot;
        inverse[c] = inv;
        for (int r = c + 1; r < n; r++) {
            double f = m[r * width + c] * inv;
            if (f != 0.0)
                for (int j = c; j < width; j++) m[r * width + j] -= f * m[c * width + j];
        }
    }
    /* the back substitution by the pivots' reciprocals from the elimination, not divisions
     * (smalllinalg divides: a difference of an ulp; the divisions were a tenth of the step) */
    for (int r = n - 1; r >= 0; r--) {
        for (int j = 0; j < k; j++) {
            double s = m[r * width + n + j];
            for (int i = r + 1; i < n; i++) s -= m[r * width + i] * x[i * k + j];
            x[r * k + j] = s * inverse[r];
        }
    }
    return det;
}

/* sum of x[r] y[r], r < n, with two partial sums: a dot product's additions are a chain of
 * dependent latencies, two chains halve it (the order differs from a plain loop only in
 * round-off, which the one-sided Jacobi's accuracy does not depend on) */
static inline double dot_(const double *x, const double *y, int n) {
    double s0 = 0.0, s1 = 0.0;
    int r = 0;
    for (; r + 1 < n; r += 2) {
        s0 += x[r] * y[r];
        s1 += x[r + 1] * y[r + 1];
    }
    if (r < n) s0 += x[r] * y[r];
    return s0 + s1;
}

/* sigma_min of a (rows x cols, row-major) with unit columns: one-sided Jacobi on the taller
 * orientation (columns rotated until orthogonal; the singular values are their norms).
 * Always inlined: its callers pass the robot's sizes as constants, so that the compiler can
 * unroll the short loops over a column. */
static inline __attribute__((always_inline)) double sigma_min_(const double *a, int rows,
                                                                int cols) {
    if (rows == 0 || cols == 0) return 1.0;
    enum { CAP = RB_NK + 3 };
    double b[CAP * CAP], inv[CAP];
    for (int j = 0; j < cols; j++) {
        double s = 0.0;
        for (int i = 0; i < rows; i++) s += a[i * cols + j] * a[i * cols + j];
        if (s == 0.0) return 0.0;
        inv[j] = 1.0 / sqrt(s);
    }
    int tall = rows >= cols, p = tall ? rows : cols, k = tall ? cols : rows;
    for (int i = 0; i < rows; i++) /* b: p x k, column c at b[c * p ...] */
        for (int j = 0; j < cols; j++) {
            double v = a[i * cols + j] * inv[j];
            if (tall) b[j * p + i] = v; else b[i * p + j] = v;
        }
    /* the columns' squared norms are carried through the rotations (a rotation that zeroes
     * gamma moves t gamma from one to the other), so each pair costs one dot product */
    double sq[CAP];
    for (int j = 0; j < k; j++) sq[j] = dot_(b + j * p, b + j * p, p);
    for (int sweep = 0; sweep < 60; sweep++) {
        int rotated = 0;
        for (int i = 0; i < k - 1; i++) {
            for (int j = i + 1; j < k; j++) {
                double *u = b + i * p, *v = b + j * p, alpha = sq[i], beta = sq[j];
                double gamma = dot_(u, v, p);
                if (gamma * gamma <= 1e-30 * (alpha * beta)) continue; /* orthogonal */
                rotated = 1;
                double zeta = (beta - alpha) / (2.0 * gamma);
                double t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                double c = 1.0 / sqrt(1.0 + t * t), s = c * t;
                for (int r = 0; r < p; r++) {
                    double x = u[r], y = v[r];
                    u[r] = c * x - s * y;
                    v[r] = s * x + c * y;
                }
                sq[i] = alpha - t * gamma;
                sq[j] = beta + t * gamma;
            }
        }
        if (!rotated) break;
    }
    double smallest = INFINITY;
    for (int j = 0; j < k; j++) smallest = py_min_(smallest, dot_(b + j * p, b + j * p, p));
    return sqrt(smallest);
}

/* The eigenvalues of the symmetric n x n matrix g (row-major, overwritten) into lam:
 * Householder reduction to tridiagonal form, then the implicit QL iteration (eigenvalues
 * only; EISPACK's tred1/tql1). Each eigenvalue has an absolute error of a few n eps ||g||.
 * Returns 0 if the QL iteration did not converge (not seen; the caller falls back). */
static int symmetric_eigenvalues_(int n, double *g, double *lam) {
    double e[RB_NK + 3];
    for (int i = n - 1; i > 0; i--) {
        int l = i - 1;
        double h = 0.0;
        if (l > 0) {
            double scale = 0.0;
            for (int k = 0; k <= l; k++) scale += fabs(g[i * n + k]);
            if (scale == 0.0) {
                e[i] = g[i * n + l];
            } else {
                double to_unit = 1.0 / scale;
                for (int k = 0; k <= l; k++) {
                    g[i * n + k] *= to_unit;
                    h += g[i * n + k] * g[i * n + k];
                }
                double f = g[i * n + l], gg = f >= 0.0 ? -sqrt(h) : sqrt(h);
                e[i] = scale * gg;
                h -= f * gg;
                g[i * n + l] = f - gg;
                f = 0.0;
                double inv_h = 1.0 / h;
                for (int j = 0; j <= l; j++) {
                    double acc = 0.0;
                    for (int k = 0; k <= j; k++) acc += g[j * n + k] * g[i * n + k];
                    for (int k = j + 1; k <= l; k++) acc += g[k * n + j] * g[i * n + k];
                    e[j] = acc * inv_h;
                    f += e[j] * g[i * n + j];
                }
                double hh = f / (h + h);
                for (int j = 0; j <= l; j++) {
                    double fj = g[i * n + j], gj = e[j] - hh * fj;
                    e[j] = gj;
                    for (int k = 0; k <= j; k++) g[j * n + k] -= fj * e[k] + gj * g[i * n + k];
                }
            }
        } else {
            e[i] = g[i * n + l];
        }
        (void)h;
    }
    for (int i = 0; i < n; i++) lam[i] = g[i * n + i];
    for (int i = 1; i < n; i++) e[i - 1] = e[i];
    e[n - 1] = 0.0;
    for (int l = 0; l < n; l++) {
        int iterations = 0, m;
        do {
            for (m = l; m < n - 1; m++) {
                double dd = fabs(lam[m]) + fabs(lam[m + 1]);
                if (fabs(e[m]) <= 0x1p-52 * dd) break; /* below round-off of the diagonal */
            }
            if (m != l) {
                if (iterations++ == 60) return 0;
                double gg = (lam[l + 1] - lam[l]) / (2.0 * e[l]);
                double r = sqrt(gg * gg + 1.0);
                gg = lam[m] - lam[l] + e[l] / (gg + (gg >= 0.0 ? r : -r));
                double s = 1.0, c = 1.0, p = 0.0;
                int i;
                for (i = m - 1; i >= l; i--) {
                    double f = s * e[i], b = c * e[i];
                    r = sqrt(f * f + gg * gg);
                    e[i + 1] = r;
                    if (r == 0.0) {
                        lam[i + 1] -= p;
                        e[m] = 0.0;
                        break;
                    }
                    double inv = 1.0 / r;
                    s = f * inv;
                    c = gg * inv;
                    gg = lam[i + 1] - p;
                    r = (lam[i] - gg) * s + 2.0 * c * b;
                    p = s * r;
                    lam[i + 1] = gg + p;
                    gg = c * r - b;
                }
                if (r == 0.0 && i >= l) continue;
                lam[l] -= p;
                e[l] = gg;
                e[m] = 0.0;
            }
        } while (m != l);
    }
    return 1;
}

/* AD = A diag(inv) (the columns scaled to unit norm) and its Gram matrix G = (AD)^T AD, whose
 * diagonal is 1 by that scaling: the matrix both square measures below work on */
static inline __attribute__((always_inline)) void scaled_gram_(const double *a, int n,
                                                               const double *inv, double *ad,
                                                               double *g) {
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) ad[i * n + j] = a[i * n + j] * inv[j];
    for (int i = 0; i < n; i++) {
        g[i * n + i] = 1.0;
        for (int j = 0; j < i; j++) {
            double s = 0.0;
            for (int r = 0; r < n; r++) s += ad[r * n + i] * ad[r * n + j];
            g[i * n + j] = g[j * n + i] = s;
        }
    }
}

/* sigma_min of a square n x n a (row-major) with unit columns, from the Gram matrix
 * G = (A D)^T (A D) (unit diagonal): its eigenvalues lam_1 <= ... <= lam_n are the squared
 * singular values, each to an absolute error of a few n eps. sqrt(lam_1) alone would lose
 * half the digits near zero, so sigma_min comes from |det(A D)| = prod sigma_i instead:
 * sigma_min = |det(A D)| / sqrt(lam_2 ... lam_n), with det(A D) from the elimination
 * (backward stable: an absolute error of a few n eps, as an SVD's). The quotient's relative
 * error is then below n eps / lam_2 besides, so it is used only where the second smallest
 * singular value is clear of zero (lam_2 >= 1e-4, i.e. a relative error below ~1e-10);
 * otherwise (two singular values near zero, or no convergence) it returns -1 and the
 * caller runs the one-sided Jacobi (which needed about 5.5 sweeps on the 3-RRR's 9 x 9; this
 * took its step from 9.3 to 8.0 us). */
static double gram_sigma_min_(const double *a, int n, const double *inv) {
    double ad[RB_NK * RB_NK], g[RB_NK * RB_NK], lam[RB_NK];
    scaled_gram_(a, n, inv, ad, g);
    if (!symmetric_eigenvalues_(n, g, lam)) return -1.0;
    int low = 0;
    for (int i = 1; i < n; i++)
        if (lam[i] < lam[low]) low = i;
    double rest = 1.0, second = INFINITY;
    for (int i = 0; i < n; i++)
        if (i != low) {
            rest *= lam[i];
            second = py_min_(second, lam[i]);
        }
    if (!(second >= 1e-4)) return -1.0;
    double det = solve(n, ad, NULL, 0, NULL);
    return fabs(det) / sqrt(rest);
}

/* inv[j] = 1 / |column j of a (rows x cols)|, the equilibration of both measures; 0 when a
 * column is zero (the measure is then 0) */
static inline __attribute__((always_inline)) int inverse_column_norms_(const double *a,
                                                                       int rows, int cols,
                                                                       double *inv) {
    for (int j = 0; j < cols; j++) {
        double s = 0.0;
        for (int i = 0; i < rows; i++) s += a[i * cols + j] * a[i * cols + j];
        if (s == 0.0) return 0;
        inv[j] = 1.0 / sqrt(s);
    }
    return 1;
}

/* the measure: sigma_min of a (rows x cols) with unit columns (equilibrated_smallest_
 * singular_value): the Gram route for a square a, the one-sided Jacobi otherwise */
static inline double measure_(const double *a, int rows, int cols) {
    if (rows == 0 || cols == 0) return 1.0;
    if (rows != cols) return sigma_min_(a, rows, cols);
    double inv[RB_NK];
    if (!inverse_column_norms_(a, rows, cols, inv)) return 0.0;
    if (cols == 1) return 1.0;
    if (cols == 2) { /* G = [[1, c], [c, 1]]: sigma_max = sqrt(1 + |c|), sigma_min = |det| / it */
        double u0 = a[0] * inv[0], u1 = a[2] * inv[0], v0 = a[1] * inv[1], v1 = a[3] * inv[1];
        return fabs(u0 * v1 - v0 * u1) / sqrt(1.0 + fabs(u0 * v0 + u1 * v1));
    }
    double sigma = gram_sigma_min_(a, cols, inv);
    return sigma >= 0.0 ? sigma : sigma_min_(a, rows, cols);
}

/* The symmetric n x n s (row-major; overwritten) factored as L D L^T (a Cholesky without its
 * square roots): 1 where every pivot is positive, i.e. s is positive definite to working
 * precision */
static inline __attribute__((always_inline)) int positive_definite_(int n, double *s) {
    double dg[RB_NK];
    for (int j = 0; j < n; j++) {
        double dj = s[j * n + j];
        for (int k = 0; k < j; k++) dj -= s[j * n + k] * s[j * n + k] * dg[k];
        if (!(dj > 0.0)) return 0;
        dg[j] = dj;
        double inv = 1.0 / dj;
        for (int i = j + 1; i < n; i++) {
            double v = s[i * n + j];
            for (int k = 0; k < j; k++) v -= s[i * n + k] * s[j * n + k] * dg[k];
            s[i * n + j] = v * inv;
        }
    }
    return 1;
}

/* sigma_min of the square n x n a (row-major, no zero column, inv its columns' reciprocal
 * norms) by Rayleigh quotient iteration on the Gram matrix G = (A D)^T (A D), from x: the
 * right singular vector of the last call at this place (the matrices move little from one
 * communication point to the next), or none (x = 0: two inverse iterations from ones).
 * Each iteration solves (G - mu I) y = x (the elimination of `solve`), mu = |A D x|^2 (from
 * A D itself, not G: sigma_min = |A D x| keeps its absolute accuracy of a few n eps near
 * zero, the error of x entering squared); converged when mu moves by less than 4 eps (two
 * iterations from the last vector: cubic convergence), or after the first where its residual
 * and a certified gap bound its error below eps / 2 (most steps). That mu is the smallest
 * eigenvalue is then certified: G - (mu - 1e-13) I + 2n x x^T (x's eigenvalue moved far up)
 * must be positive definite, i.e. no other eigenvalue lies below mu - 1e-13 -- the one-sided
 * error left (two eigenvalues within 1e-13 and the larger found) is below 5e-14 / sigma_min.
 * Returns -1 where it fails or cannot certify (the caller takes the Gram route); x holds the
 * new vector on success. A fraction of the Gram route's time (its QL iteration is a chain
 * of square roots and divisions): the five-bar's step 1.63 -> 1.40 us, the 3-RRR's 4.9 ->
 * 4.0 us with two iterations, 1.31 -> 1.16 and 3.8 -> 3.4 us with the early exit. */
static inline __attribute__((always_inline)) double rqi_sigma_min_(const double *a, int n,
                                                                   const double *inv,
                                                                   double *x, double hint) {
    double ad[RB_NK * RB_NK], g[RB_NK * RB_NK], m[RB_NK * RB_NK], y[RB_NK], r[RB_NK];
    scaled_gram_(a, n, inv, ad, g);
    double v[RB_NK], norm = 0.0;
    for (int i = 0; i < n; i++) norm += x[i] * x[i];
    double mu = 0.0;
    int have_mu = 0;
    if (hint >= 0.0) { /* cold, with sigma_min^2 known: shifted there from ones */
        for (int i = 0; i < n; i++) v[i] = 1.0 / sqrt((double)n);
        mu = hint;
        have_mu = 1;
    } else if (!(norm > 0.0 && isfinite(norm))) { /* cold: inverse iteration pulls to it */
        for (int i = 0; i < n; i++) v[i] = 1.0;
        for (int it = 0; it < 2; it++) {
            if (solve(n, g, v, 1, y) == 0.0) return -1.0;
            norm = 0.0;
            for (int i = 0; i < n; i++) norm += y[i] * y[i];
            if (!(norm > 0.0 && isfinite(norm))) return -1.0;
            double scale = 1.0 / sqrt(norm);
            for (int i = 0; i < n; i++) v[i] = y[i] * scale;
        }
    } else {
        double scale = 1.0 / sqrt(norm);
        for (int i = 0; i < n; i++) v[i] = x[i] * scale;
    }
    for (int i = 0; i < n && !have_mu; i++) {
        r[i] = dot_(ad + i * n, v, n);
        mu += r[i] * r[i];
    }
    int converged = 0;
    for (int it = 0; it < 6 && !converged; it++) {
        for (int i = 0; i < n * n; i++) m[i] = g[i];
        for (int i = 0; i < n; i++) m[i * n + i] -= mu;
        if (solve(n, m, v, 1, y) == 0.0) { /* mu an eigenvalue to the last bit: v stands */
            converged = 1;
            break;
        }
        norm = 0.0;
        for (int i = 0; i < n; i++) norm += y[i] * y[i];
        if (!(norm > 0.0 && isfinite(norm))) return -1.0;
        double scale = 1.0 / sqrt(norm), next = 0.0;
        for (int i = 0; i < n; i++) v[i] = y[i] * scale;
        for (int i = 0; i < n; i++) {
            r[i] = dot_(ad + i * n, v, n);
            next += r[i] * r[i];
        }
        converged = fabs(next - mu) <= 0x1p-50 * py_max_(next, 0x1p-50);
        mu = next;
        if (!converged && it == 0 && mu >= 1e-4) {
            /* after one iteration from the last vector: the residual res = G v - mu v bounds
             * the error of mu by |res|^2 / gap (Kato-Temple), and a certificate at mu + gap
             * with gap = mu / 4 proves every other eigenvalue at least that far above: both
             * holding, mu is the smallest eigenvalue to below eps / 2 relative, and the
             * second iteration is not needed */
            double res = 0.0, gap = 0.25 * mu;
            for (int i = 0; i < n; i++) {
                double e = dot_(g + i * n, v, n) - mu * v[i];
                res += e * e;
            }
            if (res <= 0x1p-53 * mu * gap) {
                double lift = 2.0 * n;
                for (int i = 0; i < n; i++)
                    for (int j = 0; j < n; j++)
                        m[i * n + j] = g[i * n + j] + lift * v[i] * v[j]
                                       - (i == j ? mu + gap : 0.0);
                if (positive_definite_(n, m)) {
                    memcpy(x, v, sizeof(double) * (size_t)n);
                    return sqrt(mu);
                }
            }
        }
    }
    if (!converged || !(mu >= 0.0)) return -1.0;
    if (mu < 1e-4) {
        /* near zero, G's own round-off leaves a part c ~ n eps / g of the next singular
         * vector in v (g = sigma_2^2 - sigma_min^2), which shows as g c^2 / (2 sigma_min) in
         * sigma_min = |A D v|: up to ~1e-14 for sigma_min ~ 1e-9 (below 1e-15 for
         * sigma_min >= 1e-2 unless g < 1e-13, where the two are equal to 1e-13 anyway). One
         * inverse iteration on A D itself, v = (A D)^-1 (A D)^-T v, whose error is eps / the
         * gap of the singular values, removes it. */
        double adt[RB_NK * RB_NK], z[RB_NK];
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) adt[i * n + j] = ad[j * n + i];
        if (solve(n, adt, v, 1, z) == 0.0 || solve(n, ad, z, 1, y) == 0.0) return -1.0;
        norm = 0.0;
        for (int i = 0; i < n; i++) norm += y[i] * y[i];
        if (!(norm > 0.0 && isfinite(norm))) return -1.0;
        double scale = 1.0 / sqrt(norm);
        mu = 0.0;
        for (int i = 0; i < n; i++) v[i] = y[i] * scale;
        for (int i = 0; i < n; i++) {
            r[i] = dot_(ad + i * n, v, n);
            mu += r[i] * r[i];
        }
    }
    double shift = mu - 1e-13, lift = 2.0 * n;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            m[i * n + j] = g[i * n + j] + lift * v[i] * v[j] - (i == j ? shift : 0.0);
    if (!positive_definite_(n, m)) return -1.0;
    memcpy(x, v, sizeof(double) * (size_t)n);
    return sqrt(mu);
}

/* the measure with a warm vector x (the last right singular vector here, 0 for none; see
 * rqi_sigma_min_): measure_'s value, by Rayleigh quotient iteration for n >= 3 */
/* always inlined (as its helpers): its callers pass the robot's sizes as constants, so that
 * the compiler unrolls the short loops (the five-bar's step 6 % shorter) */
static inline __attribute__((always_inline)) double warm_measure_(const double *a, int n,
                                                                  double *x) {
    if (n < 3) return measure_(a, n, n); /* 1 x 1: 1; 2 x 2: closed form */
    double inv[RB_NK];
    if (!inverse_column_norms_(a, n, n, inv)) return 0.0;
    double sigma = rqi_sigma_min_(a, n, inv, x, -1.0);
    if (sigma >= 0.0) return sigma;
    /* the Gram route, and its sigma_min^2 as the shift that finds the vector for next time */
    sigma = measure_(a, n, n);
    double seed[RB_NK] = {0.0};
    if (rqi_sigma_min_(a, n, inv, seed, sigma * sigma) >= 0.0)
        memcpy(x, seed, sizeof(double) * (size_t)n);
    else
        for (int i = 0; i < n; i++) x[i] = 0.0;
    return sigma;
}

double rb_warm_sigma_min(const double *a, int n, double *x) { return warm_measure_(a, n, x); }

double rb_equilibrated_sigma_min(const double *a, int rows, int cols) {
    return measure_(a, rows, cols);
}

double rb_jacobi_sigma_min(const double *a, int rows, int cols) {
    return sigma_min_(a, rows, cols);
}

int rb_specialised(const RobotDae *d) { return d->built; }

/* ------------------------------------------------------------------ the model's terms */
/* (cos theta_k, sin theta_k) of the angle table at q (the generated functions' input sc):
 * only an angle that differs from the cached one is evaluated again. Newton moves the passive
 * coordinates only, so the actuated joints' angles hit, and the reduced terms and the
 * outputs come at Newton's converged q, where every angle hits. An angle that moved a little
 * has its pair turned instead of evaluated (to an ulp or two of libm's values: the plant
 * agrees with PlanarDAE as before, to round-off). A NaN angle never equals itself: it is
 * evaluated (NaN), as before. */
#define TRIG_TURNS 8
static const double *trig(RobotDae *d, const double q[RB_NQ]) {
    double theta[RB_NANG_ALLOC], w[RB_SZ_W];
    const double *arg[2] = {q, d->param};
    double *res[1] = {theta};
    casadi_int_t iw[RB_SZ_IW];
    rb_angles(arg, res, iw, w, 0);
    for (int k = 0; k < RB_NANG; k++) {
        if (theta[k] == d->theta[k]) continue;
        double delta = theta[k] - d->theta[k];
        if (d->turns[k] < TRIG_TURNS && fabs(delta) <= 1e-2) {
            /* a small change (Newton's updates, a stage's move): the cached pair turned by
             * delta, with sin delta and cos delta - 1 from their series (to delta^9, far
             * below round-off for |delta| <= 1e-2); each turn adds about an ulp, and after
             * TRIG_TURNS of them the pair is evaluated afresh */
            /* (products with the reciprocals: a division by a constant stays a division
             * without -ffast-math; their rounding is below round-off of the small terms) */
            double d2 = delta * delta;
            double sd = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0)
                                                             * (1.0 - d2 * (1.0 / 42.0))));
            double cm1 = -0.5 * d2 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)
                                                                  * (1.0 - d2 * (1.0 / 56.0))));
            double c = d->sc[2 * k], s = d->sc[2 * k + 1];
            d->sc[2 * k] = c + (c * cm1 - s * sd);
            d->sc[2 * k + 1] = s + (s * cm1 + c * sd);
            d->turns[k] += 1;
        } else {
            d->sc[2 * k] = cos(theta[k]);
            d->sc[2 * k + 1] = sin(theta[k]);
            d->turns[k] = 0;
        }
        d->theta[k] = theta[k];
    }
    return d->sc;
}

static void trig_forget(RobotDae *d) {
    for (int k = 0; k < RB_NANG_ALLOC; k++) d->theta[k] = NAN;
}

static void closure(RobotDae *d, const double q[RB_NQ], double phi[RB_NC_ALLOC],
                    double phi_p[RB_NC_ALLOC * RB_NC_ALLOC]) {
    const double *arg[3] = {q, d->param, trig(d, q)};
    double *res[2] = {phi, phi_p}, w[RB_SZ_W];
    casadi_int_t iw[RB_SZ_IW];
    (d->built ? rb_closure_built : rb_closure)(arg, res, iw, w, 0);
}

typedef RbTerms Terms; /* reduced_terms' tuple (robot_plant.h) */

static void append_list(char *text, size_t size, const double *v, int n) {
    size_t used = strlen(text);
    for (int i = 0; i < n && used + 1 < size; i++) {
        char r[40];
        format_repr(r, sizeof r, v[i]);
        used += (size_t)snprintf(text + used, size - used, "%s%s", i ? ", " : "", r);
        if (used >= size) used = size - 1;
    }
}

/* reduced_terms at a q on the closure; SingularConfiguration where Phi_p is singular */
static RbStatus reduced(RobotDae *d, const double q[RB_NQ], const double *qd_a,
                        Terms *t, char *why) {
    double cm[RB_NC_ALLOC * RB_NC_ALLOC], w[RB_SZ_W];
    const double *arg[4] = {q, qd_a, d->param, trig(d, q)};
    double *res[6] = {t->mt, t->vt, t->gt, t->ft, t->qd, cm};
    casadi_int_t iw[RB_SZ_IW];
    (d->built ? rb_reduced_built : rb_reduced)(arg, res, iw, w, 0);
    for (int i = 0; i < RB_NC; i++)
        for (int j = 0; j < RB_NC; j++) t->phi_p[i * RB_NC + j] = cm[j * RB_NC + i];
    t->det = RB_NC ? solve(RB_NC, t->phi_p, NULL, 0, NULL) : 1.0;
    if (t->det == 0.0 || !isfinite(t->det)) {
        char list[MESSAGE_CAPACITY] = "";
        append_list(list, sizeof list, q, RB_NQ);
        format_message(why, MESSAGE_CAPACITY, "robot {s}: Phi_p is singular at q = [{s}] (a "
                       "parallel singularity): the passive rates are not determined there",
                       RB_MODEL_NAME, list);
        return RB_SINGULAR;
    }
    return RB_OK;
}

/* newton_closure: full q with Phi(q_a, q_p) = 0 by damped Newton from the guess */
static RbStatus newton(RobotDae *d, const double *q_a, const double *guess,
                       double q[RB_NQ], int *iterations, char *why) {
    double phi[RB_NC_ALLOC], phi_p[RB_NC_ALLOC * RB_NC_ALLOC], step[RB_NC_ALLOC];
    for (int i = 0; i < RB_NA; i++) q[RB_ACTUATED[i]] = q_a[i];
    for (int i = 0; i < RB_NC; i++) q[RB_PASSIVE[i]] = guess[i];
    double limit = NEWTON_TOLERANCE * d->length_scale, best = INFINITY, t = 1.0;
    int have_step = 0;
    for (int it = 0; it <= NEWTON_MAX_ITERATIONS; it++) {
        closure(d, q, phi, phi_p);
        double r = 0.0;
        for (int i = 0; i < RB_NC; i++)
            r = isfinite(phi[i]) ? py_max_(r, fabs(phi[i])) : NAN;
        if (r <= limit) {
            if (iterations) *iterations = it;
            return RB_OK;
        }
        if (!isfinite(r) || (have_step && r >= best)) {
            if (!have_step || t < 1e-6) break;
            t *= 0.5; /* back off along the last direction */
            for (int i = 0; i < RB_NC; i++) q[RB_PASSIVE[i]] += t * step[i];
            continue;
        }
        best = r;
        t = 1.0;
        double a[RB_NC_ALLOC * RB_NC_ALLOC];
        for (int i = 0; i < RB_NC; i++)
            for (int j = 0; j < RB_NC; j++) a[i * RB_NC + j] = phi_p[j * RB_NC + i];
        if (solve(RB_NC, a, phi, 1, step) == 0.0) break;
        have_step = 1;
        for (int i = 0; i < RB_NC; i++) q[RB_PASSIVE[i]] -= step[i];
    }
    char guesses[MESSAGE_CAPACITY] = "", given[MESSAGE_CAPACITY] = "";
    for (int i = 0; i < RB_NC; i++) {
        size_t used = strlen(guesses);
        snprintf(guesses + used, sizeof guesses - used, "%s%s = %.6g", i ? ", " : "",
                 RB_JOINT_NAMES[RB_PASSIVE[i]], guess[i]);
    }
    for (int i = 0; i < RB_NA; i++) {
        size_t used = strlen(given);
        snprintf(given + used, sizeof given - used, "%s%s = %.6g", i ? ", " : "",
                 RB_JOINT_NAMES[RB_ACTUATED[i]], q_a[i]);
    }
    format_message(why, MESSAGE_CAPACITY, "robot {s}: no assembly found near the passive guess "
                   "({s}) for the actuated coordinates ({s}): closure residual {g3} m after "
                   "Newton; the actuated coordinates may be outside the workspace, or the guess "
                   "too far from a solution", RB_MODEL_NAME, guesses, given, best);
    d->start_residual = best;
    return RB_ASSEMBLY;
}

/* _evaluate: the reduced terms at the actuated state y through the closure, in the mode.
 * on_closure: guess is Newton's converged solution at y already, where Newton would stop at
 * once with q = (y, guess) after one closure evaluation: that evaluation is skipped */
static RbStatus evaluate(RobotDae *d, const double *y, const double *guess, int on_closure,
                         Terms *t, double q[RB_NQ], char *why) {
    RbStatus s = RB_OK;
    if (on_closure) {
        for (int i = 0; i < RB_NA; i++) q[RB_ACTUATED[i]] = y[i];
        for (int i = 0; i < RB_NC; i++) q[RB_PASSIVE[i]] = guess[i];
    } else {
        s = newton(d, y, guess, q, NULL, why);
    }
    if (s == RB_OK) s = reduced(d, q, y + RB_NA, t, why);
    if (s != RB_OK) return s;
    if (t->det * d->sign <= 0.0) {
        format_message(why, MESSAGE_CAPACITY, "robot {s}: the closure solve left the assembly "
                       "mode fixed at the start (det Phi_p changed sign): the motion crossed or "
                       "jumped past a parallel singularity", RB_MODEL_NAME);
        return RB_ASSEMBLY;
    }
    return RB_OK;
}

/* |det| of Phi_p with its columns scaled to unit norm (0 for a zero column; 1 without
 * closures): a parallel measure of any square Phi_p, between 0 (singular) and 1 (orthogonal
 * columns), below the smallest singular value times m^((m-1)/2) (Hadamard); for the
 * five-bar |sin| of the angle between the distal links */
static double parallel_det(const Terms *t) {
    const int m = RB_NC;
    if (m == 0) return 1.0;
    double norms = 1.0;
    for (int j = 0; j < m; j++) {
        double s = 0.0;
        for (int i = 0; i < m; i++) s += t->phi_p[i * m + j] * t->phi_p[i * m + j];
        norms *= sqrt(s);
    }
    return norms > 0.0 ? fabs(t->det) / norms : 0.0;
}

#ifndef RB_PARALLEL_REFUSAL /* the message of a refused parallel singularity */
#define RB_PARALLEL_REFUSAL(why, time, measure, threshold)                                   \
    format_message(why, MESSAGE_CAPACITY, "at t = {g6} s robot {s} reached a parallel "     \
                   "singularity (Phi_p singular): measure {g3} < singularity_threshold = "  \
                   "{g6}; the passive rates are not determined there. Reduce the inputs or " \
                   "change the trajectory so that it stays clear of it", time, RB_MODEL_NAME, \
                   measure, threshold)
#endif

/* _check: refuse a state whose parallel measure is below the threshold; |det| of the
 * column-equilibrated Phi_p bounds the measure from below, so the measure runs only when that
 * bound fails (RB_PARALLEL_DET: that |det| is the measure) */
static RbStatus check(const RobotDae *d, const Terms *t, double time, char *why) {
    const int m = RB_NC;
    if (m == 0) return RB_OK;
    double det_measure = parallel_det(t);
#if RB_PARALLEL_DET
    double measure = det_measure;
#else
    if (det_measure >= d->singularity_threshold * pow((double)m, 0.5 * (m - 1)))
        return RB_OK;
    double measure = measure_(t->phi_p, RB_NC, RB_NC);
#endif
    if (measure < d->singularity_threshold) {
        RB_PARALLEL_REFUSAL(why, time, measure, d->singularity_threshold);
        return RB_SINGULAR;
    }
    return RB_OK;
}

__attribute__((unused)) /* without RB_SERIAL_MEASURE */
static RbStatus check_serial(const RobotDae *d, double measure, double time, char *why) {
    if (measure < d->singularity_threshold) {
        format_message(why, MESSAGE_CAPACITY, "at t = {g6} s robot {s} reached a serial "
                       "singularity (a leg stretched or folded: the actuated Jacobian of the end "
                       "effector loses rank): measure {g3} < singularity_threshold = {g6}. Reduce "
                       "the inputs or change the trajectory so that it stays clear of it", time,
                       RB_MODEL_NAME, measure, d->singularity_threshold);
        return RB_SINGULAR;
    }
    return RB_OK;
}

/* _rhs: (q_a', q_a'') of the coordinate-partitioned ODE */
static RbStatus rhs(RobotDae *d, const double *y, const double *u, const double *guess,
                    double time, const Terms *known, Terms *keep, double *out,
                    double *rates, char *why) {
    Terms fresh;
    const Terms *t = known; /* the terms at (y, guess) when already evaluated and checked */
    double q[RB_NQ], mt[RB_NA * RB_NA], b[RB_NA], acc[RB_NA];
    if (!t) {
        RbStatus s = evaluate(d, y, guess, 0, &fresh, q, why);
        if (s == RB_OK) s = check(d, &fresh, time, why);
        if (s != RB_OK) return s;
        t = &fresh;
        if (keep) *keep = fresh;
    }
    for (int i = 0; i < RB_NA; i++) {
        b[i] = u[i] * RB_GEAR[i] - t->vt[i] - t->gt[i] - t->ft[i];
        for (int j = 0; j < RB_NA; j++) mt[i * RB_NA + j] = t->mt[j * RB_NA + i];
    }
    if (solve(RB_NA, mt, b, 1, acc) == 0.0) {
        format_message(why, MESSAGE_CAPACITY, "robot {s}: the reduced mass matrix is singular "
                       "(a body without inertia?)", RB_MODEL_NAME);
        return RB_SINGULAR;
    }
    for (int i = 0; i < RB_NA; i++) {
        out[i] = y[RB_NA + i];
        out[RB_NA + i] = acc[i];
    }
    for (int i = 0; i < RB_NC; i++) rates[i] = t->qd[RB_PASSIVE[i]]; /* the passive q_p' */
    return RB_OK;
}

#define NY (2 * RB_NA)

/* _merson_step: one Kutta-Merson 4(3) step, y_new and the error relative to 1 + |y| */
static RbStatus merson_step(RobotDae *d, const double *y, double h, const double *u,
                            double t, const double *guess, const Terms *first,
                            double *y_new, double *err, double *predicted, char *why) {
    double k1[NY], k2[NY], k3[NY], k4[NY], k5[NY], z[NY], g[RB_NC_ALLOC];
    double r1[RB_NC_ALLOC], r2[RB_NC_ALLOC], r3[RB_NC_ALLOC], r4[RB_NC_ALLOC], r5[RB_NC_ALLOC];
    RbStatus s;
    if ((s = rhs(d, y, u, guess, t, first, NULL, k1, r1, why)) != RB_OK) return s;
    /* each stage's Newton starts from the passive coordinates carried along by the same
     * stage formula as the actuated ones, from the stages' passive rates (as
     * PlanarDAE._merson_step): off by the stage's local error, O(h^3) from the third stage
     * on and O(h^5) at the accepted step, instead of O(h^2) by the rates at the start */
    for (int i = 0; i < NY; i++) z[i] = y[i] + (h / 3.0) * k1[i];
    for (int i = 0; i < RB_NC; i++) g[i] = guess[i] + (h / 3.0) * r1[i];
    if ((s = rhs(d, z, u, g, t + h / 3.0, NULL, NULL, k2, r2, why)) != RB_OK) return s;
    for (int i = 0; i < NY; i++) z[i] = y[i] + (h / 6.0) * (k1[i] + k2[i]);
    for (int i = 0; i < RB_NC; i++) g[i] = guess[i] + (h / 6.0) * (r1[i] + r2[i]);
    if ((s = rhs(d, z, u, g, t + h / 3.0, NULL, NULL, k3, r3, why)) != RB_OK) return s;
    for (int i = 0; i < NY; i++) z[i] = y[i] + (h / 8.0) * (k1[i] + 3.0 * k3[i]);
    for (int i = 0; i < RB_NC; i++) g[i] = guess[i] + (h / 8.0) * (r1[i] + 3.0 * r3[i]);
    if ((s = rhs(d, z, u, g, t + 0.5 * h, NULL, NULL, k4, r4, why)) != RB_OK) return s;
    for (int i = 0; i < NY; i++)
        z[i] = y[i] + h * (0.5 * k1[i] - 1.5 * k3[i] + 2.0 * k4[i]);
    for (int i = 0; i < RB_NC; i++)
        g[i] = guess[i] + h * (0.5 * r1[i] - 1.5 * r3[i] + 2.0 * r4[i]);
    if ((s = rhs(d, z, u, g, t + h, NULL, NULL, k5, r5, why)) != RB_OK) return s;
    /* at t + h: the accepted step's Newton starts there */
    for (int i = 0; i < RB_NC; i++)
        predicted[i] = guess[i] + (h / 6.0) * (r1[i] + 4.0 * r4[i] + r5[i]);
    double e = -INFINITY;
    for (int i = 0; i < NY; i++) {
        y_new[i] = y[i] + (h / 6.0) * (k1[i] + 4.0 * k4[i] + k5[i]);
        double v = fabs((h / 30.0) * (2.0 * k1[i] - 9.0 * k3[i] + 8.0 * k4[i] - k5[i]))
                   / (1.0 + fabs(y[i]));
        e = (isnan(v) || isnan(e)) ? NAN : py_max_(e, v); /* np.max propagates NaN */
    }
    *err = e;
    return RB_OK;
}

static RbStatus communication_point(RobotDae *d, const double *y, const double *guess,
                                    const double *held, double time,
                                    double out[RB_N_SLOTS], Terms *terms, char *why);

static RbStatus step_(RobotDae *d, const double u[RB_NA], double step_size, char *why);

/* on failure the state is the step's start's, the angle table's cache included (its turned
 * pairs depend on the way they came: a refused step then leaves no trace in later numbers) */
RbStatus rb_step(RobotDae *d, const double u[RB_NA], double step_size, char *why) {
    double theta[RB_NANG_ALLOC], sc[2 * RB_NANG_ALLOC];
    int turns[RB_NANG_ALLOC];
    memcpy(theta, d->theta, sizeof theta);
    memcpy(sc, d->sc, sizeof sc);
    memcpy(turns, d->turns, sizeof turns);
    RbStatus s = step_(d, u, step_size, why);
    if (s != RB_OK) {
        memcpy(d->theta, theta, sizeof theta);
        memcpy(d->sc, sc, sizeof sc);
        memcpy(d->turns, turns, sizeof turns);
    }
    return s;
}

static RbStatus step_(RobotDae *d, const double u[RB_NA], double step_size, char *why) {
    for (int i = 0; i < RB_NA; i++) {
        if (!isfinite(u[i])) {
            char list[MESSAGE_CAPACITY] = "", names[MESSAGE_CAPACITY] = "";
            append_list(list, sizeof list, u, RB_NA);
            for (int j = 0; j < RB_NA; j++) {
                size_t used = strlen(names);
                snprintf(names + used, sizeof names - used, "%s%s", j ? ", " : "",
                         RB_ACTUATOR_NAMES[j]);
            }
            format_message(why, MESSAGE_CAPACITY, "inputs [{s}] must be {d} finite numbers "
                           "(one per actuator: {s})", list, RB_NA, names);
            return RB_ERROR;
        }
    }
    if (!(step_size > 0.0 && isfinite(step_size))) {
        format_message(why, MESSAGE_CAPACITY, "communication step {r} s must be positive and "
                       "finite", step_size);
        return RB_ERROR;
    }
    double t = d->time, h = d->h, tol = d->tolerance, t_end = t + step_size, err;
    double y[NY], y_new[NY], guess[RB_NC_ALLOC], predicted[RB_NC_ALLOC], q[RB_NQ];
    memcpy(y, d->y, sizeof y);
    memcpy(guess, d->passive, sizeof guess);
    int steps = 0;
    long accepted = 0, rejected = 0;
    RbStatus stage_status = RB_OK; /* a trial stage failed: retried smaller first */
    /* the first stage is at the communication point's (y, passive), whose terms its
     * evaluation kept (evaluated and checked there: the same numbers again) */
    const Terms *first = &d->first;
    char stage_error[MESSAGE_CAPACITY];
    while (t < t_end) {
        double remaining = t_end - t;
        int last = h >= remaining * (1.0 - 1e-9);
        double h_try = last ? remaining : h;
        steps += 1;
        if (steps > MAX_INTERNAL_STEPS || h_try < TIME_RESOLUTION * py_max_(1.0, fabs(t))) {
            d->refused_t = t;
            d->refused_h = h_try;
            d->refused_steps = steps;
            if (stage_status != RB_OK) {
                memcpy(why, stage_error, MESSAGE_CAPACITY);
                return stage_status;
            }
            format_message(why, MESSAGE_CAPACITY, "at t = {g9} s the integrator needed "
                           "internal steps below {g3} s ({d} in this communication step) to "
                           "meet tolerance {g6}; check the inputs or take a shorter "
                           "communication step", t, h_try, steps, tol);
            return RB_ERROR;
        }
        RbStatus s = merson_step(d, y, h_try, u, t, guess, first, y_new, &err, predicted,
                                 stage_error);
        if (s != RB_OK) {
            stage_status = s;
            h = 0.25 * h_try;
            rejected += 1;
            continue;
        }
        if (err <= tol) {
            t = last ? t_end : t + h_try;
            memcpy(y, y_new, sizeof y);
            first = NULL; /* the next stage 1 is at a new state */
            if ((s = newton(d, y, predicted, q, NULL, why)) != RB_OK) return s;
            for (int i = 0; i < RB_NC; i++) guess[i] = q[RB_PASSIVE[i]];
            stage_status = RB_OK;
            accepted += 1;
            double grow = err == 0.0 ? 4.0 : py_min_(4.0, 0.9 * pow(tol / err, 0.2));
            double proposal = h_try * grow;
            if (last && h_try < h) proposal = grow < 1.0 ? py_min_(h, proposal) : h;
            h = proposal;
        } else {
            h = h_try * py_max_(0.2, 0.9 * pow(tol / err, 0.2));
            rejected += 1;
        }
    }
    double at[RB_N_SLOTS];
    Terms terms;
    RbStatus s = communication_point(d, y, guess, u, t_end, at, &terms, why);
    if (s != RB_OK) return s;
    memcpy(d->at, at, sizeof at);
    d->first = terms;
    memcpy(d->y, y, sizeof y);
    memcpy(d->passive, guess, sizeof guess);
    memcpy(d->held, u, sizeof d->held);
    d->h = h;
    d->time = t_end;
    d->internal_steps += accepted;
    d->rejected_steps += rejected;
    return RB_OK;
}

/* serial_singularity_measure: [Phi_q; J_E] with the angle row scaled by the robot's size */
__attribute__((unused)) /* without RB_SERIAL_MEASURE */
static double serial_measure(const RobotDae *d, const double *phi_q_cm, const double *task_cm,
                             double *x) {
    enum { R = RB_NC + RB_TASK_ROWS };
    double a[R * RB_NQ];
    for (int i = 0; i < RB_NC; i++)
        for (int j = 0; j < RB_NQ; j++) a[i * RB_NQ + j] = phi_q_cm[j * RB_NC + i];
    for (int i = 0; i < RB_TASK_ROWS; i++)
        for (int j = 0; j < RB_NQ; j++) {
            double v = task_cm[j * 3 + i];
            a[(RB_NC + i) * RB_NQ + j] = i == 2 ? v * d->length_scale : v;
        }
    return R == RB_NQ ? warm_measure_(a, R, x) : measure_(a, R, RB_NQ);
}

/* plant_outputs at a state on the closure (q, its reduced terms t), with the inputs held */
static RbStatus outputs_at(RobotDae *d, const double q[RB_NQ], const Terms *t,
                           const double *held, double out[RB_N_OUTPUTS], double *x_parallel,
                           double *x_serial, char *why) {
    double mass[RB_NQ * RB_NQ], h[RB_NQ], phi_q[RB_NC_ALLOC * RB_NQ];
    double gamma[RB_NC_ALLOC], phi[RB_NC_ALLOC], pose[3], task[3 * RB_NQ], u_pot, w[RB_SZ_W];
    casadi_int_t iw[RB_SZ_IW];
    const double *arg[4] = {q, t->qd, d->param, trig(d, q)};
    double *res[8] = {mass, h, phi_q, gamma, phi, pose, task, &u_pot};
    (d->built ? rb_outputs_terms_built : rb_outputs_terms)(arg, res, iw, w, 0);
    /* the constraint forces from the reduced solution, as plant_outputs does (not a KKT
     * solve of size n + m): q_a'' from eq. 7, q'' = S q_a'' + c with S_p = -Phi_p^-1 Phi_a and
     * c_p = -Phi_p^-1 gamma, then Phi_p^T lambda = (M q'' + V + G + F q')_p */
    enum { W = RB_NA + 1 };
    double mt[RB_NA * RB_NA], b[RB_NA], acc[RB_NA], qdd[RB_NQ];
    for (int i = 0; i < RB_NA; i++) {
        b[i] = held[i] * RB_GEAR[i] - t->vt[i] - t->gt[i] - t->ft[i];
        for (int j = 0; j < RB_NA; j++) mt[i * RB_NA + j] = t->mt[j * RB_NA + i];
    }
    if (solve(RB_NA, mt, b, 1, acc) == 0.0) {
        format_message(why, MESSAGE_CAPACITY, "robot {s}: the reduced mass matrix is singular",
                       RB_MODEL_NAME);
        return RB_SINGULAR;
    }
    double ag[RB_NC_ALLOC * W], x[RB_NC_ALLOC * W], r_p[RB_NC_ALLOC], pt[RB_NC_ALLOC * RB_NC_ALLOC];
    double sol[RB_NC_ALLOC] = {0.0}; /* (set by the solve; -Wmaybe-uninitialized) */
    for (int i = 0; i < RB_NC; i++) {
        for (int j = 0; j < RB_NA; j++) ag[i * W + j] = phi_q[RB_ACTUATED[j] * RB_NC + i];
        ag[i * W + RB_NA] = gamma[i];
        for (int j = 0; j < RB_NC; j++) pt[i * RB_NC + j] = t->phi_p[j * RB_NC + i];
    }
    /* Phi_p is regular here (reduced() refused a zero det), so neither solve fails */
    if (RB_NC) solve(RB_NC, t->phi_p, ag, W, x);
    for (int i = 0; i < RB_NA; i++) qdd[RB_ACTUATED[i]] = acc[i];
    for (int r = 0; r < RB_NC; r++) {
        double v = -x[r * W + RB_NA];
        for (int j = 0; j < RB_NA; j++) v -= x[r * W + j] * acc[j];
        qdd[RB_PASSIVE[r]] = v;
    }
    for (int r = 0; r < RB_NC; r++) {
        int k = RB_PASSIVE[r];
        double v = 0.0;
        for (int j = 0; j < RB_NQ; j++) v += mass[j * RB_NQ + k] * qdd[j];
        r_p[r] = v + h[k];
    }
    if (RB_NC) solve(RB_NC, pt, r_p, 1, sol);
    int k = 0;
    for (int i = 0; i < RB_NQ; i++) out[k++] = q[i];
    for (int i = 0; i < RB_NQ; i++) out[k++] = t->qd[i];
    out[k++] = pose[0];
    out[k++] = pose[1];
    if (RB_TASK_ROWS == 3) out[k++] = pose[2];
    for (int i = 0; i < RB_NC; i++) out[k++] = phi[i];
    for (int i = 0; i < RB_NC; i++) {
        double v = 0.0;
        for (int j = 0; j < RB_NQ; j++) v += phi_q[j * RB_NC + i] * t->qd[j];
        out[k++] = v;
    }
    for (int i = 0; i < RB_NC; i++) out[k++] = sol[i];
    double kinetic = 0.0;
    for (int j = 0; j < RB_NQ; j++) {
        double mq = 0.0;
        for (int i = 0; i < RB_NQ; i++) mq += t->qd[i] * mass[j * RB_NQ + i];
        kinetic += mq * t->qd[j];
    }
    out[k++] = 0.5 * kinetic;
    out[k++] = u_pot;
    double pp[RB_NC_ALLOC * RB_NC_ALLOC];
    for (int i = 0; i < RB_NC; i++)
        for (int j = 0; j < RB_NC; j++) pp[i * RB_NC + j] = phi_q[RB_PASSIVE[j] * RB_NC + i];
    out[k++] = warm_measure_(pp, RB_NC, x_parallel);
#if RB_SERIAL_MEASURE
    out[k++] = serial_measure(d, phi_q, task, x_serial);
#else
    (void)task;
    (void)x_serial;
    out[k++] = NAN;
#endif
    return RB_OK;
}

/* _communication_point: the outputs at (y, guess, time), refusing a parallel singularity and
 * then a serial one (the dynamics stay defined there, so it is not checked at every stage) */
static RbStatus communication_point(RobotDae *d, const double *y, const double *guess,
                                    const double *held, double time,
                                    double out[RB_N_SLOTS], Terms *terms, char *why) {
    Terms t;
    double q[RB_NQ], x_parallel[RB_NC_ALLOC], x_serial[RB_NQ];
    /* the measures' warm vectors move on with the state only (a refused step keeps them) */
    memcpy(x_parallel, d->x_parallel, sizeof x_parallel);
    memcpy(x_serial, d->x_serial, sizeof x_serial);
    /* both callers pass Newton's solution at y (the accepted step's, the start's) */
    RbStatus s = evaluate(d, y, guess, 1, &t, q, why);
    if (s == RB_OK) s = check(d, &t, time, why);
    if (s == RB_OK) s = outputs_at(d, q, &t, held, out, x_parallel, x_serial, why);
    if (s == RB_OK) *terms = t;
    if (s == RB_OK) out[RB_SLOT_PARALLEL_DET] = parallel_det(&t);
#if RB_SERIAL_MEASURE
    if (s == RB_OK) s = check_serial(d, out[RB_N_OUTPUTS - 1], time, why);
#endif
    if (s == RB_OK) {
        memcpy(d->x_parallel, x_parallel, sizeof x_parallel);
        memcpy(d->x_serial, x_serial, sizeof x_serial);
    }
    return s;
}

const double *rb_outputs(const RobotDae *d) { return d->at; }

RbStatus rb_accelerations(const RobotDae *d, const double u[RB_NA], double acc[RB_NA]) {
    const Terms *t = &d->first;
    double mt[RB_NA * RB_NA], b[RB_NA];
    for (int i = 0; i < RB_NA; i++) {
        b[i] = u[i] * RB_GEAR[i] - t->vt[i] - t->gt[i] - t->ft[i];
        for (int j = 0; j < RB_NA; j++) mt[i * RB_NA + j] = t->mt[j * RB_NA + i];
    }
    return solve(RB_NA, mt, b, 1, acc) == 0.0 ? RB_SINGULAR : RB_OK;
}


/* ------------------------------------------------------------------ the start */
/* with_parameters' checks and _length_scale, on the run-time values */
static RbStatus take_parameters(RobotDae *d, const double param[RB_NP], char *why) {
    for (int i = 0; i < RB_NP; i++) {
        double v = param[i];
        const char *name = RB_PARAMETER_NAMES[i];
        if (!isfinite(v)) {
            format_message(why, MESSAGE_CAPACITY, "parameter {s} = {r} is not finite", name, v);
            return RB_ERROR;
        }
        if (RB_PARAMETER_CHECK[i] == 1 && !(v > 0.0)) {
            format_message(why, MESSAGE_CAPACITY, "parameter {s} = {r} kg must be positive",
                           name, v);
            return RB_ERROR;
        }
        if (RB_PARAMETER_CHECK[i] == 2 && v < 0.0) {
            format_message(why, MESSAGE_CAPACITY, "parameter {s} = {r} must not be negative",
                           name, v);
            return RB_ERROR;
        }
        d->param[i] = v;
    }
    /* bit for bit (a -0.0 for a 0.0 is a change): the folded model is exact for these only */
    d->built = memcmp(d->param, RB_BUILT_PARAMETERS, sizeof d->param) == 0;
    double bodies = 0.0, sites = 0.0;
    for (int i = 0; i < RB_N_BODY_OFFSETS; i++)
        bodies += hypot(param[RB_BODY_OFFSETS[i][0]], param[RB_BODY_OFFSETS[i][1]]);
    double scale = bodies + RB_JOINT_OFFSETS;
    for (int i = 0; i < RB_N_SITE_OFFSETS; i++)
        sites += hypot(param[RB_SITE_OFFSETS[i][0]], param[RB_SITE_OFFSETS[i][1]]);
    scale += sites;
    d->length_scale = scale > 0.0 ? scale : 1.0;
    return RB_OK;
}

#ifdef RB_START_STEP_LIMIT
/* The start's guess moved onto the closure along Newton's directions in steps of at most
 * RB_START_STEP_LIMIT per passive coordinate (a damped path, before the full Newton of
 * consistent_start): from a guess far from the closure, full Newton steps can jump into the
 * basin of another assembly; the short steps follow the residual down to the assembly the
 * guess lies nearest to (a contract's start semantics: today's five-bar polished the
 * closed-form assembly nearest its guesses). guess is updated in place; where the path
 * stalls (a singular Phi_p, no decrease), it stops and Newton goes on from there. */
static void start_path(RobotDae *d, const double *q_a, double *guess) {
    double q[RB_NQ], phi[RB_NC_ALLOC], phi_p[RB_NC_ALLOC * RB_NC_ALLOC], step[RB_NC_ALLOC];
    double a[RB_NC_ALLOC * RB_NC_ALLOC];
    for (int i = 0; i < RB_NA; i++) q[RB_ACTUATED[i]] = q_a[i];
    for (int it = 0; it < 1000; it++) {
        for (int i = 0; i < RB_NC; i++) q[RB_PASSIVE[i]] = guess[i];
        closure(d, q, phi, phi_p);
        for (int i = 0; i < RB_NC; i++)
            for (int j = 0; j < RB_NC; j++) a[i * RB_NC + j] = phi_p[j * RB_NC + i];
        if (solve(RB_NC, a, phi, 1, step) == 0.0) return;
        double largest = 0.0;
        for (int i = 0; i < RB_NC; i++) largest = py_max_(largest, fabs(step[i]));
        if (!isfinite(largest)) return;
        double scale = largest > RB_START_STEP_LIMIT ? RB_START_STEP_LIMIT / largest : 1.0;
        for (int i = 0; i < RB_NC; i++) guess[i] -= scale * step[i];
        if (scale == 1.0) return; /* within one short step of the closure: Newton's now */
    }
}

/* The assembly nearest the guess (the contract's start: today's five-bar took the nearer of
 * its two closed-form assemblies, by the summed wrapped distance of the passive angles): the
 * damped path and Newton from the guess and from a grid of RB_START_GRID^nc points about it
 * (one turn per passive hinge), each solution measured by that distance; guess is set to the
 * nearest, wrapped near the guess. The damped path alone keeps the nearest only when the
 * residual falls towards it (a guess in the other assembly's basin, or where Phi_p is
 * singular, went to the far one or to none). Where no start converges, guess is kept (Newton
 * then says why). Returns the Newton iterations that found the nearest. */
/* 4: 17 starts, 80 us a start (8: 210 us); the same assemblies in the tests */
#define RB_START_GRID 4
#define RB_TURN 6.283185307179586 /* 2 pi */
static int nearest_assembly(RobotDae *d, const double *q_a, double *guess) {
    double best[RB_NC_ALLOC] = {0}, best_distance = INFINITY, q[RB_NQ], start[RB_NC_ALLOC];
    char ignored[MESSAGE_CAPACITY];
    int n = 1, iterations = 0, best_iterations = 0;
    for (int i = 0; i < RB_NC; i++) n *= RB_START_GRID;
    for (int k = -1; k < n; k++) { /* k = -1: the guess itself */
        for (int i = 0, rest = k; i < RB_NC; i++, rest /= RB_START_GRID)
            start[i] = guess[i] + (k < 0 ? 0.0 : RB_TURN * (rest % RB_START_GRID)
                                                 / RB_START_GRID);
        start_path(d, q_a, start);
        if (newton(d, q_a, start, q, &iterations, ignored) != RB_OK) continue;
        double distance = 0.0;
        for (int i = 0; i < RB_NC; i++)
            distance += fabs(remainder(q[RB_PASSIVE[i]] - guess[i], RB_TURN));
        if (distance < best_distance) {
            best_distance = distance;
            best_iterations = iterations;
            for (int i = 0; i < RB_NC; i++) /* wrapped near the guess */
                best[i] = guess[i] + remainder(q[RB_PASSIVE[i]] - guess[i], RB_TURN);
        }
    }
    if (isfinite(best_distance))
        for (int i = 0; i < RB_NC; i++) guess[i] = best[i];
    return best_iterations;
}
#endif

RbStatus rb_initialise(RobotDae *d, const double param[RB_NP], const double qpos[RB_NQ],
                       const double qvel[RB_NQ], double tolerance, double threshold,
                       double start_time, int *iterations, double *moved, char *why) {
    memset(d, 0, sizeof *d);
    trig_forget(d);
    if (!(tolerance > 0.0 && isfinite(tolerance))) {
        format_message(why, MESSAGE_CAPACITY, "integrator tolerance = {r} must be a positive "
                       "number", tolerance);
        return RB_ERROR;
    }
    if (!(0.0 < threshold && threshold < 1.0)) {
        format_message(why, MESSAGE_CAPACITY, "singularity_threshold = {r} must lie in (0, 1)",
                       threshold);
        return RB_ERROR;
    }
    RbStatus s = take_parameters(d, param, why);
    if (s != RB_OK) return s;
    d->tolerance = tolerance;
    d->singularity_threshold = threshold;
    d->h = 1e-3;
    double q_a[RB_NA], qd_a[RB_NA], guess[RB_NC_ALLOC], q[RB_NQ];
    for (int i = 0; i < RB_NA; i++) {
        q_a[i] = qpos[RB_ACTUATED[i]];
        qd_a[i] = qvel[RB_ACTUATED[i]];
    }
    for (int i = 0; i < RB_NC; i++) guess[i] = qpos[RB_PASSIVE[i]];
    /* consistent_start */
    int found = 0;
#ifdef RB_START_STEP_LIMIT
    found = nearest_assembly(d, q_a, guess);
#endif
    if ((s = newton(d, q_a, guess, q, iterations, why)) != RB_OK) return s;
    if (iterations) *iterations += found;
    double phi[RB_NC_ALLOC], phi_p[RB_NC_ALLOC * RB_NC_ALLOC], pp[RB_NC_ALLOC * RB_NC_ALLOC];
    closure(d, q, phi, phi_p);
    for (int i = 0; i < RB_NC; i++)
        for (int j = 0; j < RB_NC; j++) pp[i * RB_NC + j] = phi_p[j * RB_NC + i];
    if (rb_jacobi_sigma_min(pp, RB_NC, RB_NC) == 0.0) { /* as numpy's SVD: 0 for a zero column */
        format_message(why, MESSAGE_CAPACITY, "robot {s}: the start is at a parallel "
                       "singularity (Phi_p singular)", RB_MODEL_NAME);
        return RB_SINGULAR;
    }
    double det = RB_NC ? solve(RB_NC, pp, NULL, 0, NULL) : 1.0;
    d->sign = det > 0.0 ? 1.0 : det < 0.0 ? -1.0 : 0.0;
    for (int i = 0; i < RB_NA; i++) {
        d->y[i] = q_a[i];
        d->y[RB_NA + i] = qd_a[i];
    }
    for (int i = 0; i < RB_NC; i++) {
        d->passive[i] = q[RB_PASSIVE[i]];
        if (moved) moved[i] = fabs(q[RB_PASSIVE[i]] - guess[i]);
    }
    d->time = start_time;
    return communication_point(d, d->y, d->passive, d->held, d->time, d->at, &d->first, why);
}

#ifdef ROBOT_PLANT_DAE_ONLY
/* for a C host that allocates the state itself (ctypes) */
size_t rb_dae_size(void) { return sizeof(RobotDae); }
#endif

#ifndef RB_NO_CALLBACKS_
/* ------------------------------------------------------------------ model callbacks */
static fmi2Status initialise(ModelInstance *m) {
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    const double *r = m->data.real;
    double param[RB_NP], qpos[RB_NQ], qvel[RB_NQ];
    for (int i = 0; i < RB_NP; i++) param[i] = r[RB_VR_PARAMETERS[i]];
    for (int i = 0; i < RB_NQ; i++) {
        qpos[i] = r[RB_VR_QPOS_START[i]];
        qvel[i] = 0.0;
    }
    for (int i = 0; i < RB_NA; i++) qvel[RB_ACTUATED[i]] = r[RB_VR_QVEL_START[i]];
    RobotDae *d = &m->data.model.dae;
    if (rb_initialise(d, param, qpos, qvel, r[RB_VR_TOLERANCE], r[RB_VR_THRESHOLD],
                      m->data.model.start_time, NULL, NULL, why) != RB_OK) {
        m->data.model.have_dae = 0;
        format_message(text, sizeof text, MSG_PLANT_INIT, m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    m->data.model.have_dae = 1;
    m->data.model.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status model_instantiate(ModelInstance *m) {
    (void)m;
    return fmi2OK;
}

void model_reset(ModelInstance *m) { memset(&m->data.model, 0, sizeof m->data.model); }

void model_changed(ModelInstance *m, fmi2ValueReference vr) {
    if (REAL_VARIABLES[vr].causality == CAUSALITY_PARAMETER) {
        m->data.model.have_dae = 0; /* the consistent start depends on every parameter */
        m->data.model.outputs_valid = 0;
    }
}

fmi2Status model_update_outputs(ModelInstance *m) {
    ModelData *md = &m->data.model;
    if (md->outputs_valid) return fmi2OK;
    if (!md->have_dae) {
        fmi2Status status = initialise(m);
        if (status != fmi2OK) return status;
    }
    const double *out = rb_outputs(&md->dae);
    for (int i = 0; i < RB_N_OUTPUTS; i++) m->data.real[RB_VR_OUTPUTS[i]] = out[i];
    md->outputs_valid = 1;
    return fmi2OK;
}

fmi2Status model_setup_experiment(ModelInstance *m, double start_time) {
    m->data.model.start_time = start_time;
    m->data.model.have_dae = 0;
    m->data.model.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status model_exit_initialization(ModelInstance *m) { return initialise(m); }

fmi2Status model_do_step(ModelInstance *m, double current_time, double step_size) {
    ModelData *md = &m->data.model;
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    if (!md->have_dae) {
        fmi2Status status = initialise(m);
        if (status != fmi2OK) return status;
    }
    fmi2Status status = check_communication_point(m, current_time, step_size, md->dae.time,
                                                  NULL, MSG_PLANT_NOT_FOLLOWING);
    if (status != fmi2OK) return status;
    double u[RB_NA];
    for (int i = 0; i < RB_NA; i++) u[i] = m->data.real[RB_VR_INPUTS[i]];
    if (rb_step(&md->dae, u, step_size, why) != RB_OK) {
        format_message(text, sizeof text, MSG_PLANT_STEP_FAILED, m->name, current_time, why);
        log_message(m, fmi2Error, text);
        return fmi2Discard;
    }
    md->dae.time = current_time + step_size; /* the master's grid, not a running sum */
    md->outputs_valid = 0;
    return fmi2OK;
}
#endif
