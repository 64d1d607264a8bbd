/* The FMI callbacks of a robot plant whose variables are a contract (contract_plant.h): every
 * contract quantity is a linear map of the generic DAE's (robot_plant.c) -- contract
 * parameters -> the file's parameters, contract starts -> qpos and qvel, the DAE's output
 * slots -> contract outputs -- with the contract's own checks and messages, all from the
 * tables of contract_config.h. No robot's formula is written here.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_glue.h"
#include "messages.h"
#include "step_check.h"
#include "contract_config.h"

#define TIME_RESOLUTION 1e-12 /* the contract's refusal of a step below it (as the DAE's) */

static inline double max_(double a, double b) { return b > a ? b : a; }

/* the contract's checks of its parameters, in its order: every value finite, then the
 * positive ones, then the ones that must not be negative */
static int check_parameters(const double *r, char *why) {
    for (int i = 0; i < CT_N_PARAMETERS; i++) {
        double v = r[CT_PARAMETER_VRS[i]];
        if (!isfinite(v)) {
            format_message(why, MESSAGE_CAPACITY, MSG_PARAMETER_NOT_FINITE,
                           CT_PARAMETER_NAMES[i], v, CT_PARAMETER_UNITS[i]);
            return 0;
        }
    }
    for (int k = 0; k < CT_N_POSITIVE; k++) {
        int i = CT_POSITIVE_ORDER[k];
        double v = r[CT_PARAMETER_VRS[i]];
        if (v <= 0.0) {
            format_message(why, MESSAGE_CAPACITY, MSG_PARAMETER_NOT_POSITIVE,
                           CT_PARAMETER_NAMES[i], v, CT_PARAMETER_UNITS[i]);
            return 0;
        }
    }
    for (int k = 0; k < CT_N_NONNEGATIVE; k++) {
        int i = CT_NONNEGATIVE_ORDER[k];
        double v = r[CT_PARAMETER_VRS[i]];
        if (v < 0.0) {
            format_message(why, MESSAGE_CAPACITY, MSG_PARAMETER_NEGATIVE, CT_PARAMETER_NAMES[i],
                           v, CT_PARAMETER_UNITS[i]);
            return 0;
        }
    }
    return 1;
}

/* out[row] = base[row] + sum of coef * value[column] over the terms of that row */
static void linear_map(int n_rows, const double *base, int n_terms, const int (*index)[2],
                       const double *coef, const double *value, double *out) {
    for (int i = 0; i < n_rows; i++) out[i] = base ? base[i] : 0.0;
    for (int k = 0; k < n_terms; k++) out[index[k][0]] += coef[k] * value[index[k][1]];
}

static void append_(char *text, size_t size, const char *piece) {
    size_t used = strlen(text);
    snprintf(text + used, size - used, "%s", piece);
}

/* "name = value unit, ..." of a list of named values ({g3}, or {g6}/{g12} for the report) */
static void named_list(char *text, size_t size, const char *const *names, const double *v,
                       int n, const char *format) {
    text[0] = '\0';
    for (int i = 0; i < n; i++) {
        char one[MESSAGE_CAPACITY];
        format_message(one, sizeof one, format, names[i], v[i]);
        if (i) append_(text, size, ", ");
        append_(text, size, one);
    }
}

/* no assembly: in the contract's starts (the generic words name the file's relative
 * coordinates, which are not today's angles) */
static void no_assembly(const double *start, double residual, char *why) {
    const char *a_names[CT_N_STARTS], *p_names[CT_N_STARTS];
    double a[CT_N_STARTS], p[CT_N_STARTS];
    char actuated[MESSAGE_CAPACITY], passive[MESSAGE_CAPACITY];
    for (int i = 0; i < CT_N_ACTUATED_STARTS; i++) {
        a_names[i] = CT_START_NAMES[CT_ACTUATED_STARTS[i]];
        a[i] = start[CT_ACTUATED_STARTS[i]];
    }
    for (int i = 0; i < CT_N_PASSIVE_STARTS; i++) {
        p_names[i] = CT_START_NAMES[CT_PASSIVE_STARTS[i]];
        p[i] = start[CT_PASSIVE_STARTS[i]];
    }
    named_list(actuated, sizeof actuated, a_names, a, CT_N_ACTUATED_STARTS, "{s} = {g6}");
    named_list(passive, sizeof passive, p_names, p, CT_N_PASSIVE_STARTS, "{s} = {g6}");
    format_message(why, MESSAGE_CAPACITY, CT_MSG_NO_ASSEMBLY, actuated, passive, residual);
}

/* the contract's consistent start: parameters, tolerance, threshold and starts checked as
 * the contract checks them, then the DAE's start from their images; report for the log */
static int start_dae(ModelInstance *m, RobotDae *d, char *why, char *report) {
    const double *r = m->data.real;
    if (!check_parameters(r, why)) return 0;
    double tolerance = r[CT_VR_TOLERANCE], threshold = r[CT_VR_THRESHOLD];
    if (!(tolerance > 0.0 && isfinite(tolerance))) {
        format_message(why, MESSAGE_CAPACITY, MSG_TOLERANCE, tolerance);
        return 0;
    }
    if (!(CT_THRESHOLD_MIN <= threshold && threshold < 1.0)) {
        format_message(why, MESSAGE_CAPACITY, CT_MSG_THRESHOLD, threshold);
        return 0;
    }
    double start[CT_N_STARTS];
    for (int i = 0; i < CT_N_STARTS; i++) {
        start[i] = r[CT_START_VRS[i]];
        if (!isfinite(start[i])) {
            format_message(why, MESSAGE_CAPACITY, MSG_START_NOT_FINITE, CT_START_NAMES[i],
                           start[i]);
            return 0;
        }
    }
    double contract[CT_N_PARAMETERS], param[RB_NP], qpos[RB_NQ], qvel[RB_NQ];
    for (int i = 0; i < CT_N_PARAMETERS; i++) contract[i] = r[CT_PARAMETER_VRS[i]];
    linear_map(RB_NP, CT_FILE_BASE, CT_N_FILE_TERMS, CT_FILE_TERM_INDEX, CT_FILE_TERM_COEF,
               contract, param);
    linear_map(RB_NQ, NULL, CT_N_QPOS_TERMS, CT_QPOS_TERM_INDEX, CT_QPOS_TERM_COEF, start,
               qpos);
    linear_map(RB_NQ, NULL, CT_N_QVEL_TERMS, CT_QVEL_TERM_INDEX, CT_QVEL_TERM_COEF, start,
               qvel);
    int iterations = 0;
    RbStatus s = rb_initialise(d, param, qpos, qvel, tolerance, threshold,
                               m->data.model.start_time, &iterations, NULL, why);
    if (s == RB_ASSEMBLY) no_assembly(start, d->start_residual, why);
    if (s != RB_OK) return 0;
    /* the report names the passive joints by the contract's outputs */
    double out[CT_N_OUTPUT_SLOTS], angles[RB_NC_ALLOC], rates[RB_NC_ALLOC];
    linear_map(CT_N_OUTPUT_SLOTS, NULL, CT_N_OUTPUT_TERMS, CT_OUTPUT_TERM_INDEX,
               CT_OUTPUT_TERM_COEF, rb_outputs(d), out);
    for (int i = 0; i < RB_NC; i++) {
        angles[i] = out[CT_REPORT_ANGLE_ROWS[i]];
        rates[i] = out[CT_REPORT_RATE_ROWS[i]];
    }
    char angle_list[MESSAGE_CAPACITY], rate_list[MESSAGE_CAPACITY];
    named_list(angle_list, sizeof angle_list, CT_REPORT_ANGLE_NAMES, angles, RB_NC,
               "{s} = {g12} rad");
    named_list(rate_list, sizeof rate_list, CT_REPORT_RATE_NAMES, rates, RB_NC, "{s} = {g6}");
    format_message(report, MESSAGE_CAPACITY, "{s}: consistent start: assembly mode of sign "
                   "det Phi_p = {s}; passive angles {s} after {d} Newton iterations to the "
                   "assembly nearest the guesses; passive rates {s} rad/s from Phi_q q' = 0",
                   m->name,
                   d->sign > 0.0 ? "+1" : "-1", angle_list, iterations, rate_list);
    return 1;
}

static fmi2Status initialise(ModelInstance *m, int log_report) {
    char why[MESSAGE_CAPACITY], report[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    RobotDae *d = &m->data.model.dae;
    if (!start_dae(m, d, why, report)) {
        m->data.model.have_dae = 0;
        format_message(text, sizeof text, MSG_PLANT_INIT, m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    m->data.model.have_dae = 1;
    m->data.model.outputs_valid = 0;
    if (log_report) log_message(m, fmi2OK, report);
    return fmi2OK;
}

/* why the DAE's error control gave up, in the contract's words (FiveBarDAE._refused_step's
 * order): inputs beyond any physical range, a singularity (only near one), accelerations
 * beyond any physical range, too many internal steps, dynamics too fast for the tolerance.
 * staged: a trial stage's own refusal was pending (the closure lost along the way), whose
 * message stands unless the inputs or the accelerations are beyond any physical range (the
 * cause then). The measure and the accelerations are the step's start's (the communication
 * point's reduced terms), not those where the integrator gave up. */
static void refused_step(const RobotDae *d, const double *u, double step_size, int staged,
                         char *why) {
    const double *slot = rb_outputs(d);
    double measure = slot[RB_SLOT_PARALLEL_DET], tol = d->tolerance, t = d->refused_t;
    double acc[RB_NA], peak = 0.0, largest = 0.0;
    char grind[MESSAGE_CAPACITY], inputs[MESSAGE_CAPACITY], size[64];
    format_message(grind, sizeof grind, MSG_GRIND, d->refused_h, d->refused_steps, tol);
    if (rb_accelerations(d, u, acc) != RB_OK) {
        peak = INFINITY;
    } else {
        for (int i = 0; i < RB_NA; i++)
            peak = isfinite(acc[i]) && isfinite(peak) ? max_(peak, fabs(acc[i])) : INFINITY;
    }
    for (int i = 0; i < RB_NA; i++) largest = max_(largest, fabs(u[i]));
    named_list(inputs, sizeof inputs, CT_INPUT_NAMES, u, RB_NA, CT_INPUT_ITEM);
    if (largest > CT_MAX_PHYSICAL_INPUT) {
        format_message(why, MESSAGE_CAPACITY, CT_MSG_INPUT_BEYOND_PHYSICAL, t, inputs, grind);
    } else if (!staged && measure < CT_NEAR_SINGULARITY) {
        format_message(why, MESSAGE_CAPACITY, CT_MSG_AT_SINGULARITY, t, grind, measure);
    } else if (peak > CT_MAX_PHYSICAL_ACCELERATION) {
        if (isfinite(peak))
            format_message(size, sizeof size, MSG_ACCELERATION_SIZE, peak);
        else
            format_message(size, sizeof size, MSG_ACCELERATION_NOT_FINITE);
        format_message(why, MESSAGE_CAPACITY, CT_MSG_ACCELERATION_BEYOND_PHYSICAL, t, inputs,
                       size, grind);
    } else if (staged) {
        return; /* the stage's refusal, as the DAE said it */
    } else if (d->refused_steps > 100000) {
        format_message(why, MESSAGE_CAPACITY, MSG_TOO_MANY_INTERNAL_STEPS, t, step_size,
                       d->refused_h, tol);
    } else {
        format_message(why, MESSAGE_CAPACITY, CT_MSG_TOO_FAST_FOR_TOLERANCE, t, grind, measure,
                       peak);
    }
}

/* ------------------------------------------------------------------ model callbacks */
fmi2Status model_instantiate(ModelInstance *m) {
    (void)m;
    return fmi2OK;
}

void model_reset(ModelInstance *m) { memset(&m->data.model, 0, sizeof m->data.model); }

void model_changed(ModelInstance *m, fmi2ValueReference vr) {
    if (REAL_VARIABLES[vr].causality == CAUSALITY_PARAMETER) {
        m->data.model.have_dae = 0; /* the consistent start depends on every parameter */
        m->data.model.outputs_valid = 0;
    }
}

fmi2Status model_update_outputs(ModelInstance *m) {
    ModelData *md = &m->data.model;
    if (md->outputs_valid) return fmi2OK;
    if (!md->have_dae) {
        fmi2Status status = initialise(m, 0);
        if (status != fmi2OK) return status;
    }
    double out[CT_N_OUTPUT_SLOTS];
    linear_map(CT_N_OUTPUT_SLOTS, NULL, CT_N_OUTPUT_TERMS, CT_OUTPUT_TERM_INDEX,
               CT_OUTPUT_TERM_COEF, rb_outputs(&md->dae), out);
    for (int i = 0; i < CT_N_OUTPUT_SLOTS; i++) m->data.real[CT_OUTPUT_VRS[i]] = out[i];
    md->outputs_valid = 1;
    return fmi2OK;
}

fmi2Status model_setup_experiment(ModelInstance *m, double start_time) {
    m->data.model.start_time = start_time;
    m->data.model.have_dae = 0;
    m->data.model.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status model_exit_initialization(ModelInstance *m) { return initialise(m, 1); }

fmi2Status model_do_step(ModelInstance *m, double current_time, double step_size) {
    ModelData *md = &m->data.model;
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    if (!md->have_dae) {
        fmi2Status status = initialise(m, 0);
        if (status != fmi2OK) return status;
    }
    fmi2Status status = check_communication_point(m, current_time, step_size, md->dae.time,
                                                  NULL, MSG_PLANT_NOT_FOLLOWING);
    if (status != fmi2OK) return status;
    double u[RB_NA];
    int refused = 0;
    for (int i = 0; i < RB_NA && !refused; i++) {
        u[i] = m->data.real[CT_INPUT_VRS[i]];
        if (!isfinite(u[i])) {
            format_message(why, MESSAGE_CAPACITY, CT_MSG_INPUT_NOT_FINITE, CT_INPUT_NAMES[i],
                           u[i], md->dae.time);
            refused = 1;
        }
    }
    double resolution = TIME_RESOLUTION * max_(1.0, fabs(md->dae.time));
    if (!refused && !(step_size > 0.0 && isfinite(step_size))) {
        format_message(why, MESSAGE_CAPACITY, MSG_STEP_SIZE, step_size);
        refused = 1;
    } else if (!refused && step_size < resolution) {
        format_message(why, MESSAGE_CAPACITY, MSG_STEP_BELOW_RESOLUTION, step_size,
                       md->dae.time, resolution, resolution);
        refused = 1;
    }
    if (!refused) {
        md->dae.refused_steps = 0;
        RbStatus s = rb_step(&md->dae, u, step_size, why);
        /* the error control gave up: say why, as the contract does */
        if (s != RB_OK && md->dae.refused_steps > 0)
            refused_step(&md->dae, u, step_size, s != RB_ERROR, why);
        refused = s != RB_OK;
    }
    if (refused) {
        format_message(text, sizeof text, MSG_PLANT_STEP_FAILED, m->name, current_time, why);
        log_message(m, fmi2Error, text);
        return fmi2Discard;
    }
    md->dae.time = current_time + step_size; /* the master's grid, not a running sum */
    md->outputs_valid = 0;
    return fmi2OK;
}
