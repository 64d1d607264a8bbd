/* Time an FMU's communication steps from C, with no Python or ctypes in the loop: the FMU's
 * own cost per step (model work plus its FMI functions). Used by benchmarks/bench_native.py.
 *
 * usage: time_fmu_steps BINARY GUID RESOURCES_URI ORDER STEPS STEP_SIZE N_IN VR... VR_OUT...
 * ORDER "step-then-get" (a plant: set inputs, doStep, get outputs) or "get-then-step" (a
 * direct-feedthrough controller: set inputs, get outputs, doStep). The inputs vary every step
 * (0.002 sin(t + i), around each input's start value). Prints the mean time per step [us]
 * of the fastest of 5 repetitions, each from a fresh initialisation.
 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

static void quiet(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                  fmi2String category, fmi2String message, ...) {
    (void)env; (void)name; (void)status; (void)category; (void)message;
}

#define LOAD(name)                                                              \
    fmi2##name##TYPE *name = (fmi2##name##TYPE *)dlsym(lib, "fmi2" #name);      \
    if (!name) { fprintf(stderr, "missing fmi2%s\n", #name); return 3; }

int main(int argc, char **argv) {
    if (argc < 9) { fprintf(stderr, "usage: see source\n"); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    LOAD(Instantiate) LOAD(SetupExperiment) LOAD(EnterInitializationMode)
    LOAD(ExitInitializationMode) LOAD(SetReal) LOAD(GetReal) LOAD(DoStep) LOAD(FreeInstance)
    LOAD(Reset)
    int get_first = strcmp(argv[4], "get-then-step") == 0;
    int steps = atoi(argv[5]);
    double h = atof(argv[6]);
    size_t n_in = (size_t)atoi(argv[7]), n_out = (size_t)argc - 8 - n_in;
    fmi2ValueReference vr_in[16], vr_out[64];
    double base[16], u[16], out[64];
    for (size_t i = 0; i < n_in; i++) vr_in[i] = (fmi2ValueReference)atoi(argv[8 + i]);
    for (size_t i = 0; i < n_out; i++) vr_out[i] = (fmi2ValueReference)atoi(argv[8 + n_in + i]);
    fmi2CallbackFunctions cb = {quiet, calloc, free, NULL, NULL};
    fmi2Component c = Instantiate("timer", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False,
                                  fmi2False);
    if (!c) return 5;
    double best = INFINITY, checksum = 0.0;
    for (int repeat = 0; repeat < 5; repeat++) {
        Reset(c);
        SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        EnterInitializationMode(c);
        ExitInitializationMode(c);
        GetReal(c, vr_in, n_in, base);
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (int k = 0; k < steps; k++) {
            double t = k * h;
            for (size_t i = 0; i < n_in; i++) u[i] = base[i] + 0.002 * sin(t + (double)i);
            if (SetReal(c, vr_in, n_in, u) > fmi2Warning) return 4;
            if (get_first && GetReal(c, vr_out, n_out, out) > fmi2Warning) return 4;
            if (DoStep(c, t, h, fmi2True) > fmi2Warning) return 4;
            if (!get_first && GetReal(c, vr_out, n_out, out) > fmi2Warning) return 4;
            checksum += out[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        double us = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / 1e3 / steps;
        if (us < best) best = us;
    }
    FreeInstance(c);
    printf("%.6f %.17g\n", best, checksum);
    return 0;
}
