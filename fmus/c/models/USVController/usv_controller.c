/* USVController: the native controller core (usvc.h) as a co-simulation model of the generic FMI
 * layer (model.h), with the behaviour of the Python controller FMU (fmus/runtime/controller_fmu.py):
 *
 * - Initialisation builds the controller from the parameters (and the `method` preset) and the
 *   measured state then; every invalid parameter, a kappa outside eq. 21's window included, is an
 *   Error here. This is where everything is allocated (the OSQP solvers are set up).
 * - Sampling: the controller samples at t0 + k sample_time (t0 = the first doStep) and holds its
 *   command between samples when the communication step is shorter; a communication step longer
 *   than sample_time is a Discard (the controller would skip samples). If the first doStep's
 *   time or measured state differ from those of initialisation, the controller restarts from
 *   them (usvc_reset, in place).
 * - A QP that OSQP did not solve is a Warning naming its status (the fallback increment, or the
 *   inaccurate solution, is applied). doStep does not allocate.
 * - trajectory_file: an absolute path as it is; a relative one in the FMU's resources folder
 *   (where an exported archive packs it), else in the working directory (waypoint_file).
 * - FMU state: the generic layer keeps the variables; the model's part is the sampling clock and
 *   the controller's own state (usvc_state_save), which is restored only into an instance whose
 *   controller has the same parameters (or, before initialisation, is created for it).
 */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>

#include "model.h"
#include "usvc.h"
#include "usvc_model.h"

#define STATE_TAG 0x55534331u  /* "USC1": the model's part of an FMU state */

typedef struct {
    usvc_controller *controller;  /* NULL before initialisation */
    double init_chi[6], init_t;   /* what the controller was (re)started from */
    bool started;                 /* a doStep has been made */
    double t0;                    /* time of the first sample (s) */
    double next_sample;           /* index of the next sample */
    double *state;                /* the controller's state (usvc_state_size), for save and load */
    size_t state_size;
    char message[1024];
    char waypoint_file[8192];     /* trajectory_file as found (waypoint_file) */
} ControllerData;

static ControllerData *data_of(const FmuInstance *inst) { return (ControllerData *)inst->model_data; }

static FmuStatus instantiate(FmuInstance *inst) {
    inst->model_data = fmu_calloc(inst, 1, sizeof(ControllerData));
    return inst->model_data ? FMU_OK : FMU_ERROR;
}

/* Free the controller and its state buffer. */
static void drop_controller(FmuInstance *inst) {
    ControllerData *d = data_of(inst);
    usvc_free(d->controller);
    d->controller = NULL;
    fmu_free(inst, d->state);
    d->state = NULL;
    d->state_size = 0;
    d->started = false;
}

static void release(FmuInstance *inst) {
    if (inst->model_data) drop_controller(inst);
    fmu_free(inst, inst->model_data);
}

static FmuStatus reset(FmuInstance *inst) {
    drop_controller(inst);
    return FMU_OK;
}

static void measured_state(const FmuInstance *inst, double chi[6]) {
    const ModelVariables *v = &inst->v;
    const double values[6] = {v->x, v->y, v->psi, v->u, v->v, v->r};
    memcpy(chi, values, sizeof values);
}

/* Whether `path` names something (the reader then refuses what is not a regular file: opening a
 * FIFO here would block). */
static bool exists(const char *path) {
    struct stat info;
    return stat(path, &info) == 0;
}

/* params->trajectory_file <- the file trajectory_file names (fmus/runtime/controller_fmu.py _waypoint_file):
 * absolute, as it is; relative, in the FMU's resources folder, else in the working directory.
 * Error naming where it looked if neither has it. */
static FmuStatus waypoint_file(FmuInstance *inst, usvc_parameters *params) {
    ControllerData *d = data_of(inst);
    const char *name = params->trajectory_file;
    if (params->trajectory_kind != USVC_TRAJECTORY_KIND_WAYPOINTS || !name[0] || name[0] == '/') return FMU_OK;
    if (inst->resources) {
        if (strlen(inst->resources) + strlen(name) >= sizeof d->waypoint_file) {
            fmu_log(inst, FMU_ERROR, "invalid parameter: trajectory_file = '%s': the path in the FMU's resources "
                    "folder %s is longer than %zu bytes", name, inst->resources, sizeof d->waypoint_file - 1);
            return FMU_ERROR;
        }
        strcpy(d->waypoint_file, inst->resources);
        strcat(d->waypoint_file, name);
        if (exists(d->waypoint_file)) {
            params->trajectory_file = d->waypoint_file;
            return FMU_OK;
        }
    }
    if (exists(name)) return FMU_OK;
    fmu_log(inst, FMU_ERROR, "invalid parameter: trajectory_file = '%s' does not exist: looked for %s%s%s and %s in "
            "the working directory", name, inst->resources ? inst->resources : "", inst->resources ? name : "",
            inst->resources ? "" : "(no resources folder given by the host)", name);
    return FMU_ERROR;
}

/* A controller for the current parameters, started from chi at t, with its state buffer. */
static FmuStatus create_controller(FmuInstance *inst, const double chi[6], double t) {
    ControllerData *d = data_of(inst);
    usvc_parameters params;
    usvc_parameters_from_model(&inst->v, &params);
    drop_controller(inst);
    if (usvc_resolve_choices(&params, d->message, sizeof d->message) != 0) {
        fmu_log(inst, FMU_ERROR, "invalid parameter: %s", d->message);
        return FMU_ERROR;
    }
    if (waypoint_file(inst, &params) != FMU_OK) return FMU_ERROR;
    d->controller = usvc_create(&params, chi, t, d->message, sizeof d->message);
    if (!d->controller) {
        fmu_log(inst, FMU_ERROR, "invalid parameter: %s", d->message);
        return FMU_ERROR;
    }
    d->state_size = usvc_state_size(d->controller);
    d->state = fmu_calloc(inst, d->state_size, sizeof *d->state);
    if (!d->state) {
        drop_controller(inst);
        return FMU_ERROR;
    }
    memcpy(d->init_chi, chi, sizeof d->init_chi);
    d->init_t = t;
    d->t0 = t;
    d->next_sample = 0.0;
    return FMU_OK;
}

/* The index of the first measured value beyond |value| <= USVC_MEASUREMENT_LIMIT (NaN included), or -1. */
static int beyond_limit(const double chi[6]) {
    for (int i = 0; i < 6; i++)
        if (!(fabs(chi[i]) <= USVC_MEASUREMENT_LIMIT)) return i;
    return -1;
}

/* The usvc_variables entry of measured value i (the inputs, in the order of measured_state). */
static const usvc_variable *measured_variable(int i) {
    for (int k = 0, inputs = 0; k < USVC_N_VARIABLES; k++)
        if (usvc_variables[k].causality == USVC_INPUT && inputs++ == i) return &usvc_variables[k];
    return NULL;
}

static FmuStatus exit_initialization(FmuInstance *inst) {
    double chi[6];
    measured_state(inst, chi);
    for (int i = beyond_limit(chi); i >= 0; i = beyond_limit(chi))
        chi[i] = 0.0;  /* as fmus/runtime/controller_fmu.py: the first doStep refuses such a value */
    return create_controller(inst, chi, inst->time);
}

/* One controller sample at t: the outputs. */
static FmuStatus sample(FmuInstance *inst, double t, const double chi[6]) {
    ControllerData *d = data_of(inst);
    ModelVariables *v = &inst->v;
    usvc_output out;
    if (usvc_step(d->controller, t, chi, &out, d->message, sizeof d->message) != 0) {
        fmu_log(inst, FMU_ERROR, "doStep at t = %.6g s failed: %s", t, d->message);
        return FMU_ERROR;
    }
    v->tau_u = out.tau[0];
    v->tau_r = out.tau[1];
    v->x_ref = out.reference[0];
    v->y_ref = out.reference[1];
    v->psi_ref = out.reference[2];
    v->u_ref = out.reference[3];
    v->v_ref = out.reference[4];
    v->r_ref = out.reference[5];
    v->tau_du_hat = out.disturbance_estimate[0];
    v->tau_dv_hat = out.disturbance_estimate[1];
    v->tau_dr_hat = out.disturbance_estimate[2];
    v->solver_status = out.qp_status;
    v->solve_time = out.solve_time;
    v->wave_frequency_hat = out.wave_frequency;
    v->sway_weight = out.sway_weight;
    v->sway_ratio = out.sway_ratio;
    v->wave_weight = out.wave_weight;
    v->wave_ratio = out.wave_ratio;
    if (out.qp_status != 0)
        fmu_log(inst, FMU_WARNING, "QP at t = %.6g s: %s (OSQP status %d); %s", t, out.qp_status_text, out.qp_status,
                out.qp_status == USVC_QP_INACCURATE ? "used the inaccurate solution"
                                                    : "applied the fallback increment");
    return FMU_OK;
}

static FmuStatus do_step(FmuInstance *inst, double t, double h) {
    ControllerData *d = data_of(inst);
    double ts = usvc_sample_time(d->controller), chi[6];
    if (h > ts * (1 + USVC_TIME_EPS)) {
        fmu_log(inst, FMU_DISCARD, "communication step %.6g s at t = %.6g s is longer than sample_time = %.6g s; "
                "set sample_time >= the communication step", h, t, ts);
        return FMU_DISCARD;
    }
    measured_state(inst, chi);
    int bad = beyond_limit(chi);
    if (bad >= 0) {  /* fmus/runtime/controller_fmu.py's message */
        const usvc_variable *var = measured_variable(bad);
        fmu_log(inst, FMU_ERROR, "doStep at t = %.6g s refused: input %s = %g %s is beyond |%s| <= %g, which no vessel "
                "reaches (and beyond which eq. 1's products overflow); check the connected output", t, var->name,
                chi[bad], var->unit, var->name, USVC_MEASUREMENT_LIMIT);
        return FMU_ERROR;
    }
    if (!d->started) {
        if (!(d->init_t == t && memcmp(d->init_chi, chi, sizeof chi) == 0)) {
            if (usvc_reset(d->controller, chi, t, d->message, sizeof d->message) != 0) {
                fmu_log(inst, FMU_ERROR, "invalid parameter: %s", d->message);
                return FMU_ERROR;
            }
            memcpy(d->init_chi, chi, sizeof chi);
            d->init_t = d->t0 = t;
            d->next_sample = 0.0;
        }
        d->started = true;
    }
    if (t >= d->t0 + (d->next_sample - USVC_TIME_EPS) * ts) {
        FmuStatus status = sample(inst, t, chi);
        if (status != FMU_OK) return status;
        d->next_sample = floor((t - d->t0) / ts + USVC_TIME_EPS) + 1.0;
    }
    return FMU_OK;
}

/* Model part of an FMU state: tag, whether there is a controller; then its start point, the
 * sampling clock and its state (usvc_state_save). */
static void save(const FmuInstance *inst, FmuWriter *w) {
    const ControllerData *d = data_of(inst);
    fmu_write_u32(w, STATE_TAG);
    fmu_write_u32(w, d->controller ? 1u : 0u);
    if (!d->controller) return;
    for (int i = 0; i < 6; i++) fmu_write_f64(w, d->init_chi[i]);
    fmu_write_f64(w, d->init_t);
    fmu_write_u32(w, d->started ? 1u : 0u);
    fmu_write_f64(w, d->t0);
    fmu_write_f64(w, d->next_sample);
    fmu_write_u32(w, (uint32_t)d->state_size);
    usvc_state_save(d->controller, d->state);  /* the buffer is the model's own: save may fill it */
    for (size_t i = 0; i < d->state_size; i++) fmu_write_f64(w, d->state[i]);
}

static FmuStatus load(FmuInstance *inst, FmuReader *r) {
    ControllerData *d = data_of(inst);
    uint32_t tag = fmu_read_u32(r), has_controller = fmu_read_u32(r);
    if (r->failed || tag != STATE_TAG || has_controller > 1) {
        fmu_log(inst, FMU_ERROR, "the controller's part of the FMU state is corrupt");
        return FMU_ERROR;
    }
    /* a controller exists from the end of initialisation on, and only then: a state whose phase
     * says otherwise is forged or damaged beyond its CRC (a doStep would use a missing controller) */
    bool initialised = fmu_is_initialized(inst);
    if (has_controller != (initialised ? 1u : 0u)) {
        fmu_log(inst, FMU_ERROR, "the FMU state is inconsistent: its phase is %s initialisation, but its controller's "
                "part %s a controller; restore a state saved by this FMU", initialised ? "after" : "before",
                has_controller ? "holds" : "lacks");
        return FMU_ERROR;
    }
    if (!has_controller) {  /* saved before initialisation */
        drop_controller(inst);
        return FMU_OK;
    }
    double init_chi[6], init_t, t0, next_sample;
    for (int i = 0; i < 6; i++) init_chi[i] = fmu_read_f64(r);
    init_t = fmu_read_f64(r);
    uint32_t started = fmu_read_u32(r);
    t0 = fmu_read_f64(r);
    next_sample = fmu_read_f64(r);
    uint32_t count = fmu_read_u32(r);
    int good = !r->failed && started <= 1 && isfinite(init_t) && isfinite(t0) && isfinite(next_sample)
               && next_sample >= 0 && next_sample == floor(next_sample);
    for (int i = 0; i < 6; i++) good = good && isfinite(init_chi[i]);
    if (!good) {
        fmu_log(inst, FMU_ERROR, "the controller's part of the FMU state is corrupt");
        return FMU_ERROR;
    }
    if (!d->controller) {  /* restored before this instance was initialised: create its controller */
        if (create_controller(inst, init_chi, init_t) != FMU_OK) return FMU_ERROR;
    }
    if (count != d->state_size || r->size - r->pos != (size_t)count * 8) {
        fmu_log(inst, FMU_ERROR, "the FMU state holds a controller state of %u values, this instance's has %zu: "
                "restore a state saved by an instance with the same parameters", (unsigned)count, d->state_size);
        return FMU_ERROR;
    }
    for (size_t i = 0; i < d->state_size; i++) d->state[i] = fmu_read_f64(r);
    if (usvc_state_load(d->controller, d->state, d->state_size, d->message, sizeof d->message) != 0) {
        fmu_log(inst, FMU_ERROR, "%s", d->message);
        return FMU_ERROR;
    }
    memcpy(d->init_chi, init_chi, sizeof init_chi);
    d->init_t = init_t;
    d->started = started == 1;
    d->t0 = t0;
    d->next_sample = next_sample;
    return FMU_OK;
}

const FmuModel fmu_model = {
    .instantiate = instantiate,
    .free = release,
    .reset = reset,
    .exit_initialization = exit_initialization,
    .do_step = do_step,
    .save = save,
    .load = load,
};
