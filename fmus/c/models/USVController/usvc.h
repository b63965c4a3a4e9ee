/* The native USV tracking controller: controller/tracking.py's TrackingController in C, no FMI.
 *
 * usvc_create validates the parameters (the FMU's parameter table, usvc_parameters.h, generated
 * from the declaration fmus/models/usv_controller.py), applies the `method` preset, reads the waypoint file, allocates
 * everything and sets the QP solvers up; usvc_step then runs one controller sample without
 * allocating. No global mutable state: instances are independent. Units SI, angles in rad. */
#ifndef USVC_H
#define USVC_H

#include <stddef.h>

#include "usvc_parameters.h"

typedef struct usvc_controller usvc_controller;

/* One controller sample (controller/tracking.py ControlOutput). */
typedef struct {
    double tau[2];                   /* applied command [tau_u N, tau_r N.m] */
    double reference[6];             /* chi_R tracked at this sample */
    double disturbance_estimate[3];  /* tau_d_hat [N, N, N.m] */
    int qp_status;                   /* 0 solved, 2 solved inaccurate (used), else OSQP's failure status */
    const char *qp_status_text;      /* OSQP's status text; valid until the next step */
    double solve_time;               /* wall time of the QP solves (s) */
    int state_bounds_active;         /* the soft state-error bounds bound (the full QP was solved) */
    double wave_frequency;           /* the wave model's omega after this sample (rad/s); 0: constant model */
    double sway_weight, wave_weight; /* the parts' shares after their monitors (1: model, 0: paper; monitor.h) */
    double sway_ratio, wave_ratio;   /* the monitors' residual ratios q (0 before they start) */
} usvc_output;

/* Each choice (usvc_choices) from its Enumeration parameter and its String companion, into the
 * Enumeration (fmus/runtime/controller_fmu.py _item). Returns 0, or -1 with a message naming the bad value,
 * or both parameters when they disagree. usvc_create does it too. */
int usvc_resolve_choices(usvc_parameters *params, char *message, size_t size);

/* A controller starting from the measured state chi0 (6) at t0 (s), or NULL with a one-line
 * message naming the bad parameter and the fix. */
usvc_controller *usvc_create(const usvc_parameters *params, const double chi0[6], double t0,
                             char *message, size_t size);

/* The command for the sample at time t (s) from the measured state chi (6). Returns 0, or -1
 * with a message (a non-finite input; the terminal cost without a solution). */
int usvc_step(usvc_controller *controller, double t, const double chi[6], usvc_output *out,
              char *message, size_t size);

/* Back to the state just after usvc_create, from chi0 at t0 (as a new controller with the same
 * parameters, without allocating). 0, or -1 with a message (chi0 not finite; kappa outside
 * eq. 21's window at the trajectory's speed at t0). */
int usvc_reset(usvc_controller *controller, const double chi0[6], double t0, char *message, size_t size);

void usvc_free(usvc_controller *controller);

/* The resolved sample time (s). */
double usvc_sample_time(const usvc_controller *controller);

/* The internal state as usvc_state_size() doubles, and back. usvc_state_load checks that the
 * state comes from a controller with the same parameters and that every value is admissible;
 * -1 with a message otherwise (the controller is then unchanged). */
size_t usvc_state_size(const usvc_controller *controller);
void usvc_state_save(const usvc_controller *controller, double *state);
int usvc_state_load(usvc_controller *controller, const double *state, size_t count, char *message, size_t size);

/* Counters of the terminal cost (controller/terminal.py): DARE and eq. 21 solves, kappa reductions. */
void usvc_terminal_counts(const usvc_controller *controller, long counts[3]);

/* Refreshes of the terminal cost prepared ahead and used, and those solved in their own sample. */
void usvc_terminal_ahead_counts(const usvc_controller *controller, long counts[2]);

#endif
