/* 3-DOF surface-vessel model of eq. 1/5 and its Jacobians (eq. 13-14); controller/vessel.py.
 * State chi = [x, y, psi, u, v, r] (m, m, rad, m/s, m/s, rad/s), input tau = [tau_u, tau_r]
 * (N, N.m), disturbance tau_d = [tau_du, tau_dv, tau_dr] (N, N, N.m). */
#ifndef USVC_VESSEL_H
#define USVC_VESSEL_H

/* Inertia (kg, kg, kg.m2) and linear damping (kg/s, kg/s, kg.m2/s). */
typedef struct {
    double m11, m22, m33, d11, d22, d33;
} usvc_vessel;

/* C(nu) nu (3) of eq. 1. */
void usvc_coriolis(const usvc_vessel *p, const double nu[3], double out[3]);

/* chi_dot (6) of eq. 1 with the disturbance tau_d (3). */
void usvc_dynamics(const usvc_vessel *p, const double chi[6], const double tau[2], const double tau_d[3],
                   double chi_dot[6]);

/* A = df/dchi (6 x 6, row-major) at chi; B = df/dtau (6 x 2) does not depend on the point. */
void usvc_jacobians(const usvc_vessel *p, const double chi[6], double A[36], double B[12]);

/* Measurement-delay compensation (controller/predictor.py): chi (6) advanced in place over
 * `count` samples of h (s) by RK4 with substeps of at most 0.05 s, commands (count x 2,
 * oldest first) held over their samples; tau_d_hat (3) held over the window (stride 0), or
 * one per sample (count x 3, stride 3: a forecast, held over its sample). */
void usvc_predict(const usvc_vessel *p, double chi[6], const double *commands, int count,
                  const double *tau_d_hat, int stride, double h);

#endif
