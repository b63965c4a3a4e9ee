/* Eq. 6 and the sway-consistent reference; expressions in the evaluation order of
 * controller/flatness.py and controller/sway_reference.py. */
#include <math.h>

#include "reference.h"

#define PI 3.14159265358979323846

/* Python's float modulo x % y for y > 0: the result takes the sign of y. */
static double python_mod(double x, double y) {
    double m = fmod(x, y);
    if (m != 0.0) {
        if (m < 0.0) m += y;
    } else {
        m = copysign(0.0, y);
    }
    return m;
}

double usvc_wrap_angle(double a) {
    return python_mod(a + PI, 2.0 * PI) - PI;
}

void usvc_flat_reference(const double d[8], const usvc_vessel *p, double previous_heading,
                         double chi_R[6], double tau_R[2]) {
    double x = d[0], y = d[1], xd = d[2], yd = d[3], xdd = d[4], ydd = d[5], xddd = d[6], yddd = d[7];
    double s2 = xd * xd + yd * yd;
    double speed = sqrt(s2);
    double psi, u_dot, r, r_dot;
    if (speed < USVC_HOLD_SPEED) {
        psi = previous_heading;
        u_dot = xdd * cos(psi) + ydd * sin(psi);
        r = r_dot = 0.0;
    } else {
        psi = previous_heading + usvc_wrap_angle(atan2(yd, xd) - previous_heading);
        double cross = ydd * xd - xdd * yd;
        double dot = xd * xdd + yd * ydd;
        u_dot = dot / speed;
        r = cross / s2;
        r_dot = ((yddd * xd - xddd * yd) * s2 - 2.0 * dot * cross) / (s2 * s2);
    }
    chi_R[0] = x;
    chi_R[1] = y;
    chi_R[2] = psi;
    chi_R[3] = speed;
    chi_R[4] = 0.0;
    chi_R[5] = r;
    tau_R[0] = p->m11 * u_dot + p->d11 * speed;
    tau_R[1] = p->m33 * r_dot + p->d33 * r;
}

/* beta_dot = f(beta) (rad/s) under the lateral force F (N), sway_reference.SwayReference.rate. */
static double rate(const usvc_vessel *p, double beta, double V, double V_dot, double chi_dot, double force) {
    double sb = sin(beta), cb = cos(beta);
    return ((force + (p->m22 * V_dot + p->d22 * V) * sb - p->m11 * V * chi_dot * cb)
            / ((p->m11 - p->m22) * V * cb));
}

void usvc_sway_init(usvc_sway *s, const usvc_sway_settings *settings, double h) {
    const usvc_vessel *p = &settings->params;
    *s = (usvc_sway){*p, h, settings->speed_floor, p->m22 / p->d22, exp(-h / USVC_RATE_MEMORY),
                     -expm1(-h / USVC_RATE_SMOOTHING), 0.0, 0, 0.0, 0.0, 0.0};
}

/* T (s) of the lateral force's first-order lag behind tau_dv_hat, SwayReference.lag. A peak
 * rate whose fourth power overflows (Python raises there) lags by T_v, the limit. */
static double lag(const usvc_sway *s) {
    double q = pow(s->rate_peak / USVC_ESTIMATE_RATE_SCALE, 4.0);
    return isinf(q) ? s->sway_time_constant : s->sway_time_constant * q / (1.0 + q);
}

/* Record the estimate tau_dv_hat (N) of this sample: the recent peak rate of its low-pass, and F
 * when running (SwayReference._follow). */
static void follow(usvc_sway *s, double tau_dv) {
    double smoothed = s->estimate + s->smoothing * (tau_dv - s->estimate);
    s->rate_peak = fmax(fabs(smoothed - s->estimate) / s->h, s->rate_peak * s->rate_decay);
    s->estimate = smoothed;
    if (s->running) {  /* exact step of the lag, T held over the sample */
        double T = lag(s);
        s->force = T == 0.0 ? tau_dv : s->force - expm1(-s->h / T) * (tau_dv - s->force);
    }
}

/* beta <- beta(t + h): RK4, path inputs by first-order Taylor expansion, the lateral force held. */
static void advance(usvc_sway *s, double V, double V_dot, double V_ddot, double chi_dot, double chi_ddot,
                    double force) {
    double h = s->h, b = s->beta;
#define F(beta, t) rate(&s->p, (beta), V + V_dot * (t), V_dot + V_ddot * (t), chi_dot + chi_ddot * (t), force)
    double k1 = F(b, 0.0);
    double k2 = F(b + 0.5 * h * k1, 0.5 * h);
    double k3 = F(b + 0.5 * h * k2, 0.5 * h);
    double k4 = F(b + h * k3, h);
#undef F
    double next = b + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0;
    s->beta = fmin(fmax(next, -USVC_BETA_MAX), USVC_BETA_MAX);
}

void usvc_sway_reference(usvc_sway *s, const double d[8], double tau_dv, double previous_heading,
                         int hold, double chi_R[6], double tau_R[2]) {
    const usvc_vessel *p = &s->p;
    if (hold || hypot(d[2], d[3]) < s->speed_floor) {
        s->beta = 0.0;
        s->running = 0;
        s->force = 0.0;
        follow(s, tau_dv);
        usvc_flat_reference(d, p, previous_heading, chi_R, tau_R);
        return;
    }
    double xd = d[2], yd = d[3], xdd = d[4], ydd = d[5], xddd = d[6], yddd = d[7];
    double s2 = xd * xd + yd * yd;
    double V = sqrt(s2);
    double dot = xd * xdd + yd * ydd;
    double cross = ydd * xd - xdd * yd;
    double V_dot = dot / V;
    double V_ddot = (xdd * xdd + ydd * ydd + xd * xddd + yd * yddd) / V - dot * dot / (V * s2);
    double chi_dot = cross / s2;
    double chi_ddot = ((yddd * xd - xddd * yd) * s2 - 2.0 * dot * cross) / (s2 * s2);
    double chi_p = atan2(yd, xd);
    if (!s->running) {  /* the ODE starts: beta = 0 stationary, the step to the estimate a jump */
        s->running = 1;
        s->force = p->m11 * V * chi_dot;
        s->rate_peak = fmax(s->rate_peak, s->smoothing * fabs(tau_dv - s->force) / s->h);
    }
    follow(s, tau_dv);
    /* F clipped to a bound on what a crab angle within the limit can balance (module docstring) */
    double balanceable = p->m11 * V * fabs(chi_dot) + fabs(p->m22 * V_dot + p->d22 * V) * sin(USVC_BETA_MAX);
    double force = fmin(fmax(s->force, -balanceable), balanceable);
    double beta = s->beta;
    double sb = sin(beta), cb = cos(beta);
    double den = (p->m11 - p->m22) * V * cb;
    double f = rate(p, beta, V, V_dot, chi_dot, force);
    double beta_ddot;
    if (fabs(beta) >= USVC_BETA_MAX && f * beta > 0.0) {  /* held at the limit: beta does not move */
        f = beta_ddot = 0.0;
    } else {  /* partial derivatives of f for beta_ddot */
        double f_beta = ((p->m22 * V_dot + p->d22 * V) * cb + p->m11 * V * chi_dot * sb) / den + f * sb / cb;
        double f_V = (p->d22 * sb - p->m11 * chi_dot * cb) / den - f / V;
        double f_Vdot = p->m22 * sb / den;
        double f_chi = -p->m11 * V * cb / den;
        beta_ddot = f_beta * f + f_V * V_dot + f_Vdot * V_ddot + f_chi * chi_ddot;
    }
    double psi = previous_heading + usvc_wrap_angle(chi_p + beta - previous_heading);
    double u = V * cb, v = -V * sb, r = chi_dot + f;
    double u_dot = V_dot * cb - V * sb * f;
    double r_dot = chi_ddot + beta_ddot;
    chi_R[0] = d[0];
    chi_R[1] = d[1];
    chi_R[2] = psi;
    chi_R[3] = u;
    chi_R[4] = v;
    chi_R[5] = r;
    tau_R[0] = p->m11 * u_dot - p->m22 * v * r + p->d11 * u;
    tau_R[1] = p->m33 * r_dot - (p->m11 - p->m22) * u * v + p->d33 * r;
    advance(s, V, V_dot, V_ddot, chi_dot, chi_ddot, force);
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static const usvc_state_field sway_fields[] = {
    {USVC_STATE_FIELD(usvc_sway, beta, 1, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_sway, running, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
    {USVC_STATE_FIELD(usvc_sway, force, 1, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_sway, estimate, 1, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_sway, rate_peak, 1, USVC_STATE_NONNEGATIVE)},
};
const usvc_state_table usvc_sway_state = USVC_STATE_TABLE(sway_fields);
