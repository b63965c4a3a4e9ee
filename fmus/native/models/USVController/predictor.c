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
