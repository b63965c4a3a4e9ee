/* Eq. 1/5, its Jacobians and the delay predictor; the expressions keep the evaluation order of
 * controller/vessel.py and controller/predictor.py so that both round alike. */
#include <math.h>
#include <string.h>

#include "usvc_parameters.h"
#include "vessel.h"

void usvc_coriolis(const usvc_vessel *p, const double nu[3], double out[3]) {
    double u = nu[0], v = nu[1], r = nu[2];
    out[0] = -p->m22 * v * r;
    out[1] = p->m11 * u * r;
    out[2] = (p->m22 - p->m11) * u * v;
}

void usvc_dynamics(const usvc_vessel *p, const double chi[6], const double tau[2], const double tau_d[3],
                   double chi_dot[6]) {
    double psi = chi[2], u = chi[3], v = chi[4], r = chi[5];
    double c = cos(psi), s = sin(psi);
    chi_dot[0] = u * c - v * s;
    chi_dot[1] = u * s + v * c;
    chi_dot[2] = r;
    chi_dot[3] = (p->m22 * v * r - p->d11 * u + tau[0] + tau_d[0]) / p->m11;
    chi_dot[4] = (-p->m11 * u * r - p->d22 * v + tau_d[1]) / p->m22;
    chi_dot[5] = ((p->m11 - p->m22) * u * v - p->d33 * r + tau[1] + tau_d[2]) / p->m33;
}

void usvc_jacobians(const usvc_vessel *p, const double chi[6], double A[36], double B[12]) {
    double psi = chi[2], u = chi[3], v = chi[4], r = chi[5];
    double c = cos(psi), s = sin(psi);
    memset(A, 0, 36 * sizeof *A);
    A[0 * 6 + 2] = -u * s - v * c;
    A[0 * 6 + 3] = c;
    A[0 * 6 + 4] = -s;
    A[1 * 6 + 2] = u * c - v * s;
    A[1 * 6 + 3] = s;
    A[1 * 6 + 4] = c;
    A[2 * 6 + 5] = 1.0;
    A[3 * 6 + 3] = -p->d11 / p->m11;
    A[3 * 6 + 4] = p->m22 * r / p->m11;
    A[3 * 6 + 5] = p->m22 * v / p->m11;
    A[4 * 6 + 3] = -p->m11 * r / p->m22;
    A[4 * 6 + 4] = -p->d22 / p->m22;
    A[4 * 6 + 5] = -p->m11 * u / p->m22;
    A[5 * 6 + 3] = (p->m11 - p->m22) * v / p->m33;
    A[5 * 6 + 4] = (p->m11 - p->m22) * u / p->m33;
    A[5 * 6 + 5] = -p->d33 / p->m33;
    memset(B, 0, 12 * sizeof *B);
    B[3 * 2 + 0] = 1.0 / p->m11;
    B[5 * 2 + 1] = 1.0 / p->m33;
}

void usvc_predict(const usvc_vessel *p, double chi[6], const double *commands, int count,
                  const double *tau_d_hat, int stride, double h) {
    int n = (int)ceil(h / USVC_MAX_SUBSTEP - USVC_SUBSTEP_SLACK);
    double dt = h / n;
    double k1[6], k2[6], k3[6], k4[6], x[6];
    for (int c = 0; c < count; c++) {
        const double *tau = commands + 2 * c, *tau_d = tau_d_hat + stride * c;
        for (int step = 0; step < n; step++) {
            usvc_dynamics(p, chi, tau, tau_d, k1);
            for (int i = 0; i < 6; i++) x[i] = chi[i] + 0.5 * dt * k1[i];
            usvc_dynamics(p, x, tau, tau_d, k2);
            for (int i = 0; i < 6; i++) x[i] = chi[i] + 0.5 * dt * k2[i];
            usvc_dynamics(p, x, tau, tau_d, k3);
            for (int i = 0; i < 6; i++) x[i] = chi[i] + dt * k3[i];
            usvc_dynamics(p, x, tau, tau_d, k4);
            for (int i = 0; i < 6; i++)
                chi[i] = chi[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
}
