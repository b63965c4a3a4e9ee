/* OSQP's timer (inc/private/timing.h), which the osqp package's sources leave to the platform:
 * a monotonic clock (usvc_seconds, clock.h; tracking.c's solve_time reads it too). OSQP_ENABLE_PROFILING (osqp_configure.h) needs it for
 * OSQP's time_limit, the safety stop of a solve (USVC_QP_TIME_LIMIT, controller/tracking.py). */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200809L  /* clock_gettime */
#endif
#include <time.h>

#include "clock.h"
#include "glob_opts.h"
#include "timing.h"

struct OSQPTimer_ {
    double start;  /* s */
};

double usvc_seconds(void) {
    struct timespec ts;
#ifdef _WIN32
    timespec_get(&ts, TIME_UTC);
#else
    clock_gettime(CLOCK_MONOTONIC, &ts);
#endif
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

OSQPTimer *OSQPTimer_new(void) { return c_calloc(1, sizeof(OSQPTimer)); }

void OSQPTimer_free(OSQPTimer *t) { c_free(t); }

void osqp_tic(OSQPTimer *t) { t->start = usvc_seconds(); }

OSQPFloat osqp_toc(OSQPTimer *t) { return usvc_seconds() - t->start; }
