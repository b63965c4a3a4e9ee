/* Transition process (controller/transition.py): Han's tracking differentiator (eq. 7-8) on
 * x and y and the latched switch of eq. 9. */
#ifndef USVC_TRANSITION_H
#define USVC_TRANSITION_H

#include "state_table.h"
#include "usvc_settings.h"  /* usvc_transition_settings: TransitionSettings of controller/transition.py */

typedef struct {
    double x1[2];  /* position (m) */
    double x2[2];  /* velocity (m/s) */
    double k_r;    /* acceleration bound (m/s2) */
    double dt;     /* sample time (s) */
} usvc_differentiator;

/* Han's fhan of eq. 8 (m/s2), |fhan| <= k_r. */
double usvc_fhan(double x1, double x2, double k_r, double dt);

/* The differentiator at `position` (2, m) at rest, sampled every dt (s). */
void usvc_differentiator_init(usvc_differentiator *td, const usvc_transition_settings *s, const double position[2],
                              double dt);

/* out (3 x 2): rows x1, x2, u_f at this sample; then advance one sample towards target (2). */
void usvc_differentiator_step(usvc_differentiator *td, const double target[2], double out[6]);

/* The fields of a usvc_differentiator in an FMU state (state_table.h). */
extern const usvc_state_table usvc_differentiator_state;

#endif
