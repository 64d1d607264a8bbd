/* fmi2DoStep's communication-point checks (see step_check.h). */
#include <math.h>

#include "step_check.h"

fmi2Status check_communication_point(ModelInstance *m, double current_time, double step_size,
                                     double model_time, const char *bad_step,
                                     const char *not_following) {
    char text[MESSAGE_CAPACITY];
    if (bad_step != NULL
        && !(isfinite(current_time) && isfinite(step_size) && step_size > 0.0)) {
        format_message(text, sizeof text, bad_step, m->name, current_time, step_size);
        log_message(m, fmi2Error, text);
        return fmi2Discard;
    }
    /* fmax: 1.0 when current_time is NaN, as the Python side's max(1.0, nan) */
    if (fabs(current_time - model_time) > 1e-9 * fmax(1.0, fabs(current_time))) {
        format_message(text, sizeof text, not_following, m->name, current_time, model_time);
        log_message(m, fmi2Error, text);
        return fmi2Discard;
    }
    return fmi2OK;
}
