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
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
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

/* ------------------------------------------------------------------ the lean start
 * What `fivebar run --native --no-log` needs besides the loop, so that it imports neither
 * fmpy nor numpy (cosim/lean_run.py, cosim/fmi2_ctypes.py).
 *
 * fb_logger is the FMUs' fmi2CallbackLogger: it formats the variadic arguments exactly as
 * fmpy's logger proxy does (vsnprintf into 2048 bytes) and hands the line to the one sink
 * the master installed (ctypes cannot take variadic callbacks).
 */
#define FB_MAX_MESSAGE_LENGTH 2048

typedef void (*fb_sink)(void *, const char *, int, const char *, const char *);
static fb_sink fb_log_sink = NULL;

void fb_set_log_sink(fb_sink sink) { fb_log_sink = sink; }

void fb_logger(void *env, const char *instance, int status, const char *category,
               const char *message, ...) {
    char buffer[FB_MAX_MESSAGE_LENGTH];
    va_list args;
    if (!fb_log_sink) return;
    va_start(args, message);
    vsnprintf(buffer, FB_MAX_MESSAGE_LENGTH, message, args);
    va_end(args);
    fb_log_sink(env, instance, status, category, buffer);
}

/* Columns `cols` of `n` rows of `width` values into dst, column j at dst + j * stride + at:
 * the summary's variables, one contiguous array each. */
void fb_gather(const double *rows, long n, long width, const long *cols, long n_cols,
               double *dst, long stride, long at) {
    for (long j = 0; j < n_cols; j++) {
        double *out = dst + j * stride + at;
        const double *in = rows + cols[j];
        for (long i = 0; i < n; i++)
            out[i] = in[i * width];
    }
}

/* numpy's pairwise summation of float64 (numpy/_core/src/umath/loops_utils.h.src,
 * PW_BLOCKSIZE 128, eight accumulators), the order np.sum adds a contiguous array in: the
 * summary's RMS then has numpy's rounding, bit for bit (tests/test_lean_run.py). */
static double fb_pairwise(const double *a, long n) {
    if (n < 8) {
        double res = 0.;
        for (long i = 0; i < n; i++)
            res += a[i];
        return res;
    } else if (n <= 128) {
        double r[8], res;
        long i;
        for (int j = 0; j < 8; j++)
            r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++)
                r[j] += a[i + j];
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++)
            res += a[i];
        return res;
    } else {
        long n2 = n / 2;
        n2 -= n2 % 8;
        return fb_pairwise(a, n2) + fb_pairwise(a + n2, n - n2);
    }
}

double fb_sum(const double *a, long n) { return fb_pairwise(a, n); }

/* np.sum(x * x) of a column without NaN (the caller checks: fb_count_nan); -1 when no
 * memory for the squares. */
double fb_sum_squares(const double *x, long n) {
    double *sq = malloc((size_t)(n > 0 ? n : 1) * sizeof(double)), res;
    if (!sq) return -1.0;
    for (long i = 0; i < n; i++)
        sq[i] = x[i] * x[i];
    res = fb_pairwise(sq, n);
    free(sq);
    return res;
}

long fb_count_nan(const double *x, long n) {
    long count = 0;
    for (long i = 0; i < n; i++)
        count += isnan(x[i]) ? 1 : 0;
    return count;
}

/* max |x| of a column without NaN (n >= 1); the largest value is the same in any order */
double fb_max_abs(const double *x, long n) {
    double m = fabs(x[0]);
    for (long i = 1; i < n; i++)
        if (fabs(x[i]) > m) m = fabs(x[i]);
    return m;
}

/* max over the rows of sqrt(x_0^2 + x_1^2 + ...), the columns `stride` apart, summed in
 * the order of the summary's Python sum (left to right) */
double fb_max_norm(const double *x, long n, long n_cols, long stride) {
    double m = 0.;
    for (long i = 0; i < n; i++) {
        double s = x[i] * x[i];
        for (long j = 1; j < n_cols; j++)
            s = s + x[j * stride + i] * x[j * stride + i];
        s = sqrt(s);
        if (i == 0 || s > m) m = s;
    }
    return m;
}
