/* controller/observer.py, elementwise in the same evaluation order. */
#include <math.h>

#include "observer.h"

void usvc_observer_init(usvc_observer *o, const usvc_observer_settings *s, double h, const double nu0[3]) {
    const usvc_vessel *p = &s->params;
    const double *gains = s->observer_gains;
    double m[3] = {p->m11, p->m22, p->m33}, d[3] = {p->d11, p->d22, p->d33};
    o->p = *p;
    o->coriolis_sign = s->paper_printed_signs ? 1.0 : -1.0;
    for (int i = 0; i < 3; i++) {
        double lh = gains[i] * h;
        o->LM[i] = gains[i] * m[i];
        o->d[i] = d[i];
        o->decay[i] = exp(-lh);
        o->beta[i] = (1.0 - o->decay[i]) - (1.0 - o->decay[i] - o->decay[i] * lh) / lh;
        o->z[i] = -o->LM[i] * nu0[i];
        o->w_prev[i] = o->tau_prev[i] = 0.0;
    }
    o->pending = 0;
}

static void w_of(const usvc_observer *o, const double nu[3], const double tau3[3], double w[3]) {
    double cor[3];
    usvc_coriolis(&o->p, nu, cor);
    for (int i = 0; i < 3; i++) w[i] = o->LM[i] * nu[i] + o->coriolis_sign * cor[i] - o->d[i] * nu[i] + tau3[i];
}

void usvc_observer_estimate(usvc_observer *o, const double nu[3], double tau_d_hat[3]) {
    if (o->pending) {
        double w_now[3];
        w_of(o, nu, o->tau_prev, w_now);
        for (int i = 0; i < 3; i++)
            o->z[i] = o->decay[i] * o->z[i] - (1.0 - o->decay[i]) * o->w_prev[i]
                      - o->beta[i] * (w_now[i] - o->w_prev[i]);
        o->pending = 0;
    }
    for (int i = 0; i < 3; i++) tau_d_hat[i] = o->z[i] + o->LM[i] * nu[i];
}

void usvc_observer_hold(usvc_observer *o, const double nu[3], const double tau3[3]) {
    w_of(o, nu, tau3, o->w_prev);
    for (int i = 0; i < 3; i++) o->tau_prev[i] = tau3[i];
    o->pending = 1;
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static const usvc_state_field observer_fields[] = {
    {USVC_STATE_FIELD(usvc_observer, z, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_observer, w_prev, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_observer, tau_prev, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_observer, pending, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
};
const usvc_state_table usvc_observer_state = USVC_STATE_TABLE(observer_fields);
