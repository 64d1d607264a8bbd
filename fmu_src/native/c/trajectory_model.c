/* FiveBarTrajectory: the five-bar's reference and its derivatives, task and joint space.
 *
 * A mirror of fmu_src/trajectory_slave.py: the outputs depend on time only and are computed
 * at the trajectory's current time; fmi2DoStep only advances time.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_glue.h"
#include "messages.h"
#include "reference_config.h"
#include "step_check.h"

static int parse_working_mode(const char *text) {
    return strcmp(text, "left") == 0 ? 1 : strcmp(text, "right") == 0 ? 0 : -1;
}

static FbStatus configure(ModelInstance *m, char *why) {
    ModelData *c = &m->data.model;
    const double *r = m->data.real;
    static const int parameter_vrs[FB_N_PARAMETERS] = PARAMETER_VRS;
    double values[FB_N_PARAMETERS];
    for (int i = 0; i < FB_N_PARAMETERS; i++) values[i] = r[parameter_vrs[i]];
    FbStatus status = fb_make_parameters(&c->params, values, why);
    if (status != FB_OK) return status;
    const double ref[5] = {r[vr_center_x], r[vr_center_y], r[vr_radius], r[vr_angular_rate],
                           r[vr_phase]};
    if ((status = fb_make_reference(&c->reference, ref, why)) != FB_OK) return status;
    if (strcmp(m->data.string[vr_reference_kind - STRING_VR_OFFSET], "external") == 0) {
        format_message(why, MESSAGE_CAPACITY, MSG_TRAJECTORY_EXTERNAL);
        return FB_MODEL_ERROR;
    }
    if ((status = read_path(m, &c->kind, &c->path, why)) != FB_OK) return status;
    const char *assembly = m->data.string[vr_assembly_mode - STRING_VR_OFFSET];
    const char *mode1 = m->data.string[vr_working_mode1 - STRING_VR_OFFSET];
    const char *mode2 = m->data.string[vr_working_mode2 - STRING_VR_OFFSET];
    if (strcmp(assembly, "up") != 0 && strcmp(assembly, "down") != 0) {
        format_message(why, MESSAGE_CAPACITY, MSG_ASSEMBLY_MODE, assembly);
        return FB_MODEL_ERROR;
    }
    double threshold = r[vr_singularity_threshold];
    if (!(isfinite(threshold) && 0.0 < threshold && threshold < 1.0)) {
        format_message(why, MESSAGE_CAPACITY, MSG_CONTROLLER_THRESHOLD, threshold);
        return FB_MODEL_ERROR;
    }
    c->up = strcmp(assembly, "up") == 0;
    static const char *const mode_names[2] = {"working_mode1", "working_mode2"};
    const char *modes[2] = {mode1, mode2};
    for (int k = 0; k < 2; k++) {
        if (parse_working_mode(modes[k]) < 0) {
            format_message(why, MESSAGE_CAPACITY, MSG_WORKING_MODE, mode_names[k], modes[k]);
            return FB_MODEL_ERROR;
        }
    }
    c->left1 = parse_working_mode(mode1);
    c->left2 = parse_working_mode(mode2);
    int ref_up;
    if (c->kind == KIND_CIRCLE)
        status = fb_check_reference_reachable(&c->params, &c->reference, c->left1, c->left2,
                                              threshold, &ref_up, why);
    else
        status = fb_check_path_reachable(&c->params, &c->path, c->left1, c->left2, c->up,
                                         threshold, &ref_up, why);
    if (status != FB_OK) return status;
    if (ref_up != c->up) {
        format_message(why, MESSAGE_CAPACITY, MSG_MODES_DISAGREE, mode1, mode2,
                       ref_up ? "up" : "down", assembly);
        return FB_MODEL_ERROR;
    }
    return FB_OK;
}

static fmi2Status ensure_configured(ModelInstance *m) {
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    if (m->data.model.config_valid) return fmi2OK;
    if (configure(m, why) != FB_OK) {
        format_message(text, sizeof text, MSG_TRAJECTORY_SETUP, m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    m->data.model.config_valid = 1;
    return fmi2OK;
}

fmi2Status model_instantiate(ModelInstance *m) {
    (void)m; /* resources/reference.csv's values are the start values already */
    return fmi2OK;
}

void model_reset(ModelInstance *m) {
    memset(&m->data.model, 0, sizeof m->data.model);
}

void model_changed(ModelInstance *m, fmi2ValueReference vr) {
    (void)vr; /* parameters only */
    m->data.model.config_valid = 0;
    m->data.model.outputs_valid = 0;
}

fmi2Status model_update_outputs(ModelInstance *m) {
    ModelData *c = &m->data.model;
    if (c->outputs_valid) return fmi2OK;
    fmi2Status status = ensure_configured(m);
    if (status != fmi2OK) return status;
    double *r = m->data.real, t = c->time;
    double qd[2], qd_dot[2], qd_ddot[2], task[6];
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    /* reference.task_and_joint */
    FbStatus fb;
    if (c->kind == KIND_CIRCLE)
        fb = fb_desired_active(&c->params, &c->reference, t, c->left1, c->left2, qd, qd_dot,
                               qd_ddot, why);
    else
        fb = fb_desired_active_path(&c->params, &c->path, t, c->left1, c->left2, qd, qd_dot,
                                    qd_ddot, why);
    if (fb == FB_OK) {
        if (c->kind == KIND_JOINT)
            fb = fb_task_of_active(&c->params, qd, qd_dot, qd_ddot, c->up, task, why);
        else if (c->kind == KIND_CIRCLE)
            fb_reference_point(&c->reference, t, task);
        else
            fb_waypoints_evaluate(&c->path, t, task);
    }
    if (fb != FB_OK) {
        format_message(text, sizeof text, MSG_CONTROLLER_AT, m->name, t, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    r[vr_x_d] = task[0]; r[vr_y_d] = task[1];
    r[vr_vx_d] = task[2]; r[vr_vy_d] = task[3];
    r[vr_ax_d] = task[4]; r[vr_ay_d] = task[5];
    r[vr_theta11_d] = qd[0]; r[vr_theta21_d] = qd[1];
    r[vr_omega11_d] = qd_dot[0]; r[vr_omega21_d] = qd_dot[1];
    r[vr_alpha11_d] = qd_ddot[0]; r[vr_alpha21_d] = qd_ddot[1];
    c->outputs_valid = 1;
    return fmi2OK;
}

fmi2Status model_setup_experiment(ModelInstance *m, double start_time) {
    m->data.model.time = start_time;
    m->data.model.outputs_valid = 0;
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
                                                  MSG_TRAJECTORY_NOT_FOLLOWING);
    if (status != fmi2OK) return status;
    if (ensure_configured(m) != fmi2OK) return fmi2Error;
    c->time = current_time + step_size;
    c->outputs_valid = 0;
    return fmi2OK;
}
