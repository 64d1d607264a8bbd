/* The five-bar's closed-form kinematics and reference in C.
 *
 * A line-by-line mirror of fmu_src/model/{parameters,kinematics,reference,trajectory}.py
 * (same formulas, same order of floating-point operations, same checks and messages), held
 * to the Python model by tests/test_native_model.py at thousands of random states, and to
 * the generic closure, S(q) and task Newton of fmu_src/robots/fivebar.xml at asymmetric
 * robots and circles by tests/test_fivebar_fast_paths.py (the five-bar's fast path, which
 * issue 17 allows only so held). The parameter list itself is generated from the Python
 * dataclass (five_bar_parameters.h). No dynamics are here: five_bar_control.c runs the
 * controller's generated from fivebar.xml, and the plant is the generic plant of
 * fivebar.xml; the retired plant's hand-written dynamics, chain inertia constants and
 * closure Newton live with it in benchmarks/c/handwritten_plant/.
 *
 * Functions that can fail return a FbStatus and write the reason into `why`
 * (MESSAGE_CAPACITY bytes), as the Python model raises an exception with that text.
 */
#ifndef FIVEBAR_FIVE_BAR_H
#define FIVEBAR_FIVE_BAR_H

#include "five_bar_parameters.h"
#include "text_format.h"

typedef enum { /* the Python model's exception classes (fmu_src/model/errors.py) */
    FB_OK = 0,
    FB_MODEL_ERROR,   /* ModelError, InvalidParameter */
    FB_UNREACHABLE,   /* UnreachablePose */
    FB_SINGULAR       /* SingularConfiguration */
} FbStatus;

typedef struct {
#define FB_FIELD(name, unit) double name;
    FB_PARAMETERS(FB_FIELD)
#undef FB_FIELD
} FiveBarParams; /* the parameters alone: nothing here is derived from the masses */

typedef struct {
    double center_x, center_y, radius, angular_rate, phase;
} CircleReference;

/* trajectory.py's WaypointPath: rest-to-rest quintic segments through n points (a_k, b_k)
 * reached at times t_k; (a, b) = (x, y) in task space, (th11, th21) in joint space */
#define FB_MAX_WAYPOINTS 8
typedef struct {
    int n, joint;
    double t[FB_MAX_WAYPOINTS], a[FB_MAX_WAYPOINTS], b[FB_MAX_WAYPOINTS];
} WaypointPath;

#define TWO_PI 6.283185307179586

/* Python's min(a, b) and max(a, b): the first argument unless the second is smaller
 * (larger); so a NaN second argument is never chosen. */
static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double py_max(double a, double b) { return b > a ? b : a; }

/* parameters.py's checks (the values as given; the retired plant derives its chain inertia
 * constants itself, benchmarks/c/handwritten_plant/five_bar_dynamics.h) */
FbStatus fb_make_parameters(FiveBarParams *p, const double values[FB_N_PARAMETERS], char *why);

/* kinematics.py */
FbStatus fb_passive_directions(const FiveBarParams *p, double s11, double c11, double s21,
                               double c21, int up, double dir[4], char *why);
FbStatus fb_passive_angles(const FiveBarParams *p, double th11, double th21, int up,
                           double *th12, double *th22, char *why);
FbStatus fb_passive_rates(const FiveBarParams *p, const double q[4], double w11, double w21,
                          double *w12, double *w22, char *why);
void fb_elbows(const FiveBarParams *p, double th11, double th21, double a[4]);
void fb_chain_tips(const FiveBarParams *p, const double q[4], double e[4]);

/* reference.py; working modes: 1 = "left", 0 = "right" */
FbStatus fb_make_reference(CircleReference *ref, const double values[5], char *why);
void fb_reference_point(const CircleReference *ref, double t, double point[6]);
FbStatus fb_chain_inverse_kinematics(const FiveBarParams *p, int chain, double x, double y,
                                     int left, double *th1, double *th2, char *why);
FbStatus fb_desired_active(const FiveBarParams *p, const CircleReference *ref, double t,
                           int left1, int left2, double qd[2], double qd_dot[2],
                           double qd_ddot[2], char *why);
FbStatus fb_check_reference_reachable(const FiveBarParams *p, const CircleReference *ref,
                                      int left1, int left2, double singularity_threshold,
                                      int *up, char *why);

/* trajectory.py and reference.py's path functions */
FbStatus fb_make_waypoints(WaypointPath *w, int n, int joint, const double t[], const double a[],
                           const double b[], char *why);
void fb_waypoints_evaluate(const WaypointPath *w, double t, double out[6]); /* (p, p', p'') */
FbStatus fb_desired_active_path(const FiveBarParams *p, const WaypointPath *w, double t,
                                int left1, int left2, double qd[2], double qd_dot[2],
                                double qd_ddot[2], char *why);
FbStatus fb_check_path_reachable(const FiveBarParams *p, const WaypointPath *w, int left1,
                                 int left2, int up_assembly, double singularity_threshold,
                                 int *up, char *why);
/* E of the desired active angles in the given assembly mode (reference.point_of_active) */
FbStatus fb_point_of_active(const FiveBarParams *p, const double qd[2], int up, double e[2],
                            char *why);

/* reference.task_of_active: (x, y, x', y', x'', y'') of the end effector moving with the
 * active angles, rates and accelerations, assembled in the given mode */
FbStatus fb_task_of_active(const FiveBarParams *p, const double qd[2], const double qd_dot[2],
                           const double qd_ddot[2], int up, double out[6], char *why);

/* control.py's law: five_bar_control.h (on the dynamics generated from fivebar.xml) */

#endif
