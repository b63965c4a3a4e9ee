/* Wave-disturbance observer (beyond the paper; controller/wave_observer.py, whose module
 * docstring states the model): per axis j of tau_d = [tau_du, tau_dv, tau_dr] a bias and an
 * oscillator x_j = [b, q1, q2] at the wave frequency omega; a main observer (estimate,
 * compensation) and a narrow-band one (forecast, frequency lock) on the same measurement z_k,
 * and the frequency lock. No allocation: the state is this structure. */
#ifndef USVC_WAVE_OBSERVER_H
#define USVC_WAVE_OBSERVER_H

#include "state_table.h"
#include "usvc_settings.h"  /* usvc_wave_settings: WaveSettings of controller/wave_observer.py */
#include "vessel.h"

typedef struct {
    usvc_vessel p;
    double h;                 /* sample time (s) */
    double m[3], d[3];        /* diag(M), diag(D) */
    double l[3];              /* bandwidths l (1/s) */
    double bias_poles[3];     /* exp(-l h) */
    double ratio, lock_ratio, gain;  /* c, c_f, kappa */
    double omega_min, omega_max;     /* rad/s */
    double coriolis_sign;     /* -1, or +1 for the paper's printed sign */
    double start_length;      /* n_s = ceil(START_TIME_CONSTANTS / (min l h)) */
    double lock_delay;        /* ceil(LOCK_TIME_CONSTANTS / (c_f omega_0 h)): the lock runs from start_samples + this */
    /* state */
    double start_samples;     /* the bias-only start ends at this update (n_s, moved on by usvc_wave_hold_start) */
    double X[6][3];           /* rows 0-2 the main observer, 3-5 the narrow-band one (u, v, r); b, q1, q2 */
    double C, D;              /* averaged lag-one products of the lock */
    double samples;           /* updates so far */
    double nu_prev[3], n_prev[3], tau_prev[3];  /* nu, n(nu), tau3 of the last sample */
    int pending;              /* tau_prev holds a command not yet used (Python: tau_prev is not None) */
    /* of the last usvc_wave_estimate only (the consistency monitor's residuals; not state) */
    double sample_mean[3];    /* z_k / h (N) */
    double innovation[3];     /* (z_k - H x^_k) / h of the main observer (N) */
    int innovated;            /* that estimate updated the oscillators (Python: innovation is not None) */
    double omega;             /* rad/s */
    /* derived from omega (usvc_wave_set_omega) */
    double Phi_c, Phi_s;      /* Phi = blockdiag(1, [[c, s], [-s, c]]) */
    double H[3];
    double K[6][3];
} usvc_wave_observer;

/* WaveObserver(settings, h): sampled every h (s). */
void usvc_wave_init(usvc_wave_observer *obs, const usvc_wave_settings *s, double h);

/* omega (rad/s) and what follows from it: Phi, H and the gains K (WaveObserver._set_omega). */
void usvc_wave_set_omega(usvc_wave_observer *obs, double omega);

/* Advance to this sample with the measured nu (3), then tau_d_hat (3) [N, N, N.m]. */
void usvc_wave_estimate(usvc_wave_observer *obs, const double nu[3], double tau_d_hat[3]);

/* Keep the bias-only start for n_s updates from now: the controller's transient lasts
 * (WaveObserver.hold_start). */
void usvc_wave_hold_start(usvc_wave_observer *obs);

/* Record this sample's nu (3) and the applied tau3 = [tau_u, 0, tau_r] held until the next one. */
void usvc_wave_hold(usvc_wave_observer *obs, const double nu[3], const double tau3[3]);

/* out (n x 3, row-major): the forecast mean disturbance over samples k .. k + n - 1. */
void usvc_wave_forecast(const usvc_wave_observer *obs, int n, double *out);

/* K (rows x 3): for each row of poles (rows x 3) the gain with eig(Phi - K_j H) = that row,
 * Phi = blockdiag(1, [[c, s], [-s, c]]) (Ackermann in closed form; observer_gains). */
void usvc_wave_gains(double c, double s, const double H[3], const double *poles, int rows, double *K);

/* The fields of a usvc_wave_observer in an FMU state (state_table.h). */
extern const usvc_state_table usvc_wave_state;

#endif
