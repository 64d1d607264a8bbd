/* FiveBarTrajectory's own state (part of the FMU state, see fmi2_glue.h). */
#ifndef FIVEBAR_TRAJECTORY_MODEL_H
#define FIVEBAR_TRAJECTORY_MODEL_H

#include "five_bar.h"

typedef struct {
    double time;
    int config_valid; /* (params, reference) built from the parameters on need */
    FiveBarParams params;
    CircleReference reference;
    int kind; /* KIND_* of reference_config.h */
    WaypointPath path;
    int up, left1, left2;
    int outputs_valid;
} ModelData;

#endif
