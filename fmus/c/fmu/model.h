/* The interface between a native model and the generic FMI layer (FMI 2.0 and 3.0, CS and ME).
 *
 * How to add a model <Name>:
 *  1. fmus/build/native_models/<name>.py defines MODEL = fmus.build.spec.ModelSpec(...): its
 *     variables (name, type, causality, variability, start, unit, description), its continuous
 *     states, and whether it offers model exchange. The build generates from it
 *     "model_variables.h" (struct ModelVariables: one field per variable, named after it,
 *     der(x) -> der_x), the variable table, #define MODEL_<NAME> for every entry of
 *     ModelSpec.constants (numbers shared with Python; a model with continuous states gives the
 *     integrator's STEP_MAX, RTOL, ATOL, SEQUENCE, MAX_HALVINGS), and model_check_limits from
 *     the variables' limits; never write those by hand.
 *     fmus.build.spec.pythonfmu_variables(cls) takes the variables of a Python FMU class,
 *     so that a native model offers exactly its interface.
 *  2. fmus/c/models/<Name>/ C files: #include "model.h" and define
 *         const FmuModel fmu_model = { .evaluate = ..., ... };
 *     with the hooks below (the equations). Read and write variables as inst->v.<name>.
 *  3. One entry in MODELS of fmus/build/native.py (`make fmus` then builds
 *     build/fmus/native/fmi2/<Name>.fmu and fmi3/<Name>.fmu).
 *
 * The generic layer does everything else: the FMI functions of both versions, the state
 * machine (a call in the wrong state is an Error naming the call and the state), setting
 * and getting variables (causality and variability checked, NaN and inf rejected), the
 * continuous states, FMU state get/set/serialize (the USVCOSIM envelope), logging, and, for
 * co-simulation of a model with continuous states, an extrapolation integrator over
 * `evaluate` (fmu_integrate_gbs) unless the model brings its own `do_step`.
 *
 * Rules for hooks: return FMU_OK, or FMU_ERROR (or FMU_DISCARD where stated) after
 * fmu_log() has said what is wrong and how to fix it. No global mutable state (everything
 * lives in the instance); allocate only in `instantiate` and `exit_initialization`, with
 * fmu_calloc; never in evaluate, do_step or save.
 */
#ifndef USV_COSIM_MODEL_H
#define USV_COSIM_MODEL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "model_variables.h"

typedef enum { FMU_OK = 0, FMU_WARNING = 1, FMU_DISCARD = 2, FMU_ERROR = 3, FMU_FATAL = 4 } FmuStatus;

/* When check_parameters is called: at the end of initialisation (every parameter may have
 * changed), or while running (a tunable parameter was set, or an FMU state was restored). */
typedef enum { FMU_CHECK_INITIALIZATION, FMU_CHECK_RUNNING } FmuCheckPhase;

typedef enum { FMU_CO_SIMULATION = 1, FMU_MODEL_EXCHANGE = 2 } FmuInterface;

typedef struct FmuInstance FmuInstance;

/* Sequential writer / bounds-checked reader of a model's own part of a serialized FMU state
 * (little-endian, independent of the platform). A reader past its end sets `failed`. */
typedef struct { uint8_t *data; size_t size; size_t capacity; } FmuWriter;
typedef struct { const uint8_t *data; size_t size; size_t pos; bool failed; } FmuReader;

typedef struct {
    /* Optional: allocate the model's own data (inst->model_data) with fmu_calloc. Called once
     * per instance, after the variables hold their start values. */
    FmuStatus (*instantiate)(FmuInstance *inst);
    /* Optional: release inst->model_data with fmu_free (also after a failed instantiate). */
    void (*free)(FmuInstance *inst);
    /* Optional: back to the state just after instantiate (fmi*Reset; the variables are back at
     * their start values already). */
    FmuStatus (*reset)(FmuInstance *inst);
    /* Optional: Error if a parameter value is unusable (log which one and why). */
    FmuStatus (*check_parameters)(FmuInstance *inst, FmuCheckPhase phase);
    /* Optional: in initialisation mode, the continuous states (and other outputs that follow
     * the parameters) from the parameters, e.g. x = x0. Called whenever the host reads a value
     * after changing one, and at the end of initialisation. */
    void (*initial_state)(FmuInstance *inst);
    /* Optional: once, at the end of initialisation, after check_parameters and initial_state
     * (read files, set up solvers: may allocate). */
    FmuStatus (*exit_initialization)(FmuInstance *inst);
    /* From inst->time, the continuous states, the inputs and the parameters: the derivatives
     * der_* and every output that is not a state. Must not allocate. FMU_DISCARD or FMU_ERROR
     * only with a log. Required if the model has continuous states. */
    FmuStatus (*evaluate)(FmuInstance *inst);
    /* Optional (CS): advance from inst->time = t by h with the inputs held, leaving the
     * variables at t + h (it may change inst->time; the generic layer then sets it to t + h
     * and calls evaluate). NULL:
     * fmu_integrate_gbs over evaluate with the settings below. On an error the generic layer
     * restores the variables of time t. */
    FmuStatus (*do_step)(FmuInstance *inst, double t, double h);
    /* Optional: the model's own state beyond its variables (inst->model_data), for FMU states.
     * `save` writes it (the same number of bytes for the same instance, every time); `load`
     * reads and validates all of it before it changes inst->model_data (Error + log on
     * anything unusable, never crash). The variables and time are restored before `load`. */
    void (*save)(const FmuInstance *inst, FmuWriter *w);
    FmuStatus (*load)(FmuInstance *inst, FmuReader *r);

    /* Settings of the generic integrator (fmu_integrate_gbs): longest substep (s), tolerances,
     * and a hint appended to its error when it does not converge (which parameters to check). */
    double step_max;
    double rtol;
    double atol;
    const char *stiff_hint;
} FmuModel;

extern const FmuModel fmu_model; /* defined by the model */

/* Generated (model_limits.c) from the limits of the model's declared variables: Error, with a
 * log naming the first parameter out of its range (in the order of the variables) and the rule,
 * or OK. A model's check_parameters calls it, or is it. */
FmuStatus model_check_limits(FmuInstance *inst, FmuCheckPhase phase);

/* What a model may read and write in an instance. The generic layer owns the rest. */
struct FmuInstance {
    ModelVariables v;        /* every variable of the model, by name */
    double time;             /* s: the model's current time */
    FmuInterface interface;  /* co-simulation or model exchange */
    void *model_data;        /* the model's own data (instantiate/free) */
    const char *name;        /* instance name, for messages */
    const char *resources;   /* the FMU's resources folder, a path ending in '/' (from FMI 2.0's
                                fmuResourceLocation file: URI, FMI 3.0's resourcePath); NULL if
                                the host gave none */
    struct FmuCore *core;    /* generic layer internals */
};

/* Log `fmt` (printf) with status; shown when the host enables its category (errors and
 * warnings are shown unless the host switched them off). The message is prefixed with the
 * instance name. */
void fmu_log(const FmuInstance *inst, FmuStatus status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Whether the instance is past its initialisation (EventMode, ContinuousTimeMode, StepMode,
 * Terminated); in `load`, that of the restored FMU state. */
bool fmu_is_initialized(const FmuInstance *inst);

/* Heap memory through the host's allocator (FMI 2.0) or calloc/free (FMI 3.0). Only in
 * instantiate and exit_initialization. fmu_calloc logs an Error and returns NULL on failure. */
void *fmu_calloc(const FmuInstance *inst, size_t count, size_t size);
void fmu_free(const FmuInstance *inst, void *pointer);

/* The writer and reader of `save` and `load`. */
void fmu_write_u32(FmuWriter *w, uint32_t value);
void fmu_write_f64(FmuWriter *w, double value);
void fmu_write_bytes(FmuWriter *w, const void *bytes, size_t size);
uint32_t fmu_read_u32(FmuReader *r);
double fmu_read_f64(FmuReader *r);
void fmu_read_bytes(FmuReader *r, void *bytes, size_t size);

#if MODEL_N_STATES > 0
/* Gragg-Bulirsch-Stoer over evaluate (modified midpoint rule with n = 2, 4, ..., 12 substeps,
 * Aitken-Neville extrapolation in h^2; Hairer, Norsett, Wanner, Solving ODEs I, sec. II.9):
 * the continuous states from inst->time = t to t + h, in equal substeps of at most
 * fmu_model.step_max, each halved up to MODEL_MAX_HALVINGS times where it does not converge to
 * rtol/atol. Error with a log if it still does not. The default do_step. */
FmuStatus fmu_integrate_gbs(FmuInstance *inst, double t, double h);
#endif

#endif
