/* Run-time consistency monitors (controller/monitor.py). */
#include "monitor.h"

#include <math.h>

void usvc_monitor_init(usvc_monitor *m, double h, double floor) {
    m->smoothing = -expm1(-h / USVC_MONITOR_MEMORY);
    m->step = h / USVC_MONITOR_BLEND_TIME;
    m->floor2 = floor * floor;
    m->warm_up = ceil(USVC_MONITOR_MEMORY / h);
    m->model_power = m->paper_power = 0.0;
    m->ratio = 0.0;
    m->updates = 0.0;
    m->active = 1;
    m->weight = 1.0;
}

void usvc_monitor_update(usvc_monitor *m, double model_residual2, double paper_residual2) {
    m->model_power += m->smoothing * (model_residual2 - m->model_power);
    m->paper_power += m->smoothing * (paper_residual2 - m->paper_power);
    m->ratio = sqrt((m->model_power + m->floor2) / (m->paper_power + m->floor2));
    m->updates += 1.0;
    if (m->updates < m->warm_up) return;
    if (m->active && m->ratio > USVC_MONITOR_OFF_RATIO)
        m->active = 0;
    else if (!m->active && m->ratio < USVC_MONITOR_ON_RATIO)
        m->active = 1;
    double target = m->active ? 1.0 : 0.0;
    m->weight = fmin(fmax(target, m->weight - m->step), m->weight + m->step);
}

void usvc_blend(const double *paper, const double *model, double weight, int n, double *out) {
    for (int i = 0; i < n; i++)
        out[i] = weight >= 1.0 ? model[i] : weight <= 0.0 ? paper[i] : paper[i] + weight * (model[i] - paper[i]);
}
