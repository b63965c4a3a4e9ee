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

/* beta_dot = f(beta) (rad/s), sway_reference.SwayReference.rate. */
static double rate(const usvc_vessel *p, double beta, double V, double V_dot, double chi_dot, double tau_dv) {
    double sb = sin(beta), cb = cos(beta);
    return ((tau_dv + (p->m22 * V_dot + p->d22 * V) * sb - p->m11 * V * chi_dot * cb)
            / ((p->m11 - p->m22) * V * cb));
}

/* beta <- beta(t + h): RK4, path inputs by first-order Taylor expansion, tau_dv held. */
static void advance(usvc_sway *s, double V, double V_dot, double V_ddot, double chi_dot, double chi_ddot,
                    double tau_dv) {
    double h = s->h, b = s->beta;
#define F(beta, t) rate(&s->p, (beta), V + V_dot * (t), V_dot + V_ddot * (t), chi_dot + chi_ddot * (t), tau_dv)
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
    double beta = s->beta;
    double sb = sin(beta), cb = cos(beta);
    double den = (p->m11 - p->m22) * V * cb;
    double f = rate(p, beta, V, V_dot, chi_dot, tau_dv);
    double f_beta = ((p->m22 * V_dot + p->d22 * V) * cb + p->m11 * V * chi_dot * sb) / den + f * sb / cb;
    double f_V = (p->d22 * sb - p->m11 * chi_dot * cb) / den - f / V;
    double f_Vdot = p->m22 * sb / den;
    double f_chi = -p->m11 * V * cb / den;
    double beta_ddot = f_beta * f + f_V * V_dot + f_Vdot * V_ddot + f_chi * chi_ddot;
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
    advance(s, V, V_dot, V_ddot, chi_dot, chi_ddot, tau_dv);
}
