/* USVPlant: the 3-DOF underactuated USV of eq. 1 (Wang et al. 2022), as in fmus/runtime/plant_fmu.py.
 *
 *     eta_dot = J(psi) nu
 *     M nu_dot + C(nu) nu + D nu = tau + tau_d,   tau = [sat(tau_u), 0, sat(tau_r)]
 *
 * M = diag(m11, m22, m33), D = diag(d11, d22, d33), C(nu) as printed in the paper, and the
 * disturbance of the interface contract tau_d,i(t) = bias_i + amp_i sin(omega_i t). Inputs
 * saturate at +-tau_u_max, +-tau_r_max. State eta = [x, y, psi] (m, m, rad; psi not wrapped),
 * nu = [u, v, r] (m/s, m/s, rad/s). The variables, their limits (checked by the generated
 * model_check_limits) and the integrator's settings are the plant's declaration,
 * fmus/models/usv_plant.py; co-simulation integrates with the generic GBS integrator.
 */
#include <math.h>

#include "model.h"

static double saturate(double value, double limit) { return fmin(fmax(value, -limit), limit); }

static void initial_state(FmuInstance *inst) {
    ModelVariables *v = &inst->v;
    v->x = v->x0;
    v->y = v->y0;
    v->psi = v->psi0;
    v->u = v->u0;
    v->v = v->v0;
    v->r = v->r0;
}

/* Eq. 1 written out, in the operation order of eq1 and usv_rhs in fmus/runtime/plant_fmu.py. */
static FmuStatus evaluate(FmuInstance *inst) {
    ModelVariables *v = &inst->v;
    double t = inst->time;
    double tau_u = saturate(v->tau_u, v->tau_u_max), tau_r = saturate(v->tau_r, v->tau_r_max);
    double c = cos(v->psi), s = sin(v->psi);
    /* the sines are most of the cost of an evaluation: the axes often share one frequency */
    double sin_u = sin(v->dist_u_omega * t);
    double sin_v = v->dist_v_omega == v->dist_u_omega ? sin_u : sin(v->dist_v_omega * t);
    double sin_r = v->dist_r_omega == v->dist_u_omega ? sin_u
                   : v->dist_r_omega == v->dist_v_omega ? sin_v : sin(v->dist_r_omega * t);
    v->tau_du = v->dist_u_bias + v->dist_u_amp * sin_u;
    v->tau_dv = v->dist_v_bias + v->dist_v_amp * sin_v;
    v->tau_dr = v->dist_r_bias + v->dist_r_amp * sin_r;
    v->der_x = c * v->u - s * v->v;
    v->der_y = s * v->u + c * v->v;
    v->der_psi = v->r;
    v->der_u = (tau_u + v->dist_u_bias + v->dist_u_amp * sin_u + v->m22 * v->v * v->r - v->d11 * v->u) / v->m11;
    v->der_v = (v->dist_v_bias + v->dist_v_amp * sin_v - v->m11 * v->u * v->r - v->d22 * v->v) / v->m22;
    v->der_r = (tau_r + v->dist_r_bias + v->dist_r_amp * sin_r + (v->m11 - v->m22) * v->u * v->v - v->d33 * v->r)
               / v->m33;
    return FMU_OK;
}

const FmuModel fmu_model = {
    .check_parameters = model_check_limits, /* the declared limits (fmus/models/usv_plant.py) */
    .initial_state = initial_state,
    .evaluate = evaluate,
    .step_max = MODEL_STEP_MAX, /* the declaration's integrator settings */
    .rtol = MODEL_RTOL,
    .atol = MODEL_ATOL,
    .stiff_hint = "check the inertias m11..m33 against the dampings d11..d33 (time constants m_ii / d_ii "
                  "below ~1 ms)",
};
