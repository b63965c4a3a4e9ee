/* Line (Case I), sine (Case II) and waypoints; the expressions follow controller/trajectory.py. */
#include <math.h>
#include <string.h>

#include "trajectory.h"

void usvc_trajectory_evaluate(const usvc_trajectory *tr, double t, double derivs[8]) {
    double a = tr->speed;
    memset(derivs, 0, 8 * sizeof *derivs);
    switch (tr->kind) {
    case USVC_LINE: {
        double k = tr->slope;
        derivs[0] = a * t;
        derivs[1] = k * a * t + tr->offset;
        derivs[2] = a;
        derivs[3] = k * a;
        break;
    }
    case USVC_SINE: {
        double amp = tr->amplitude, w = tr->wavenumber;
        double phase = w * a * t, s = sin(phase), c = cos(phase), wa = w * a;
        derivs[0] = a * t;
        derivs[1] = amp * s + tr->offset;
        derivs[2] = a;
        derivs[3] = amp * wa * c;
        derivs[5] = -amp * pow(wa, 2.0) * s;  /* pow: Python's ** on floats */
        derivs[7] = -amp * pow(wa, 3.0) * c;
        break;
    }
    case USVC_WAYPOINTS:
        usvc_spline_evaluate(&tr->spline, t, derivs);
        break;
    }
}
