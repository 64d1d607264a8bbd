/* A plain C loop over the paper's two FMUs, in the order `fivebar run` uses: the reference
 * for the master's stepping loop (benchmarks/bench_master.py writes its plan file).
 *
 * usage: closed_loop PLAN_FILE
 * The plan file (text, written from the master's SystemPlan):
 *   instances N, then per instance: BINARY GUID RESOURCE_URI NAME
 *   params M, then per parameter: INSTANCE VR VALUE (Real, set before initialisation)
 *   run START STOP_STEPS H
 *   width W (values in the buffer), ops P, then per operation
 *     g INSTANCE N OFFSET VR...               (fmi2GetReal into buffer[OFFSET..])
 *     s INSTANCE N OFFSET VR... C DST SRC...  (copy C values in the buffer, then fmi2SetReal)
 * Set-up as the master does (setup experiment, initialisation mode, transfer, exit,
 * transfer), then STOP_STEPS steps: every doStep(t_k, h), then the operations at t_{k+1}.
 * Prints the loop's seconds (best of REPEATS fresh runs) and the final buffer (%.17g).
 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

#define MAX_INST 8
#define MAX_OPS 64
#define MAX_N 256
#define REPEATS 5

static void quiet(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                  fmi2String category, fmi2String message, ...) {
    (void)env; (void)name; (void)category;
    if (status > fmi2Warning) fprintf(stderr, "FMU error: %s\n", message);
}

typedef struct {
    void *lib;
    char binary[4096], guid[256], uri[4096], name[64];
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2Component c;
} Inst;

typedef struct {
    char kind;
    int inst, n, offset, n_copies;
    fmi2ValueReference vr[MAX_N];
    int dst[MAX_N], src[MAX_N];
} Op;

static Inst inst[MAX_INST];
static Op ops[MAX_OPS];
static int n_inst, n_ops, n_params, width;
static int p_inst[MAX_N];
static fmi2ValueReference p_vr[MAX_N];
static double p_value[MAX_N];
static double buffer[4 * MAX_N];

#define LOAD(i, field, name)                                                   \
    inst[i].field = dlsym(inst[i].lib, name);                                  \
    if (!inst[i].field) { fprintf(stderr, "missing %s\n", name); exit(3); }

static int transfer(void) {
    for (int o = 0; o < n_ops; o++) {
        Op *op = &ops[o];
        Inst *in = &inst[op->inst];
        if (op->kind == 'g') {
            if (in->get_real(in->c, op->vr, (size_t)op->n, buffer + op->offset) != fmi2OK)
                return 1;
        } else {
            for (int i = 0; i < op->n_copies; i++) buffer[op->dst[i]] = buffer[op->src[i]];
            if (in->set_real(in->c, op->vr, (size_t)op->n, buffer + op->offset) != fmi2OK)
                return 1;
        }
    }
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 2) { fprintf(stderr, "usage: closed_loop PLAN_FILE\n"); return 2; }
    FILE *f = fopen(argv[1], "r");
    if (!f) { perror(argv[1]); return 2; }
    double start, h;
    long steps;
    if (fscanf(f, " instances %d", &n_inst) != 1 || n_inst > MAX_INST) return 2;
    for (int i = 0; i < n_inst; i++) {
        if (fscanf(f, " %4095s %255s %4095s %63s", inst[i].binary, inst[i].guid, inst[i].uri,
                   inst[i].name) != 4) return 2;
        inst[i].lib = dlopen(inst[i].binary, RTLD_NOW | RTLD_LOCAL);
        if (!inst[i].lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
        LOAD(i, instantiate, "fmi2Instantiate") LOAD(i, setup, "fmi2SetupExperiment")
        LOAD(i, enter, "fmi2EnterInitializationMode")
        LOAD(i, exit_init, "fmi2ExitInitializationMode") LOAD(i, set_real, "fmi2SetReal")
        LOAD(i, get_real, "fmi2GetReal") LOAD(i, do_step, "fmi2DoStep")
        LOAD(i, free_instance, "fmi2FreeInstance")
    }
    if (fscanf(f, " params %d", &n_params) != 1 || n_params > MAX_N) return 2;
    for (int p = 0; p < n_params; p++)
        if (fscanf(f, " %d %u %lf", &p_inst[p], &p_vr[p], &p_value[p]) != 3) return 2;
    if (fscanf(f, " run %lf %ld %lf", &start, &steps, &h) != 3) return 2;
    if (fscanf(f, " width %d ops %d", &width, &n_ops) != 2 || n_ops > MAX_OPS) return 2;
    for (int o = 0; o < n_ops; o++) {
        Op *op = &ops[o];
        if (fscanf(f, " %c %d %d %d", &op->kind, &op->inst, &op->n, &op->offset) != 4)
            return 2;
        for (int i = 0; i < op->n; i++) if (fscanf(f, " %u", &op->vr[i]) != 1) return 2;
        op->n_copies = 0;
        if (op->kind == 's') {
            if (fscanf(f, " %d", &op->n_copies) != 1) return 2;
            for (int i = 0; i < op->n_copies; i++)
                if (fscanf(f, " %d %d", &op->dst[i], &op->src[i]) != 2) return 2;
        }
    }
    fclose(f);
    fmi2CallbackFunctions cb = {quiet, calloc, free, NULL, NULL};
    double best = 1e300;
    for (int repeat = 0; repeat < REPEATS; repeat++) {
        memset(buffer, 0, sizeof buffer);
        for (int i = 0; i < n_inst; i++) {
            inst[i].c = inst[i].instantiate(inst[i].name, fmi2CoSimulation, inst[i].guid,
                                            inst[i].uri, &cb, fmi2False, fmi2False);
            if (!inst[i].c) return 5;
        }
        for (int p = 0; p < n_params; p++) {
            Inst *in = &inst[p_inst[p]];
            if (in->set_real(in->c, &p_vr[p], 1, &p_value[p]) != fmi2OK) return 4;
        }
        for (int i = 0; i < n_inst; i++)
            inst[i].setup(inst[i].c, fmi2False, 0.0, start, fmi2True, start + steps * h);
        for (int i = 0; i < n_inst; i++) inst[i].enter(inst[i].c);
        if (transfer()) return 4;
        for (int i = 0; i < n_inst; i++) inst[i].exit_init(inst[i].c);
        if (transfer()) return 4;
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (long k = 0; k < steps; k++) {
            const double t = start + (double)k * h;
            for (int i = 0; i < n_inst; i++)
                if (inst[i].do_step(inst[i].c, t, h, fmi2True) != fmi2OK) return 4;
            if (transfer()) return 4;
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        double s = (double)(b.tv_sec - a.tv_sec) + (double)(b.tv_nsec - a.tv_nsec) * 1e-9;
        if (s < best) best = s;
        for (int i = 0; i < n_inst; i++) inst[i].free_instance(inst[i].c);
    }
    printf("%.9f\n", best);
    for (int i = 0; i < width; i++) printf("%.17g\n", buffer[i]);
    return 0;
}
