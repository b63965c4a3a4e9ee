/* A monotonic clock, in seconds: OSQP's timer (osqp/timing.c, which defines it) and the
 * controller's solve_time (tracking.c). */
#ifndef USVC_CLOCK_H
#define USVC_CLOCK_H

double usvc_seconds(void);

#endif
