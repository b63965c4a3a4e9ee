/* Nonlinear disturbance observer of eq. 11 (corrected sign), exactly discretised with the
 * input held and nu first-order held over a sample (controller/observer.py). */
#ifndef USVC_OBSERVER_H
#define USVC_OBSERVER_H

#include "state_table.h"
#include "usvc_settings.h"  /* usvc_observer_settings: ObserverSettings of controller/observer.py */
#include "vessel.h"

typedef struct {
    usvc_vessel p;
    double LM[3];       /* l m_ii (kg/s) */
    double d[3];        /* d_ii */
    double decay[3];    /* e^{-l h} */
    double beta[3];
    double coriolis_sign;  /* -1, or +1 for the paper's printed sign */
    double z[3];
    double w_prev[3];   /* w at the last sample with the tau applied then */
    double tau_prev[3];
    int pending;        /* tau_prev holds a command not yet propagated */
} usvc_observer;

/* The observer sampled every h (s), from nu0 (3) with a zero estimate. */
void usvc_observer_init(usvc_observer *obs, const usvc_observer_settings *s, double h, const double nu0[3]);

/* Advance z to this sample with the measured nu (3), then tau_d_hat (3) [N, N, N.m]. */
void usvc_observer_estimate(usvc_observer *obs, const double nu[3], double tau_d_hat[3]);

/* Record this sample's nu and the applied tau3 = [tau_u, 0, tau_r] held until the next one. */
void usvc_observer_hold(usvc_observer *obs, const double nu[3], const double tau3[3]);

/* The fields of a usvc_observer in an FMU state (state_table.h). */
extern const usvc_state_table usvc_observer_state;

#endif
