/* Run-time consistency monitors (controller/monitor.py). */
#include "monitor.h"

#include <math.h>

void usvc_monitor_init(usvc_monitor *m, double h, double floor, double prefilter, double warm_up,
                       double off_ratio) {
    m->off_ratio = off_ratio;
    m->prefilter = prefilter == 0.0 ? 1.0 : -expm1(-h / prefilter);
    m->smoothing = -expm1(-h / USVC_MONITOR_MEMORY);
    for (int i = 0; i < 3; i++) m->model_residual[i] = m->paper_residual[i] = 0.0;
    m->step = h / USVC_MONITOR_BLEND_TIME;
    m->floor2 = floor * floor;
    m->warm_up = ceil(warm_up / h);
    m->model_power = m->paper_power = 0.0;
    m->ratio = 0.0;
    m->updates = 0.0;
    m->active = 1;
    m->weight = 1.0;
}

void usvc_monitor_update(usvc_monitor *m, const double model_residual[3], const double paper_residual[3]) {
    double model2 = 0.0, paper2 = 0.0;
    for (int i = 0; i < 3; i++) {
        m->model_residual[i] += m->prefilter * (model_residual[i] - m->model_residual[i]);
        m->paper_residual[i] += m->prefilter * (paper_residual[i] - m->paper_residual[i]);
        model2 += m->model_residual[i] * m->model_residual[i];
        paper2 += m->paper_residual[i] * m->paper_residual[i];
    }
    m->model_power += m->smoothing * (model2 - m->model_power);
    m->paper_power += m->smoothing * (paper2 - m->paper_power);
    m->ratio = sqrt((m->model_power + m->floor2) / (m->paper_power + m->floor2));
    m->updates += 1.0;
    if (m->updates < m->warm_up) return;
    if (m->active && m->ratio > m->off_ratio)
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

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static const usvc_state_field monitor_fields[] = {
    {USVC_STATE_FIELD(usvc_monitor, model_residual, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_monitor, paper_residual, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_monitor, model_power, 1, USVC_STATE_NONNEGATIVE)},
    {USVC_STATE_FIELD(usvc_monitor, paper_power, 1, USVC_STATE_NONNEGATIVE)},
    {USVC_STATE_FIELD(usvc_monitor, ratio, 1, USVC_STATE_NONNEGATIVE)},
    {USVC_STATE_FIELD(usvc_monitor, updates, 1, USVC_STATE_COUNT)},
    {USVC_STATE_FIELD(usvc_monitor, active, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
    {USVC_STATE_FIELD(usvc_monitor, weight, 1, USVC_STATE_BOUNDED), .lo = 0.0, .hi = 1.0},
};
const usvc_state_table usvc_monitor_state = USVC_STATE_TABLE(monitor_fields);
