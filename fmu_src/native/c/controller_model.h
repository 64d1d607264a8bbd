/* FiveBarController's own state (part of the FMU state, see fmi2_glue.h). */
#ifndef FIVEBAR_CONTROLLER_MODEL_H
#define FIVEBAR_CONTROLLER_MODEL_H

#include "five_bar.h"

#define N_CHECK_KEY (FB_N_PARAMETERS + 6)

typedef struct {
    double time;
    int config_valid; /* (params, reference, gains) built from the parameters on need */
    FiveBarParams params;
    CircleReference reference;
    double kp[4], kv[4]; /* row-major */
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
