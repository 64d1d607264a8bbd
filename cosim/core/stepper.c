/* The master's compiled stepping core: many communication steps in one call.
 *
 * The plan (built in Python, cosim/algorithm.py) is what the Python loop does at each step,
 * in the same order: fmi2DoStep(t_k, h) on every slave, then the planned get/set calls at
 * t_{k+1}, a set preceded by the copies of its inputs' values from the outputs they are
 * connected to. All values live in one buffer (every instance side by side); after each step
 * the whole buffer is copied into the caller's block of rows, one row per communication
 * point. Time is start + k h, never summed, exactly as the Python loop computes it (compiled
 * without contraction into fused multiply-adds, so the same rounding).
 *
 * fb_run returns 0 once the steps up to k_end are taken, or 1 at the first status that is
 * not fmi2OK: p->k is then the step, p->op the operation (0 .. n_steppers - 1: that slave's
 * doStep; n_steppers + i: call i) and p->status its status. The caller reports it exactly as
 * the Python loop does and, for a warning, resumes at p->op + 1. p->k is also the step being
 * taken while an FMU's logger callback runs: the caller hands the rows of the points up to
 * p->k to its observers before the log line.
 */
#include <stddef.h>
#include <string.h>

typedef int (*fb_get)(void *, const unsigned int *, size_t, double *);
typedef int (*fb_set)(void *, const unsigned int *, size_t, const double *);
typedef int (*fb_do_step)(void *, double, double, int);

typedef struct {
    void *function;           /* fmi2GetReal or fmi2SetReal */
    void *component;
    const unsigned int *vrs;  /* n value references */
    size_t n;
    long offset;              /* the first of its n values in the buffer */
    long is_get;
    long n_copies;            /* before a set: buffer[copies[2i]] = buffer[copies[2i + 1]] */
    const long *copies;
} fb_call;

typedef struct {
    void *function;  /* fmi2DoStep */
    void *component;
} fb_stepper;

typedef struct {
    double start, h;
    long n_steppers, n_calls, width;
    const fb_stepper *steppers;
    const fb_call *calls;
    double *buffer;
    long k;       /* the step to take next (or being taken, or that failed) */
    long op;      /* the operation of step k to do next (or that failed) */
    long status;  /* the status of the operation that stopped the run */
} fb_plan;

int fb_run(fb_plan *p, long k_end, double *rows, long row0) {
    const long ops = p->n_steppers + p->n_calls;
    double *buffer = p->buffer;
    const size_t row_bytes = (size_t)p->width * sizeof(double);
    for (; p->k < k_end; p->k++, p->op = 0) {
        const double t = p->start + (double)p->k * p->h;
        for (; p->op < ops; p->op++) {
            int status;
            if (p->op < p->n_steppers) {
                const fb_stepper *s = &p->steppers[p->op];
                status = ((fb_do_step)s->function)(s->component, t, p->h, 1);
            } else {
                const fb_call *c = &p->calls[p->op - p->n_steppers];
                if (c->is_get) {
                    status = ((fb_get)c->function)(c->component, c->vrs, c->n,
                                                   buffer + c->offset);
                } else {
                    for (long i = 0; i < c->n_copies; i++)
                        buffer[c->copies[2 * i]] = buffer[c->copies[2 * i + 1]];
                    status = ((fb_set)c->function)(c->component, c->vrs, c->n,
                                                   buffer + c->offset);
                }
            }
            if (status != 0) {
                p->status = status;
                return 1;
            }
        }
        memcpy(rows + (size_t)(p->k + 1 - row0) * (size_t)p->width, buffer, row_bytes);
    }
    return 0;
}
