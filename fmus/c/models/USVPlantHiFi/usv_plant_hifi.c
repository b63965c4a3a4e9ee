/* USVPlantHiFi: CyberShip II in 3 DOF (Skjetne, Smogeli and Fossen 2004; parameters in fmus/build/native_models/usvplanthifi.py).
 *
 *     eta_dot = R(psi) nu
 *     M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r = tau_act + tau_d
 *
 * eta = [x, y, psi] (m, m, rad; psi not wrapped), nu = [u, v, r] (m/s, m/s, rad/s), and the
 * velocity relative to the water nu_r = nu - nu_c. The current has speed current_speed and
 * direction current_direction, constant in the earth frame: in the body frame
 * nu_c = [Vc cos(beta_c - psi), Vc sin(beta_c - psi), 0], so nu_r_dot = nu_dot - nu_c_dot with
 * nu_c_dot = [r v_c, -r u_c, 0], and
 *
 *     (M_RB + M_A) nu_dot = tau_act + tau_d - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r + M_A nu_c_dot
 *
 * (Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2011, ch. 10).
 *   M_RB = [m 0 0; 0 m m xg; 0 m xg Iz],  M_A = -[X_udot 0 0; 0 Y_vdot Y_rdot; 0 N_vdot N_rdot]
 *   C_RB(nu) = [0 0 -m(xg r + v); 0 0 m u; m(xg r + v) -m u 0]
 *   C_A(nu_r) = [0 0 a; 0 0 b; -a -b 0], a = Y_vdot v_r + (N_vdot + Y_rdot) r / 2, b = -X_udot u_r
 *   D(nu_r) = [d11 0 0; 0 d22 d23; 0 d32 d33] with d11 = -X_u - X_|u|u |u_r| - X_uuu u_r^2,
 *     d22 = -Y_v - Y_|v|v |v_r| - Y_|r|v |r|, d23 = -Y_r - Y_|v|r |v_r| - Y_|r|r |r|,
 *     d32 = -N_v - N_|v|v |v_r| - N_|r|v |r|, d33 = -N_r - N_|v|r |v_r| - N_|r|r |r|
 * tau_act = [tau_u_act, 0, tau_r_act]: each thruster follows its command, saturated at
 * +-tau_*_max, through a first-order lag (tau_*_lag) with a rate limit (tau_*_rate_max):
 *     d tau_u_act / dt = clamp((sat(tau_u) - tau_u_act) / tau_u_lag, -tau_u_rate_max, tau_u_rate_max)
 * (the actuators start idle). tau_d is the contract's additive disturbance bias + amp sin(omega t).
 * Outputs beside the state: tau_du, tau_dv, tau_dr (that disturbance) and tau_cu, tau_cv, tau_cr,
 * what the current adds: the hydrodynamic force at nu_r minus the one at nu, plus M_A nu_c_dot.
 * Co-simulation integrates with the generic GBS integrator at the plants' settings.
 */
#include <math.h>

#include "model.h"

static double saturate(double value, double limit) { return fmin(fmax(value, -limit), limit); }

/* C_A(w) w + D(w) w (3) for a velocity w = [a, b, r] relative to the water. */
static void hydrodynamics(const ModelVariables *v, double a, double b, double r, double out[3]) {
    double ca = v->Y_vdot * b + 0.5 * (v->N_vdot + v->Y_rdot) * r, cb = -v->X_udot * a;
    double d11 = -v->X_u - v->X_uu * fabs(a) - v->X_uuu * a * a;
    double d22 = -v->Y_v - v->Y_vv * fabs(b) - v->Y_rv * fabs(r);
    double d23 = -v->Y_r - v->Y_vr * fabs(b) - v->Y_rr * fabs(r);
    double d32 = -v->N_v - v->N_vv * fabs(b) - v->N_rv * fabs(r);
    double d33 = -v->N_r - v->N_vr * fabs(b) - v->N_rr * fabs(r);
    out[0] = ca * r + d11 * a;
    out[1] = cb * r + d22 * b + d23 * r;
    out[2] = -ca * a - cb * b + d32 * b + d33 * r;
}

static FmuStatus fail(const FmuInstance *inst, const char *name, double value, const char *why) {
    fmu_log(inst, FMU_ERROR, "parameter %s = %g at t = %.6g s: %s", name, value, inst->time, why);
    return FMU_ERROR;
}

/* The ranges of single parameters (its spec's LIMITS, fmus/build/native_models/usvplanthifi.py, and the contract's), then what combines several. */
static FmuStatus check_parameters(FmuInstance *inst, FmuCheckPhase phase) {
    const ModelVariables *v = &inst->v;
    if (model_check_limits(inst, phase) != FMU_OK) return FMU_ERROR;
    if (!(v->m - v->X_udot > 0)) return fail(inst, "X_udot", v->X_udot, "m - X_udot must be > 0 (surge inertia)");
    double m22 = v->m - v->Y_vdot, m23 = v->m * v->xg - v->Y_rdot, m32 = v->m * v->xg - v->N_vdot,
           m33 = v->Iz - v->N_rdot;
    if (!(m22 > 0 && m33 > 0 && m22 * m33 - m23 * m32 > 0))
        return fail(inst, "Y_vdot", v->Y_vdot, "the sway-yaw block of M_RB + M_A (with xg, Y_rdot, N_vdot, "
                    "N_rdot) must have positive diagonal and determinant");
    return FMU_OK;
}

static void initial_state(FmuInstance *inst) {
    ModelVariables *v = &inst->v;
    v->x = v->x0;
    v->y = v->y0;
    v->psi = v->psi0;
    v->u = v->u0;
    v->v = v->v0;
    v->r = v->r0;
    v->tau_u_act = 0.0;
    v->tau_r_act = 0.0;
}

static double actuator_rate(double command, double limit, double actual, double lag, double rate_max) {
    double rate = (saturate(command, limit) - actual) / lag;
    return saturate(rate, rate_max);
}

static FmuStatus evaluate(FmuInstance *inst) {
    ModelVariables *v = &inst->v;
    double t = inst->time, u = v->u, sway = v->v, r = v->r;
    double c = cos(v->psi), s = sin(v->psi);
    double uc = v->current_speed * cos(v->current_direction - v->psi);
    double vc = v->current_speed * sin(v->current_direction - v->psi);
    double ur = u - uc, vr = sway - vc;
    double current_accel[3] = {-v->X_udot * r * vc, v->Y_vdot * r * uc, v->N_vdot * r * uc}; /* M_A nu_c_dot */
    double relative[3], still[3];
    hydrodynamics(v, ur, vr, r, relative);
    hydrodynamics(v, u, sway, r, still);
    v->tau_du = v->dist_u_bias + v->dist_u_amp * sin(v->dist_u_omega * t);
    v->tau_dv = v->dist_v_bias + v->dist_v_amp * sin(v->dist_v_omega * t);
    v->tau_dr = v->dist_r_bias + v->dist_r_amp * sin(v->dist_r_omega * t);
    v->tau_cu = still[0] - relative[0] + current_accel[0];
    v->tau_cv = still[1] - relative[1] + current_accel[1];
    v->tau_cr = still[2] - relative[2] + current_accel[2];
    double mg = v->m * (v->xg * r + sway); /* C_RB(nu) nu = [-mg r, m u r, (mg - m v) u] */
    double f_u = v->tau_u_act + v->tau_du + mg * r - relative[0] + current_accel[0];
    double f_v = v->tau_dv - v->m * u * r - relative[1] + current_accel[1];
    double f_r = v->tau_r_act + v->tau_dr - v->m * v->xg * r * u - relative[2] + current_accel[2];
    double m11 = v->m - v->X_udot, m22 = v->m - v->Y_vdot, m23 = v->m * v->xg - v->Y_rdot,
           m32 = v->m * v->xg - v->N_vdot, m33 = v->Iz - v->N_rdot, det = m22 * m33 - m23 * m32;
    v->der_x = c * u - s * sway;
    v->der_y = s * u + c * sway;
    v->der_psi = r;
    v->der_u = f_u / m11;
    v->der_v = (m33 * f_v - m23 * f_r) / det;
    v->der_r = (m22 * f_r - m32 * f_v) / det;
    v->der_tau_u_act = actuator_rate(v->tau_u, v->tau_u_max, v->tau_u_act, v->tau_u_lag, v->tau_u_rate_max);
    v->der_tau_r_act = actuator_rate(v->tau_r, v->tau_r_max, v->tau_r_act, v->tau_r_lag, v->tau_r_rate_max);
    return FMU_OK;
}

const FmuModel fmu_model = {
    .check_parameters = check_parameters,
    .initial_state = initial_state,
    .evaluate = evaluate,
    .step_max = MODEL_STEP_MAX, /* the plants' integrator settings (fmus/models/usv_plant.py) */
    .rtol = MODEL_RTOL,
    .atol = MODEL_ATOL,
    .stiff_hint = "check the inertias (m, Iz, the added masses) against the dampings and the actuator lags "
                  "tau_u_lag, tau_r_lag (time constants below ~1 ms)",
};
