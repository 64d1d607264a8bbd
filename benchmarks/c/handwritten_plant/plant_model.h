/* FiveBarPlant's own state (part of the FMU state, see fmi2_glue.h). */
#ifndef FIVEBAR_PLANT_MODEL_H
#define FIVEBAR_PLANT_MODEL_H

#include "five_bar_dynamics.h"

/* fmu_src/model/simulation.py, FiveBarDAE: the integrator's state */
typedef struct {
    FiveBarParams params;
    ChainInertia inertia; /* from params (fb_chain_inertia) */
    double tolerance, singularity_threshold;
    double time;
    double y[4]; /* (theta11, theta21, omega11, omega21) */
    int mode_up;
    double passive[2]; /* last passive angles, for continuous (unwrapped) output */
    double h;          /* internal step carried across communication steps */
    double held_tau[2];
    int terms_valid;   /* terms0 are the reduced terms at y (from the outputs) */
    double terms0[5];
} PlantDae;

typedef struct {
    int have_dae; /* built from the parameters on first need (init mode or later) */
    int outputs_valid;
    double start_time;
    PlantDae dae;
} ModelData;

#endif
