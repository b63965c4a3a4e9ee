/* Run-time consistency monitors of the beyond-the-paper parts (controller/monitor.py, whose module
 * docstring states them): the low-passed powers of a part's prediction residual and of the
 * paper's method's, their ratio q, the hysteresis and the weight w that blends the part back to
 * the paper's method. No allocation: the state is this structure. */
#ifndef USVC_MONITOR_H
#define USVC_MONITOR_H

#include "usvc_parameters.h"  /* USVC_MONITOR_MEMORY, _OFF_RATIO, _ON_RATIO, _BLEND_TIME, USVC_SWAY_MONITOR_FLOOR,
                                  USVC_WAVE_MONITOR_FLOOR (controller/monitor.py), read from the library */

typedef struct {
    double smoothing;     /* 1 - exp(-h / memory) */
    double step;          /* the weight's move per sample, h / blend_time */
    double floor2;        /* floor^2 */
    double warm_up;       /* ceil(memory / h): updates before q decides */
    /* state */
    double model_power, paper_power;
    double ratio;         /* q; 0 until the first update */
    double updates;
    int active;
    double weight;        /* 1: the part's model, 0: the paper's method */
} usvc_monitor;

/* monitor(sample_time, floor) of controller/monitor.py: the shared settings, the part's floor. */
void usvc_monitor_init(usvc_monitor *m, double h, double floor);

/* One sample: the squared residuals of the part's model and of the paper's method. */
void usvc_monitor_update(usvc_monitor *m, double model_residual2, double paper_residual2);

/* out (n) = paper + weight (model - paper), exactly one of them at weight 0 and 1 (monitor.blend). */
void usvc_blend(const double *paper, const double *model, double weight, int n, double *out);

#endif
