/* Run-time consistency monitors of the beyond-the-paper parts (controller/monitor.py, whose module
 * docstring states them): the low-passed powers of a part's prediction residual and of the
 * paper's method's, their ratio q, the hysteresis and the weight w that blends the part back to
 * the paper's method. No allocation: the state is this structure. */
#ifndef USVC_MONITOR_H
#define USVC_MONITOR_H

#include "state_table.h"
#include "usvc_parameters.h"  /* USVC_MONITOR_MEMORY, _OFF_RATIO, _ON_RATIO, _BLEND_TIME, _RESIDUAL_SMOOTHING,
                                  USVC_SWAY_MONITOR_FLOOR, USVC_WAVE_MONITOR_WARM_UP,
                                  USVC_WAVE_MONITOR_FLOOR (controller/monitor.py), read from the library */

typedef struct {
    double prefilter;     /* 1 - exp(-h / prefilter time constant) (1: none): the residuals' low-pass */
    double smoothing;     /* 1 - exp(-h / memory) */
    double step;          /* the weight's move per sample, h / blend_time */
    double floor2;        /* floor^2 */
    double off_ratio;     /* q above it: the part turns off */
    double warm_up;       /* ceil(memory / h): updates before q decides */
    /* state */
    double model_residual[3], paper_residual[3];  /* the low-passed residuals */
    double model_power, paper_power;
    double ratio;         /* q; 0 until the first update */
    double updates;
    int active;
    double weight;        /* 1: the part's model, 0: the paper's method */
} usvc_monitor;

/* ConsistencyMonitor of controller/monitor.py with the shared settings, the part's floor (in its residual's
 * unit), prefilter time constant (s; 0: none), warm-up (s) and off ratio: sway_monitor, wave_monitor there. */
void usvc_monitor_init(usvc_monitor *m, double h, double floor, double prefilter, double warm_up,
                       double off_ratio);

/* One sample: the residuals (3) of the part's model and of the paper's method. */
void usvc_monitor_update(usvc_monitor *m, const double model_residual[3], const double paper_residual[3]);

/* out (n) = paper + weight (model - paper), exactly one of them at weight 0 and 1 (monitor.blend). */
void usvc_blend(const double *paper, const double *model, double weight, int n, double *out);

/* The fields of a usvc_monitor in an FMU state (state_table.h). */
extern const usvc_state_table usvc_monitor_state;

#endif
