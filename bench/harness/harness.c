/*
 * Timing harness of `make bench` (bench/run.py builds it into build/bench/<model>/harness.so).
 *
 * Every implementation lives in its own translation unit and is reached only through a function
 * pointer, so nothing is inlined into the timing loop. Inputs are cycled from a table of random
 * states, inputs and parameters (a different row every call), so no part of a call can be hoisted
 * out of the loop; one output entry per call (a different one each time) is summed into a sink
 * that is stored to a volatile at the end, so no call can be dropped.
 *
 * bench_run() interleaves the implementations: every repeat times each entry once, in an order
 * shuffled afresh per repeat, and the caller takes medians over repeats.
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <stdint.h>
#include <time.h>

enum { SIG_F, SIG_JAC, SIG_FJ, SIG_RK4, SIG_F32, SIG_JAC32, SIG_FJ32, SIG_RK4_32, SIG_COUNT };

typedef void (*f64_fn)(const double *x, const double *u, const double *p, double *xdot);
typedef void (*jac64_fn)(const double *x, const double *u, const double *p, double *A, double *B);
typedef void (*fj64_fn)(const double *x, const double *u, const double *p, double *xdot, double *A, double *B);
typedef void (*rk464_fn)(const double *x, const double *u, const double *p, double dt, double *x_next);
typedef void (*f32_fn)(const float *x, const float *u, const float *p, float *xdot);
typedef void (*jac32_fn)(const float *x, const float *u, const float *p, float *A, float *B);
typedef void (*fj32_fn)(const float *x, const float *u, const float *p, float *xdot, float *A, float *B);
typedef void (*rk432_fn)(const float *x, const float *u, const float *p, float dt, float *x_next);

/* The input table: n rows of x (nx), u (nu), p (np), in double and (the same values) in float. */
typedef struct {
    const double *x, *u, *p;
    const float *xf, *uf, *pf;
    int nx, nu, np, n;
    double dt;
} Table;

/* One thing to time: a function, its signature and how many calls make one timed batch. */
typedef struct {
    void *fn;
    int sig;
    long calls;
} Entry;

#define MAX_NX 32
static double A64[MAX_NX * MAX_NX] __attribute__((aligned(64)));
static double B64[MAX_NX * MAX_NX] __attribute__((aligned(64)));
static double v64[MAX_NX] __attribute__((aligned(64)));
static float A32[MAX_NX * MAX_NX] __attribute__((aligned(64)));
static float B32[MAX_NX * MAX_NX] __attribute__((aligned(64)));
static float v32[MAX_NX] __attribute__((aligned(64)));

volatile double bench_sink;

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* The loop, once per signature: CALL is the call, OUT the array one entry of is summed, NOUT its size. */
#define TIMED_LOOP(REAL, XS, US, PS, CALL, OUT, NOUT)                                           \
    do {                                                                                        \
        const REAL *xs = (XS), *us = (US), *ps = (PS);                                          \
        const int nx = t->nx, nu = t->nu, np = t->np, n = t->n, nout = (NOUT);                  \
        int j = 0, k = 0;                                                                       \
        double acc = 0.0;                                                                       \
        const double start = now_ns();                                                          \
        for (long i = 0; i < e->calls; ++i) {                                                   \
            const REAL *x = xs + (long)j * nx, *u = us + (long)j * nu, *p = ps + (long)j * np;  \
            CALL;                                                                               \
            acc += (double)(OUT)[k];                                                            \
            if (++j == n) j = 0;                                                                \
            if (++k == nout) k = 0;                                                             \
        }                                                                                       \
        elapsed = now_ns() - start;                                                             \
        bench_sink = bench_sink + acc;                                                          \
    } while (0)

/* Nanoseconds per call of one entry, over e->calls calls. */
static double time_entry(const Table *t, const Entry *e)
{
    double elapsed = 0.0;
    const int nxx = t->nx * t->nx, nxu = t->nx * t->nu;
    const float dtf = (float)t->dt;
    switch (e->sig) {
    case SIG_F:
        TIMED_LOOP(double, t->x, t->u, t->p, ((f64_fn)e->fn)(x, u, p, v64), v64, nx);
        break;
    case SIG_JAC:
        TIMED_LOOP(double, t->x, t->u, t->p, ((jac64_fn)e->fn)(x, u, p, A64, B64), A64, nxx);
        break;
    case SIG_FJ:
        TIMED_LOOP(double, t->x, t->u, t->p, ((fj64_fn)e->fn)(x, u, p, v64, A64, B64), B64, nxu);
        break;
    case SIG_RK4:
        TIMED_LOOP(double, t->x, t->u, t->p, ((rk464_fn)e->fn)(x, u, p, t->dt, v64), v64, nx);
        break;
    case SIG_F32:
        TIMED_LOOP(float, t->xf, t->uf, t->pf, ((f32_fn)e->fn)(x, u, p, v32), v32, nx);
        break;
    case SIG_JAC32:
        TIMED_LOOP(float, t->xf, t->uf, t->pf, ((jac32_fn)e->fn)(x, u, p, A32, B32), A32, nxx);
        break;
    case SIG_FJ32:
        TIMED_LOOP(float, t->xf, t->uf, t->pf, ((fj32_fn)e->fn)(x, u, p, v32, A32, B32), B32, nxu);
        break;
    case SIG_RK4_32:
        TIMED_LOOP(float, t->xf, t->uf, t->pf, ((rk432_fn)e->fn)(x, u, p, dtf, v32), v32, nx);
        break;
    default:
        return -1.0;
    }
    return elapsed / (double)e->calls;
}

static uint64_t xorshift(uint64_t *s)
{
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    return *s;
}

/*
 * Time every entry `repeats` times, interleaved: ns[r * n_entries + i] is entry i in repeat r.
 * One untimed warm-up round comes first. Returns 0, or -1 for a bad signature or size.
 */
int bench_run(const Table *t, const Entry *entries, int n_entries, int repeats, uint64_t seed, double *ns)
{
    int order[1024];
    if (n_entries > 1024 || t->nx > MAX_NX || t->nu > MAX_NX) return -1;
    for (int i = 0; i < n_entries; ++i) {
        if (entries[i].sig < 0 || entries[i].sig >= SIG_COUNT) return -1;
        order[i] = i;
    }
    uint64_t s = seed ? seed : 0x9E3779B97F4A7C15u;
    for (int r = -1; r < repeats; ++r) {
        for (int i = n_entries - 1; i > 0; --i) { /* Fisher-Yates shuffle of the order */
            const int j = (int)(xorshift(&s) % (uint64_t)(i + 1));
            const int tmp = order[i];
            order[i] = order[j];
            order[j] = tmp;
        }
        for (int i = 0; i < n_entries; ++i) {
            const double v = time_entry(t, &entries[order[i]]);
            if (r >= 0) ns[(long)r * n_entries + order[i]] = v;
        }
    }
    return 0;
}

/* ns per call of one entry over its calls (used to choose e->calls for a batch of a given length). */
double bench_once(const Table *t, const Entry *e)
{
    return time_entry(t, e);
}
