/* FMI 2.0 co-simulation API, written once for both FMUs (see fmi2_glue.h).
 *
 * Every function checks the instance and its lifecycle state, then calls the model. Errors
 * of set-up return fmi2Error with a message through the logger, never fmi2Fatal: the
 * instance stays usable (fix the parameter, or fmi2Reset).
 */
#include "fmi2_glue.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "messages.h"


#define ALL_STATES                                                                     \
    (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE | STATE_STEP_COMPLETE | STATE_TERMINATED)
#define MASK_SETUP_EXPERIMENT STATE_INSTANTIATED
#define MASK_ENTER_INITIALIZATION STATE_INSTANTIATED
#define MASK_EXIT_INITIALIZATION STATE_INITIALIZATION_MODE
#define MASK_DO_STEP STATE_STEP_COMPLETE
#define MASK_SET (STATE_INSTANTIATED | STATE_INITIALIZATION_MODE | STATE_STEP_COMPLETE)
#define MASK_GET ALL_STATES
#define MASK_TERMINATE (STATE_INITIALIZATION_MODE | STATE_STEP_COMPLETE)

static const char *state_name(ModelState state) {
    switch (state) {
    case STATE_INSTANTIATED: return "instantiated";
    case STATE_INITIALIZATION_MODE: return "initialization mode";
    case STATE_STEP_COMPLETE: return "step complete";
    default: return "terminated";
    }
}

void log_message(ModelInstance *m, fmi2Status status, const char *text) {
    if (m->callbacks.logger == NULL || (status == fmi2OK && !m->logging_on)) return;
    static const char *const categories[] = {"logAll", "logStatusWarning", "logStatusDiscard",
                                             "logStatusError", "logStatusFatal", "logAll"};
    /* the logger's message is a printf format: escape '%' rather than rely on varargs */
    char escaped[2 * MESSAGE_CAPACITY];
    size_t n = 0;
    for (const char *c = text; *c && n + 2 < sizeof escaped; c++) {
        if (*c == '%') escaped[n++] = '%';
        escaped[n++] = *c;
    }
    escaped[n] = '\0';
    m->callbacks.logger(m->callbacks.componentEnvironment, m->name, status,
                        categories[status <= fmi2Pending ? status : 0], escaped);
}

static int allowed(ModelInstance *m, const char *function, int mask) {
    if (m->data.state & mask) return 1;
    char text[MESSAGE_CAPACITY];
    format_message(text, sizeof text, MSG_NOT_ALLOWED, m->name, function,
                   state_name(m->data.state));
    log_message(m, fmi2Error, text);
    return 0;
}

static char *copy_string(const char *s) {
    char *copy = malloc(strlen(s) + 1);
    if (copy) strcpy(copy, s);
    return copy;
}

static int is_hex(char c) {
    return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f') || (c >= 'A' && c <= 'F');
}

/* file:///a/b%20c (or file:/a/b) -> /a/b c; NULL for anything else */
static char *path_from_uri(const char *uri) {
    if (uri == NULL || strncmp(uri, "file:", 5) != 0) return NULL;
    const char *p = uri + 5;
    if (strncmp(p, "//localhost/", 12) == 0) p += 11;
    else if (strncmp(p, "///", 3) == 0) p += 2;
    char *path = malloc(strlen(p) + 1), *out = path;
    if (path == NULL) return NULL;
    for (; *p; p++) {
        if (*p == '%' && is_hex(p[1]) && is_hex(p[2])) {
            char hex[3] = {p[1], p[2], '\0'};
            *out++ = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            *out++ = *p;
        }
    }
    while (out > path + 1 && out[-1] == '/') out--;
    *out = '\0';
    return path;
}

static void load_start_values(ModelInstance *m) {
    memset(&m->data, 0, sizeof m->data);
    m->data.state = STATE_INSTANTIATED;
    memmove(m->data.real, m->start_real, sizeof m->data.real);
    for (int i = 0; i < N_STRINGS; i++)
        snprintf(m->data.string[i], STRING_CAPACITY, "%s", STRING_STARTS[i]);
    model_reset(m);
}

/* ------------------------------------------------------------------ inquiry, logging */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    if (c == NULL) return fmi2Error;
    ((ModelInstance *)c)->logging_on = loggingOn;
    return fmi2OK;
}

/* ------------------------------------------------------------------ lifecycle */
fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)visible;
    ModelInstance *m = calloc(1, sizeof *m);
    if (m == NULL) return NULL;
    if (functions) m->callbacks = *functions;
    m->logging_on = loggingOn;
    m->name = copy_string(instanceName ? instanceName : "");
    m->resources = path_from_uri(fmuResourceLocation);
    char text[MESSAGE_CAPACITY];
    int ok = m->name != NULL;
    if (ok && fmuType != fmi2CoSimulation) {
        format_message(text, sizeof text, "{s}: " MODEL_IDENTIFIER " supports co-simulation "
                                          "only", m->name);
        log_message(m, fmi2Error, text);
        ok = 0;
    }
    if (ok && (fmuGUID == NULL || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0)) {
        format_message(text, sizeof text, "{s}: GUID {s} is not this FMU's ({s})", m->name,
                       fmuGUID ? fmuGUID : "(null)", INSTANTIATION_TOKEN);
        log_message(m, fmi2Error, text);
        ok = 0;
    }
    if (ok) {
        for (int vr = 0; vr < N_REALS; vr++) m->start_real[vr] = REAL_VARIABLES[vr].start;
        ok = model_instantiate(m) == fmi2OK;
    }
    if (!ok) {
        free(m->name);
        free(m->resources);
        free(m);
        return NULL;
    }
    load_start_values(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    ModelInstance *m = c;
    if (m == NULL) return;
    free(m->name);
    free(m->resources);
    free(m);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ModelInstance *m = c;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (m == NULL || !allowed(m, "fmi2SetupExperiment", MASK_SETUP_EXPERIMENT)) return fmi2Error;
    return model_setup_experiment(m, startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2EnterInitializationMode", MASK_ENTER_INITIALIZATION))
        return fmi2Error;
    m->data.state = STATE_INITIALIZATION_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2ExitInitializationMode", MASK_EXIT_INITIALIZATION))
        return fmi2Error;
    fmi2Status status = model_exit_initialization(m);
    if (status <= fmi2Warning) { /* on failure stay in initialisation mode: fix and retry */
        m->data.state = STATE_STEP_COMPLETE;
        m->data.initialised = 1;
    }
    return status;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2Terminate", MASK_TERMINATE)) return fmi2Error;
    m->data.state = STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    ModelInstance *m = c;
    if (m == NULL) return fmi2Error;
    load_start_values(m); /* start values, gains.json's gains included */
    return fmi2OK;
}

/* ------------------------------------------------------------------ variables */
static int is_string(fmi2ValueReference vr) {
    return vr >= STRING_VR_OFFSET && vr < STRING_VR_OFFSET + N_STRINGS;
}
/* Reals declared after the Strings sit after their block (see description.string_block) */
static int is_real(fmi2ValueReference vr) { return vr < N_REALS && !is_string(vr); }

static fmi2Status unknown_vr(ModelInstance *m, fmi2ValueReference vr, const char *type) {
    char text[MESSAGE_CAPACITY];
    format_message(text, sizeof text, MSG_UNKNOWN_VR, m->name, (int)vr, type);
    log_message(m, fmi2Error, text);
    return fmi2Error;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2GetReal", MASK_GET)) return fmi2Error;
    int outputs_ready = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (!is_real(vr[i])) return unknown_vr(m, vr[i], "Real");
        if (REAL_VARIABLES[vr[i]].causality == CAUSALITY_OUTPUT && !outputs_ready) {
            fmi2Status status = model_update_outputs(m);
            if (status > fmi2Warning) return status;
            outputs_ready = 1;
        }
        value[i] = m->data.real[vr[i]];
    }
    return fmi2OK;
}

/* may this variable be set now? (inputs always; fixed parameters before initialisation) */
static fmi2Status settable(ModelInstance *m, fmi2ValueReference vr, const char *name,
                           int causality, int tunable) {
    char text[MESSAGE_CAPACITY];
    if (causality == CAUSALITY_OUTPUT) {
        format_message(text, sizeof text, MSG_SET_OUTPUT, m->name, name);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    if (causality == CAUSALITY_PARAMETER && !tunable && m->data.initialised) {
        format_message(text, sizeof text, MSG_FIXED_PARAMETER, m->name, name);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    (void)vr;
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2SetReal", MASK_SET)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (!is_real(vr[i])) return unknown_vr(m, vr[i], "Real");
        const RealVariable *v = &REAL_VARIABLES[vr[i]];
        fmi2Status status = settable(m, vr[i], v->name, v->causality, v->tunable);
        if (status != fmi2OK) return status;
        m->data.real[vr[i]] = value[i];
        model_changed(m, vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2GetString", MASK_GET)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (!is_string(vr[i])) return unknown_vr(m, vr[i], "String");
        value[i] = m->data.string[vr[i] - STRING_VR_OFFSET];
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    ModelInstance *m = c;
    if (m == NULL || !allowed(m, "fmi2SetString", MASK_SET)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (!is_string(vr[i])) return unknown_vr(m, vr[i], "String");
        const char *name = STRING_NAMES[vr[i] - STRING_VR_OFFSET];
        fmi2Status status = settable(m, vr[i], name, CAUSALITY_PARAMETER, 0);
        if (status != fmi2OK) return status;
        if (value[i] == NULL || strlen(value[i]) >= STRING_CAPACITY) {
            char text[MESSAGE_CAPACITY];
            format_message(text, sizeof text, MSG_STRING_TOO_LONG, m->name, name,
                           STRING_CAPACITY - 1);
            log_message(m, fmi2Error, text);
            return fmi2Error;
        }
        snprintf(m->data.string[vr[i] - STRING_VR_OFFSET], STRING_CAPACITY, "%s", value[i]);
        model_changed(m, vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    (void)value;
    return nvr == 0 ? fmi2OK : c ? unknown_vr(c, vr[0], "Integer") : fmi2Error;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    (void)value;
    return nvr == 0 ? fmi2OK : c ? unknown_vr(c, vr[0], "Integer") : fmi2Error;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    (void)value;
    return nvr == 0 ? fmi2OK : c ? unknown_vr(c, vr[0], "Boolean") : fmi2Error;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)value;
    return nvr == 0 ? fmi2OK : c ? unknown_vr(c, vr[0], "Boolean") : fmi2Error;
}

/* ------------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    ModelInstance *m = c;
    if (m == NULL || state == NULL) return fmi2Error;
    if (*state == NULL) *state = malloc(sizeof(InstanceData));
    if (*state == NULL) return fmi2Error;
    memmove(*state, &m->data, sizeof(InstanceData));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    ModelInstance *m = c;
    if (m == NULL || state == NULL) return fmi2Error;
    memmove(&m->data, state, sizeof(InstanceData));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    if (state == NULL) return fmi2Error;
    free(*state);
    *state = NULL;
    return fmi2OK;
}

/* serialised form: the instantiation token (a state belongs to one build), then the bytes */
#define TOKEN_SIZE sizeof INSTANTIATION_TOKEN

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c;
    (void)state;
    *size = TOKEN_SIZE + sizeof(InstanceData);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    (void)c;
    if (state == NULL || size < TOKEN_SIZE + sizeof(InstanceData)) return fmi2Error;
    memmove(bytes, INSTANTIATION_TOKEN, TOKEN_SIZE);
    memmove(bytes + TOKEN_SIZE, state, sizeof(InstanceData));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    ModelInstance *m = c;
    if (m == NULL || state == NULL) return fmi2Error;
    if (size != TOKEN_SIZE + sizeof(InstanceData)
        || memcmp(bytes, INSTANTIATION_TOKEN, TOKEN_SIZE) != 0) {
        char text[MESSAGE_CAPACITY];
        format_message(text, sizeof text, MSG_STATE_BLOB, m->name, (int)size);
        log_message(m, fmi2Error, text);
        return fmi2Error;
    }
    if (*state == NULL) *state = malloc(sizeof(InstanceData));
    if (*state == NULL) return fmi2Error;
    memmove(*state, bytes + TOKEN_SIZE, sizeof(InstanceData));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown; (void)nUnknown; (void)vKnown; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    if (c) log_message(c, fmi2Error, "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

/* ------------------------------------------------------------------ co-simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    if (c) log_message(c, fmi2Error, "fmi2SetRealInputDerivatives is not provided "
                                     "(canInterpolateInputs=\"false\")");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    if (c) log_message(c, fmi2Error, "fmi2GetRealOutputDerivatives is not provided "
                                     "(maxOutputDerivativeOrder=\"0\")");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ModelInstance *m = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (m == NULL || !allowed(m, "fmi2DoStep", MASK_DO_STEP)) return fmi2Error;
    /* a discarded step leaves the state at the start of the step (the instance stays in
     * "step complete"): the master may retry, smaller or with other inputs, or stop */
    return model_do_step(m, currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    if (c) log_message(c, fmi2Error, "fmi2CancelStep: steps are never asynchronous here");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)c;
    if (s == fmi2Terminated && value) { /* a discarded step may be retried: not terminated */
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
