/* fmi2DoStep's communication-point checks, shared by the models that keep their own time
 * (plant_model.c, controller_model.c, trajectory_model.c). Each model passes its own
 * messages.h templates, so that the text names the FMU as its Python slave does. */
#ifndef FIVEBAR_STEP_CHECK_H
#define FIVEBAR_STEP_CHECK_H

#include "fmi2_glue.h"

/* fmi2OK when the step may be taken; else the cause is logged at status Error and the result
 * is fmi2Discard (the model's state stays at the start of the step, as the master expects).
 * bad_step (fields: name, t, h): current_time and step_size must be finite and step_size
 * positive; NULL skips this check (the plant's DAE step reports a bad step itself).
 * not_following (fields: name, t, model_time): current_time must be the model's own time,
 * to 1e-9 relative (the Python slaves use the same tolerance). */
fmi2Status check_communication_point(ModelInstance *m, double current_time, double step_size,
                                     double model_time, const char *bad_step,
                                     const char *not_following);

#endif
