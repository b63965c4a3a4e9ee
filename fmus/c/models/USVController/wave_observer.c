/* controller/wave_observer.py, equation for equation and in the same evaluation order; the
 * sections cited are those of its module docstring. START_TIME_CONSTANTS and
 * LOCK_TIME_CONSTANTS come from that module through the generated usvc_parameters.h. */
#include <math.h>
#include <string.h>

#include "usvc_parameters.h"
#include "wave_observer.h"

void usvc_wave_gains(double c, double s, const double H[3], const double *poles, int rows, double *K) {
    double h0 = H[0], h1 = H[1], h2 = H[2];
    double r1[3] = {h0, h1 * c - h2 * s, h1 * s + h2 * c};                /* H Phi */
    double r2[3] = {h0, r1[1] * c - r1[2] * s, r1[1] * s + r1[2] * c};    /* H Phi^2 */
    double normal[3] = {h1 * r1[2] - h2 * r1[1], h2 * r1[0] - h0 * r1[2], h0 * r1[1] - h1 * r1[0]};  /* H x H Phi */
    double det = r2[0] * normal[0] + r2[1] * normal[1] + r2[2] * normal[2];
    double l0 = normal[0] / det, l1 = normal[1] / det, l2 = normal[2] / det;  /* O^-1 e_3 */
    for (int j = 0; j < rows; j++) {
        /* prod_i (Phi - a_i I) = blockdiag(prod (1 - a_i), [[X, Y], [-Y, X]]), X + jY = prod (c + j s - a_i) */
        double bias = 1.0, re = 1.0, im = 0.0;
        for (int i = 0; i < 3; i++) {
            double a = poles[3 * j + i], br = c - a, bi = s;
            bias *= 1.0 - a;
            double next_re = re * br - im * bi, next_im = re * bi + im * br;  /* Python's complex product */
            re = next_re;
            im = next_im;
        }
        K[3 * j] = bias * l0;
        K[3 * j + 1] = re * l1 + im * l2;
        K[3 * j + 2] = re * l2 - im * l1;
    }
}

void usvc_wave_set_omega(usvc_wave_observer *o, double omega) {
    double h = o->h;
    o->omega = omega;
    /* transition(): Phi and H = [h, sin(omega h)/omega, (1 - cos(omega h))/omega] */
    o->Phi_c = cos(omega * h);
    o->Phi_s = sin(omega * h);
    o->H[0] = h;
    o->H[1] = o->Phi_s / omega;
    o->H[2] = (1.0 - o->Phi_c) / omega;
    /* main observer: exp(-l h) and twice exp(-l_w h), l_w = min(c omega, l / 3); narrow-band:
     * three times exp(-c_f omega h) */
    double narrow = exp(-o->lock_ratio * omega * h), poles[18];
    for (int j = 0; j < 3; j++) {
        double w = exp(-fmin(o->ratio * omega, o->l[j] / 3.0) * h);
        poles[3 * j] = o->bias_poles[j];
        poles[3 * j + 1] = poles[3 * j + 2] = w;
        for (int i = 0; i < 3; i++) poles[9 + 3 * j + i] = narrow;
    }
    usvc_wave_gains(o->Phi_c, o->Phi_s, o->H, poles, 6, &o->K[0][0]);
}

void usvc_wave_init(usvc_wave_observer *o, const usvc_wave_settings *s, double h) {
    const usvc_vessel *p = &s->params;
    const double *bandwidths = s->wave_bandwidth;
    double omega = s->wave_frequency;
    memset(o, 0, sizeof *o);
    o->p = *p;
    o->h = h;
    o->m[0] = p->m11; o->m[1] = p->m22; o->m[2] = p->m33;
    o->d[0] = p->d11; o->d[1] = p->d22; o->d[2] = p->d33;
    double l_min = bandwidths[0];
    for (int j = 0; j < 3; j++) {
        o->l[j] = bandwidths[j];
        o->bias_poles[j] = exp(-o->l[j] * h);
        l_min = fmin(l_min, o->l[j]);
    }
    o->ratio = s->wave_oscillator_ratio;
    o->lock_ratio = s->wave_lock_ratio;
    o->gain = s->wave_frequency_gain;
    o->omega_min = s->wave_frequency_min;
    o->omega_max = s->wave_frequency_max;
    o->coriolis_sign = s->paper_printed_signs ? 1.0 : -1.0;
    o->start_length = ceil(USVC_WAVE_START_TIME_CONSTANTS / (l_min * h));
    o->lock_delay = ceil(USVC_WAVE_LOCK_TIME_CONSTANTS / (o->lock_ratio * omega * h));
    o->start_samples = o->start_length;
    usvc_wave_set_omega(o, omega);
}

/* n(nu) = C(nu) nu + D nu, with the Coriolis sign of eq. 10 (or the printed one) (WaveObserver._n). */
static void n_of(const usvc_wave_observer *o, const double nu[3], double n[3]) {
    double cor[3];
    usvc_coriolis(&o->p, nu, cor);
    for (int i = 0; i < 3; i++) n[i] = -o->coriolis_sign * cor[i] + o->d[i] * nu[i];
}

/* Frequency lock: one step from the narrow-band oscillator's old and new [q1, q2] per axis. */
static void lock(usvc_wave_observer *o, const double old[3][2], const double new_[3][2]) {
    double cross = 0.0, dot = 0.0;  /* sum_j (q2_old q1_new - q1_old q2_new), sum_j (q1_old q1_new + q2_old q2_new) */
    for (int j = 0; j < 3; j++) cross += old[j][1] * new_[j][0] - old[j][0] * new_[j][1];
    for (int j = 0; j < 3; j++) dot = dot + old[j][0] * new_[j][0] + old[j][1] * new_[j][1];
    double omega = o->omega, h = o->h;
    if (o->samples == o->start_samples + o->lock_delay) {  /* the guess weighs as much as the products now */
        o->C = dot * sin(omega * h);
        o->D = dot * cos(omega * h);
    }
    double mu = o->gain * omega * h;
    o->C += mu * (cross - o->C);
    o->D += mu * (dot - o->D);
    double low = fmax(omega * (1.0 - mu), o->omega_min), high = fmin(omega * (1.0 + mu), o->omega_max);
    usvc_wave_set_omega(o, fmin(fmax(atan2(o->C, o->D) / h, low), high));
}

void usvc_wave_estimate(usvc_wave_observer *o, const double nu[3], double tau_d_hat[3]) {
    o->innovated = 0;
    if (o->pending) {
        double h = o->h, n_now[3], z[3];
        n_of(o, nu, n_now);
        /* z_k = m_jj (nu_j(k+1) - nu_j(k)) - h (tau_j(k) - (n_j(nu(k)) + n_j(nu(k+1))) / 2) */
        for (int i = 0; i < 3; i++)
            z[i] = o->m[i] * (nu[i] - o->nu_prev[i]) - h * (o->tau_prev[i] - 0.5 * (o->n_prev[i] + n_now[i]));
        for (int i = 0; i < 3; i++) o->sample_mean[i] = z[i] / h;
        if (o->samples < o->start_samples) {  /* Start: bias only, pole exp(-l h) (the paper's observer) */
            for (int i = 0; i < 3; i++) {
                o->X[i][0] += (1.0 - o->bias_poles[i]) * (z[i] / h - o->X[i][0]);
                o->X[3 + i][0] = o->X[i][0];
            }
        } else {  /* x^(k+1) = Phi x^(k) + K (z_k - H x^(k)) for both observers */
            double old[3][2], c = o->Phi_c, s = o->Phi_s;
            for (int j = 0; j < 3; j++) {
                old[j][0] = o->X[3 + j][1];
                old[j][1] = o->X[3 + j][2];
            }
            for (int r = 0; r < 6; r++) {
                double *x = o->X[r];
                double innovation = z[r % 3] - (x[0] * o->H[0] + x[1] * o->H[1] + x[2] * o->H[2]);
                if (r < 3) o->innovation[r] = innovation / h;
                double b = x[0], q1 = c * x[1] + s * x[2], q2 = -s * x[1] + c * x[2];  /* x Phi^T */
                x[0] = b + o->K[r][0] * innovation;
                x[1] = q1 + o->K[r][1] * innovation;
                x[2] = q2 + o->K[r][2] * innovation;
            }
            if (o->gain > 0.0 && o->samples >= o->start_samples + o->lock_delay) {
                double new_[3][2];
                for (int j = 0; j < 3; j++) {
                    new_[j][0] = o->X[3 + j][1];
                    new_[j][1] = o->X[3 + j][2];
                }
                lock(o, old, new_);
            }
            o->innovated = 1;
        }
        o->samples += 1.0;
        o->pending = 0;
    }
    for (int i = 0; i < 3; i++) tau_d_hat[i] = o->X[i][0] + o->X[i][1];  /* b^ + q1^ */
}

void usvc_wave_hold_start(usvc_wave_observer *o) { o->start_samples = o->samples + o->start_length; }

void usvc_wave_hold(usvc_wave_observer *o, const double nu[3], const double tau3[3]) {
    memcpy(o->nu_prev, nu, sizeof o->nu_prev);
    n_of(o, o->nu_prev, o->n_prev);
    memcpy(o->tau_prev, tau3, sizeof o->tau_prev);
    o->pending = 1;
}

void usvc_wave_forecast(const usvc_wave_observer *o, int n, double *out) {
    /* Outputs: H x^ / h + H (Phi^i - I) x_f^ / h per axis, Phi^i - I on the oscillator
     * = R(i omega h) - I */
    double step = o->omega * o->h, mean[3];
    for (int j = 0; j < 3; j++) mean[j] = o->X[j][0] * o->H[0] + o->X[j][1] * o->H[1] + o->X[j][2] * o->H[2];
    for (int i = 0; i < n; i++) {
        double angle = step * i, c = cos(angle) - 1.0, s = sin(angle);
        for (int j = 0; j < 3; j++) {
            double q1 = o->X[3 + j][1], q2 = o->X[3 + j][2];
            double r1 = c * q1 + s * q2, r2 = c * q2 - s * q1;
            out[3 * i + j] = (mean[j] + r1 * o->H[1] + r2 * o->H[2]) / o->h;
        }
    }
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
/* omega and what follows from it (Phi, H, K: parameters and omega only) */
static void restore_omega(void *o, double omega) {
    usvc_wave_set_omega(o, omega);
}

static const usvc_state_field wave_fields[] = {
    {USVC_STATE_FIELD(usvc_wave_observer, X, 18, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_wave_observer, omega, 1, USVC_STATE_BOUNDED_BY),
     .lo_at = offsetof(usvc_wave_observer, omega_min), .hi_at = offsetof(usvc_wave_observer, omega_max),
     .set = restore_omega},
    {USVC_STATE_FIELD(usvc_wave_observer, C, 1, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_wave_observer, D, 1, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_wave_observer, samples, 1, USVC_STATE_COUNT)},
    {USVC_STATE_FIELD(usvc_wave_observer, start_samples, 1, USVC_STATE_COUNT)},
    {USVC_STATE_FIELD(usvc_wave_observer, nu_prev, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_wave_observer, n_prev, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_wave_observer, tau_prev, 3, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_wave_observer, pending, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
};
const usvc_state_table usvc_wave_state = USVC_STATE_TABLE(wave_fields);
