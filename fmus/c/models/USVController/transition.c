/* Eq. 7-8, elementwise as controller/transition.py (numpy's sign: 0 at 0). */
#include <math.h>

#include "transition.h"

static double sign(double x) {
    return x > 0.0 ? 1.0 : x < 0.0 ? -1.0 : x;  /* x itself for 0 and NaN, as np.sign */
}

static double fsg(double x, double d) {
    return (sign(x + d) - sign(x - d)) / 2.0;
}

double usvc_fhan(double x1, double x2, double k_r, double dt) {
    double d = k_r * dt * dt;
    double a0 = x1 + dt * x2;
    double a1 = sqrt(d * (d + 8.0 * fabs(a0)));
    double a2 = dt * x2 + sign(a0) * (a1 - d) / 2.0;
    double a = (x1 + 2.0 * dt * x2) * fsg(a0, d) + a2 * (1.0 - fsg(a0, d));
    return -k_r * (a / d) * fsg(a, d) - k_r * sign(a) * (1.0 - fsg(a, d));
}

void usvc_differentiator_init(usvc_differentiator *td, const usvc_transition_settings *s, const double position[2],
                              double dt) {
    *td = (usvc_differentiator){{position[0], position[1]}, {0.0, 0.0}, s->k_r, dt};
}

void usvc_differentiator_step(usvc_differentiator *td, const double target[2], double out[6]) {
    for (int i = 0; i < 2; i++) {
        double u_f = usvc_fhan(td->x1[i] - target[i], td->x2[i], td->k_r, td->dt);
        out[i] = td->x1[i];
        out[2 + i] = td->x2[i];
        out[4 + i] = u_f;
        td->x1[i] = td->x1[i] + td->dt * td->x2[i];
        td->x2[i] = td->x2[i] + td->dt * u_f;
    }
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static const usvc_state_field differentiator_fields[] = {
    {USVC_STATE_FIELD(usvc_differentiator, x1, 2, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_differentiator, x2, 2, USVC_STATE_FINITE)},
};
const usvc_state_table usvc_differentiator_state = USVC_STATE_TABLE(differentiator_fields);
