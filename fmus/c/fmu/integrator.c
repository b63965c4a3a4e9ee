/* fmu_integrate_gbs (model.h): the co-simulation integrator of models with continuous states.
 *
 * Why hand-written: it is the Python plant's integrator (fmus/runtime/plant_fmu.py, gbs_step) step
 * for step, so that the native and the Python plant agree to rounding, with no allocation
 * and no library a host would have to carry. Tests check it against scipy's DOP853 and
 * against the Python plant.
 */
#include <math.h>
#include <string.h>

#include "fmu_table.h"
#include "model.h"

#if MODEL_N_STATES > 0

/* The midpoint substeps per row and the halvings of a substep are the model's declaration's
 * (fmus/models/usv_plant.py for the plants). MAX_SUBSTEPS: a communication step needing more
 * substeps of step_max is a Discard (10^6 are 28 h at the plants' 0.1 s; beyond INT_MAX the
 * count would not even fit the loop); the Python plant has no such limit. */
enum { N = MODEL_N_STATES, ROWS = MODEL_SEQUENCE_LENGTH, MAX_HALVINGS = MODEL_MAX_HALVINGS, MAX_SUBSTEPS = 1000000 };
static const int SEQUENCE[ROWS] = MODEL_SEQUENCE;

static double *state_field(FmuInstance *inst, size_t i) {
    return (double *)((char *)&inst->v + fmu_variables[fmu_state_vrs[i]].offset);
}

static double derivative_field(const FmuInstance *inst, size_t i) {
    return *(const double *)((const char *)&inst->v + fmu_variables[fmu_derivative_vrs[i]].offset);
}

/* f = d chi / dt at (t, chi), through the model's evaluate. */
static FmuStatus rhs(FmuInstance *inst, double t, const double chi[N], double f[N]) {
    inst->time = t;
    for (size_t i = 0; i < N; i++) *state_field(inst, i) = chi[i];
    FmuStatus status = fmu_model.evaluate(inst);
    for (size_t i = 0; i < N; i++) f[i] = derivative_field(inst, i);
    return status;
}

/* Gragg's modified midpoint rule over [t, t + H] with n substeps, no smoothing. */
static FmuStatus midpoint(FmuInstance *inst, double t, double H, int n, const double chi[N], const double f0[N],
                          double out[N]) {
    double h = H / n, h2 = 2.0 * h, x0[N], x1[N], f[N];
    for (size_t i = 0; i < N; i++) {
        x0[i] = chi[i];
        x1[i] = chi[i] + h * f0[i];
    }
    for (int m = 1; m < n; m++) {
        FmuStatus status = rhs(inst, t + m * h, x1, f);
        if (status > FMU_WARNING) return status;
        for (size_t i = 0; i < N; i++) {
            double next = x0[i] + h2 * f[i];
            x0[i] = x1[i];
            x1[i] = next;
        }
    }
    memcpy(out, x1, sizeof x1);
    return FMU_OK;
}

/* chi at t + H by extrapolation; *converged false if two successive orders do not agree. */
static FmuStatus extrapolate(FmuInstance *inst, double t, double H, const double chi[N], double out[N],
                             bool *converged) {
    double f0[N], previous[ROWS][N], row[ROWS][N];
    *converged = false;
    FmuStatus status = rhs(inst, t, chi, f0);
    if (status > FMU_WARNING) return status;
    for (int j = 0; j < ROWS; j++) {
        status = midpoint(inst, t, H, SEQUENCE[j], chi, f0, row[0]);
        if (status > FMU_WARNING) return status;
        for (int k = 0; k < j; k++) { /* Aitken-Neville in h^2 */
            double ratio = (double)SEQUENCE[j] / SEQUENCE[j - k - 1];
            double w = 1.0 / (ratio * ratio - 1.0);
            for (size_t i = 0; i < N; i++) row[k + 1][i] = row[k][i] + (row[k][i] - previous[k][i]) * w;
        }
        if (j > 0) {
            double err = 0.0;
            for (size_t i = 0; i < N; i++) {
                double scaled = (row[j][i] - row[j - 1][i]) / (fmu_model.atol + fmu_model.rtol * fabs(row[j][i]));
                err += scaled * scaled;
            }
            if (err <= (double)N) { /* RMS of the scaled difference <= 1; false for NaN */
                memcpy(out, row[j], sizeof row[j]);
                *converged = true;
                return FMU_OK;
            }
        }
        memcpy(previous, row, sizeof row);
    }
    return FMU_OK;
}

static FmuStatus step(FmuInstance *inst, double t, double H, double chi[N], int halvings) {
    bool converged;
    double out[N];
    FmuStatus status = extrapolate(inst, t, H, chi, out, &converged);
    if (status > FMU_WARNING) return status;
    if (converged) {
        memcpy(chi, out, sizeof out);
        return FMU_OK;
    }
    if (halvings == MAX_HALVINGS) {
        fmu_log(inst, FMU_ERROR, "doStep: the integration did not converge to rtol = %g, atol = %g on a substep of "
                "%.3g s at t = %.6g s; the model is too stiff or diverges: %s", fmu_model.rtol, fmu_model.atol,
                H, t, fmu_model.stiff_hint ? fmu_model.stiff_hint : "check the parameters");
        return FMU_ERROR;
    }
    double half = 0.5 * H;
    status = step(inst, t, half, chi, halvings + 1);
    return status > FMU_WARNING ? status : step(inst, t + half, half, chi, halvings + 1);
}

FmuStatus fmu_integrate_gbs(FmuInstance *inst, double t, double h) {
    double chi[N];
    for (size_t i = 0; i < N; i++) chi[i] = *state_field(inst, i);
    /* hosts that derive h from a difference of times pass e.g. 0.4 - 0.3 = 0.10000000000000003:
     * that is one substep, not two */
    double substeps = ceil(h / fmu_model.step_max - 1e-9);
    if (!(substeps <= MAX_SUBSTEPS)) {
        fmu_log(inst, FMU_DISCARD, "doStep: a communication step of %g s at t = %.6g s needs %.3g substeps of at "
                "most %g s, more than the %d one doStep takes; use communication steps <= %g s", h, t, substeps,
                fmu_model.step_max, (int)MAX_SUBSTEPS, MAX_SUBSTEPS * fmu_model.step_max);
        return FMU_DISCARD;
    }
    int n = substeps < 1.0 ? 1 : (int)substeps;
    for (int i = 0; i < n; i++) {
        FmuStatus status = step(inst, t + i * h / n, h / n, chi, 0);
        if (status > FMU_WARNING) return status;
    }
    for (size_t i = 0; i < N; i++) *state_field(inst, i) = chi[i];
    return FMU_OK;
}

#endif
