/* The machine's own scheduling jitter: a bare loop that sleeps to each tick of a period
 * (clock_nanosleep, TIMER_ABSTIME on CLOCK_MONOTONIC) and records how late it wakes.
 *
 *   jitter <period_us> <ticks> [priority]
 *   ->   "late_ns <median> <p99> <max> <ticks over 2x the median> <ticks late by over 1 ms> <over 10 ms>"
 *
 * With a priority (1-99), SCHED_FIFO at it with memory locked, as usv-target --rt: where that is
 * not permitted a line on stderr says so and the loop runs as it is.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 3 && argc != 4) {
        fprintf(stderr, "usage: jitter <period_us> <ticks> [priority]\n");
        return 2;
    }
    long period = atol(argv[1]) * 1000L, ticks = atol(argv[2]), priority = argc == 4 ? atol(argv[3]) : 0;
    double *late = malloc(sizeof *late * (size_t)ticks);
    if (period <= 0 || ticks <= 0 || priority < 0 || priority > 99 || !late) return 2;
    if (priority > 0) {
        struct sched_param param = {.sched_priority = (int)priority};
        if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) fprintf(stderr, "jitter: memory not locked (%s)\n", strerror(errno));
        if (sched_setscheduler(0, SCHED_FIFO, &param) != 0)
            fprintf(stderr, "jitter: SCHED_FIFO not permitted (%s); running SCHED_OTHER\n", strerror(errno));
    }
    struct timespec next, now;
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (long k = 0; k < ticks; k++) {
        next.tv_nsec += period;
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec++;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        clock_gettime(CLOCK_MONOTONIC, &now);
        late[k] = (double)(now.tv_sec - next.tv_sec) * 1e9 + (double)(now.tv_nsec - next.tv_nsec);
    }
    qsort(late, (size_t)ticks, sizeof *late, by_value);
    long over = 0, over_1ms = 0, over_10ms = 0;
    for (long k = 0; k < ticks; k++) {
        over += late[k] > 2.0 * late[ticks / 2];
        over_1ms += late[k] > 1e6;
        over_10ms += late[k] > 1e7;
    }
    printf("late_ns %.0f %.0f %.0f %ld %ld %ld\n", late[ticks / 2], late[(long)(0.99 * (ticks - 1))], late[ticks - 1],
           over, over_1ms, over_10ms);
    free(late);
    return 0;
}
