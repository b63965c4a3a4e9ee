/* Waypoints (controller/trajectory.py Waypoints): the quintic interpolating B-spline through
 * timed waypoints (t_i s, x_i m, y_i m) with not-a-knot end conditions, as scipy's
 * make_interp_spline(t, [x, y], k=5) builds it, and its first three derivatives. Outside
 * [t_0, t_end] the reference holds the end point at rest. */
#ifndef USVC_SPLINE_H
#define USVC_SPLINE_H

#include <stddef.h>

typedef struct {
    int n;               /* waypoints = B-spline coefficients (0: no spline) */
    double *knots;       /* n + 6 knots; derivative d uses knots + d */
    double *coef[4];     /* derivative d: n - d coefficients of (x, y), interleaved */
    double t_start, t_end;
} usvc_spline;

/* Fit the spline through n rows (t, x, y); returns 0, or -1 with a one-line message (bad rows,
 * fewer than 6, times not strictly increasing, out of memory). Allocates; usvc_spline_free. */
int usvc_spline_fit(usvc_spline *spline, const double *t, const double *x, const double *y, int n,
                    char *message, size_t size);

/* Read a CSV with header t,x,y and one waypoint a row, and fit the spline (as usvc_spline_fit). */
int usvc_spline_from_csv(usvc_spline *spline, const char *path, char *message, size_t size);

/* derivs (4 x 2, row-major): position, velocity, acceleration, jerk of (x, y) at time t (s). */
void usvc_spline_evaluate(const usvc_spline *spline, double t, double derivs[8]);

void usvc_spline_free(usvc_spline *spline);

#endif
