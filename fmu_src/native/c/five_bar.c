/* The five-bar's closed-form kinematics and reference: a mirror of fmu_src/model's
 * (see five_bar.h); no dynamics here. */
#include "five_bar.h"

#include <math.h>
#include <string.h>

#include "messages.h"

/* ------------------------------------------------------------------ parameters.py */
static const char *const PARAMETER_NAMES[FB_N_PARAMETERS] = {
#define FB_NAME(name, unit) #name,
    FB_PARAMETERS(FB_NAME)
#undef FB_NAME
};
static const char *const PARAMETER_UNITS[FB_N_PARAMETERS] = {
#define FB_UNIT(name, unit) unit,
    FB_PARAMETERS(FB_UNIT)
#undef FB_UNIT
};

FbStatus fb_make_parameters(FiveBarParams *p, const double values[FB_N_PARAMETERS], char *why) {
    static const int positive[] = FB_POSITIVE_ORDER;
    static const int nonnegative[] = FB_NONNEGATIVE_ORDER;
    for (int i = 0; i < FB_N_PARAMETERS; i++) {
        if (!isfinite(values[i])) {
            format_message(why, MESSAGE_CAPACITY, MSG_PARAMETER_NOT_FINITE, PARAMETER_NAMES[i],
                           values[i], PARAMETER_UNITS[i]);
            return FB_MODEL_ERROR;
        }
    }
    for (size_t k = 0; k < sizeof positive / sizeof positive[0]; k++) {
        int i = positive[k];
        if (values[i] <= 0.0) {
            format_message(why, MESSAGE_CAPACITY, MSG_PARAMETER_NOT_POSITIVE,
                           PARAMETER_NAMES[i], values[i], PARAMETER_UNITS[i]);
            return FB_MODEL_ERROR;
        }
    }
    for (size_t k = 0; k < sizeof nonnegative / sizeof nonnegative[0]; k++) {
        int i = nonnegative[k];
        if (values[i] < 0.0) {
            format_message(why, MESSAGE_CAPACITY, MSG_PARAMETER_NEGATIVE, PARAMETER_NAMES[i],
                           values[i], PARAMETER_UNITS[i]);
            return FB_MODEL_ERROR;
        }
    }
    int i = 0;
#define FB_ASSIGN(name, unit) p->name = values[i++];
    FB_PARAMETERS(FB_ASSIGN)
#undef FB_ASSIGN
    return FB_OK;
}

/* ------------------------------------------------------------------ kinematics.py */
enum { CIRCLES_MEET = 0, CIRCLES_COINCIDE, CIRCLES_APART };

/* _circle_intersection: the point at ra from A and rb from B, left (right) of A -> B */
static int circle_intersection(double ax, double ay, double ra, double bx, double by,
                               double rb, int left, double *x, double *y, char *reason) {
    double dx = bx - ax, dy = by - ay;
    double d2 = dx * dx + dy * dy;
    double d = sqrt(d2);
    if (d <= 1e-12 * (ra + rb) && ra == rb) return CIRCLES_COINCIDE;
    if (d > ra + rb || d < fabs(ra - rb) || d == 0.0) {
        format_message(reason, MESSAGE_CAPACITY, MSG_NO_INTERSECTION, d, fabs(ra - rb), ra + rb);
        return CIRCLES_APART;
    }
    double a = (d2 + ra * ra - rb * rb) / (2.0 * d);
    double h = sqrt(py_max(ra * ra - a * a, 0.0));
    double ux = dx / d, uy = dy / d;
    double sign = left ? 1.0 : -1.0;
    *x = ax + a * ux - sign * h * uy;
    *y = ay + a * uy + sign * h * ux;
    return CIRCLES_MEET;
}

/* _no_intersection: the exception for a failed circle_intersection, prefixed by `what` */
static FbStatus no_intersection(int outcome, const char *reason, const char *what, char *why) {
    if (outcome == CIRCLES_COINCIDE) {
        format_message(why, MESSAGE_CAPACITY, MSG_COINCIDE, what);
        return FB_SINGULAR;
    }
    format_message(why, MESSAGE_CAPACITY, "{s}: {s}", what, reason);
    return FB_UNREACHABLE;
}

FbStatus fb_passive_directions(const FiveBarParams *p, double s11, double c11, double s21,
                               double c21, int up, double dir[4], char *why) {
    double b = 0.5 * p->base_distance;
    double a1x = -b + p->l11 * c11, a1y = p->l11 * s11;
    double a2x = b + p->l21 * c21, a2y = p->l21 * s21;
    double ex, ey;
    char reason[MESSAGE_CAPACITY];
    int outcome = circle_intersection(a1x, a1y, p->l12, a2x, a2y, p->l22, up, &ex, &ey, reason);
    if (outcome != CIRCLES_MEET) {
        char what[MESSAGE_CAPACITY];
        format_message(what, sizeof what, MSG_ELBOWS_AT, atan2(s11, c11), atan2(s21, c21));
        return no_intersection(outcome, reason, what, why);
    }
    dir[0] = (ex - a1x) / p->l12; /* c12 */
    dir[1] = (ey - a1y) / p->l12; /* s12 */
    dir[2] = (ex - a2x) / p->l22; /* c22 */
    dir[3] = (ey - a2y) / p->l22; /* s22 */
    return FB_OK;
}

FbStatus fb_passive_angles(const FiveBarParams *p, double th11, double th21, int up,
                           double *th12, double *th22, char *why) {
    double dir[4];
    FbStatus status = fb_passive_directions(p, sin(th11), cos(th11), sin(th21), cos(th21), up,
                                            dir, why);
    if (status != FB_OK) return status;
    *th12 = atan2(dir[1], dir[0]);
    *th22 = atan2(dir[3], dir[2]);
    return FB_OK;
}

void fb_elbows(const FiveBarParams *p, double th11, double th21, double a[4]) {
    double half = 0.5 * p->base_distance;
    a[0] = -half + p->l11 * cos(th11);
    a[1] = 0.0 + p->l11 * sin(th11);
    a[2] = half + p->l21 * cos(th21);
    a[3] = 0.0 + p->l21 * sin(th21);
}

void fb_chain_tips(const FiveBarParams *p, const double q[4], double e[4]) {
    double a[4];
    fb_elbows(p, q[0], q[1], a);
    e[0] = a[0] + p->l12 * cos(q[2]);
    e[1] = a[1] + p->l12 * sin(q[2]);
    e[2] = a[2] + p->l22 * cos(q[3]);
    e[3] = a[3] + p->l22 * sin(q[3]);
}

/* Passive rates from Phi_q q' = 0 (docs/method.md section 2); used by the joint-space
 * reference's task-space outputs (fb_task_of_active), held to the Python model by
 * tests/test_trajectories.py and to the file's S(q) by tests/test_fivebar_fast_paths.py. */
FbStatus fb_passive_rates(const FiveBarParams *p, const double q[4], double w11, double w21,
                          double *w12, double *w22, char *why) {
    double det = p->l12 * p->l22 * sin(q[2] - q[3]);
    if (det == 0.0) {
        format_message(why, MESSAGE_CAPACITY, "passive rates undetermined: distal links are "
                                              "aligned");
        return FB_SINGULAR;
    }
    double vx = -p->l11 * sin(q[0]) * w11 + p->l21 * sin(q[1]) * w21;
    double vy = p->l11 * cos(q[0]) * w11 - p->l21 * cos(q[1]) * w21;
    *w12 = (p->l22 * cos(q[3]) * vx + p->l22 * sin(q[3]) * vy) / det;
    *w22 = (p->l12 * cos(q[2]) * vx + p->l12 * sin(q[2]) * vy) / det;
    return FB_OK;
}

/* ------------------------------------------------------------------ reference.py */
FbStatus fb_make_reference(CircleReference *ref, const double v[5], char *why) {
    static const char *const names[5] = {"center_x", "center_y", "radius", "angular_rate",
                                         "phase"};
    for (int i = 0; i < 5; i++) {
        if (!isfinite(v[i])) {
            format_message(why, MESSAGE_CAPACITY, MSG_REFERENCE_NOT_FINITE, names[i], v[i]);
            return FB_MODEL_ERROR;
        }
    }
    if (v[2] < 0.0) {
        format_message(why, MESSAGE_CAPACITY, MSG_REFERENCE_RADIUS, v[2]);
        return FB_MODEL_ERROR;
    }
    ref->center_x = v[0]; ref->center_y = v[1]; ref->radius = v[2];
    ref->angular_rate = v[3]; ref->phase = v[4];
    return FB_OK;
}

void fb_reference_point(const CircleReference *ref, double t, double out[6]) {
    double a = ref->angular_rate * t + ref->phase;
    double c = cos(a), s = sin(a);
    double r = ref->radius, w = ref->angular_rate;
    out[0] = ref->center_x + r * c;
    out[1] = ref->center_y + r * s;
    out[2] = -r * w * s;
    out[3] = r * w * c;
    out[4] = -r * w * w * c;
    out[5] = -r * w * w * s;
}

/* _chain_rates: active rate and acceleration of chain i from the tip's motion */
static FbStatus chain_rates(double l1, double l2, double th1, double th2, double xd, double yd,
                            double xdd, double ydd, int chain, double *w1_out, double *a1_out,
                            char *why) {
    double s1 = sin(th1), c1 = cos(th1), s2 = sin(th2), c2 = cos(th2);
    double det = l1 * l2 * (c1 * s2 - s1 * c2);
    if (fabs(det) < 1e-9 * l1 * l2) {
        format_message(why, MESSAGE_CAPACITY, MSG_SERIAL_SINGULARITY, chain);
        return FB_SINGULAR;
    }
    double w1 = (l2 * c2 * xd + l2 * s2 * yd) / det;
    double w2 = (-l1 * c1 * xd - l1 * s1 * yd) / det;
    double bx = xdd + l1 * c1 * w1 * w1 + l2 * c2 * w2 * w2;
    double by = ydd + l1 * s1 * w1 * w1 + l2 * s2 * w2 * w2;
    *w1_out = w1;
    *a1_out = (l2 * c2 * bx + l2 * s2 * by) / det;
    return FB_OK;
}

FbStatus fb_chain_inverse_kinematics(const FiveBarParams *p, int chain, double x, double y,
                                     int left, double *th1, double *th2, char *why) {
    double half = 0.5 * p->base_distance;
    double bx = chain == 1 ? -half : half, by = 0.0;
    double l1 = chain == 1 ? p->l11 : p->l21, l2 = chain == 1 ? p->l12 : p->l22;
    double ax, ay;
    char reason[MESSAGE_CAPACITY];
    int outcome = circle_intersection(bx, by, l1, x, y, l2, left, &ax, &ay, reason);
    if (outcome != CIRCLES_MEET) {
        char what[MESSAGE_CAPACITY];
        format_message(what, sizeof what, MSG_TIP_FROM_BASE, x, y, chain);
        return no_intersection(outcome, reason, what, why);
    }
    *th1 = atan2(ay - by, ax - bx);
    *th2 = atan2(y - ay, x - ax);
    return FB_OK;
}

/* desired_active's task-space part: the chains' inverse kinematics of the point pt */
static FbStatus desired_of_point(const FiveBarParams *p, const double pt[6], int left1,
                                 int left2, double qd[2], double qd_dot[2], double qd_ddot[2],
                                 char *why) {
    double th11 = NAN, th12 = NAN, th21 = NAN, th22 = NAN;
    FbStatus status = fb_chain_inverse_kinematics(p, 1, pt[0], pt[1], left1, &th11, &th12, why);
    if (status == FB_OK)
        status = fb_chain_inverse_kinematics(p, 2, pt[0], pt[1], left2, &th21, &th22, why);
    if (status == FB_OK)
        status = chain_rates(p->l11, p->l12, th11, th12, pt[2], pt[3], pt[4], pt[5], 1,
                             &qd_dot[0], &qd_ddot[0], why);
    if (status == FB_OK)
        status = chain_rates(p->l21, p->l22, th21, th22, pt[2], pt[3], pt[4], pt[5], 2,
                             &qd_dot[1], &qd_ddot[1], why);
    qd[0] = th11;
    qd[1] = th21;
    return status;
}

FbStatus fb_desired_active(const FiveBarParams *p, const CircleReference *ref, double t,
                           int left1, int left2, double qd[2], double qd_dot[2],
                           double qd_ddot[2], char *why) {
    double pt[6];
    fb_reference_point(ref, t, pt);
    return desired_of_point(p, pt, left1, left2, qd, qd_dot, qd_ddot, why);
}

/* ------------------------------------------------------------------ trajectory.py */
FbStatus fb_make_waypoints(WaypointPath *w, int n, int joint, const double t[], const double a[],
                           const double b[], char *why) {
    for (int k = 0; k < n; k++) {
        const double values[3] = {t[k], a[k], b[k]};
        for (int i = 0; i < 3; i++) {
            if (!isfinite(values[i])) {
                format_message(why, MESSAGE_CAPACITY, MSG_WAYPOINT_NOT_FINITE, k + 1, values[i]);
                return FB_MODEL_ERROR;
            }
        }
        if (k > 0 && !(t[k] > t[k - 1])) {
            format_message(why, MESSAGE_CAPACITY, MSG_WAYPOINT_ORDER, k + 1, t[k], k, t[k - 1]);
            return FB_MODEL_ERROR;
        }
        w->t[k] = t[k];
        w->a[k] = a[k];
        w->b[k] = b[k];
    }
    w->n = n;
    w->joint = joint;
    return FB_OK;
}

void fb_waypoints_evaluate(const WaypointPath *w, double t, double out[6]) {
    int k = -1;
    for (int i = 0; i < w->n; i++)
        if (w->t[i] <= t) k = i;
    if (k < 0 || k == w->n - 1) { /* at rest on the first or the last point */
        int i = k < 0 ? 0 : w->n - 1;
        out[0] = w->a[i]; out[1] = w->b[i];
        out[2] = out[3] = out[4] = out[5] = 0.0;
        return;
    }
    double t0 = w->t[k], t1 = w->t[k + 1];
    double span = t1 - t0;
    double s = (t - t0) / span; /* quintic_blend(s) */
    double s2 = s * s;
    double h = s2 * s * (10.0 + s * (-15.0 + 6.0 * s));
    double dh = s2 * (30.0 + s * (-60.0 + 30.0 * s));
    double ddh = s * (60.0 + s * (-180.0 + 120.0 * s));
    const double p0[2] = {w->a[k], w->b[k]}, p1[2] = {w->a[k + 1], w->b[k + 1]};
    for (int i = 0; i < 2; i++) {
        out[i] = p0[i] + (p1[i] - p0[i]) * h;
        out[2 + i] = (p1[i] - p0[i]) * dh / span;
        out[4 + i] = (p1[i] - p0[i]) * ddh / (span * span);
    }
}

FbStatus fb_desired_active_path(const FiveBarParams *p, const WaypointPath *w, double t,
                                int left1, int left2, double qd[2], double qd_dot[2],
                                double qd_ddot[2], char *why) {
    double pt[6];
    fb_waypoints_evaluate(w, t, pt);
    if (w->joint) {
        qd[0] = pt[0]; qd[1] = pt[1];
        qd_dot[0] = pt[2]; qd_dot[1] = pt[3];
        qd_ddot[0] = pt[4]; qd_ddot[1] = pt[5];
        return FB_OK;
    }
    return desired_of_point(p, pt, left1, left2, qd, qd_dot, qd_ddot, why);
}

FbStatus fb_point_of_active(const FiveBarParams *p, const double qd[2], int up, double e[2],
                            char *why) {
    double th12, th22, tips[4];
    FbStatus status = fb_passive_angles(p, qd[0], qd[1], up, &th12, &th22, why);
    if (status != FB_OK) return status;
    const double q[4] = {qd[0], qd[1], th12, th22};
    fb_chain_tips(p, q, tips);
    e[0] = tips[0];
    e[1] = tips[1];
    return FB_OK;
}

FbStatus fb_task_of_active(const FiveBarParams *p, const double qd[2], const double qd_dot[2],
                           const double qd_ddot[2], int up, double out[6], char *why) {
    double th11 = qd[0], th21 = qd[1], w11 = qd_dot[0], w21 = qd_dot[1], th12, th22, w12, w22;
    FbStatus status = fb_passive_angles(p, th11, th21, up, &th12, &th22, why);
    if (status != FB_OK) return status;
    const double q[4] = {th11, th21, th12, th22};
    status = fb_passive_rates(p, q, w11, w21, &w12, &w22, why);
    if (status != FB_OK) return status;
    double s11 = sin(th11), c11 = cos(th11), s21 = sin(th21), c21 = cos(th21);
    double s12 = sin(th12), c12 = cos(th12), s22 = sin(th22), c22 = cos(th22);
    /* E_i'' = (known part k_i) + l_i2 a_i2 (-s_i2, c_i2); E_1'' = E_2'' gives a12, a22 */
    double k1x = -p->l11 * s11 * qd_ddot[0] - p->l11 * c11 * w11 * w11 - p->l12 * c12 * w12 * w12;
    double k1y = p->l11 * c11 * qd_ddot[0] - p->l11 * s11 * w11 * w11 - p->l12 * s12 * w12 * w12;
    double k2x = -p->l21 * s21 * qd_ddot[1] - p->l21 * c21 * w21 * w21 - p->l22 * c22 * w22 * w22;
    double k2y = p->l21 * c21 * qd_ddot[1] - p->l21 * s21 * w21 * w21 - p->l22 * s22 * w22 * w22;
    double rx = k2x - k1x, ry = k2y - k1y;
    double det = p->l12 * p->l22 * sin(th12 - th22);
    double a12 = (-rx * p->l22 * c22 - ry * p->l22 * s22) / det;
    double tips[4];
    fb_chain_tips(p, q, tips);
    out[0] = tips[0];
    out[1] = tips[1];
    out[2] = -p->l11 * s11 * w11 - p->l12 * s12 * w12;
    out[3] = p->l11 * c11 * w11 + p->l12 * c12 * w12;
    out[4] = k1x - p->l12 * s12 * a12;
    out[5] = k1y + p->l12 * c12 * a12;
    return FB_OK;
}

/* reference.describe_place */
static void describe_place(const WaypointPath *w, double t, int number, char *out) {
    double pt[6];
    fb_waypoints_evaluate(w, t, pt);
    if (number > 0)
        format_message(out, MESSAGE_CAPACITY, w->joint ? MSG_WAYPOINT_JOINT : MSG_WAYPOINT_TASK,
                       number, t, pt[0], pt[1]);
    else
        format_message(out, MESSAGE_CAPACITY, w->joint ? MSG_PATH_AT_JOINT : MSG_PATH_AT_TASK, t,
                       pt[0], pt[1]);
}

/* one point of check_path_reachable: `number` > 0 names a waypoint; *found is the assembly
 * mode met so far (-1: none) */
static FbStatus check_path_point(const FiveBarParams *p, const WaypointPath *w, double t,
                                 int number, int left1, int left2, int up_assembly,
                                 double singularity_threshold, int *found, char *why) {
    char where[MESSAGE_CAPACITY], inner[MESSAGE_CAPACITY];
    double pt[6], th12 = NAN, th22 = NAN;
    describe_place(w, t, number, where);
    fb_waypoints_evaluate(w, t, pt);
    FbStatus status = FB_OK;
    if (!w->joint) {
        double half = 0.5 * p->base_distance;
        for (int chain = 1; chain <= 2; chain++) {
            double bx = chain == 1 ? -half : half;
            double l1 = chain == 1 ? p->l11 : p->l21, l2 = chain == 1 ? p->l12 : p->l22;
            double distance = hypot(pt[0] - bx, pt[1]);
            double near = fabs(l1 - l2), far = l1 + l2;
            if (!(near <= distance && distance <= far)) {
                format_message(why, MESSAGE_CAPACITY, MSG_PATH_OUTSIDE, where, chain,
                               distance, near, far);
                return FB_UNREACHABLE;
            }
            double th1;
            status = fb_chain_inverse_kinematics(p, chain, pt[0], pt[1],
                                                 chain == 1 ? left1 : left2, &th1,
                                                 chain == 1 ? &th12 : &th22, inner);
            if (status != FB_OK) {
                format_message(why, MESSAGE_CAPACITY, "{s}: {s}", where, inner);
                return status;
            }
        }
        double qd[2], qd_dot[2], qd_ddot[2];
        status = fb_desired_active_path(p, w, t, left1, left2, qd, qd_dot, qd_ddot,
                                        inner);
        if (status != FB_OK) {
            format_message(why, MESSAGE_CAPACITY, "{s}: {s}", where, inner);
            return status;
        }
    } else {
        status = fb_passive_angles(p, pt[0], pt[1], up_assembly, &th12, &th22, inner);
        if (status != FB_OK) {
            format_message(why, MESSAGE_CAPACITY, MSG_PATH_NOT_ASSEMBLED, where, inner);
            return status;
        }
    }
    double measure = sin(th22 - th12);
    if (fabs(measure) < singularity_threshold) {
        format_message(why, MESSAGE_CAPACITY, MSG_PATH_SINGULAR, where, fabs(measure),
                       singularity_threshold);
        return FB_SINGULAR;
    }
    int here = measure > 0.0;
    if (*found >= 0 && here != *found) {
        format_message(why, MESSAGE_CAPACITY, MSG_PATH_MODE_CHANGE, where);
        return FB_SINGULAR;
    }
    *found = here;
    return FB_OK;
}

FbStatus fb_check_path_reachable(const FiveBarParams *p, const WaypointPath *w, int left1,
                                 int left2, int up_assembly, double singularity_threshold,
                                 int *up, char *why) {
    const int per_segment = 64;
    int found = -1; /* none yet */
    FbStatus status = FB_OK;
    /* path.sample_times: every waypoint first, then per_segment - 1 interior points of each
     * segment in time order */
    for (int k = 0; k < w->n && status == FB_OK; k++)
        status = check_path_point(p, w, w->t[k], k + 1, left1, left2, up_assembly,
                                  singularity_threshold, &found, why);
    for (int k = 0; k + 1 < w->n && status == FB_OK; k++) {
        for (int j = 1; j < per_segment && status == FB_OK; j++) {
            double t = w->t[k] + (w->t[k + 1] - w->t[k]) * j / per_segment;
            status = check_path_point(p, w, t, 0, left1, left2, up_assembly,
                                      singularity_threshold, &found, why);
        }
    }
    if (status != FB_OK) return status;
    *up = found;
    return FB_OK;
}

FbStatus fb_check_reference_reachable(const FiveBarParams *p, const CircleReference *ref,
                                      int left1, int left2, double singularity_threshold,
                                      int *up, char *why) {
    const int samples = 720;
    int mode = -1; /* none yet */
    for (int k = 0; k <= samples; k++) {
        double a = TWO_PI * k / samples; /* = 2.0 * math.pi * k / samples */
        double t = ref->angular_rate != 0.0 ? (a - ref->phase) / ref->angular_rate : 0.0;
        double pt[6], qd[2], qd_dot[2], qd_ddot[2], th1, th12, th22;
        fb_reference_point(ref, t, pt);
        double x = pt[0], y = pt[1];
        char inner[MESSAGE_CAPACITY];
        FbStatus status = fb_desired_active(p, ref, t, left1, left2, qd, qd_dot, qd_ddot, inner);
        if (status == FB_UNREACHABLE) {
            format_message(why, MESSAGE_CAPACITY, MSG_REFERENCE_LEAVES, ref->center_x,
                           ref->center_y, ref->radius, x, y, inner);
            return FB_UNREACHABLE;
        }
        if (status != FB_OK) {
            memcpy(why, inner, MESSAGE_CAPACITY);
            return status;
        }
        fb_chain_inverse_kinematics(p, 1, x, y, left1, &th1, &th12, inner);
        fb_chain_inverse_kinematics(p, 2, x, y, left2, &th1, &th22, inner);
        double measure = sin(th22 - th12);
        if (fabs(measure) < singularity_threshold) {
            format_message(why, MESSAGE_CAPACITY, MSG_REFERENCE_SINGULAR, x, y, fabs(measure));
            return FB_SINGULAR;
        }
        int here = measure > 0.0;
        if (mode >= 0 && here != mode) {
            format_message(why, MESSAGE_CAPACITY, MSG_REFERENCE_MODE_CHANGE, x, y);
            return FB_SINGULAR;
        }
        mode = here;
        if (ref->angular_rate == 0.0) break;
    }
    *up = mode;
    return FB_OK;
}
