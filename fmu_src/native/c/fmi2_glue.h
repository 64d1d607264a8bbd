/* The FMI 2.0 co-simulation glue shared by both FMUs (in the style of the Modelica Reference
 * FMUs): fmi2_glue.c implements every fmi2* function once, checks the lifecycle state and
 * the value references, and calls the model callbacks below, which each model file
 * (plant_model.c, controller_model.c) implements. Models never name an fmi2* function.
 */
#ifndef FIVEBAR_FMI2_GLUE_H
#define FIVEBAR_FMI2_GLUE_H

#include "fmi2Functions.h"
#include "model_config.h" /* generated: identity, value references, variable table */
#include "text_format.h"

typedef enum { /* lifecycle states; each fmi2 function lists the ones it is allowed in */
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION_MODE = 1 << 1,
    STATE_STEP_COMPLETE = 1 << 2, /* also after a discarded step: the state before it */
    STATE_TERMINATED = 1 << 3
} ModelState;

/* Everything fmi2GetFMUstate saves: plain data, no pointers, so a copy is a memcpy and the
 * serialised form is its bytes. */
typedef struct {
    ModelState state;
    int initialised; /* fmi2ExitInitializationMode succeeded: fixed parameters are frozen */
    double real[N_REALS];
    char string[N_STRINGS_ALLOCATED][STRING_CAPACITY];
    ModelData model; /* the model file's own state (plant_model.h, controller_model.h) */
} InstanceData;

typedef struct {
    char *name;
    char *resources; /* directory of the FMU's resources, decoded from the URI (or NULL) */
    fmi2CallbackFunctions callbacks;
    int logging_on;
    double start_real[N_REALS]; /* what fmi2Reset restores: start values, gains.json */
    InstanceData data;
} ModelInstance;

/* logging: the category follows pythonfmu's (logStatusError, ..., logAll) */
void log_message(ModelInstance *m, fmi2Status status, const char *text);

/* ---- model callbacks ---- */
/* after the start values are in m->start_real: adjust them from resources (gains.json) */
fmi2Status model_instantiate(ModelInstance *m);
/* m->data.real and strings hold the start values: set up the model's own state */
void model_reset(ModelInstance *m);
/* a Real or String input or parameter was set */
void model_changed(ModelInstance *m, fmi2ValueReference vr);
/* fill every output into m->data.real (cached by the model until something changes) */
fmi2Status model_update_outputs(ModelInstance *m);
fmi2Status model_setup_experiment(ModelInstance *m, double start_time);
fmi2Status model_exit_initialization(ModelInstance *m);
fmi2Status model_do_step(ModelInstance *m, double current_time, double step_size);

#endif
