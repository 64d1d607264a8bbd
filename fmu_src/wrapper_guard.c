/* A guard in front of pythonfmu 0.7.0's C wrapper (pythonfmu-export), compiled at build time.
 *
 * The FMU's binaries/linux64/<model>.so is this library; pythonfmu's own library sits next
 * to it as <model>.pythonfmu.so and is loaded from here (RTLD_LOCAL) on first instantiation.
 * Every FMI call goes through the guard, which adds what the wrapper lacks:
 *
 * - After fmi2Fatal no call reaches pythonfmu again: every call returns fmi2Fatal, and
 *   fmi2FreeInstance frees only the guard. pythonfmu's handle_py_exception (every Python
 *   exception) releases the instance's Python objects (the slave, its log queue, a reference
 *   to its class) but keeps the pointers; the next call reads the freed log queue, and
 *   fmi2FreeInstance releases them a second time (the class's count drops below its true
 *   value, so the class is freed while its module holds it: SIGSEGV at exit). The instance
 *   pythonfmu keeps after a Fatal is leaked on purpose: it holds no Python object any more.
 * - A call that the slave refused returns fmi2Error: pythonfmu can only return fmi2OK (the
 *   Python method returned) or fmi2Fatal (it raised). The slaves (fmu_src/fmi_glue.py) log
 *   a refusal at status fmi2Error and return; a call that returned fmi2OK after the slave
 *   logged at fmi2Error or worse returns fmi2Error. (A discarded step stays fmi2Discard.)
 * - Messages reach the host with every '%' doubled (pythonfmu passes the message as the
 *   printf format: a '%' in it made the host's formatter read arguments that are not there);
 *   errors and warnings are logged even with logging off (pythonfmu dropped every message).
 * - What a C wrapper can check before Python sees it: the instantiation token, NULL arrays,
 *   NULL or non-UTF-8 strings (Py_BuildValue("s") fails on them and pythonfmu goes on with
 *   the exception pending), NULL status pointers, and the FMU-state functions, which this FMU
 *   does not provide (canGetAndSetFMUstate="false"; pythonfmu's serialise copies as many
 *   bytes as the host names, and states from other instances are raw PyObject pointers).
 */
#define _GNU_SOURCE /* dladdr, strdup */
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef MODEL_IDENTIFIER
#error "compile with -DMODEL_IDENTIFIER=\"...\""
#endif
#ifndef INSTANTIATION_TOKEN
#error "compile with -DINSTANTIATION_TOKEN=\"...\""
#endif
#define INNER_LIBRARY MODEL_IDENTIFIER ".pythonfmu.so"

typedef struct Guard {
    fmi2Component inner;        /* pythonfmu's instance */
    int fatal;                  /* a call returned fmi2Fatal: pythonfmu is never called again */
    int logging_on;             /* the host's fmi2SetDebugLogging (pythonfmu always logs) */
    fmi2Status logged;          /* worst status the slave logged during the current call */
    char *name;
    fmi2CallbackFunctions host; /* the host's callbacks */
    fmi2CallbackFunctions own;  /* pythonfmu's: it keeps a pointer, so it lives with the guard */
} Guard;

/* pythonfmu's functions, resolved once */
static struct {
    void *handle;
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetDebugLoggingTYPE *SetDebugLogging;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2DoStepTYPE *DoStep;
    fmi2GetRealStatusTYPE *GetRealStatus;
    fmi2GetBooleanStatusTYPE *GetBooleanStatus;
} api;
static pthread_mutex_t api_lock = PTHREAD_MUTEX_INITIALIZER;

/* pass a text on to the host. The host reads the message as a printf format: each '%' is
 * doubled (as the native FMUs do), so that a host that formats it prints the text, and one
 * that prints it as it is still shows it (pythonfmu passed the text itself as the format) */
static void forward(Guard *g, fmi2String instance, fmi2Status status, fmi2String category,
                    const char *text) {
    if (g->host.logger == NULL || (status == fmi2OK && !g->logging_on)) return;
    char *escaped = malloc(2 * strlen(text) + 1);
    if (escaped == NULL) return;
    char *out = escaped;
    for (const char *c = text; *c; c++) {
        if (*c == '%') *out++ = '%';
        *out++ = *c;
    }
    *out = '\0';
    g->host.logger(g->host.componentEnvironment, instance ? instance : g->name, status,
                   category, escaped);
    free(escaped);
}

static void say(Guard *g, fmi2Status status, const char *format, ...) {
    char text[1024];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    forward(g, g->name, status, status == fmi2Error ? "logStatusError" : "logAll", text);
}

/* pythonfmu's logger: remember the worst status, pass the text on */
static void guard_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
    Guard *g = env;
    if (g == NULL) return;
    if (status > g->logged && status <= fmi2Pending) g->logged = status;
    forward(g, instance, status, category, message ? message : "");
}

static void anchor(void) {} /* a hidden symbol: its address names this library's file */

#define RESOLVE(field, symbol)                                                       \
    if ((api.field = (void *)dlsym(handle, symbol)) == NULL) missing = symbol;

static const char *load_inner(char *why, size_t size) {
    pthread_mutex_lock(&api_lock);
    if (api.handle != NULL) {
        pthread_mutex_unlock(&api_lock);
        return NULL;
    }
    Dl_info info;
    const char *failure = NULL;
    if (dladdr((void *)&anchor, &info) == 0 || info.dli_fname == NULL) {
        failure = "cannot locate its own library file";
    } else {
        const char *slash = strrchr(info.dli_fname, '/');
        size_t dir = slash ? (size_t)(slash - info.dli_fname + 1) : 0;
        char path[4096];
        snprintf(path, sizeof path, "%.*s%s", (int)dir, info.dli_fname, INNER_LIBRARY);
        void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
        if (handle == NULL) {
            snprintf(why, size, "cannot load %s: %s", path, dlerror());
            failure = why;
        } else {
            const char *missing = NULL;
            RESOLVE(Instantiate, "fmi2Instantiate")
            RESOLVE(FreeInstance, "fmi2FreeInstance")
            RESOLVE(SetDebugLogging, "fmi2SetDebugLogging")
            RESOLVE(SetupExperiment, "fmi2SetupExperiment")
            RESOLVE(EnterInitializationMode, "fmi2EnterInitializationMode")
            RESOLVE(ExitInitializationMode, "fmi2ExitInitializationMode")
            RESOLVE(Terminate, "fmi2Terminate")
            RESOLVE(Reset, "fmi2Reset")
            RESOLVE(GetReal, "fmi2GetReal")
            RESOLVE(GetInteger, "fmi2GetInteger")
            RESOLVE(GetBoolean, "fmi2GetBoolean")
            RESOLVE(GetString, "fmi2GetString")
            RESOLVE(SetReal, "fmi2SetReal")
            RESOLVE(SetInteger, "fmi2SetInteger")
            RESOLVE(SetBoolean, "fmi2SetBoolean")
            RESOLVE(SetString, "fmi2SetString")
            RESOLVE(DoStep, "fmi2DoStep")
            RESOLVE(GetRealStatus, "fmi2GetRealStatus")
            RESOLVE(GetBooleanStatus, "fmi2GetBooleanStatus")
            if (missing != NULL) {
                snprintf(why, size, "%s lacks %s", path, missing);
                failure = why;
            } else {
                api.handle = handle;
            }
        }
    }
    pthread_mutex_unlock(&api_lock);
    return failure;
}

/* the status of a call that reached pythonfmu */
static fmi2Status finish(Guard *g, fmi2Status status) {
    if (status == fmi2OK && g->logged >= fmi2Error) status = fmi2Error; /* the slave refused */
    if (status < fmi2OK || status > fmi2Pending) status = fmi2Fatal;
    if (status == fmi2Fatal) g->fatal = 1;
    return status;
}

/* the common entry: NULL instance, a Fatal before; resets the logged status */
#define ENTER(g)                                                                     \
    Guard *g = c;                                                                    \
    if (g == NULL) return fmi2Error;                                                 \
    if (g->fatal) return fmi2Fatal;                                                  \
    g->logged = fmi2OK

static int arrays_ok(Guard *g, const char *function, const void *vr, size_t nvr,
                     const void *value) {
    if (nvr == 0 || (vr != NULL && value != NULL)) return 1;
    say(g, fmi2Error, "%s: %s: the value reference or value array is NULL (%zu values)",
        g->name, function, nvr);
    return 0;
}

/* ------------------------------------------------------------------ lifecycle */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    Guard *g = calloc(1, sizeof *g);
    if (g == NULL) return NULL;
    g->name = strdup(instanceName ? instanceName : "");
    if (g->name == NULL) {
        free(g);
        return NULL;
    }
    if (functions != NULL) g->host = *functions;
    g->logging_on = loggingOn;
    g->own = g->host;
    g->own.logger = guard_logger;
    g->own.componentEnvironment = g;
    char why[4200];
    const char *failure = NULL;
    if (fmuType != fmi2CoSimulation) failure = MODEL_IDENTIFIER " supports co-simulation only";
    else if (fmuGUID == NULL || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        snprintf(why, sizeof why, "GUID %s is not this FMU's (%s)",
                 fmuGUID ? fmuGUID : "(null)", INSTANTIATION_TOKEN);
        failure = why;
    } else if (fmuResourceLocation == NULL) failure = "no resource location given";
    else failure = load_inner(why, sizeof why);
    if (failure == NULL) {
        g->inner = api.Instantiate(g->name, fmuType, fmuGUID, fmuResourceLocation, &g->own,
                                   visible, fmi2True);
        if (g->inner == NULL) failure = "the Python slave could not be created (see above)";
    }
    if (failure != NULL) {
        say(g, fmi2Error, "%s: fmi2Instantiate: %s", g->name, failure);
        free(g->name);
        free(g);
        return NULL;
    }
    return g;
}

void fmi2FreeInstance(fmi2Component c) {
    Guard *g = c;
    if (g == NULL) return;
    if (!g->fatal) api.FreeInstance(g->inner); /* after a Fatal pythonfmu's copy is leaked */
    free(g->name);
    free(g);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    ENTER(g);
    g->logging_on = loggingOn; /* pythonfmu keeps logging everything: the guard filters */
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ENTER(g);
    return finish(g, api.SetupExperiment(g->inner, toleranceDefined, tolerance, startTime,
                                         stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ENTER(g);
    return finish(g, api.EnterInitializationMode(g->inner));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ENTER(g);
    return finish(g, api.ExitInitializationMode(g->inner));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ENTER(g);
    return finish(g, api.Terminate(g->inner));
}

fmi2Status fmi2Reset(fmi2Component c) {
    ENTER(g);
    return finish(g, api.Reset(g->inner));
}

/* ------------------------------------------------------------------ variables */
#define GET_OR_SET(Function, name, Type)                                                  \
    fmi2Status fmi2##Function(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                              Type value[]) {                                              \
        ENTER(g);                                                                         \
        if (nvr == 0) return fmi2OK;                                                      \
        if (!arrays_ok(g, name, vr, nvr, value)) return fmi2Error;                        \
        return finish(g, api.Function(g->inner, vr, nvr, value));                         \
    }

GET_OR_SET(GetReal, "fmi2GetReal", fmi2Real)
GET_OR_SET(GetInteger, "fmi2GetInteger", fmi2Integer)
GET_OR_SET(GetBoolean, "fmi2GetBoolean", fmi2Boolean)
GET_OR_SET(GetString, "fmi2GetString", fmi2String)
GET_OR_SET(SetReal, "fmi2SetReal", const fmi2Real)
GET_OR_SET(SetInteger, "fmi2SetInteger", const fmi2Integer)
GET_OR_SET(SetBoolean, "fmi2SetBoolean", const fmi2Boolean)

/* is s well-formed UTF-8 (what Python's "s" conversion accepts)? */
static int is_utf8(const unsigned char *s) {
    while (*s) {
        int n = *s < 0x80 ? 0 : (*s & 0xE0) == 0xC0 ? 1 : (*s & 0xF0) == 0xE0 ? 2
              : (*s & 0xF8) == 0xF0 ? 3 : -1;
        if (n < 0 || (n == 1 && *s < 0xC2) || (n == 3 && *s > 0xF4)) return 0;
        unsigned code = n == 0 ? *s : *s & (0x3F >> n);
        for (int k = 1; k <= n; k++) {
            if ((s[k] & 0xC0) != 0x80) return 0;
            code = (code << 6) | (s[k] & 0x3F);
        }
        if ((n == 2 && code < 0x800) || (n == 3 && (code < 0x10000 || code > 0x10FFFF))
            || (code >= 0xD800 && code <= 0xDFFF))
            return 0;
        s += n + 1;
    }
    return 1;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    ENTER(g);
    if (nvr == 0) return fmi2OK;
    if (!arrays_ok(g, "fmi2SetString", vr, nvr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (value[i] == NULL || !is_utf8((const unsigned char *)value[i])) {
            say(g, fmi2Error, "%s: fmi2SetString: the value for value reference %u is %s; give "
                "UTF-8 text", g->name, vr[i], value[i] ? "not UTF-8 text" : "NULL");
            return fmi2Error;
        }
    }
    return finish(g, api.SetString(g->inner, vr, nvr, value));
}

/* ------------------------------------------------------------------ FMU state: not provided */
static fmi2Status no_state(fmi2Component c, const char *function) {
    ENTER(g);
    say(g, fmi2Error, "%s: %s is not supported by this FMU (canGetAndSetFMUstate=\"false\"); "
        "the native FMUs (fivebar build --native) provide it", g->name, function);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)state;
    return no_state(c, "fmi2GetFMUstate");
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    (void)state;
    return no_state(c, "fmi2SetFMUstate");
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)state;
    return no_state(c, "fmi2FreeFMUstate");
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)state;
    (void)size;
    return no_state(c, "fmi2SerializedFMUstateSize");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    (void)state;
    (void)bytes;
    (void)size;
    return no_state(c, "fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    (void)bytes;
    (void)size;
    (void)state;
    return no_state(c, "fmi2DeSerializeFMUstate");
}

/* ------------------------------------------------------------------ not provided */
static fmi2Status not_provided(fmi2Component c, const char *function) {
    ENTER(g);
    say(g, fmi2Error, "%s: %s is not provided by this FMU", g->name, function);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown; (void)nUnknown; (void)vKnown; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return not_provided(c, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_provided(c, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_provided(c, "fmi2GetRealOutputDerivatives");
}
fmi2Status fmi2CancelStep(fmi2Component c) { return not_provided(c, "fmi2CancelStep"); }

/* ------------------------------------------------------------------ co-simulation */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ENTER(g);
    return finish(g, api.DoStep(g->inner, currentCommunicationPoint, communicationStepSize,
                                noSetFMUStatePriorToCurrentPoint));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    ENTER(g);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    ENTER(g);
    if (value == NULL) return fmi2Error;
    return finish(g, api.GetRealStatus(g->inner, s, value));
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    ENTER(g);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    ENTER(g);
    if (value == NULL) return fmi2Error;
    return finish(g, api.GetBooleanStatus(g->inner, s, value));
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    ENTER(g);
    return fmi2Discard;
}
