/* FiveBarController's own state (part of the FMU state, see fmi2_glue.h). */
#ifndef FIVEBAR_CONTROLLER_MODEL_H
#define FIVEBAR_CONTROLLER_MODEL_H

#include "five_bar_control.h"

/* the key of the reference check: the parameters, the circle (5), the threshold, the kind,
 * the assembly mode, the waypoint count and the waypoints (t, a, b) */
#define N_CHECK_KEY (FB_N_PARAMETERS + 9 + 3 * FB_MAX_WAYPOINTS)


typedef struct {
    double time;
    int config_valid; /* (params, reference, gains) built from the parameters on need */
    FiveBarParams params;
    CircleReference reference;
    int kind; /* KIND_* */
    WaypointPath path; /* kinds waypoints and joint */
    double kp[4], kv[4], ki[4]; /* row-major */
    int integral_on; /* some Ki != 0: do_step advances the integral */
    double integral[2]; /* z = int(e) dt, part of the FMU state */
    int saturated; /* the last outputs clipped a torque at tau_max: z is held */
    int up, left1, left2;
    /* what check_reference_reachable last accepted: the geometry, the reference, the
     * threshold and the working modes (redone only when one of them changes) */
    int checked_valid;
    double checked_key[N_CHECK_KEY];
    char checked_modes[2][STRING_CAPACITY];
    int outputs_valid;
    int fault_logged;
} ModelData;

#endif
