/* A C host that drives one FMU through its whole lifecycle, used by
 * tests/test_native_acceptance.py (under valgrind too).
 *
 * usage: fmu_lifecycle_host BINARY.so GUID RESOURCES_URI STEPS STEP_SIZE AMP N_IN VR:BASE...
 *        VR_OUT...
 * Prints one line per communication point, tagged with the run:
 *   A  instantiate, initialise, STEPS steps; the state at STEPS/2 is saved and serialised
 *   B  fmi2Reset, initialise again, STEPS steps
 *   C  the serialised state of run A deserialised and set: steps STEPS/2 .. STEPS again
 *   D  fmi2FreeInstance, instantiate again, STEPS steps, free
 * Inputs are input_i = BASE_i + AMP sin(t + i pi/2), as in fmu_host.c.
 */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s status=%d %s] ", name, (int)status, category);
    vfprintf(stderr, message, args);
    fprintf(stderr, "\n");
    va_end(args);
    (void)env;
}

#define LOAD(name)                                                              \
    F.name = (fmi2##name##TYPE *)dlsym(lib, "fmi2" #name);                      \
    if (!F.name) { fprintf(stderr, "missing symbol fmi2%s\n", #name); return 3; }

#define CHECK(call)                                                             \
    if ((call) > fmi2Warning) { fprintf(stderr, "%s failed\n", #call); exit(4); }

/* the FMU's functions, looked up by name (the header declares fmi2* itself) */
static struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2SetRealTYPE *SetReal;
    fmi2GetRealTYPE *GetReal;
    fmi2DoStepTYPE *DoStep;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
} F;

static size_t n_in, n_out;
static fmi2ValueReference *vr_in, *vr_out;
static double *base, *u, *out, h, amp;

static void initialise(fmi2Component c) {
    CHECK(F.SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(F.EnterInitializationMode(c))
    CHECK(F.ExitInitializationMode(c))
}

/* steps first..last-1, printing every point first..last; saves the state at `save` */
static void run(fmi2Component c, char tag, int first, int last, int save, fmi2FMUstate *state) {
    for (int k = first; k <= last; k++) {
        double t = k * h; /* time from the step count, never summed */
        if (k == save) CHECK(F.GetFMUstate(c, state))
        CHECK(F.GetReal(c, vr_out, n_out, out))
        printf("%c %.17g", tag, t);
        for (size_t i = 0; i < n_out; i++) printf(" %.17g", out[i]);
        printf("\n");
        if (k == last) break;
        for (size_t i = 0; i < n_in; i++) u[i] = base[i] + amp * sin(t + i * 1.5707963267948966);
        CHECK(F.SetReal(c, vr_in, n_in, u))
        CHECK(F.DoStep(c, t, h, fmi2True))
    }
}

int main(int argc, char **argv) {
    if (argc < 9) { fprintf(stderr, "usage: see source\n"); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    LOAD(Instantiate) LOAD(SetupExperiment) LOAD(EnterInitializationMode)
    LOAD(ExitInitializationMode) LOAD(SetReal) LOAD(GetReal) LOAD(DoStep)
    LOAD(Terminate) LOAD(Reset) LOAD(FreeInstance) LOAD(GetFMUstate)
    LOAD(SetFMUstate) LOAD(FreeFMUstate) LOAD(SerializedFMUstateSize)
    LOAD(SerializeFMUstate) LOAD(DeSerializeFMUstate)

    int steps = atoi(argv[4]);
    h = atof(argv[5]);
    amp = atof(argv[6]);
    n_in = (size_t)atoi(argv[7]);
    if (argc < 8 + (int)n_in + 1) { fprintf(stderr, "too few arguments\n"); return 2; }
    vr_in = calloc(n_in, sizeof *vr_in);
    base = calloc(n_in, sizeof *base);
    u = calloc(n_in, sizeof *u);
    for (size_t i = 0; i < n_in; i++) {
        unsigned vr;
        if (sscanf(argv[8 + i], "%u:%lf", &vr, &base[i]) != 2) return 2;
        vr_in[i] = vr;
    }
    n_out = (size_t)argc - 8 - n_in;
    vr_out = calloc(n_out, sizeof *vr_out);
    out = calloc(n_out, sizeof *out);
    for (size_t i = 0; i < n_out; i++) vr_out[i] = (fmi2ValueReference)atoi(argv[8 + n_in + i]);

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = F.Instantiate("lifecycle", fmi2CoSimulation, argv[2], argv[3], &cb,
                                      fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "fmi2Instantiate returned NULL\n"); return 5; }
    fmi2FMUstate saved = NULL, restored = NULL;
    initialise(c);
    run(c, 'A', 0, steps, steps / 2, &saved);
    size_t size;
    CHECK(F.SerializedFMUstateSize(c, saved, &size))
    fmi2Byte *bytes = malloc(size);
    CHECK(F.SerializeFMUstate(c, saved, bytes, size))
    CHECK(F.FreeFMUstate(c, &saved))

    CHECK(F.Reset(c))
    initialise(c);
    run(c, 'B', 0, steps, -1, NULL);

    CHECK(F.DeSerializeFMUstate(c, bytes, size, &restored))
    CHECK(F.SetFMUstate(c, restored))
    CHECK(F.FreeFMUstate(c, &restored))
    run(c, 'C', steps / 2, steps, -1, NULL);
    CHECK(F.Terminate(c))
    F.FreeInstance(c);
    free(bytes);

    c = F.Instantiate("lifecycle", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False,
                        fmi2False);
    if (!c) { fprintf(stderr, "second fmi2Instantiate returned NULL\n"); return 5; }
    initialise(c);
    run(c, 'D', 0, steps, -1, NULL);
    CHECK(F.Terminate(c))
    F.FreeInstance(c);
    dlclose(lib);
    free(vr_in); free(base); free(u); free(vr_out); free(out);
    return 0;
}
