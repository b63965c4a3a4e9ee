/* Reference states and inputs from the flat output (x_R, y_R): eq. 6 with the exact r_dot_R
 * (controller/flatness.py) and the sway-consistent reference (controller/sway_reference.py). */
#ifndef USVC_REFERENCE_H
#define USVC_REFERENCE_H

#include "state_table.h"
#include "usvc_parameters.h"  /* USVC_HOLD_SPEED (flatness.HOLD_SPEED), USVC_BETA_MAX, USVC_ESTIMATE_RATE_SCALE,
                                  USVC_RATE_MEMORY, USVC_RATE_SMOOTHING (sway_reference), read from the library */
#include "usvc_settings.h"  /* usvc_sway_settings: SwaySettings of controller/sway_reference.py */
#include "vessel.h"

/* Angle wrapped to [-pi, pi) (rad), as Python's (a + pi) % (2 pi) - pi. */
double usvc_wrap_angle(double a);

/* chi_R (6) and tau_R (2) [N, N.m] of eq. 6 from derivs (4 x 2: p, p', p'', p''' of (x, y));
 * previous_heading (rad) unwraps psi_R and is held below USVC_HOLD_SPEED. */
void usvc_flat_reference(const double derivs[8], const usvc_vessel *p, double previous_heading,
                         double chi_R[6], double tau_R[2]);

/* The crab-angle state beta (rad) of the sway-consistent reference and the lateral force F (N)
 * it is driven by: tau_dv_hat through a first-order lag whose time constant grows with the
 * estimate's recent peak rate (controller/sway_reference.py's module docstring). */
typedef struct {
    usvc_vessel p;
    double h;                   /* sample time (s) */
    double speed_floor;         /* m/s: below it the paper's reference is used */
    double sway_time_constant;  /* T_v = m22 / d22 (s) */
    double rate_decay;          /* exp(-h / USVC_RATE_MEMORY) */
    double smoothing;           /* 1 - exp(-h / USVC_RATE_SMOOTHING) */
    double beta;
    int running;                /* the ODE runs and F holds a value (Python: force is not None) */
    double force;               /* F (N); 0 while not running */
    double estimate;            /* tau_dv_hat low-passed (USVC_RATE_SMOOTHING), N: the observer starts at zero */
    double rate_peak;           /* rho (N/s) */
} usvc_sway;

/* The reference sampled every h (s), its state at the start: beta = 0, not running, no estimate seen. */
void usvc_sway_init(usvc_sway *sway, const usvc_sway_settings *s, double h);

/* chi_R, tau_R at this sample from derivs and the observer's tau_dv_hat (N); advances beta and F.
 * hold: the transition process is active (paper's reference, beta held at 0, F stopped). */
void usvc_sway_reference(usvc_sway *sway, const double derivs[8], double tau_dv, double previous_heading,
                         int hold, double chi_R[6], double tau_R[2]);

/* The fields of a usvc_sway in an FMU state (state_table.h). */
extern const usvc_state_table usvc_sway_state;

#endif
