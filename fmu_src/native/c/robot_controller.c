/* <Model>Controller for any robot file: computed torque on the reduced model (paper eq. 8).
 *
 * A mirror of fmu_src/robot/control.py, step by step, on the functions that
 * fmu_src/robot/codegen_control.py generates with CasADi (robot_model.c):
 *   1. the reference: the circle's point (and the held platform angle), its inverse
 *      kinematics by Newton on [Phi(q); E(q) - E_ref] = 0 from the previous solution, the
 *      working mode (sign of det [Phi_q; J_E]) fixed at the first evaluation; rates from
 *      A q' = [0; E_ref'], accelerations from A q'' = [0; E_ref''] - [gamma; a_E];
 *   2. the measured configuration: the passive coordinates from the measured actuated ones by
 *      Newton on Phi = 0 from the previous solution (the first: the <joint>_start guesses),
 *      the assembly mode (sign of det Phi_p) fixed at the first evaluation;
 *   3. the law: e = q_a,ref - q_a, u = -(Kp e + Kv e' + Ki z),
 *      tau = M~ (q_a,ref'' - u) + V~ + G~ + F~ q_a', output tau / gear clipped to ctrlrange.
 * The torque is a direct-feedthrough output of the current inputs at the controller's time;
 * fmi2DoStep advances the time and the integral z (held while a control is clipped).
 * The default gains are resources/gains.json's when the FMU carries one, read at
 * instantiation into the start values (so fmi2Reset restores them), as the five-bar's
 * controller_model.c and the pythonfmu slave's load_defaults do, with the circle the design
 * wrote beside them, if any.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_glue.h"
#include "json_numbers.h"
#include "messages.h"
#include "step_check.h"

#define RC_NEWTON_TOLERANCE 1e-14 /* residual / length scale (reduction.NEWTON_TOLERANCE) */
#define RC_NEWTON_MAX_ITERATIONS 50

#define RC_START_CONTINUATION_STEPS 10 /* control.START_CONTINUATION_STEPS */
#define RC_TWO_PI 6.283185307179586

/* the messages: fmu_src/robot/control.py's wording, behind "<instance>: at t = ... s: " */
#define RC_MSG_AT "{s}: at t = {g6} s: {s}"
/* controller_slave.py load_defaults, _gain_matrix and _circle (MSG_GAINS_FILE in front) */
#define RC_MSG_GAINS_SHAPE "\"{s}\" must be a {d} x {d} list of numbers (actuator order)"
#define RC_MSG_GAINS_FINITE "{s}[{d},{d}] = {r} is not finite"
#define RC_MSG_CIRCLE_SHAPE \
    "\"circle\" must be a list of 5 numbers (center_x, center_y, radius, rate, phase)"
#define RC_MSG_CIRCLE_FINITE "circle[{d}] = {r} is not finite"
#define RC_MSG_GAINS_MISSING \
    "no \"{s}\" (expected {d} x {d} lists \"Kp\", \"Kv\" and optionally \"Ki\")"
#define RC_MSG_INTEGRAL "{s}: doStep at t = {g6} s: the integral needs the error: {s}"
/* the slave's _configure, model.with_parameters, control.Circle and control.check_gains */
#define RC_MSG_SETUP "{s}: invalid controller set-up: {s}"
#define RC_MSG_NOT_FINITE "parameter {s} = {r} is not finite"
#define RC_MSG_MASS "parameter {s} = {r} kg must be positive"
#define RC_MSG_NEGATIVE "parameter {s} = {r} must not be negative"
#define RC_MSG_RADIUS "reference radius = {r} m must not be negative"
#define RC_MSG_GAIN "gain {s} = {r} is not finite; set a finite gain or run `fivebar design`"
#define RC_MSG_CTRL_RANGE "{s}_ctrl_min = {r} must be below {s}_ctrl_max = {r}"
#define RC_MSG_MEASUREMENT "measurement {s} = {r} is not finite; check the plant"
#define RC_MSG_START_SINGULAR \
    "robot {s}: the start posture is at a {s} singularity ({s} singular)"
/* reduction.newton_closure (the start posture's), and control.reconstruct's wrapping of it */
#define RC_MSG_NO_ASSEMBLY \
    "robot {s}: no assembly found near the passive guess ({s}) for the actuated coordinates " \
    "({s}): closure residual {g3} m after Newton; the actuated coordinates may be outside the " \
    "workspace, or the guess too far from a solution"
#define RC_MSG_RECONSTRUCTION \
    "the passive coordinates cannot be reconstructed from the measured ones: {s}"
#define RC_MSG_ASSEMBLY \
    "robot {s}: the passive reconstruction at the measured ({s}) left the assembly mode " \
    "fixed at initialisation (det Phi_p changed sign): the robot crossed or jumped past a " \
    "parallel singularity"
/* control.solve_task, _solve_in_mode, reference_at */
#define RC_MSG_IK \
    "robot {s}: the inverse kinematics found no posture for the reference ({s}) near the " \
    "previous one: residual {g3} m after Newton; the circle may leave the workspace (shrink " \
    "or move it)"
#define RC_MSG_MODE \
    "at t = {g6} s the reference of robot {s} changes {s} mode (sign of det {s} flipped): " \
    "the circle crosses or comes too near a singularity; shrink or move it"
#define RC_MSG_REF_SINGULAR \
    "at t = {g6} s the reference of robot {s} is at a singularity ([Phi_q; J_E] singular)"

static const int ACTUATED[RC_NA] = RC_ACTUATED;
static const int PASSIVE[RC_NP1] = RC_PASSIVE;
static const double GEAR[RC_NA] = RC_GEAR;

static const fmi2ValueReference VR_Q[RC_NA] = RC_VR_Q, VR_QD[RC_NA] = RC_VR_QD;
static const fmi2ValueReference VR_CONTROL[RC_NA] = RC_VR_CONTROL;
static const fmi2ValueReference VR_ERROR[RC_NA] = RC_VR_ERROR;
static const fmi2ValueReference VR_ERROR_RATE[RC_NA] = RC_VR_ERROR_RATE;
static const fmi2ValueReference VR_Q_REF[RC_NA] = RC_VR_Q_REF;
static const fmi2ValueReference VR_QD_REF[RC_NA] = RC_VR_QD_REF;
static const fmi2ValueReference VR_QDD_REF[RC_NA] = RC_VR_QDD_REF;
static const fmi2ValueReference VR_TASK_REF[RC_NT] = RC_VR_TASK_REF;
static const fmi2ValueReference VR_KP[RC_NA * RC_NA] = RC_VR_KP;
static const fmi2ValueReference VR_KV[RC_NA * RC_NA] = RC_VR_KV;
static const fmi2ValueReference VR_KI[RC_NA * RC_NA] = RC_VR_KI;
static const fmi2ValueReference VR_CIRCLE[5] = RC_VR_CIRCLE;
static const fmi2ValueReference VR_PARAMETERS[RC_NPAR] = RC_VR_PARAMETERS;
static const fmi2ValueReference VR_CTRL_MIN[RC_NA] = RC_VR_CTRL_MIN;
static const fmi2ValueReference VR_CTRL_MAX[RC_NA] = RC_VR_CTRL_MAX;
#if RC_NP > 0
static const fmi2ValueReference VR_PASSIVE_START[RC_NP] = RC_VR_PASSIVE_START;
#endif

/* ------------------------------------------------------------------ generated functions */
/* robot_model.c (codegen_control.control_functions; dense column-major outputs) */
typedef int (*Generated)(const double **arg, double **res, long long int *iw, double *w,
                         int mem);
int rc_kin(const double **arg, double **res, long long int *iw, double *w, int mem);
int rc_bias(const double **arg, double **res, long long int *iw, double *w, int mem);
int rc_reduced(const double **arg, double **res, long long int *iw, double *w, int mem);
int rc_scale(const double **arg, double **res, long long int *iw, double *w, int mem);

static void call(Generated f, const double *a0, const double *a1, const double *a2,
                 double *r0, double *r1, double *r2, double *r3) {
    const double *arg[RC_SZ_ARG];
    double *res[RC_SZ_RES];
    long long int iw[RC_SZ_IW];
    double w[RC_SZ_W];
    memset(arg, 0, sizeof arg);
    memset(res, 0, sizeof res);
    arg[0] = a0;
    if (RC_SZ_ARG > 1) arg[1] = a1;
    if (RC_SZ_ARG > 2) arg[2] = a2;
    res[0] = r0;
    if (RC_SZ_RES > 1) res[1] = r1;
    if (RC_SZ_RES > 2) res[2] = r2;
    if (RC_SZ_RES > 3) res[3] = r3;
    f(arg, res, iw, w, 0);
}

/* rc_kin: Phi [m], E [n_t], A = [Phi_q; J_E] (n x n, column-major) */
static void kin(const ModelData *c, const double q[RC_NQ], double phi[RC_NC + 1],
                double e[RC_NT], double a[RC_NQ * RC_NQ]) {
    call(rc_kin, q, c->p, NULL, phi, e, a, NULL);
}

/* ------------------------------------------------------------------ small dense solves */
/* x = A^-1 b by Gaussian elimination with partial pivoting (A row-major n x n, destroyed);
 * returns det A (0: singular, x unset) */
static double solve(int n, double *a, double *b) {
    double det = 1.0;
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(a[i * n + k]) > fabs(a[p * n + k])) p = i;
        if (a[p * n + k] == 0.0) return 0.0;
        if (p != k) {
            for (int j = 0; j < n; j++) {
                double t = a[k * n + j];
                a[k * n + j] = a[p * n + j];
                a[p * n + j] = t;
            }
            double t = b[k];
            b[k] = b[p];
            b[p] = t;
            det = -det;
        }
        det *= a[k * n + k];
        for (int i = k + 1; i < n; i++) {
            double f = a[i * n + k] / a[k * n + k];
            for (int j = k; j < n; j++) a[i * n + j] -= f * a[k * n + j];
            b[i] -= f * b[k];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (int j = i + 1; j < n; j++) s -= a[i * n + j] * b[j];
        b[i] = s / a[i * n + i];
    }
    return isfinite(det) ? det : 0.0;
}

static double sign_of(double x) { return x > 0.0 ? 1.0 : x < 0.0 ? -1.0 : 0.0; }

/* The Newton system at q: the residual f (size k) and its row-major k x k matrix, for the
 * inverse kinematics (all n coordinates, rows [Phi; E - target]) or the reconstruction
 * (the passive columns of Phi_q, rows Phi). */
typedef struct {
    int ik; /* 1: inverse kinematics; 0: reconstruction */
    const double *target; /* E_ref (ik only) */
} NewtonKind;

static int unknowns(const NewtonKind *kind) { return kind->ik ? RC_NQ : RC_NP; }

static int column(const NewtonKind *kind, int j) {
    return kind->ik ? j : PASSIVE[j];
}

/* also hands back rc_kin's A at q (column-major, unscaled) in a_out unless NULL */
static double system_at(const ModelData *c, const NewtonKind *kind, const double q[RC_NQ],
                        double *f, double *jac, double *a_out) {
    double phi[RC_NC + 1], e[RC_NT], own[RC_NQ * RC_NQ], *a = a_out ? a_out : own;
    kin(c, q, phi, e, a);
    int k = unknowns(kind);
    double r = 0.0;
    for (int i = 0; i < k; i++) {
        /* the angle row in m: scaled by the length scale, as the other rows' units */
        double w = i >= RC_NC + 2 ? c->scale : 1.0;
        f[i] = i < RC_NC ? phi[i] : w * (e[i - RC_NC] - kind->target[i - RC_NC]);
        if (!(fabs(f[i]) <= r)) r = isnan(f[i]) ? NAN : fabs(f[i]);
        if (jac != NULL)
            for (int j = 0; j < k; j++) jac[i * k + j] = w * a[i + column(kind, j) * RC_NQ];
    }
    return r;
}

/* Damped Newton from q (updated in place), reduction.newton_closure's steps: a full step
 * while the residual max|f| decreases, else halve back along the last direction. Returns 1
 * when max|f| <= tol, with det of the Newton matrix at the solution in *det (and rc_kin's A
 * there in a_out unless NULL); 0 otherwise, the best residual in *best. */
static int newton(const ModelData *c, const NewtonKind *kind, double q[RC_NQ], double *det,
                  double *best_out, double *a_out) {
    int k = unknowns(kind);
    double f[RC_NQ], jac[RC_NQ * RC_NQ], step[RC_NQ];
    double limit = RC_NEWTON_TOLERANCE * c->scale, best = INFINITY, t = 1.0;
    int have_step = 0;
    for (int it = 0; it <= RC_NEWTON_MAX_ITERATIONS; it++) {
        double r = system_at(c, kind, q, f, jac, a_out);
        if (r <= limit) {
            *det = solve(k, jac, f);
            *best_out = r;
            return 1;
        }
        if (!isfinite(r) || (have_step && r >= best)) {
            if (!have_step || t < 1e-6) break;
            t *= 0.5;
            for (int j = 0; j < k; j++) q[column(kind, j)] += t * step[j];
            continue;
        }
        best = r;
        t = 1.0;
        if (solve(k, jac, f) == 0.0) break;
        for (int j = 0; j < k; j++) {
            step[j] = f[j];
            q[column(kind, j)] -= f[j];
        }
        have_step = 1;
    }
    *best_out = best;
    return 0;
}

/* "name = value, ..." of the coordinates `which` (indices into q, or NULL: the actuated) */
static void joint_list(char *out, size_t size, const int *which, int count, const double *q) {
    static const char *const names[RC_NQ] = RC_JOINT_NAMES;
    size_t used = 0;
    out[0] = '\0';
    for (int i = 0; i < count && used + 1 < size; i++) {
        int k = which == NULL ? ACTUATED[i] : which[i];
        format_message(out + used, size - used, i ? ", {s} = {g6}" : "{s} = {g6}", names[k],
                       q[k]);
        used += strlen(out + used);
    }
}

/* reduction.newton_closure's failure: the guesses and the actuated coordinates of `guess` */
static void no_assembly(char *why, const double guess[RC_NQ], double best) {
    char guesses[512], given[512];
    joint_list(guesses, sizeof guesses, PASSIVE, RC_NP, guess);
    joint_list(given, sizeof given, NULL, RC_NA, guess);
    format_message(why, MESSAGE_CAPACITY, RC_MSG_NO_ASSEMBLY, RC_ROBOT_NAME, guesses, given,
                   best);
}

/* ------------------------------------------------------------------ set-up */
static void mode_labels(const ModelData *c, const double q[RC_NQ], double labels[2]);

/* control.start_posture, reference_start and assembly_label: the keyframe's actuated
 * coordinates (the inputs' start values) with the passive starts polished onto the closure,
 * its mode labels and its platform angle */
static int start_posture(ModelInstance *m, char *why) {
    ModelData *c = &m->data.model;
    double *q = c->q_start, det = 1.0, best = 0.0, labels[2], phi[RC_NC + 1], e[RC_NT];
    double a[RC_NQ * RC_NQ];
    for (int i = 0; i < RC_NA; i++) q[ACTUATED[i]] = REAL_VARIABLES[VR_Q[i]].start;
#if RC_NP > 0
    for (int i = 0; i < RC_NP; i++) q[PASSIVE[i]] = m->data.real[VR_PASSIVE_START[i]];
    NewtonKind closure = {0, NULL};
    double guess[RC_NQ];
    memmove(guess, q, sizeof guess);
    if (!newton(c, &closure, q, &det, &best, NULL)) {
        no_assembly(why, guess, best);
        return 0;
    }
#endif
    mode_labels(c, q, labels);
    if (labels[1] == 0.0 || labels[0] == 0.0) {
        int parallel = labels[1] == 0.0;
        format_message(why, MESSAGE_CAPACITY, RC_MSG_START_SINGULAR, RC_ROBOT_NAME,
                       parallel ? "parallel" : "serial", parallel ? "Phi_p" : "[Phi_q; J_E]");
        return 0;
    }
    c->label_a = labels[0];
    c->label_p = labels[1];
    kin(c, q, phi, e, a);
    c->phi_hold = RC_NT == 3 ? e[RC_NT - 1] : 0.0;
    return 1;
}

static int ends_with(const char *name, const char *tail) {
    size_t n = strlen(name), k = strlen(tail);
    return n >= k && strcmp(name + n - k, tail) == 0;
}

/* the pythonfmu slave's _configure, check for check in its order: every model parameter, the
 * circle and the passive starts finite; with_parameters' signs; the radius; the gains; the
 * ctrl limits; then the start posture and its labels */
static int configure(ModelInstance *m, char *why) {
    ModelData *c = &m->data.model;
    const double *r = m->data.real;
    fmi2ValueReference finite[RC_NPAR + 5 + RC_NP1];
    int n_finite = 0;
    for (int i = 0; i < RC_NPAR; i++) finite[n_finite++] = VR_PARAMETERS[i];
    for (int i = 0; i < 5; i++) finite[n_finite++] = VR_CIRCLE[i];
#if RC_NP > 0
    for (int i = 0; i < RC_NP; i++) finite[n_finite++] = VR_PASSIVE_START[i];
#endif
    for (int i = 0; i < n_finite; i++) {
        if (!isfinite(r[finite[i]])) {
            format_message(why, MESSAGE_CAPACITY, RC_MSG_NOT_FINITE,
                           REAL_VARIABLES[finite[i]].name, r[finite[i]]);
            return 0;
        }
    }
    for (int i = 0; i < RC_NPAR; i++) {
        double v = r[VR_PARAMETERS[i]];
        const char *name = REAL_VARIABLES[VR_PARAMETERS[i]].name;
        if (ends_with(name, ".mass") && !(v > 0.0)) {
            format_message(why, MESSAGE_CAPACITY, RC_MSG_MASS, name, v);
            return 0;
        }
        if ((ends_with(name, ".Izz") || ends_with(name, ".damping")) && v < 0.0) {
            format_message(why, MESSAGE_CAPACITY, RC_MSG_NEGATIVE, name, v);
            return 0;
        }
        c->p[i] = v;
    }
    for (int i = 0; i < 5; i++) c->circle[i] = r[VR_CIRCLE[i]];
    if (c->circle[2] < 0.0) {
        format_message(why, MESSAGE_CAPACITY, RC_MSG_RADIUS, c->circle[2]);
        return 0;
    }
    const fmi2ValueReference *gains[3] = {VR_KP, VR_KV, VR_KI};
    double *into[3] = {c->kp, c->kv, c->ki};
    for (int g = 0; g < 3; g++) {
        for (int i = 0; i < RC_NA * RC_NA; i++) {
            double v = r[gains[g][i]];
            if (!isfinite(v)) {
                format_message(why, MESSAGE_CAPACITY, RC_MSG_GAIN, REAL_VARIABLES[gains[g][i]].name,
                               v);
                return 0;
            }
            into[g][i] = v;
        }
    }
    c->integral_on = 0;
    for (int i = 0; i < RC_NA * RC_NA; i++) c->integral_on |= c->ki[i] != 0.0;
    for (int i = 0; i < RC_NA; i++) {
        c->ctrl_min[i] = r[VR_CTRL_MIN[i]];
        c->ctrl_max[i] = r[VR_CTRL_MAX[i]];
        if (!(c->ctrl_min[i] < c->ctrl_max[i])) { /* also refuses NaN */
            const char *name = REAL_VARIABLES[VR_CONTROL[i]].name;
            format_message(why, MESSAGE_CAPACITY, RC_MSG_CTRL_RANGE, name, c->ctrl_min[i], name,
                           c->ctrl_max[i]);
            return 0;
        }
    }
    call(rc_scale, c->p, NULL, NULL, &c->scale, NULL, NULL, NULL);
    return start_posture(m, why);
}

/* the set-up from the parameters when they changed; its failure logged, its cause in why */
static fmi2Status configured(ModelInstance *m, char *why) {
    char text[MESSAGE_CAPACITY];
    if (m->data.model.config_valid) return fmi2OK;
    if (!configure(m, why)) {
        format_message(text, sizeof text, RC_MSG_SETUP, m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    m->data.model.config_valid = 1;
    return fmi2OK;
}

static fmi2Status ensure_configured(ModelInstance *m) {
    char why[MESSAGE_CAPACITY];
    return configured(m, why);
}

/* ------------------------------------------------------------------ one evaluation */
/* the circle's point, velocity and acceleration, then the held platform angle (rate 0) */
static void task_reference(const ModelData *c, double t, double e[RC_NT], double ed[RC_NT],
                           double edd[RC_NT]) {
    const double cx = c->circle[0], cy = c->circle[1], rad = c->circle[2], w = c->circle[3];
    double a = w * t + c->circle[4], co = cos(a), si = sin(a);
    e[0] = cx + rad * co;
    e[1] = cy + rad * si;
    ed[0] = -rad * w * si;
    ed[1] = rad * w * co;
    edd[0] = -rad * w * w * co;
    edd[1] = -rad * w * w * si;
    for (int i = 2; i < RC_NT; i++) {
        e[i] = c->phi_hold;
        ed[i] = edd[i] = 0.0;
    }
}

/* (label_a, label_p) at q: the signs of det A (the angle row scaled) and det Phi_p */
/* A = [Phi_q; J_T] row-major with the angle row scaled by L, from rc_kin's column-major A */
static void task_matrix(const ModelData *c, const double a[RC_NQ * RC_NQ],
                        double out[RC_NQ * RC_NQ]) {
    for (int i = 0; i < RC_NQ; i++) {
        double w = i >= RC_NC + 2 ? c->scale : 1.0;
        for (int j = 0; j < RC_NQ; j++) out[i * RC_NQ + j] = w * a[i + j * RC_NQ];
    }
}

/* control.mode_labels from rc_kin's A at q: (sign det A, sign det Phi_p) */
static void labels_of(const ModelData *c, const double a[RC_NQ * RC_NQ], double labels[2]) {
    double m[RC_NQ * RC_NQ], rhs[RC_NQ] = {0.0};
    task_matrix(c, a, m);
    labels[0] = sign_of(solve(RC_NQ, m, rhs));
    labels[1] = 1.0;
#if RC_NP > 0
    for (int i = 0; i < RC_NP; i++)
        for (int j = 0; j < RC_NP; j++) m[i * RC_NP + j] = a[i + PASSIVE[j] * RC_NQ];
    labels[1] = sign_of(solve(RC_NP, m, rhs));
#endif
}

static void mode_labels(const ModelData *c, const double q[RC_NQ], double labels[2]) {
    double phi[RC_NC + 1], e[RC_NT], a[RC_NQ * RC_NQ];
    kin(c, q, phi, e, a);
    labels_of(c, a, labels);
}

/* control.solve_task from q (in place) for target, then the labels must be the start's */
static int solve_in_mode(const ModelData *c, double q[RC_NQ], const double target[RC_NT],
                         double t, double a[RC_NQ * RC_NQ], char *why) {
    double det, best, labels[2];
    NewtonKind kind = {1, target};
    if (!newton(c, &kind, q, &det, &best, a)) {
        char where[256];
        format_message(where, sizeof where, RC_NT == 3 ? "{g6}, {g6}, {g6}" : "{g6}, {g6}",
                       target[0], target[1], RC_NT == 3 ? target[RC_NT - 1] : 0.0);
        format_message(why, MESSAGE_CAPACITY, RC_MSG_IK, RC_ROBOT_NAME, where, best);
        return 0;
    }
    labels_of(c, a, labels);
    if (labels[0] != c->label_a || labels[1] != c->label_p) {
        int assembly = labels[1] != c->label_p;
        format_message(why, MESSAGE_CAPACITY, RC_MSG_MODE, t, RC_ROBOT_NAME,
                       assembly ? "assembly" : "working", assembly ? "Phi_p" : "[Phi_q; J_E]");
        return 0;
    }
    return 1;
}

/* control.reference_at: the reference's joint coordinates, rates and accelerations (full q);
 * the first call continues from the start posture's task point in 10 steps */
static int reference(ModelData *c, double t, double e[RC_NT], double q[RC_NQ],
                     double qd[RC_NQ], double qdd[RC_NQ], char *why) {
    double ed[RC_NT], edd[RC_NT], a[RC_NQ * RC_NQ]; /* rc_kin's A at the solution */
    task_reference(c, t, e, ed, edd);
    if (c->started) {
        memmove(q, c->q_ref, sizeof c->q_ref);
        if (!solve_in_mode(c, q, e, t, a, why)) return 0;
    } else {
        double phi[RC_NC + 1], first[RC_NT], target[RC_NT];
        memmove(q, c->q_start, sizeof c->q_start);
        kin(c, q, phi, first, a);
        for (int s = 1; s <= RC_START_CONTINUATION_STEPS; s++) {
            double f = (double)s / RC_START_CONTINUATION_STEPS;
            for (int i = 0; i < RC_NT; i++) target[i] = first[i] + f * (e[i] - first[i]);
            if (!solve_in_mode(c, q, target, t, a, why)) return 0;
        }
    }
    /* A q' = [0; x_d'] and A q'' = [-gamma; x_d'' - b_E] (the angle row: 0) */
    double jac[RC_NQ * RC_NQ], lu[RC_NQ * RC_NQ];
    task_matrix(c, a, jac);
    for (int i = 0; i < RC_NQ; i++) qd[i] = i < RC_NC ? 0.0 : ed[i - RC_NC];
    memmove(lu, jac, sizeof jac);
    if (solve(RC_NQ, lu, qd) == 0.0) {
        format_message(why, MESSAGE_CAPACITY, RC_MSG_REF_SINGULAR, t, RC_ROBOT_NAME);
        return 0;
    }
    double b[RC_NQ];
    call(rc_bias, q, qd, c->p, b, NULL, NULL, NULL);
    for (int i = 0; i < RC_NQ; i++) qdd[i] = (i < RC_NC ? 0.0 : edd[i - RC_NC]) - b[i];
    solve(RC_NQ, jac, qdd);
    memmove(c->q_ref, q, sizeof c->q_ref);
    return 1;
}

/* control.reconstruct: the measured actuated coordinates with the passive ones from Newton
 * on the closure from the previous solution (the first: the start posture's) */
static int measured(ModelData *c, const double *r, double q[RC_NQ], char *why) {
    memmove(q, c->started ? c->q_meas : c->q_start, sizeof c->q_meas);
    for (int i = 0; i < RC_NA; i++) q[ACTUATED[i]] = r[VR_Q[i]];
#if RC_NP > 0
    double guess[RC_NQ], det, best;
    memmove(guess, q, sizeof guess);
    NewtonKind kind = {0, NULL};
    char given[512];
    if (!newton(c, &kind, q, &det, &best, NULL)) {
        char inner[MESSAGE_CAPACITY];
        no_assembly(inner, guess, best);
        format_message(why, MESSAGE_CAPACITY, RC_MSG_RECONSTRUCTION, inner);
        return 0;
    }
    if (sign_of(det) != c->label_p) {
        joint_list(given, sizeof given, NULL, RC_NA, q);
        format_message(why, MESSAGE_CAPACITY, RC_MSG_ASSEMBLY, RC_ROBOT_NAME, given);
        return 0;
    }
#else
    (void)why;
#endif
    memmove(c->q_meas, q, sizeof c->q_meas);
    return 1;
}

/* control.control_law's first check */
static int finite_measurements(const double *r, char *why) {
    for (int i = 0; i < RC_NA; i++) {
        const fmi2ValueReference vrs[2] = {VR_Q[i], VR_QD[i]};
        for (int k = 0; k < 2; k++) {
            if (!isfinite(r[vrs[k]])) {
                format_message(why, MESSAGE_CAPACITY, RC_MSG_MEASUREMENT,
                               REAL_VARIABLES[vrs[k]].name, r[vrs[k]]);
                return 0;
            }
        }
    }
    return 1;
}

/* the outputs at the controller's time; on failure the cause (logged with the instance and
 * the time) is also left in why */
static fmi2Status evaluate(ModelInstance *m, char *why) {
    ModelData *c = &m->data.model;
    if (c->outputs_valid) return fmi2OK;
    why[0] = '\0';
    fmi2Status status = configured(m, why);
    if (status != fmi2OK) return status;
    double *r = m->data.real, t = c->time;
    char text[MESSAGE_CAPACITY];
    ModelData saved = *c; /* a failed evaluation leaves the previous solutions as they were */
    double q[RC_NQ], qref[RC_NQ], qdref[RC_NQ], qddref[RC_NQ], e[RC_NT];
    int ok = reference(c, t, e, qref, qdref, qddref, why) && finite_measurements(r, why)
             && measured(c, r, q, why);
    if (!ok) {
        *c = saved;
        format_message(text, sizeof text, RC_MSG_AT, m->name, t, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    c->started = 1;
    static const int HINGE[RC_NQ] = RC_HINGE;
    double qd_a[RC_NA], err[RC_NA], err_rate[RC_NA], acc[RC_NA];
    for (int i = 0; i < RC_NA; i++) {
        int k = ACTUATED[i];
        double d = qref[k] - r[VR_Q[i]];
        qd_a[i] = r[VR_QD[i]];
        err[i] = HINGE[k] ? remainder(d, RC_TWO_PI) : d; /* hinges: the shortest angle */
        err_rate[i] = qdref[k] - qd_a[i];
    }
    /* control.control_law: u_PD = -(Kp e) - (Kv e'), acc = (q_a,ref'' + Ki z) - u_PD */
    for (int i = 0; i < RC_NA; i++) {
        double sp = 0.0, sv = 0.0, si = 0.0;
        for (int j = 0; j < RC_NA; j++) {
            sp += c->kp[i * RC_NA + j] * err[j];
            sv += c->kv[i * RC_NA + j] * err_rate[j];
            si += c->ki[i * RC_NA + j] * c->integral[j];
        }
        acc[i] = (qddref[ACTUATED[i]] + si) - (-sp - sv);
    }
    double mt[RC_NA * RC_NA], vt[RC_NA], gt[RC_NA], ft[RC_NA];
    call(rc_reduced, q, qd_a, c->p, mt, vt, gt, ft);
    c->saturated = 0;
    for (int i = 0; i < RC_NA; i++) {
        double tau = 0.0;
        for (int j = 0; j < RC_NA; j++) tau += mt[i + j * RC_NA] * acc[j];
        tau = tau + vt[i] + gt[i] + ft[i];
        double u = tau / GEAR[i];
        /* clipped exactly when the unclipped control reached a limit */
        if (u >= c->ctrl_max[i]) {
            c->saturated = 1;
            u = c->ctrl_max[i];
        } else if (u <= c->ctrl_min[i]) {
            c->saturated = 1;
            u = c->ctrl_min[i];
        }
        r[VR_CONTROL[i]] = u;
        r[VR_ERROR[i]] = err[i];
        r[VR_ERROR_RATE[i]] = err_rate[i];
        r[VR_Q_REF[i]] = qref[ACTUATED[i]];
        r[VR_QD_REF[i]] = qdref[ACTUATED[i]];
        r[VR_QDD_REF[i]] = qddref[ACTUATED[i]];
    }
    for (int i = 0; i < RC_NT; i++) r[VR_TASK_REF[i]] = e[i];
    c->outputs_valid = 1;
    return fmi2OK;
}

fmi2Status model_update_outputs(ModelInstance *m) {
    char why[MESSAGE_CAPACITY];
    return evaluate(m, why);
}

/* ------------------------------------------------------------------ resources/gains.json */
/* {"Kp": [[.., ..], ...], ...}: the matrix named key, RC_NA x RC_NA numbers row-major into
 * out. 1: read; 0: no such key; -1: not RC_NA x RC_NA numbers (reason in why); -2: a
 * number is not finite (why). */
static int read_gain_matrix(const char *text, const char *key, double out[RC_NA * RC_NA],
                            char *why) {
    const char *s = json_find_key(text, key);
    if (s == NULL) return 0;
    if (json_number_rows(json_expect(s, ':'), RC_NA, RC_NA, out) == NULL) {
        format_message(why, MESSAGE_CAPACITY, RC_MSG_GAINS_SHAPE, key, RC_NA, RC_NA);
        return -1;
    }
    for (int k = 0; k < RC_NA * RC_NA; k++) {
        if (!isfinite(out[k])) {
            format_message(why, MESSAGE_CAPACITY, RC_MSG_GAINS_FINITE, key, k / RC_NA + 1,
                           k % RC_NA + 1, out[k]);
            return -2;
        }
    }
    return 1;
}

/* {"circle": [cx, cy, r, rate, phase], ...}: the reference circle the gains were designed on
 * (design/robot_fmu_writer.py writes it beside the gains, so that the instance starts on the
 * modelDescription's start values even when the importer sets none). 1: read; 0: no such key;
 * -1 / -2: not 5 numbers / not finite (why). */
static int read_circle(const char *text, double out[5], char *why) {
    const char *s = json_find_key(text, "circle");
    if (s == NULL) return 0;
    if (json_numbers(json_expect(s, ':'), 5, out) == NULL) {
        format_message(why, MESSAGE_CAPACITY, RC_MSG_CIRCLE_SHAPE);
        return -1;
    }
    for (int i = 0; i < 5; i++) {
        if (!isfinite(out[i])) {
            format_message(why, MESSAGE_CAPACITY, RC_MSG_CIRCLE_FINITE, i + 1, out[i]);
            return -2;
        }
    }
    return 1;
}

/* the whole file (NUL-terminated, malloc'ed) or NULL */
static char *read_text(FILE *f) {
    if (fseek(f, 0, SEEK_END) != 0) return NULL;
    long size = ftell(f);
    if (size < 0 || fseek(f, 0, SEEK_SET) != 0) return NULL;
    char *text = malloc((size_t)size + 1);
    if (text == NULL) return NULL;
    size_t n = fread(text, 1, (size_t)size, f);
    text[n] = '\0';
    return text;
}

/* resources/gains.json's Kp, Kv (and Ki, else 0) and its circle (if any) into the start
 * values: the defaults the instance starts from and fmi2Reset restores; no file: the
 * interface's starts stand */
static fmi2Status read_default_gains(ModelInstance *m) {
    if (m->resources == NULL) return fmi2OK;
    size_t size = strlen(m->resources) + sizeof "/gains.json";
    char *path = malloc(size);
    if (path == NULL) return fmi2Error;
    snprintf(path, size, "%s/gains.json", m->resources);
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        free(path);
        return fmi2OK;
    }
    char *text = read_text(f);
    fclose(f);
    static const char *const keys[3] = {"Kp", "Kv", "Ki"};
    static const fmi2ValueReference *const vrs[3] = {VR_KP, VR_KV, VR_KI};
    double gains[3][RC_NA * RC_NA];
    char why[MESSAGE_CAPACITY], message[MESSAGE_CAPACITY];
    int ok = text != NULL;
    if (!ok) snprintf(why, sizeof why, "cannot read it");
    for (int g = 0; ok && g < 3; g++) {
        int found = read_gain_matrix(text, keys[g], gains[g], why);
        if (found == 0 && g < 2) {
            format_message(why, sizeof why, RC_MSG_GAINS_MISSING, keys[g], RC_NA, RC_NA);
            ok = 0;
        } else if (found == 0) {
            for (int k = 0; k < RC_NA * RC_NA; k++) gains[g][k] = 0.0; /* no Ki: no integral */
        } else {
            ok = found > 0;
        }
    }
    double circle[5];
    int has_circle = 0;
    if (ok) {
        has_circle = read_circle(text, circle, why);
        ok = has_circle >= 0;
    }
    free(text);
    if (!ok) {
        format_message(message, sizeof message, MSG_GAINS_FILE, m->name, path, why);
        log_message(m, fmi2Error, message);
        free(path);
        return fmi2Error;
    }
    free(path);
    for (int g = 0; g < 3; g++)
        for (int k = 0; k < RC_NA * RC_NA; k++) m->start_real[vrs[g][k]] = gains[g][k];
    if (has_circle > 0)
        for (int i = 0; i < 5; i++) m->start_real[VR_CIRCLE[i]] = circle[i];
    return fmi2OK;
}

/* ------------------------------------------------------------------ model callbacks */
fmi2Status model_instantiate(ModelInstance *m) {
    return read_default_gains(m);
}

void model_reset(ModelInstance *m) {
    memset(&m->data.model, 0, sizeof m->data.model);
}

void model_changed(ModelInstance *m, fmi2ValueReference vr) {
    /* direct feedthrough: the control follows the inputs at once */
    if (REAL_VARIABLES[vr].causality == CAUSALITY_PARAMETER) {
        m->data.model.config_valid = 0;
        /* before initialisation a fixed parameter moves the start: forget the solutions */
        if (!m->data.initialised) m->data.model.started = 0;
    }
    m->data.model.outputs_valid = 0;
}

fmi2Status model_setup_experiment(ModelInstance *m, double start_time) {
    ModelData *c = &m->data.model;
    c->time = start_time;
    memset(c->integral, 0, sizeof c->integral);
    c->started = 0;
    c->outputs_valid = 0;
    return fmi2OK;
}

fmi2Status model_exit_initialization(ModelInstance *m) {
    m->data.model.config_valid = 0; /* a bad set-up is reported here, before any step */
    fmi2Status status = ensure_configured(m);
    m->data.model.outputs_valid = 0;
    return status;
}

fmi2Status model_do_step(ModelInstance *m, double current_time, double step_size) {
    ModelData *c = &m->data.model;
    fmi2Status status = check_communication_point(m, current_time, step_size, c->time,
                                                  MSG_CONTROLLER_BAD_STEP,
                                                  MSG_CONTROLLER_NOT_FOLLOWING);
    if (status != fmi2OK) return status;
    if (ensure_configured(m) != fmi2OK) return fmi2Error;
    if (c->integral_on) {
        /* z += h e(t_k), held while a control is clipped (conditional-integration
         * anti-windup); the outputs at t_k are the ones the control used */
        char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
        if (evaluate(m, why) != fmi2OK) { /* the slave's fail_step, after _compute's log */
            format_message(text, sizeof text, RC_MSG_INTEGRAL, m->name, c->time, why);
            log_message(m, fmi2Error, text);
            return fmi2Discard;
        }
        if (!c->saturated)
            for (int i = 0; i < RC_NA; i++)
                c->integral[i] = c->integral[i] + step_size * m->data.real[VR_ERROR[i]];
    }
    c->time = current_time + step_size;
    c->outputs_valid = 0;
    return fmi2OK;
}
