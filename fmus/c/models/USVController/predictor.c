/* The disturbance estimate's trend for the delay compensation; controller/predictor.py. */
#include "predictor.h"

#include <math.h>

void usvc_trend_init(usvc_trend *t, double h) {
    *t = (usvc_trend){.h = h, .decay = exp(-h / USVC_TREND_MEMORY)};
}

void usvc_trend_update(usvc_trend *t, const double estimate[3], double trend[3]) {
    for (int i = 0; i < 3; i++) {
        double change = t->started ? estimate[i] - t->previous[i] : 0.0;
        t->previous[i] = estimate[i];
        t->peak[i] = fmax(fabs(change) / t->h, t->peak[i] * t->decay);
        trend[i] = change / (1.0 + pow(t->peak[i] / USVC_TREND_RATE_SCALE, 4.0));
    }
    t->started = 1;
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static const usvc_state_field trend_fields[] = {
    {USVC_STATE_FIELD(usvc_trend, previous, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_trend, peak, 3, USVC_STATE_NONNEGATIVE)},
    {USVC_STATE_FIELD(usvc_trend, started, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
};
const usvc_state_table usvc_trend_state = USVC_STATE_TABLE(trend_fields);
