/* FiveBarPlant: the five-bar DAE, coordinate-partitioned and integrated by Kutta-Merson 4(3).
 *
 * A mirror of fmu_src/model/simulation.py (FiveBarDAE) and fmu_src/plant_slave.py: the same
 * consistent initialisation, error control, singularity checks and messages.
 */
#include <math.h>
#include <string.h>

#include "fmi2_glue.h"
#include "messages.h"
#include "step_check.h"

#define MAX_INTERNAL_STEPS 100000 /* per communication step: beyond this the step is refused */
/* the constants of fmu_src/model/simulation.py (their values are also in messages.h) */
#define TIME_RESOLUTION 1e-12          /* internal steps below this x max(1 s, |t|) */
#define MAX_PHYSICAL_TORQUE 1e9        /* N.m: above it the input is the cause */
#define MAX_PHYSICAL_ACCELERATION 1e9  /* rad/s^2 */
#define NEAR_SINGULARITY 0.05          /* |sin(theta12 - theta22)| "near a singularity" */

/* ------------------------------------------------------------------ the DAE */
static FbStatus check_singularity(const PlantDae *d, const double q[4], double time, char *why) {
    double measure = fabs(sin(q[2] - q[3]));
    if (measure < d->singularity_threshold) {
        const FiveBarParams *p = &d->params;
        double a[4];
        char text[MESSAGE_CAPACITY];
        fb_elbows(p, q[0], q[1], a);
        double a_gap = hypot(a[2] - a[0], a[3] - a[1]);
        if (a_gap < 0.05 * py_min(p->l11, p->l21))
            format_message(text, sizeof text, MSG_BRANCH_POINT, a_gap);
        else
            format_message(text, sizeof text, MSG_PARALLEL_SINGULARITY);
        format_message(why, MESSAGE_CAPACITY, MSG_SINGULARITY, time, text, measure,
                       d->singularity_threshold);
        return FB_SINGULAR;
    }
    return FB_OK;
}

/* _terms: the reduced terms at an active state, through the closure in the fixed mode */
static FbStatus dae_terms(const PlantDae *d, double th11, double th21, double w11, double w21,
                          double time, double terms[FB_N_TERMS], char *why) {
    const FiveBarParams *p = &d->params;
    double s11 = sin(th11), c11 = cos(th11), s21 = sin(th21), c21 = cos(th21), dir[4];
    FbStatus status = fb_passive_directions(p, s11, c11, s21, c21, d->mode_up, dir, why);
    if (status != FB_OK) return status;
    double c12 = dir[0], s12 = dir[1], c22 = dir[2], s22 = dir[3];
    if (fabs(s12 * c22 - c12 * s22) < d->singularity_threshold) { /* |sin(th12 - th22)| */
        const double q[4] = {th11, th21, atan2(s12, c12), atan2(s22, c22)};
        status = check_singularity(d, q, time, why);
        if (status != FB_OK) return status;
    }
    return fb_reduced_terms_trig(p, &d->inertia, s11, c11, s21, c21, s12, c12, s22, c22, w11,
                                 w21, terms, why);
}

/* _rhs: the active accelerations of the coordinate-partitioned ODE */
static FbStatus dae_rhs(const PlantDae *d, double th11, double th21, double w11, double w21,
                        double tau1, double tau2, double time, double *a11, double *a21,
                        char *why) {
    double t[FB_N_TERMS];
    FbStatus status = dae_terms(d, th11, th21, w11, w21, time, t, why);
    if (status != FB_OK) return status;
    double r1 = tau1 - t[3], r2 = tau2 - t[4];
    double det = t[0] * t[2] - t[1] * t[1];
    *a11 = (t[2] * r1 - t[1] * r2) / det;
    *a21 = (t[0] * r2 - t[1] * r1) / det;
    return FB_OK;
}

/* _merson_step: one Kutta-Merson 4(3) step, y_new and Merson's error estimate */
static FbStatus merson_step(const PlantDae *d, const double y[4], double h, double tau1,
                            double tau2, double t, const double *terms0, double y_new[4],
                            double *err, char *why) {
    double a0 = y[0], b0 = y[1], c0 = y[2], d0 = y[3];
    double k1c, k1d, k2c, k2d, k3c, k3d, k4c, k4d, k5c, k5d;
    FbStatus s;
    if (terms0 == NULL) {
        if ((s = dae_rhs(d, a0, b0, c0, d0, tau1, tau2, t, &k1c, &k1d, why)) != FB_OK) return s;
    } else {
        double r1 = tau1 - terms0[3], r2 = tau2 - terms0[4];
        double det = terms0[0] * terms0[2] - terms0[1] * terms0[1];
        k1c = (terms0[2] * r1 - terms0[1] * r2) / det;
        k1d = (terms0[0] * r2 - terms0[1] * r1) / det;
    }
    double k1a = c0, k1b = d0;
    double r = h / 3.0;
    double k2a = c0 + r * k1c, k2b = d0 + r * k1d;
    if ((s = dae_rhs(d, a0 + r * k1a, b0 + r * k1b, k2a, k2b, tau1, tau2, t + r, &k2c, &k2d,
                     why)) != FB_OK) return s;
    r = h / 6.0;
    double k3a = c0 + r * (k1c + k2c), k3b = d0 + r * (k1d + k2d);
    if ((s = dae_rhs(d, a0 + r * (k1a + k2a), b0 + r * (k1b + k2b), k3a, k3b, tau1, tau2,
                     t + h / 3.0, &k3c, &k3d, why)) != FB_OK) return s;
    r = h / 8.0;
    double k4a = c0 + r * (k1c + 3.0 * k3c), k4b = d0 + r * (k1d + 3.0 * k3d);
    if ((s = dae_rhs(d, a0 + r * (k1a + 3.0 * k3a), b0 + r * (k1b + 3.0 * k3b), k4a, k4b,
                     tau1, tau2, t + 0.5 * h, &k4c, &k4d, why)) != FB_OK) return s;
    double k5a = c0 + h * (0.5 * k1c - 1.5 * k3c + 2.0 * k4c);
    double k5b = d0 + h * (0.5 * k1d - 1.5 * k3d + 2.0 * k4d);
    if ((s = dae_rhs(d, a0 + h * (0.5 * k1a - 1.5 * k3a + 2.0 * k4a),
                     b0 + h * (0.5 * k1b - 1.5 * k3b + 2.0 * k4b), k5a, k5b, tau1, tau2, t + h,
                     &k5c, &k5d, why)) != FB_OK) return s;
    r = h / 6.0;
    y_new[0] = a0 + r * (k1a + 4.0 * k4a + k5a);
    y_new[1] = b0 + r * (k1b + 4.0 * k4b + k5b);
    y_new[2] = c0 + r * (k1c + 4.0 * k4c + k5c);
    y_new[3] = d0 + r * (k1d + 4.0 * k4d + k5d);
    r = h / 30.0;
    double e = fabs(r * (2.0 * k1a - 9.0 * k3a + 8.0 * k4a - k5a)) / (1.0 + fabs(a0));
    e = py_max(e, fabs(r * (2.0 * k1b - 9.0 * k3b + 8.0 * k4b - k5b)) / (1.0 + fabs(b0)));
    e = py_max(e, fabs(r * (2.0 * k1c - 9.0 * k3c + 8.0 * k4c - k5c)) / (1.0 + fabs(c0)));
    e = py_max(e, fabs(r * (2.0 * k1d - 9.0 * k3d + 8.0 * k4d - k5d)) / (1.0 + fabs(d0)));
    *err = e;
    return FB_OK;
}

/* _full_angles: all four angles at an active state, the passive ones unwrapped */
static FbStatus full_angles(const PlantDae *d, const double y[4], double q[4], char *why) {
    double th12, th22;
    FbStatus status = fb_passive_angles(&d->params, y[0], y[1], d->mode_up, &th12, &th22, why);
    if (status != FB_OK) return status;
    q[0] = y[0];
    q[1] = y[1];
    q[2] = fb_wrap_near(th12, d->passive[0]);
    q[3] = fb_wrap_near(th22, d->passive[1]);
    return FB_OK;
}

/* FiveBarDAE._refused_step: why the error control gave up, said as it is: a torque or an
 * acceleration beyond any physical range, a singularity (only near one), a communication
 * step too long for the internal step count, or dynamics too fast for the tolerance */
static FbStatus refused_step(const PlantDae *d, const double y[4], double t, double tau1,
                             double tau2, double h_try, int steps, double step_size,
                             char *why) {
    double q[4], a11, a21, peak;
    char grind[MESSAGE_CAPACITY], scratch[MESSAGE_CAPACITY], size[64];
    FbStatus status = full_angles(d, y, q, why);
    if (status != FB_OK) return status;
    double measure = fabs(sin(q[2] - q[3])), tol = d->tolerance;
    format_message(grind, sizeof grind, MSG_GRIND, h_try, steps, tol);
    if (dae_rhs(d, y[0], y[1], y[2], y[3], tau1, tau2, t, &a11, &a21, scratch) != FB_OK)
        peak = NAN; /* the assembly is lost at the state itself: a singularity */
    else
        peak = isfinite(a11) && isfinite(a21) ? py_max(fabs(a11), fabs(a21)) : INFINITY;
    if (py_max(fabs(tau1), fabs(tau2)) > MAX_PHYSICAL_TORQUE) {
        format_message(why, MESSAGE_CAPACITY, MSG_TORQUE_BEYOND_PHYSICAL, t, tau1, tau2, grind);
        return FB_MODEL_ERROR;
    }
    if (measure < NEAR_SINGULARITY || isnan(peak)) {
        format_message(why, MESSAGE_CAPACITY, MSG_AT_SINGULARITY, t, grind, measure,
                       measure < NEAR_SINGULARITY ? MSG_NEAR_BELOW : MSG_NEAR_LOST);
        return FB_SINGULAR;
    }
    if (peak > MAX_PHYSICAL_ACCELERATION) {
        if (isfinite(peak))
            format_message(size, sizeof size, MSG_ACCELERATION_SIZE, peak);
        else
            format_message(size, sizeof size, MSG_ACCELERATION_NOT_FINITE);
        format_message(why, MESSAGE_CAPACITY, MSG_ACCELERATION_BEYOND_PHYSICAL, t, tau1, tau2,
                       size, grind);
        return FB_MODEL_ERROR;
    }
    if (steps > MAX_INTERNAL_STEPS) {
        format_message(why, MESSAGE_CAPACITY, MSG_TOO_MANY_INTERNAL_STEPS, t, step_size, h_try,
                       tol);
        return FB_MODEL_ERROR;
    }
    format_message(why, MESSAGE_CAPACITY, MSG_TOO_FAST_FOR_TOLERANCE, t, grind, measure, peak);
    return FB_MODEL_ERROR;
}

/* FiveBarDAE.step: advance by step_size with the torques held; on failure d is unchanged */
static FbStatus dae_step(PlantDae *d, double tau1, double tau2, double step_size, char *why) {
    const double tau[2] = {tau1, tau2};
    static const char *const names[2] = {"tau1", "tau2"};
    for (int i = 0; i < 2; i++) {
        if (!isfinite(tau[i])) {
            format_message(why, MESSAGE_CAPACITY, MSG_INPUT_NOT_FINITE, names[i], tau[i],
                           d->time);
            return FB_MODEL_ERROR;
        }
    }
    if (!(step_size > 0.0 && isfinite(step_size))) {
        format_message(why, MESSAGE_CAPACITY, MSG_STEP_SIZE, step_size);
        return FB_MODEL_ERROR;
    }
    double resolution = TIME_RESOLUTION * py_max(1.0, fabs(d->time));
    if (step_size < resolution) {
        format_message(why, MESSAGE_CAPACITY, MSG_STEP_BELOW_RESOLUTION, step_size, d->time,
                       resolution, resolution);
        return FB_MODEL_ERROR;
    }
    double t = d->time, h = d->h, y[4], y_new[4], q[4], err;
    memmove(y, d->y, sizeof y);
    const double *terms0 = d->terms_valid ? d->terms0 : NULL;
    double t_end = t + step_size, tol = d->tolerance;
    int steps = 0;
    FbStatus stage_status = FB_OK; /* a trial stage left the assembly: stage_error */
    char stage_error[MESSAGE_CAPACITY];
    while (t < t_end) {
        double remaining = t_end - t;
        /* the step that reaches t_end is clipped; h is only changed by the error control */
        int last = h >= remaining * (1.0 - 1e-9);
        double h_try = last ? remaining : h;
        double h_min = TIME_RESOLUTION * py_max(1.0, fabs(t));
        steps += 1;
        if (steps > MAX_INTERNAL_STEPS || h_try < h_min) {
            if (stage_status != FB_OK) {
                memcpy(why, stage_error, MESSAGE_CAPACITY);
                return stage_status;
            }
            return refused_step(d, y, t, tau1, tau2, h_try, steps, step_size, why);
        }
        FbStatus status = merson_step(d, y, h_try, tau1, tau2, t, terms0, y_new, &err,
                                      stage_error);
        if (status != FB_OK) { /* retry smaller before concluding */
            stage_status = status;
            h = 0.25 * h_try;
            continue;
        }
        if (err <= tol) {
            t = last ? t_end : t + h_try;
            memmove(y, y_new, sizeof y);
            terms0 = NULL;
            stage_status = FB_OK;
            double grow = err == 0.0 ? 4.0 : py_min(4.0, 0.9 * pow(tol / err, 0.2));
            double proposal = h_try * grow;
            if (last && h_try < h) /* a clipped step says little about the carried one */
                proposal = grow < 1.0 ? py_min(h, proposal) : h;
            h = proposal;
        } else {
            h = h_try * py_max(0.2, 0.9 * pow(tol / err, 0.2));
        }
    }
    FbStatus status = full_angles(d, y, q, why);
    if (status == FB_OK) status = check_singularity(d, q, t, why);
    if (status != FB_OK) return status;
    memmove(d->y, y, sizeof y);
    d->h = h;
    d->time = t_end;
    d->held_tau[0] = tau1;
    d->held_tau[1] = tau2;
    d->passive[0] = q[2];
    d->passive[1] = q[3];
    d->terms_valid = 0;
    return FB_OK;
}

/* outputs(): every output at the current communication point, in OUTPUT_NAMES order */
static FbStatus dae_outputs(PlantDae *d, double out[18], char *why) {
    const FiveBarParams *p = &d->params;
    double q[4], t[FB_N_TERMS], a11, a21, lambda[2], v[2], e[4];
    FbStatus status = full_angles(d, d->y, q, why);
    if (status == FB_OK) status = dae_terms(d, q[0], q[1], d->y[2], d->y[3], d->time, t, why);
    if (status != FB_OK) return status;
    memmove(d->terms0, t, sizeof d->terms0);
    d->terms_valid = 1;
    const double w[4] = {d->y[2], d->y[3], t[11], t[12]};
    fb_reduced_accelerations(t, d->held_tau[0], d->held_tau[1], &a11, &a21);
    status = fb_constraint_force(p, &d->inertia, q, w, t, a11, a21, lambda, why);
    if (status != FB_OK) return status;
    fb_velocity_residual(p, q, w, v);
    fb_chain_tips(p, q, e); /* Phi = E1 - E2 (paper eq. 20) */
    const double values[18] = {q[0], q[1], q[2], q[3], w[0], w[1], w[2], w[3], e[0], e[1],
                               e[0] - e[2], e[1] - e[3], v[0], v[1], lambda[0], lambda[1],
                               fb_kinetic_energy(&d->inertia, q, w), fabs(sin(q[2] - q[3]))};
    memmove(out, values, sizeof values);
    return FB_OK;
}

/* FiveBarDAE.__init__ and initialise: the consistent start; report for the log */
static FbStatus dae_initialise(ModelInstance *m, PlantDae *d, char *why, char *report) {
    const double *r = m->data.real;
    static const int parameter_vrs[FB_N_PARAMETERS] = PARAMETER_VRS;
    double values[FB_N_PARAMETERS];
    for (int i = 0; i < FB_N_PARAMETERS; i++) values[i] = r[parameter_vrs[i]];
    FbStatus status = fb_make_parameters(&d->params, values, why);
    if (status != FB_OK) return status;
    fb_chain_inertia(&d->params, &d->inertia);
    const FiveBarParams *p = &d->params;
    double tolerance = r[vr_tolerance], threshold = r[vr_singularity_threshold];
    if (!(tolerance > 0.0 && isfinite(tolerance))) {
        format_message(why, MESSAGE_CAPACITY, MSG_TOLERANCE, tolerance);
        return FB_MODEL_ERROR;
    }
    if (!(1e-6 <= threshold && threshold < 1.0)) {
        /* below ~1e-6 the passive rates blow up before the check fires */
        format_message(why, MESSAGE_CAPACITY, MSG_SINGULARITY_THRESHOLD, threshold);
        return FB_MODEL_ERROR;
    }
    d->tolerance = tolerance;
    d->singularity_threshold = threshold;
    d->h = 1e-3;
    d->held_tau[0] = d->held_tau[1] = 0.0;
    d->terms_valid = 0;
    static const char *const start_names[6] = {"theta11_start", "theta21_start",
                                               "omega11_start", "omega21_start",
                                               "theta12_start", "theta22_start"};
    const double start[6] = {r[vr_theta11_start], r[vr_theta21_start], r[vr_omega11_start],
                             r[vr_omega21_start], r[vr_theta12_start], r[vr_theta22_start]};
    for (int i = 0; i < 6; i++) {
        if (!isfinite(start[i])) {
            format_message(why, MESSAGE_CAPACITY, MSG_START_NOT_FINITE, start_names[i], start[i]);
            return FB_MODEL_ERROR;
        }
    }
    double th11 = start[0], th21 = start[1], guess12 = start[4], guess22 = start[5];
    /* the closed-form assembly nearest the guesses, then Newton on the closure from it */
    double best12 = 0.0, best22 = 0.0, best = INFINITY, c12, c22;
    int found = 0;
    for (int up = 1; up >= 0; up--) {
        status = fb_passive_angles(p, th11, th21, up, &c12, &c22, why);
        if (status == FB_UNREACHABLE) continue;
        if (status != FB_OK) return status;
        double distance = fabs(remainder(c12 - guess12, TWO_PI))
                          + fabs(remainder(c22 - guess22, TWO_PI));
        if (!found || distance < best) { best = distance; best12 = c12; best22 = c22; }
        found = 1;
    }
    if (!found) return fb_passive_angles(p, th11, th21, 1, &c12, &c22, why);
    double th12, th22;
    int iterations;
    status = fb_solve_passive_newton(p, th11, th21, fb_wrap_near(best12, guess12),
                                     fb_wrap_near(best22, guess22), &th12, &th22, &iterations,
                                     why);
    if (status != FB_OK) return status;
    th12 = fb_wrap_near(th12, guess12);
    th22 = fb_wrap_near(th22, guess22);
    const double q[4] = {th11, th21, th12, th22};
    if ((status = check_singularity(d, q, m->data.model.start_time, why)) != FB_OK) return status;
    /* the passive rates of the report: the model's own (Phi_q q' = 0, as in every step) */
    double terms[FB_N_TERMS];
    if ((status = fb_reduced_terms(p, &d->inertia, q, start[2], start[3], terms, why)) != FB_OK)
        return status;
    double w12 = terms[11], w22 = terms[12];
    d->mode_up = sin(th22 - th12) > 0.0;
    d->y[0] = th11; d->y[1] = th21; d->y[2] = start[2]; d->y[3] = start[3];
    d->passive[0] = th12;
    d->passive[1] = th22;
    d->time = m->data.model.start_time;
    format_message(report, MESSAGE_CAPACITY, MSG_START_REPORT, m->name,
                   d->mode_up ? "up" : "down", d->mode_up ? ">" : "<", th12,
                   fabs(th12 - guess12), th22, fabs(th22 - guess22), iterations, w12, w22);
    return FB_OK;
}

/* ------------------------------------------------------------------ model callbacks */
static fmi2Status initialise(ModelInstance *m, int log_report) {
    char why[MESSAGE_CAPACITY], report[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    PlantDae dae;
    memset(&dae, 0, sizeof dae);
    if (dae_initialise(m, &dae, why, report) != FB_OK) {
        format_message(text, sizeof text, MSG_PLANT_INIT, m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    m->data.model.dae = dae;
    m->data.model.have_dae = 1;
    m->data.model.outputs_valid = 0;
    if (log_report) log_message(m, fmi2OK, report);
    return fmi2OK;
}

fmi2Status model_instantiate(ModelInstance *m) {
    (void)m;
    return fmi2OK;
}

void model_reset(ModelInstance *m) {
    memset(&m->data.model, 0, sizeof m->data.model);
}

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
    static const int output_vrs[18] = OUTPUT_VRS;
    double out[18];
    char why[MESSAGE_CAPACITY], text[MESSAGE_CAPACITY];
    if (dae_outputs(&md->dae, out, why) != FB_OK) {
        format_message(text, sizeof text, "{s}: {s}", m->name, why);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    for (int i = 0; i < 18; i++) m->data.real[output_vrs[i]] = out[i];
    md->outputs_valid = 1;
    return fmi2OK;
}

fmi2Status model_setup_experiment(ModelInstance *m, double start_time) {
    m->data.model.start_time = start_time;
    m->data.model.have_dae = 0;
    m->data.model.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status model_exit_initialization(ModelInstance *m) {
    return initialise(m, 1);
}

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
    if (dae_step(&md->dae, m->data.real[vr_tau1], m->data.real[vr_tau2], step_size, why)
        != FB_OK) {
        format_message(text, sizeof text, MSG_PLANT_STEP_FAILED, m->name, current_time, why);
        log_message(m, fmi2Error, text);
        return fmi2Discard;
    }
    md->dae.time = current_time + step_size; /* the master's grid, not a running sum */
    md->outputs_valid = 0;
    return fmi2OK;
}
