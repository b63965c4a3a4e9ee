/* The disturbance estimate's trend for the delay compensation (controller/predictor.py
 * DisturbanceTrend): its change over the last sample, weighted by 1 / (1 + q),
 * q = (rho / USVC_TREND_RATE_SCALE)^4, rho the recent peak of its rate per axis (decay time
 * USVC_TREND_MEMORY). */
#ifndef USVC_PREDICTOR_H
#define USVC_PREDICTOR_H

#include "state_table.h"
#include "usvc_parameters.h"  /* USVC_TREND_RATE_SCALE, USVC_TREND_MEMORY (predictor), read from the library */

typedef struct {
    double h, decay;     /* sample time (s), exp(-h / USVC_TREND_MEMORY) */
    double previous[3];  /* the estimate of the last sample [N, N, N.m] */
    double peak[3];      /* rho (N/s, N/s, N.m/s) */
    int started;         /* previous holds an estimate */
} usvc_trend;

void usvc_trend_init(usvc_trend *t, double h);

/* Record this sample's estimate (3) and write its trend per sample (3; zero at the first). */
void usvc_trend_update(usvc_trend *t, const double estimate[3], double trend[3]);

/* The fields of a usvc_trend in an FMU state (state_table.h). */
extern const usvc_state_table usvc_trend_state;

#endif
