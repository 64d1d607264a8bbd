/* FiveBarController: computed torque with full 2x2 gains on the reduced model.
 *
 * A mirror of fmu_src/controller_slave.py: the torque is a direct-feedthrough output computed
 * from the current inputs at the controller's current time; fmi2DoStep only advances time.
 * The internal default gains are read from resources/gains.json at instantiation (the file
 * `fivebar design` rewrites), as the Python slave does.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_glue.h"
#include "json_numbers.h"
#include "messages.h"
#include "reference_config.h"
#include "step_check.h"

static const fmi2ValueReference GAIN_VRS[8] = {vr_Kp_1_1, vr_Kp_1_2, vr_Kp_2_1, vr_Kp_2_2,
                                               vr_Kv_1_1, vr_Kv_1_2, vr_Kv_2_1, vr_Kv_2_2};
static const char *const GAIN_NAMES[8] = {"Kp[1,1]", "Kp[1,2]", "Kp[2,1]", "Kp[2,2]",
                                          "Kv[1,1]", "Kv[1,2]", "Kv[2,1]", "Kv[2,2]"};
static const fmi2ValueReference KI_VRS[4] = {vr_Ki_1_1, vr_Ki_1_2, vr_Ki_2_1, vr_Ki_2_2};
static const char *const KI_NAMES[4] = {"Ki[1,1]", "Ki[1,2]", "Ki[2,1]", "Ki[2,2]"};
static const fmi2ValueReference EXTERNAL_VRS[6] = {vr_theta11_d, vr_theta21_d, vr_omega11_d,
                                                   vr_omega21_d, vr_alpha11_d, vr_alpha21_d};
static const char *const EXTERNAL_NAMES[6] = {"theta11_d", "theta21_d", "omega11_d",
                                              "omega21_d", "alpha11_d", "alpha21_d"};

/* ------------------------------------------------------------------ resources/gains.json */
/* {"Kp": [[a, b], [c, d]], "Kv": [[...], [...]]}: the matrix named key, row-major */
static int parse_matrix(const char *text, const char *key, double out[4]) {
    const char *s = json_find_key(text, key);
    return s != NULL && json_number_rows(json_expect(s, ':'), 2, 2, out) != NULL;
}

static fmi2Status read_default_gains(ModelInstance *m) {
    if (m->resources == NULL) return fmi2OK; /* no resources: the start values stand */
    size_t size = strlen(m->resources) + sizeof "/gains.json";
    char *path = malloc(size);
    if (path == NULL) return fmi2Error;
    snprintf(path, size, "%s/gains.json", m->resources);
    FILE *f = fopen(path, "rb");
    if (f == NULL) { /* like the Python slave: no file, the baseline gains */
        free(path);
        return fmi2OK;
    }
    char text[4096], message[MESSAGE_CAPACITY];
    size_t n = fread(text, 1, sizeof text - 1, f);
    fclose(f);
    text[n] = '\0';
    double kp[4], kv[4];
    if (!parse_matrix(text, "Kp", kp) || !parse_matrix(text, "Kv", kv)) {
        format_message(message, sizeof message, MSG_GAINS_FILE, m->name, path,
                       "expected {\"Kp\": [[., .], [., .]], \"Kv\": [[., .], [., .]]}");
        log_message(m, fmi2Error, message);
        free(path);
        return fmi2Error;
    }
    double ki[4] = {0.0, 0.0, 0.0, 0.0};
    if (json_find_key(text, "Ki") != NULL && !parse_matrix(text, "Ki", ki)) {
        format_message(message, sizeof message, MSG_GAINS_FILE, m->name, path,
                       "expected \"Ki\": [[., .], [., .]]");
        log_message(m, fmi2Error, message);
        free(path);
        return fmi2Error;
    }
    free(path);
    for (int k = 0; k < 4; k++) {
        m->start_real[GAIN_VRS[k]] = kp[k];
        m->start_real[GAIN_VRS[4 + k]] = kv[k];
        m->start_real[KI_VRS[k]] = ki[k]; /* no "Ki" in the file: 0, as in the Python slave */
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------ set-up (_configure) */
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
    if ((status = read_path(m, &c->kind, &c->path, why)) != FB_OK) return status;
    for (int k = 0; k < 8; k++) {
        if (!isfinite(r[GAIN_VRS[k]])) {
            format_message(why, MESSAGE_CAPACITY, MSG_GAIN_NOT_FINITE, GAIN_NAMES[k],
                           r[GAIN_VRS[k]]);
            return FB_MODEL_ERROR;
        }
        (k < 4 ? c->kp : c->kv)[k % 4] = r[GAIN_VRS[k]];
    }
    c->integral_on = 0;
    for (int k = 0; k < 4; k++) {
        if (!isfinite(r[KI_VRS[k]])) {
            format_message(why, MESSAGE_CAPACITY, MSG_GAIN_NOT_FINITE, KI_NAMES[k],
                           r[KI_VRS[k]]);
            return FB_MODEL_ERROR;
        }
        c->ki[k] = r[KI_VRS[k]];
        c->integral_on |= c->ki[k] != 0.0;
    }
    const char *assembly = m->data.string[vr_assembly_mode - STRING_VR_OFFSET];
    const char *mode1 = m->data.string[vr_working_mode1 - STRING_VR_OFFSET];
    const char *mode2 = m->data.string[vr_working_mode2 - STRING_VR_OFFSET];
    if (strcmp(assembly, "up") != 0 && strcmp(assembly, "down") != 0) {
        format_message(why, MESSAGE_CAPACITY, MSG_ASSEMBLY_MODE, assembly);
        return FB_MODEL_ERROR;
    }
    static const char *const finite_names[3] = {"tau_max", "singularity_threshold", "fault_time"};
    const double finite_values[3] = {r[vr_tau_max], r[vr_singularity_threshold],
                                     r[vr_fault_time]};
    for (int k = 0; k < 3; k++) {
        if (!isfinite(finite_values[k])) {
            format_message(why, MESSAGE_CAPACITY, MSG_CONTROLLER_NOT_FINITE, finite_names[k],
                           finite_values[k]);
            return FB_MODEL_ERROR;
        }
    }
    if (r[vr_tau_max] < 0.0) {
        format_message(why, MESSAGE_CAPACITY, MSG_TAU_MAX, r[vr_tau_max]);
        return FB_MODEL_ERROR;
    }
    double threshold = r[vr_singularity_threshold];
    if (!(0.0 < threshold && threshold < 1.0)) {
        format_message(why, MESSAGE_CAPACITY, MSG_CONTROLLER_THRESHOLD, threshold);
        return FB_MODEL_ERROR;
    }
    c->up = strcmp(assembly, "up") == 0;
    /* the reachability check samples a whole revolution: only redo it when the geometry,
     * the reference or the modes changed (not when a tunable gain did) */
    double key[N_CHECK_KEY];
    memset(key, 0, sizeof key);
    memmove(key, values, sizeof values);
    memmove(key + FB_N_PARAMETERS, ref, sizeof ref);
    double *tail = key + FB_N_PARAMETERS + 5;
    tail[0] = threshold;
    tail[1] = c->kind;
    tail[2] = c->up;
    tail[3] = c->path.n;
    memmove(tail + 4, c->path.t, sizeof c->path.t);
    memmove(tail + 4 + FB_MAX_WAYPOINTS, c->path.a, sizeof c->path.a);
    memmove(tail + 4 + 2 * FB_MAX_WAYPOINTS, c->path.b, sizeof c->path.b);
    int same = c->checked_valid && strcmp(c->checked_modes[0], mode1) == 0
               && strcmp(c->checked_modes[1], mode2) == 0;
    for (int k = 0; same && k < N_CHECK_KEY; k++) same = key[k] == c->checked_key[k];
    if (!same && c->kind != KIND_EXTERNAL) {
        static const char *const mode_names[2] = {"working_mode1", "working_mode2"};
        const char *modes[2] = {mode1, mode2};
        for (int k = 0; k < 2; k++) {
            if (parse_working_mode(modes[k]) < 0) {
                format_message(why, MESSAGE_CAPACITY, MSG_WORKING_MODE, mode_names[k], modes[k]);
                return FB_MODEL_ERROR;
            }
        }
        int ref_up;
        if (c->kind == KIND_CIRCLE)
            status = fb_check_reference_reachable(&c->params, &c->reference,
                                                  parse_working_mode(mode1),
                                                  parse_working_mode(mode2), threshold, &ref_up,
                                                  why);
        else
            status = fb_check_path_reachable(&c->params, &c->path, parse_working_mode(mode1),
                                             parse_working_mode(mode2), c->up, threshold,
                                             &ref_up, why);
        if (status != FB_OK) return status;
        if (ref_up != c->up) {
            format_message(why, MESSAGE_CAPACITY, MSG_MODES_DISAGREE, mode1, mode2,
                           ref_up ? "up" : "down", assembly);
            return FB_MODEL_ERROR;
        }
        memmove(c->checked_key, key, sizeof key);
        snprintf(c->checked_modes[0], STRING_CAPACITY, "%s", mode1);
        snprintf(c->checked_modes[1], STRING_CAPACITY, "%s", mode2);
        c->checked_valid = 1;
    }
    c->left1 = parse_working_mode(mode1);
    c->left2 = parse_working_mode(mode2);
    return FB_OK;
}

static fmi2Status ensure_configured(ModelInstance *m) {
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    if (m->data.model.config_valid) return fmi2OK;
    if (configure(m, why) != FB_OK) {
        format_message(text, sizeof text, MSG_CONTROLLER_SETUP, m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    m->data.model.config_valid = 1;
    return fmi2OK;
}

/* ------------------------------------------------------------------ model callbacks */
fmi2Status model_instantiate(ModelInstance *m) {
    return read_default_gains(m);
}

void model_reset(ModelInstance *m) {
    memset(&m->data.model, 0, sizeof m->data.model);
}

void model_changed(ModelInstance *m, fmi2ValueReference vr) {
    /* direct feedthrough: the torque follows the inputs at once */
    if ((vr >= STRING_VR_OFFSET && vr < STRING_VR_OFFSET + N_STRINGS)
        || REAL_VARIABLES[vr].causality == CAUSALITY_PARAMETER)
        m->data.model.config_valid = 0;
    m->data.model.outputs_valid = 0;
}

fmi2Status model_update_outputs(ModelInstance *m) {
    ModelData *c = &m->data.model;
    if (c->outputs_valid) return fmi2OK;
    fmi2Status status = ensure_configured(m);
    if (status != fmi2OK) return status;
    double *r = m->data.real, t = c->time;
    double qd[2], qd_dot[2], qd_ddot[2], out[FB_N_CONTROL], point[6];
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    const double q[2] = {r[vr_theta11], r[vr_theta21]}, w[2] = {r[vr_omega11], r[vr_omega21]};
    FbStatus fb = FB_OK;
    if (c->kind == KIND_CIRCLE) {
        fb = fb_desired_active(&c->params, &c->reference, t, c->left1, c->left2, qd, qd_dot,
                               qd_ddot, why);
    } else if (c->kind == KIND_EXTERNAL) {
        for (int k = 0; k < 6 && fb == FB_OK; k++) {
            if (!isfinite(r[EXTERNAL_VRS[k]])) {
                format_message(why, MESSAGE_CAPACITY, MSG_EXTERNAL_NOT_FINITE, EXTERNAL_NAMES[k],
                               r[EXTERNAL_VRS[k]]);
                fb = FB_MODEL_ERROR;
            }
        }
        qd[0] = r[vr_theta11_d]; qd[1] = r[vr_theta21_d];
        qd_dot[0] = r[vr_omega11_d]; qd_dot[1] = r[vr_omega21_d];
        qd_ddot[0] = r[vr_alpha11_d]; qd_ddot[1] = r[vr_alpha21_d];
    } else {
        fb = fb_desired_active_path(&c->params, &c->path, t, c->left1, c->left2, qd, qd_dot,
                                    qd_ddot, why);
    }
    /* -Ki z enters as q~d'' + Ki z - u_PD (control.py computes it in the same order) */
    const double *ki = c->ki, *z = c->integral;
    double kiz1 = ki[0] * z[0] + ki[1] * z[1], kiz2 = ki[2] * z[0] + ki[3] * z[1];
    const double shifted[2] = {qd_ddot[0] + kiz1, qd_ddot[1] + kiz2};
    if (fb == FB_OK)
        fb = fb_computed_torque(&c->params, c->kp, c->kv, q, w, qd, qd_dot, shifted, c->up,
                                r[vr_tau_max], r[vr_singularity_threshold], out, why);
    if (fb != FB_OK) {
        format_message(text, sizeof text, MSG_CONTROLLER_AT, m->name, t, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    out[6] -= kiz1;
    out[7] -= kiz2;
    double tau1 = out[0], tau2 = out[1];
    /* clipped exactly when the unclipped torque reached tau_max (control.py's rule) */
    c->saturated = r[vr_tau_max] > 0.0
                   && (fabs(tau1) >= r[vr_tau_max] || fabs(tau2) >= r[vr_tau_max]);
    if (0.0 <= r[vr_fault_time] && r[vr_fault_time] <= t + 1e-12) {
        if (!c->fault_logged) {
            format_message(text, sizeof text, MSG_FAULT, m->name, t, r[vr_fault_time]);
            log_message(m, fmi2Warning, text);
            c->fault_logged = 1;
        }
        tau1 = tau2 = NAN;
    }
    if (c->kind == KIND_CIRCLE) {
        fb_reference_point(&c->reference, t, point);
    } else if (c->kind == KIND_WAYPOINTS) {
        fb_waypoints_evaluate(&c->path, t, point);
    } else if (fb_point_of_active(&c->params, qd, c->up, point, why) != FB_OK) {
        format_message(text, sizeof text, MSG_CONTROLLER_AT, m->name, t, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    r[vr_tau1] = tau1;
    r[vr_tau2] = tau2;
    r[vr_theta11_ref] = qd[0];
    r[vr_theta21_ref] = qd[1];
    r[vr_omega11_ref] = qd_dot[0];
    r[vr_omega21_ref] = qd_dot[1];
    r[vr_error1] = out[2];
    r[vr_error2] = out[3];
    r[vr_error_rate1] = out[4];
    r[vr_error_rate2] = out[5];
    r[vr_u1] = out[6];
    r[vr_u2] = out[7];
    r[vr_x_ref] = point[0];
    r[vr_y_ref] = point[1];
    c->outputs_valid = 1;
    return fmi2OK;
}

fmi2Status model_setup_experiment(ModelInstance *m, double start_time) {
    m->data.model.time = start_time;
    m->data.model.integral[0] = m->data.model.integral[1] = 0.0;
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
                                                  MSG_CONTROLLER_NOT_FOLLOWING);
    if (status != fmi2OK) return status;
    if (ensure_configured(m) != fmi2OK) return fmi2Error;
    if (c->integral_on) {
        /* z += h e(t_k), held while a torque is clipped (conditional-integration
         * anti-windup); the outputs at t_k are the ones the torque used */
        if (model_update_outputs(m) != fmi2OK) return fmi2Discard;
        if (!c->saturated) {
            c->integral[0] = c->integral[0] + step_size * m->data.real[vr_error1];
            c->integral[1] = c->integral[1] + step_size * m->data.real[vr_error2];
        }
    }
    c->time = current_time + step_size;
    c->outputs_valid = 0;
    return fmi2OK;
}
