/* A minimal non-Python FMI 2.0 co-simulation host, used by tests/test_plant_fmu.py.
 *
 * usage: fmu_host BINARY.so GUID RESOURCES_URI STEPS STEP_SIZE AMP N_IN VR:BASE... VR_OUT...
 * Runs instantiate, setupExperiment, enter/exitInitializationMode, then STEPS times
 * getReal(outputs) / setReal(input_i = BASE_i + AMP sin(t + i pi/2)) / doStep,
 * then terminate and free.
 * Prints one line per communication point: t followed by the outputs (%.17g).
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
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                         \
    if (!name) { fprintf(stderr, "missing symbol %s\n", #name); return 3; }

#define CHECK(call)                                                             \
    if ((call) > fmi2Warning) { fprintf(stderr, "%s failed\n", #call); return 4; }

int main(int argc, char **argv) {
    if (argc < 9) { fprintf(stderr, "usage: see source\n"); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)
    LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)

    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    double amp = atof(argv[6]);
    size_t n_in = (size_t)atoi(argv[7]);
    if (argc < 8 + (int)n_in + 1) { fprintf(stderr, "too few arguments\n"); return 2; }
    fmi2ValueReference *vr_in = calloc(n_in, sizeof *vr_in);
    double *base = calloc(n_in, sizeof *base), *u = calloc(n_in, sizeof *u);
    for (size_t i = 0; i < n_in; i++) {
        unsigned vr;
        if (sscanf(argv[8 + i], "%u:%lf", &vr, &base[i]) != 2) {
            fprintf(stderr, "bad input spec %s\n", argv[8 + i]);
            return 2;
        }
        vr_in[i] = vr;
    }
    size_t n_out = (size_t)argc - 8 - n_in;
    fmi2ValueReference *vr_out = calloc(n_out, sizeof *vr_out);
    double *out = calloc(n_out, sizeof *out);
    for (size_t i = 0; i < n_out; i++) vr_out[i] = (fmi2ValueReference)atoi(argv[8 + n_in + i]);

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("c_host", fmi2CoSimulation, argv[2], argv[3], &cb,
                                      fmi2False, fmi2True);
    if (!c) { fprintf(stderr, "fmi2Instantiate returned NULL\n"); return 5; }
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(fmi2EnterInitializationMode(c))
    CHECK(fmi2ExitInitializationMode(c))
    for (int k = 0; k <= steps; k++) {
        double t = k * h; /* time from the step count, never summed */
        CHECK(fmi2GetReal(c, vr_out, n_out, out))
        printf("%.17g", t);
        for (size_t i = 0; i < n_out; i++) printf(" %.17g", out[i]);
        printf("\n");
        if (k == steps) break;
        for (size_t i = 0; i < n_in; i++) u[i] = base[i] + amp * sin(t + i * 1.5707963267948966);
        CHECK(fmi2SetReal(c, vr_in, n_in, u))
        CHECK(fmi2DoStep(c, t, h, fmi2True))
    }
    fprintf(stderr, "host: stepping done, terminating\n");
    CHECK(fmi2Terminate(c))
    fprintf(stderr, "host: terminated, freeing the instance\n");
    fmi2FreeInstance(c);
    fprintf(stderr, "host: instance freed\n");
    free(vr_out);
    free(out);
    free(vr_in);
    free(base);
    free(u);
    /* A normal exit: the build removes pythonfmu 0.7.0's use-after-free in its library
     * destructor (fmu_src/exit_fix.py), so the host needs no _exit. */
    return 0;
}
