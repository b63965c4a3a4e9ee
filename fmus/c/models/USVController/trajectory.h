/* Reference position trajectories with derivatives up to third order (controller/trajectory.py).
 * evaluate -> derivs (4 x 2, row-major): rows position (m), velocity (m/s), acceleration (m/s2),
 * jerk (m/s3) of (x, y) at time t (s). */
#ifndef USVC_TRAJECTORY_H
#define USVC_TRAJECTORY_H

#include "spline.h"

typedef enum { USVC_LINE, USVC_SINE, USVC_WAYPOINTS } usvc_trajectory_kind;

typedef struct {
    usvc_trajectory_kind kind;
    double speed, slope, offset;   /* line: x_R = speed t, y_R = slope x_R + offset */
    double amplitude, wavenumber;  /* sine: y_R = amplitude sin(wavenumber x_R) + offset */
    usvc_spline spline;            /* waypoints (spline.h) */
} usvc_trajectory;

void usvc_trajectory_evaluate(const usvc_trajectory *trajectory, double t, double derivs[8]);

#endif
