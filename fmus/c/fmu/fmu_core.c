/* The generic FMI layer (see fmu_core.h): one implementation for FMI 2.0 and 3.0. */
#include "fmu_core.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct FmuCore {
    unsigned state;
    bool dirty;           /* a value changed since evaluate last ran */
    unsigned log_mask;    /* enabled log categories (bits of LOG_CATEGORIES) */
    FmuSink sink;
    FmuHostLogger logger;
    void *env;
    void *(*calloc_fn)(size_t, size_t);
    void (*free_fn)(void *);
    bool time_variable;
    char *name;
    ModelVariables backup; /* the variables before a step, a tunable change or a state restore */
};

typedef struct {
    FmuInstance inst;
    struct FmuCore core;
} FmuBlock;

/* ---------------------------------------------------------------- logging */

static const char *const LOG_CATEGORIES[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                             "logStatusFatal", "logAll"};
#define N_LOG_CATEGORIES (sizeof LOG_CATEGORIES / sizeof LOG_CATEGORIES[0])
#define LOG_ALL_BIT (1u << 4)
/* With logging off, failures and warnings still reach the host (it can switch them off). */
#define LOG_DEFAULT_MASK 0x0Fu

static unsigned category_of(FmuStatus status) {
    switch (status) {
    case FMU_WARNING: return 0;
    case FMU_DISCARD: return 1;
    case FMU_ERROR: return 2;
    case FMU_FATAL: return 3;
    default: return 4;
    }
}

void fmu_log(const FmuInstance *inst, FmuStatus status, const char *fmt, ...) {
    const struct FmuCore *core = inst->core;
    unsigned category = category_of(status);
    if (!core->logger || !(core->log_mask & ((1u << category) | LOG_ALL_BIT))) return;
    char text[1024];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    char message[1200];
    snprintf(message, sizeof message, "%s: %s", inst->name, text);
    core->sink(core->logger, core->env, inst->name, status, LOG_CATEGORIES[category], message);
}

FmuStatus fmu_set_debug_logging(FmuInstance *inst, bool on, size_t n, const char *const categories[]) {
    if (n == 0) {
        inst->core->log_mask = on ? (1u << N_LOG_CATEGORIES) - 1 : 0;
        return FMU_OK;
    }
    if (!categories) {
        fmu_log(inst, FMU_ERROR, "SetDebugLogging: NULL category array for %zu categories; pass the names or 0", n);
        return FMU_ERROR;
    }
    for (size_t i = 0; i < n; i++) { /* check every name before changing anything */
        size_t k = 0;
        while (k < N_LOG_CATEGORIES && (!categories[i] || strcmp(categories[i], LOG_CATEGORIES[k]) != 0)) k++;
        if (k == N_LOG_CATEGORIES) {
            fmu_log(inst, FMU_ERROR, "SetDebugLogging: unknown log category \"%s\"; the categories are "
                    "logStatusWarning, logStatusDiscard, logStatusError, logStatusFatal, logAll",
                    categories[i] ? categories[i] : "(null)");
            return FMU_ERROR;
        }
    }
    for (size_t i = 0; i < n; i++) {
        for (size_t k = 0; k < N_LOG_CATEGORIES; k++) {
            if (strcmp(categories[i], LOG_CATEGORIES[k]) == 0) {
                if (on) inst->core->log_mask |= 1u << k;
                else inst->core->log_mask &= ~(1u << k);
            }
        }
    }
    return FMU_OK;
}

/* ---------------------------------------------------------------- memory */

void *fmu_calloc(const FmuInstance *inst, size_t count, size_t size) {
    void *p = inst->core->calloc_fn ? inst->core->calloc_fn(count, size) : calloc(count, size);
    if (!p) fmu_log(inst, FMU_ERROR, "out of memory (%zu x %zu bytes)", count, size);
    return p;
}

void fmu_free(const FmuInstance *inst, void *pointer) {
    if (!pointer) return;
    if (inst->core->free_fn) inst->core->free_fn(pointer);
    else free(pointer);
}

/* ---------------------------------------------------------------- state machine */

const char *fmu_state_name(unsigned state) {
    switch (state) {
    case FMU_STATE_INSTANTIATED: return "Instantiated";
    case FMU_STATE_INITIALIZATION: return "InitializationMode";
    case FMU_STATE_EVENT: return "EventMode";
    case FMU_STATE_CONTINUOUS: return "ContinuousTimeMode";
    case FMU_STATE_STEP: return "StepMode";
    case FMU_STATE_TERMINATED: return "Terminated";
    case FMU_STATE_ERROR: return "Error (after a failed call: restore an FMU state, reset or free)";
    default: return "unknown";
    }
}

unsigned fmu_state(const FmuInstance *inst) { return inst->core->state; }

void fmu_set_state(FmuInstance *inst, unsigned state) { inst->core->state = state; }

bool fmu_is_initialized(const FmuInstance *inst) {
    return (inst->core->state & (FMU_STATES_INITIALIZED | FMU_STATE_TERMINATED)) != 0;
}

bool fmu_allowed(FmuInstance *inst, const char *call, unsigned states) {
    if (inst->core->state & states) return true;
    char allowed[256] = "";
    for (unsigned bit = 1; bit <= FMU_STATE_ERROR; bit <<= 1) {
        if (!(states & bit)) continue;
        if (allowed[0]) strncat(allowed, ", ", sizeof allowed - strlen(allowed) - 1);
        strncat(allowed, bit == FMU_STATE_ERROR ? "Error" : fmu_state_name(bit), sizeof allowed - strlen(allowed) - 1);
    }
    fmu_log(inst, FMU_ERROR, "%s is not allowed in state %s (only in: %s)", call,
            fmu_state_name(inst->core->state), allowed);
    return false;
}

FmuStatus fmu_unsupported(FmuInstance *inst, const char *call, const char *why) {
    fmu_log(inst, FMU_ERROR, "%s: not supported: %s", call, why);
    return FMU_ERROR;
}

/* ---------------------------------------------------------------- variables */

static void *field_of(FmuInstance *inst, const FmuVariable *var) { return (char *)&inst->v + var->offset; }

static void reset_variables(FmuInstance *inst) {
    memset(&inst->v, 0, sizeof inst->v);
    for (size_t i = 0; i < MODEL_N_VARIABLES; i++) {
        const FmuVariable *var = &fmu_variables[i];
        void *p = field_of(inst, var);
        switch (var->type) {
        case FMU_REAL: *(double *)p = var->start_real; break;
        case FMU_INTEGER: case FMU_ENUMERATION: *(int32_t *)p = var->start_integer; break;
        case FMU_BOOLEAN: *(bool *)p = var->start_boolean; break;
        case FMU_STRING: strncpy((char *)p, var->start_string ? var->start_string : "", var->max_length); break;
        }
    }
}

static const char *const TYPE_NAMES[] = {"Real (Float64)", "Integer (Int32)", "Boolean", "String",
                                         "Enumeration (Int64 in FMI 3.0)"};
static const char *const CAUSALITY_NAMES[] = {"parameter", "calculated parameter", "input", "output", "local variable"};

static int hex_digit(char c) {
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* out <- the path of a file: URI (file:///p, file://localhost/p, file:/p; %XX decoded), which is
 * never longer than the URI. NULL (out untouched) for another scheme or host, or a bad escape. */
static char *file_uri_path(const char *uri, char *out) {
    const char *p;
    if (strncmp(uri, "file:///", 8) == 0) p = uri + 7;
    else if (strncmp(uri, "file://localhost/", 17) == 0) p = uri + 16;
    else if (strncmp(uri, "file:/", 6) == 0 && uri[6] != '/') p = uri + 5;
    else return NULL;
    size_t n = 0;
    for (; *p; p++) {
        if (*p == '%') {
            int hi = hex_digit(p[1]), lo = hi < 0 ? -1 : hex_digit(p[2]);
            if (lo < 0 || (hi == 0 && lo == 0)) return NULL;
            out[n++] = (char)(hi * 16 + lo);
            p += 2;
        } else {
            out[n++] = *p;
        }
    }
    out[n] = '\0';
    return out;
}

FmuInstance *fmu_instantiate(const FmuSetup *setup) {
    char message[512];
    const char *problem = NULL;
    if (!setup->name || !setup->name[0]) problem = "no instance name given";
    else if (!setup->token || strcmp(setup->token, MODEL_TOKEN) != 0) {
        snprintf(message, sizeof message, "%s: the GUID/instantiationToken \"%s\" is not the one of this "
                 MODEL_IDENTIFIER_STRING " (%s): use the modelDescription.xml of the same FMU file",
                 setup->name, setup->token ? setup->token : "(null)", MODEL_TOKEN);
        problem = message;
    }
#if !MODEL_HAS_CO_SIMULATION
    else if (setup->interface == FMU_CO_SIMULATION) problem = MODEL_IDENTIFIER_STRING " offers no co-simulation";
#endif
#if !MODEL_HAS_MODEL_EXCHANGE
    else if (setup->interface == FMU_MODEL_EXCHANGE) problem = MODEL_IDENTIFIER_STRING " offers no model exchange";
#endif
    if (problem) {
        if (setup->logger)
            setup->sink(setup->logger, setup->env, setup->name ? setup->name : "", FMU_ERROR, "logStatusError", problem);
        return NULL;
    }
    void *(*alloc)(size_t, size_t) = setup->calloc_fn ? setup->calloc_fn : calloc;
    void (*release)(void *) = setup->free_fn ? setup->free_fn : free;
    FmuBlock *block = alloc(1, sizeof *block);
    char *name = alloc(strlen(setup->name) + 1, 1);
    const char *where = setup->resources ? setup->resources : setup->resource_uri;
    char *resources = where && *where ? alloc(strlen(where) + 2, 1) : NULL; /* + a '/' and the NUL */
    if (!block || !name || (where && *where && !resources)) {
        if (setup->logger) setup->sink(setup->logger, setup->env, setup->name, FMU_ERROR, "logStatusError", "out of memory");
        if (block) release(block);
        if (name) release(name);
        if (resources) release(resources);
        return NULL;
    }
    strcpy(name, setup->name);
    if (resources && !(setup->resources ? strcpy(resources, setup->resources) : file_uri_path(setup->resource_uri,
                                                                                              resources))) {
        release(resources);
        resources = NULL;
    }
    if (resources && resources[strlen(resources) - 1] != '/') strcat(resources, "/");
    FmuInstance *inst = &block->inst;
    struct FmuCore *core = &block->core;
    core->state = FMU_STATE_INSTANTIATED;
    core->dirty = true;
    core->log_mask = setup->logging_on ? (1u << N_LOG_CATEGORIES) - 1 : LOG_DEFAULT_MASK;
    core->sink = setup->sink;
    core->logger = setup->logger;
    core->env = setup->env;
    core->calloc_fn = setup->calloc_fn;
    core->free_fn = setup->free_fn;
    core->time_variable = setup->time_variable;
    core->name = name;
    inst->core = core;
    inst->name = name;
    inst->resources = resources;
    inst->interface = setup->interface;
    inst->time = 0.0;
    inst->model_data = NULL;
    reset_variables(inst);
    if (fmu_model.instantiate && fmu_model.instantiate(inst) != FMU_OK) {
        fmu_free_instance(inst);
        return NULL;
    }
    return inst;
}

void fmu_free_instance(FmuInstance *inst) {
    if (!inst) return;
    if (fmu_model.free) fmu_model.free(inst);
    struct FmuCore *core = inst->core;
    void (*release)(void *) = core->free_fn ? core->free_fn : free;
    release(core->name);
    if (inst->resources) release((void *)inst->resources);
    release((FmuBlock *)inst);
}

/* Model exchange: Error with a log unless every derivative is finite (finite but huge states
 * overflow eq. 1's products; co-simulation's integrator then fails to converge, an Error too). */
static FmuStatus check_derivatives(FmuInstance *inst) {
#if MODEL_N_STATES > 0
    for (size_t i = 0; i < MODEL_N_STATES; i++) {
        const FmuVariable *der = &fmu_variables[fmu_derivative_vrs[i]];
        double value = *(const double *)field_of(inst, der);
        if (isfinite(value)) continue;
        char states[512] = "";
        for (size_t k = 0; k < MODEL_N_STATES; k++) {
            const FmuVariable *x = &fmu_variables[fmu_state_vrs[k]];
            size_t used = strlen(states);
            snprintf(states + used, sizeof states - used, "%s%s = %g", k ? ", " : "", x->name,
                     *(const double *)field_of(inst, x));
        }
        fmu_log(inst, FMU_ERROR, "%s = %g at t = %.6g s is not finite: the states (%s) or the inputs are beyond "
                "what the model can integrate; restore an FMU state or reset the instance", der->name, value,
                inst->time, states);
        return FMU_ERROR;
    }
#else
    (void)inst;
#endif
    return FMU_OK;
}

/* The outputs and derivatives for the current values (once after any change). */
static FmuStatus update(FmuInstance *inst) {
    struct FmuCore *core = inst->core;
    if (!core->dirty || core->state == FMU_STATE_ERROR) return FMU_OK;
    if (core->state == FMU_STATE_INITIALIZATION && fmu_model.initial_state) fmu_model.initial_state(inst);
    FmuStatus status = fmu_model.evaluate ? fmu_model.evaluate(inst) : FMU_OK;
    if (status == FMU_OK && inst->interface == FMU_MODEL_EXCHANGE) status = check_derivatives(inst);
    if (status == FMU_OK) core->dirty = false;
    return status;
}

FmuStatus fmu_set_start_time(FmuInstance *inst, const char *call, double start_time) {
    if (!fmu_allowed(inst, call, FMU_STATE_INSTANTIATED)) return FMU_ERROR;
    if (!isfinite(start_time)) {
        fmu_log(inst, FMU_ERROR, "%s: start time %g is not finite", call, start_time);
        return FMU_ERROR;
    }
    inst->time = start_time;
    inst->core->dirty = true;
    return FMU_OK;
}

FmuStatus fmu_enter_initialization(FmuInstance *inst, const char *call) {
    if (!fmu_allowed(inst, call, FMU_STATE_INSTANTIATED)) return FMU_ERROR;
    inst->core->state = FMU_STATE_INITIALIZATION;
    inst->core->dirty = true;
    return FMU_OK;
}

FmuStatus fmu_exit_initialization(FmuInstance *inst, const char *call) {
    if (!fmu_allowed(inst, call, FMU_STATE_INITIALIZATION)) return FMU_ERROR;
    if (fmu_model.check_parameters && fmu_model.check_parameters(inst, FMU_CHECK_INITIALIZATION) != FMU_OK) {
        fmu_log(inst, FMU_ERROR, "%s: the instance stays in InitializationMode: set a valid value and call "
                "it again", call);
        return FMU_ERROR;
    }
    if (fmu_model.initial_state) fmu_model.initial_state(inst);
    if (fmu_model.exit_initialization) {
        FmuStatus status = fmu_model.exit_initialization(inst);
        if (status != FMU_OK) return status;
    }
    inst->core->state = inst->interface == FMU_CO_SIMULATION ? FMU_STATE_STEP : FMU_STATE_EVENT;
    inst->core->dirty = true;
    FmuStatus status = update(inst);
    if (status > FMU_WARNING) inst->core->state = FMU_STATE_ERROR;
    return status;
}

FmuStatus fmu_terminate(FmuInstance *inst, const char *call) {
    if (!fmu_allowed(inst, call, FMU_STATES_INITIALIZED | FMU_STATE_ERROR)) return FMU_ERROR;
    inst->core->state = FMU_STATE_TERMINATED;
    return FMU_OK;
}

FmuStatus fmu_reset(FmuInstance *inst, const char *call) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY)) return FMU_ERROR;
    reset_variables(inst);
    inst->time = 0.0;
    inst->core->state = FMU_STATE_INSTANTIATED;
    inst->core->dirty = true;
    return fmu_model.reset ? fmu_model.reset(inst) : FMU_OK;
}

/* The variable of value reference `vr` if it is one of `type`; NULL for `time`. Logs why not. */
static bool lookup(FmuInstance *inst, const char *call, uint32_t vr, FmuType type, const FmuVariable **var) {
    if (inst->core->time_variable && vr == MODEL_N_VARIABLES) {
        *var = NULL;
        if (type == FMU_REAL) return true;
        fmu_log(inst, FMU_ERROR, "%s: value reference %u is time, a Float64", call, (unsigned)vr);
        return false;
    }
    if (vr >= MODEL_N_VARIABLES) {
        fmu_log(inst, FMU_ERROR, "%s: value reference %u is not a variable of " MODEL_IDENTIFIER_STRING
                " (they are 0 to %u): use the modelDescription.xml of this FMU", call, (unsigned)vr,
                (unsigned)(MODEL_N_VARIABLES - 1 + (inst->core->time_variable ? 1 : 0)));
        return false;
    }
    *var = &fmu_variables[vr];
    bool fmi2_enumeration = (*var)->type == FMU_ENUMERATION && type == FMU_INTEGER && !inst->core->time_variable;
    if ((*var)->type != type && !fmi2_enumeration) {
        fmu_log(inst, FMU_ERROR, "%s: value reference %u is %s, a %s, not a %s", call, (unsigned)vr, (*var)->name,
                TYPE_NAMES[(*var)->type], TYPE_NAMES[type]);
        return false;
    }
    return true;
}

FmuStatus fmu_get(FmuInstance *inst, const char *call, const uint32_t vrs[], size_t n, FmuValues out) {
    if (!fmu_allowed(inst, call, FMU_STATES_READABLE)) return FMU_ERROR;
    if (n > 0 && (!vrs || !out.values)) {
        fmu_log(inst, FMU_ERROR, "%s: NULL value reference or value array for %zu values", call, n);
        return FMU_ERROR;
    }
    const FmuVariable *var;
    for (size_t i = 0; i < n; i++)
        if (!lookup(inst, call, vrs[i], out.type, &var)) return FMU_ERROR;
    FmuStatus status = update(inst);
    if (status > FMU_WARNING) {
        inst->core->state = FMU_STATE_ERROR;
        return status;
    }
    for (size_t i = 0; i < n; i++) {
        lookup(inst, call, vrs[i], out.type, &var);
        const void *p = var ? field_of(inst, var) : &inst->time;
        switch (out.type) {
        case FMU_REAL: ((double *)out.values)[i] = *(const double *)p; break;
        case FMU_INTEGER: ((int32_t *)out.values)[i] = *(const int32_t *)p; break;
        case FMU_ENUMERATION: ((int64_t *)out.values)[i] = *(const int32_t *)p; break;
        case FMU_BOOLEAN:
            if (out.int_booleans) ((int *)out.values)[i] = *(const bool *)p;
            else ((bool *)out.values)[i] = *(const bool *)p;
            break;
        case FMU_STRING: ((const char **)out.values)[i] = (const char *)p; break;
        }
    }
    return status;
}

/* Why `var` cannot be set to value i of `in` now, logged; true if it can. */
static bool settable(FmuInstance *inst, const char *call, const FmuVariable *var, FmuValues in, size_t i) {
    unsigned state = inst->core->state;
    if (!var) {
        fmu_log(inst, FMU_ERROR, "%s: time is the independent variable: the host sets it (fmi3SetTime, "
                "fmi3DoStep), not fmi3SetFloat64", call);
        return false;
    }
    if (var->causality == FMU_OUTPUT || var->causality == FMU_LOCAL || var->causality == FMU_CALCULATED_PARAMETER
        || var->variability == FMU_CONSTANT) {
        fmu_log(inst, FMU_ERROR, "%s: %s is %s %s computed by the FMU: it cannot be set", call, var->name,
                var->variability == FMU_CONSTANT ? "a constant," : "an", CAUSALITY_NAMES[var->causality]);
        return false;
    }
    if (var->causality == FMU_PARAMETER && var->variability == FMU_FIXED
        && !(state & (FMU_STATE_INSTANTIATED | FMU_STATE_INITIALIZATION))) {
        fmu_log(inst, FMU_ERROR, "%s: %s is a fixed parameter: it can be set only before the end of "
                "initialisation (now in %s); set it before ExitInitializationMode, or reset the instance",
                call, var->name, fmu_state_name(state));
        return false;
    }
    if (var->causality == FMU_PARAMETER && state == FMU_STATE_CONTINUOUS) {
        fmu_log(inst, FMU_ERROR, "%s: %s is a tunable parameter: set it in EventMode, not in ContinuousTimeMode",
                call, var->name);
        return false;
    }
    switch (in.type) {
    case FMU_REAL: {
        double value = ((const double *)in.values)[i];
        if (!isfinite(value)) {
            fmu_log(inst, FMU_ERROR, "%s: %s %s = %g at t = %.6g s is not finite; check the connected output or "
                    "the value given", call, CAUSALITY_NAMES[var->causality], var->name, value, inst->time);
            return false;
        }
        break;
    }
    case FMU_STRING: {
        const char *value = ((const char *const *)in.values)[i];
        if (!value) {
            fmu_log(inst, FMU_ERROR, "%s: %s: NULL string", call, var->name);
            return false;
        }
        if (strlen(value) > var->max_length) {
            fmu_log(inst, FMU_ERROR, "%s: %s: the value has %zu bytes, more than the %zu this variable holds",
                    call, var->name, strlen(value), var->max_length);
            return false;
        }
        break;
    }
    default: break;
    }
    if (var->type == FMU_ENUMERATION) {
        int64_t value = in.type == FMU_ENUMERATION ? ((const int64_t *)in.values)[i] : ((const int32_t *)in.values)[i];
        bool item = false;
        for (size_t k = 0; k < var->n_items; k++) item |= var->items[k] == value;
        if (!item) {
            fmu_log(inst, FMU_ERROR, "%s: %s = %lld is not an item of %s", call, var->name, (long long)value,
                    var->items_text);
            return false;
        }
    }
    return true;
}

FmuStatus fmu_set(FmuInstance *inst, const char *call, const uint32_t vrs[], size_t n, FmuValues in) {
    if (!fmu_allowed(inst, call, FMU_STATES_WRITABLE)) return FMU_ERROR;
    if (n > 0 && (!vrs || !in.values)) {
        fmu_log(inst, FMU_ERROR, "%s: NULL value reference or value array for %zu values", call, n);
        return FMU_ERROR;
    }
    const FmuVariable *var;
    bool tunable_change = false;
    for (size_t i = 0; i < n; i++) { /* every value is checked before any is set */
        if (!lookup(inst, call, vrs[i], in.type, &var) || !settable(inst, call, var, in, i)) return FMU_ERROR;
        tunable_change |= var->causality == FMU_PARAMETER;
    }
    tunable_change &= (inst->core->state & FMU_STATES_INITIALIZED) != 0;
    if (tunable_change) inst->core->backup = inst->v;
    for (size_t i = 0; i < n; i++) {
        lookup(inst, call, vrs[i], in.type, &var);
        void *p = field_of(inst, var);
        switch (in.type) {
        case FMU_REAL: *(double *)p = ((const double *)in.values)[i]; break;
        case FMU_INTEGER: *(int32_t *)p = ((const int32_t *)in.values)[i]; break;
        case FMU_ENUMERATION: *(int32_t *)p = (int32_t)((const int64_t *)in.values)[i]; break; /* an item */
        case FMU_BOOLEAN:
            *(bool *)p = in.int_booleans ? ((const int *)in.values)[i] != 0 : ((const bool *)in.values)[i];
            break;
        case FMU_STRING:
            memset(p, 0, var->max_length + 1);
            memcpy(p, ((const char *const *)in.values)[i], strlen(((const char *const *)in.values)[i]));
            break;
        }
    }
    if (tunable_change && fmu_model.check_parameters
        && fmu_model.check_parameters(inst, FMU_CHECK_RUNNING) != FMU_OK) {
        inst->v = inst->core->backup;
        fmu_log(inst, FMU_ERROR, "%s: rejected, no value changed", call);
        return FMU_ERROR;
    }
    inst->core->dirty = true;
    return FMU_OK;
}

FmuStatus fmu_no_variables_of_type(FmuInstance *inst, const char *call, const uint32_t vrs[], size_t n,
                                   const char *type) {
    if (!fmu_allowed(inst, call, FMU_STATES_READABLE | FMU_STATE_INSTANTIATED)) return FMU_ERROR;
    if (n == 0) return FMU_OK;
    uint32_t vr = vrs ? vrs[0] : 0;
    const char *name = vr < MODEL_N_VARIABLES ? fmu_variables[vr].name
                       : inst->core->time_variable && vr == MODEL_N_VARIABLES ? "time" : "no variable";
    fmu_log(inst, FMU_ERROR, "%s: value reference %u is %s, not a %s: " MODEL_IDENTIFIER_STRING " has no %s "
            "variables", call, (unsigned)vr, name, type, type);
    return FMU_ERROR;
}

/* ---------------------------------------------------------------- co-simulation */

FmuStatus fmu_do_step(FmuInstance *inst, const char *call, double t, double h) {
    if (!fmu_allowed(inst, call, FMU_STATE_STEP)) return FMU_ERROR;
    if (!isfinite(t) || !isfinite(h) || h < 0) {
        fmu_log(inst, FMU_ERROR, "%s: communication point %g s and step %g s must be finite and the step >= 0",
                call, t, h);
        return FMU_ERROR;
    }
    if (fabs(t - inst->time) > 1e-9 * fmax(1.0, fabs(inst->time))) {
        fmu_log(inst, FMU_ERROR, "%s: currentCommunicationPoint = %.17g s, but the instance is at t = %.17g s: "
                "step from where the last step ended (or restore an FMU state)", call, t, inst->time);
        return FMU_ERROR;
    }
    FmuStatus status = FMU_OK;
    inst->core->backup = inst->v;
    inst->time = t;
    if (h > 0) {
        if (fmu_model.do_step) status = fmu_model.do_step(inst, t, h);
#if MODEL_N_STATES > 0
        else status = fmu_integrate_gbs(inst, t, h);
#endif
    }
    if (status > FMU_WARNING) {
        inst->v = inst->core->backup;
        inst->time = t;
        if (status != FMU_DISCARD) inst->core->state = FMU_STATE_ERROR;
        inst->core->dirty = true;
        return status;
    }
    inst->time = t + h;
    inst->core->dirty = true;
    FmuStatus after = update(inst);
    if (after > FMU_WARNING) inst->core->state = FMU_STATE_ERROR;
    return after > status ? after : status;
}

/* ---------------------------------------------------------------- model exchange */

static bool is_model_exchange(FmuInstance *inst, const char *call) {
    if (inst->interface == FMU_MODEL_EXCHANGE) return true;
    fmu_log(inst, FMU_ERROR, "%s: a model-exchange call on a co-simulation instance", call);
    return false;
}

static bool count_is(FmuInstance *inst, const char *call, size_t n, size_t expected, const char *what) {
    if (n == expected) return true;
    fmu_log(inst, FMU_ERROR, "%s: %zu %s given, " MODEL_IDENTIFIER_STRING " has %zu", call, n, what, expected);
    return false;
}

FmuStatus fmu_set_time(FmuInstance *inst, const char *call, double t) {
    if (!is_model_exchange(inst, call) || !fmu_allowed(inst, call, FMU_STATE_EVENT | FMU_STATE_CONTINUOUS))
        return FMU_ERROR;
    if (!isfinite(t)) {
        fmu_log(inst, FMU_ERROR, "%s: time %g is not finite", call, t);
        return FMU_ERROR;
    }
    inst->time = t;
    inst->core->dirty = true;
    return FMU_OK;
}

FmuStatus fmu_set_continuous_states(FmuInstance *inst, const char *call, const double x[], size_t n) {
    if (!is_model_exchange(inst, call) || !fmu_allowed(inst, call, FMU_STATE_EVENT | FMU_STATE_CONTINUOUS)
        || !count_is(inst, call, n, MODEL_N_STATES, "states"))
        return FMU_ERROR;
#if MODEL_N_STATES > 0
    if (!x) return fmu_unsupported(inst, call, "NULL state array");
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(x[i])) {
            fmu_log(inst, FMU_ERROR, "%s: state %s = %g at t = %.6g s is not finite", call,
                    fmu_variables[fmu_state_vrs[i]].name, x[i], inst->time);
            return FMU_ERROR;
        }
    }
    for (size_t i = 0; i < n; i++) *(double *)field_of(inst, &fmu_variables[fmu_state_vrs[i]]) = x[i];
    inst->core->dirty = true;
#else
    (void)x;
#endif
    return FMU_OK;
}

static FmuStatus copy_states(FmuInstance *inst, const char *call, double out[], size_t n, bool derivatives) {
    if (!is_model_exchange(inst, call) || !fmu_allowed(inst, call, FMU_STATES_READABLE)
        || !count_is(inst, call, n, MODEL_N_STATES, derivatives ? "derivatives" : "states"))
        return FMU_ERROR;
    FmuStatus status = update(inst);
    if (status > FMU_WARNING) {
        inst->core->state = FMU_STATE_ERROR;
        return status;
    }
#if MODEL_N_STATES > 0
    if (!out) return fmu_unsupported(inst, call, "NULL array");
    const uint32_t *vrs = derivatives ? fmu_derivative_vrs : fmu_state_vrs;
    for (size_t i = 0; i < n; i++) out[i] = *(const double *)field_of(inst, &fmu_variables[vrs[i]]);
#else
    (void)out;
#endif
    return status;
}

FmuStatus fmu_get_continuous_states(FmuInstance *inst, const char *call, double x[], size_t n) {
    return copy_states(inst, call, x, n, false);
}

FmuStatus fmu_get_derivatives(FmuInstance *inst, const char *call, double dx[], size_t n) {
    return copy_states(inst, call, dx, n, true);
}

FmuStatus fmu_get_nominals(FmuInstance *inst, const char *call, double nominals[], size_t n) {
    if (!is_model_exchange(inst, call) || !fmu_allowed(inst, call, FMU_STATE_INSTANTIATED | FMU_STATES_READABLE)
        || !count_is(inst, call, n, MODEL_N_STATES, "nominals"))
        return FMU_ERROR;
#if MODEL_N_STATES > 0
    if (!nominals) return fmu_unsupported(inst, call, "NULL array");
    for (size_t i = 0; i < n; i++) nominals[i] = 1.0;
#else
    (void)nominals;
#endif
    return FMU_OK;
}

FmuStatus fmu_get_event_indicators(FmuInstance *inst, const char *call, size_t n) {
    if (!is_model_exchange(inst, call) || !fmu_allowed(inst, call, FMU_STATES_READABLE)
        || !count_is(inst, call, n, 0, "event indicators"))
        return FMU_ERROR;
    return FMU_OK;
}

FmuStatus fmu_change_mode(FmuInstance *inst, const char *call, unsigned from, unsigned to) {
    if (!is_model_exchange(inst, call) || !fmu_allowed(inst, call, from)) return FMU_ERROR;
    inst->core->state = to;
    return FMU_OK;
}

/* ---------------------------------------------------------------- FMU states */

uint32_t fmu_crc32(const uint8_t *bytes, size_t size) {
    /* reflected polynomial 0xEDB88320, four bits at a time (zlib.crc32 computes the same) */
    static const uint32_t NIBBLE[16] = {
        0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u, 0x4DB26158u, 0x5005713Cu,
        0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu, 0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < size; i++) {
        crc ^= bytes[i];
        crc = (crc >> 4) ^ NIBBLE[crc & 0x0Fu];
        crc = (crc >> 4) ^ NIBBLE[crc & 0x0Fu];
    }
    return crc ^ 0xFFFFFFFFu;
}

static void put(FmuWriter *w, const void *bytes, size_t size) {
    if (w->data && w->size + size <= w->capacity) memcpy(w->data + w->size, bytes, size);
    w->size += size;
}

void fmu_write_u32(FmuWriter *w, uint32_t value) {
    uint8_t b[4] = {(uint8_t)value, (uint8_t)(value >> 8), (uint8_t)(value >> 16), (uint8_t)(value >> 24)};
    put(w, b, 4);
}

void fmu_write_f64(FmuWriter *w, double value) {
    uint64_t bits;
    memcpy(&bits, &value, 8);
    uint8_t b[8];
    for (int i = 0; i < 8; i++) b[i] = (uint8_t)(bits >> (8 * i));
    put(w, b, 8);
}

void fmu_write_bytes(FmuWriter *w, const void *bytes, size_t size) { put(w, bytes, size); }

static const uint8_t *take(FmuReader *r, size_t size) {
    if (r->failed || size > r->size - r->pos) {
        r->failed = true;
        return NULL;
    }
    const uint8_t *p = r->data + r->pos;
    r->pos += size;
    return p;
}

uint32_t fmu_read_u32(FmuReader *r) {
    const uint8_t *b = take(r, 4);
    return b ? (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24 : 0;
}

double fmu_read_f64(FmuReader *r) {
    const uint8_t *b = take(r, 8);
    if (!b) return 0.0;
    uint64_t bits = 0;
    for (int i = 0; i < 8; i++) bits |= (uint64_t)b[i] << (8 * i);
    double value;
    memcpy(&value, &bits, 8);
    return value;
}

void fmu_read_bytes(FmuReader *r, void *bytes, size_t size) {
    const uint8_t *b = take(r, size);
    if (b) memcpy(bytes, b, size);
    else memset(bytes, 0, size);
}

#define STATE_MAGIC "USVCOSIM"
#define STATE_FORMAT_VERSION 1u
#define STATE_OBJECT_TAG 0x55535653u /* marks an FmuStateObject in memory */

typedef struct {
    uint32_t tag;
    size_t size;
    uint8_t bytes[];
} FmuStateObject;

/* Payload: u32 interface, u32 state machine state, f64 time, u32 number of variables, each
 * variable in value-reference order (Real f64, Integer u32, Boolean u32 0/1, String u32 length
 * + bytes), u32 length + the model's own part (fmu_model.save). */
static void write_payload(const FmuInstance *inst, FmuWriter *w) {
    fmu_write_u32(w, (uint32_t)inst->interface);
    fmu_write_u32(w, inst->core->state);
    fmu_write_f64(w, inst->time);
    fmu_write_u32(w, MODEL_N_VARIABLES);
    for (size_t i = 0; i < MODEL_N_VARIABLES; i++) {
        const FmuVariable *var = &fmu_variables[i];
        const void *p = (const char *)&inst->v + var->offset;
        switch (var->type) {
        case FMU_REAL: fmu_write_f64(w, *(const double *)p); break;
        case FMU_INTEGER: case FMU_ENUMERATION: fmu_write_u32(w, (uint32_t) * (const int32_t *)p); break;
        case FMU_BOOLEAN: fmu_write_u32(w, *(const bool *)p ? 1u : 0u); break;
        case FMU_STRING: {
            size_t length = strlen((const char *)p);
            fmu_write_u32(w, (uint32_t)length);
            fmu_write_bytes(w, p, length);
            break;
        }
        }
    }
    FmuWriter count = {NULL, 0, 0};
    if (fmu_model.save) fmu_model.save(inst, &count);
    fmu_write_u32(w, (uint32_t)count.size);
    if (fmu_model.save) fmu_model.save(inst, w);
}

static void write_string(FmuWriter *w, const char *s) {
    fmu_write_u32(w, (uint32_t)strlen(s));
    fmu_write_bytes(w, s, strlen(s));
}

static void write_envelope(const FmuInstance *inst, FmuWriter *w) {
    fmu_write_bytes(w, STATE_MAGIC, 8);
    fmu_write_u32(w, STATE_FORMAT_VERSION);
    write_string(w, MODEL_TOKEN);
    write_string(w, MODEL_IDENTIFIER_STRING);
    FmuWriter count = {NULL, 0, 0};
    write_payload(inst, &count);
    fmu_write_u32(w, (uint32_t)count.size);
    write_payload(inst, w);
    uint32_t crc = w->data && w->size <= w->capacity ? fmu_crc32(w->data, w->size) : 0;
    fmu_write_u32(w, crc);
}

static const unsigned RESTORABLE[] = {FMU_STATE_INSTANTIATED, FMU_STATE_INITIALIZATION, FMU_STATE_EVENT,
                                      FMU_STATE_CONTINUOUS, FMU_STATE_STEP, FMU_STATE_TERMINATED};

static bool restorable(FmuInterface interface, unsigned state) {
    if (state == FMU_STATE_STEP) return interface == FMU_CO_SIMULATION;
    if (state == FMU_STATE_EVENT || state == FMU_STATE_CONTINUOUS) return interface == FMU_MODEL_EXCHANGE;
    for (size_t i = 0; i < sizeof RESTORABLE / sizeof RESTORABLE[0]; i++)
        if (RESTORABLE[i] == state) return true;
    return false;
}

/* Reads the payload; with `apply`, into the instance (which the caller has backed up). */
static bool read_payload(FmuInstance *inst, const char *call, FmuReader *r, bool apply) {
    uint32_t interface = fmu_read_u32(r);
    uint32_t state = fmu_read_u32(r);
    double time = fmu_read_f64(r);
    uint32_t n = fmu_read_u32(r);
    if (r->failed) goto truncated;
    if (interface != (uint32_t)inst->interface) {
        fmu_log(inst, FMU_ERROR, "%s: the FMU state is of a %s instance, this one is %s", call,
                interface == FMU_MODEL_EXCHANGE ? "model-exchange" : "co-simulation",
                inst->interface == FMU_MODEL_EXCHANGE ? "model exchange" : "co-simulation");
        return false;
    }
    if (!restorable(inst->interface, state) || !isfinite(time) || n != MODEL_N_VARIABLES) {
        fmu_log(inst, FMU_ERROR, "%s: the FMU state is corrupt (state code %u, time %g, %u variables)", call,
                (unsigned)state, time, (unsigned)n);
        return false;
    }
    if (apply) {
        inst->time = time;
        inst->core->state = state;
    }
    for (size_t i = 0; i < MODEL_N_VARIABLES; i++) {
        const FmuVariable *var = &fmu_variables[i];
        void *p = field_of(inst, var);
        switch (var->type) {
        case FMU_REAL: {
            double value = fmu_read_f64(r);
            if (!r->failed && !isfinite(value)) {
                fmu_log(inst, FMU_ERROR, "%s: the FMU state holds %s = %g (not finite)", call, var->name, value);
                return false;
            }
            if (apply) *(double *)p = value;
            break;
        }
        case FMU_INTEGER: {
            uint32_t value = fmu_read_u32(r);
            if (apply) *(int32_t *)p = (int32_t)value;
            break;
        }
        case FMU_ENUMERATION: {
            int32_t value = (int32_t)fmu_read_u32(r);
            bool item = false;
            for (size_t k = 0; k < var->n_items; k++) item |= var->items[k] == value;
            if (!r->failed && !item) {
                fmu_log(inst, FMU_ERROR, "%s: the FMU state holds %s = %d, not an item of %s", call, var->name,
                        (int)value, var->items_text);
                return false;
            }
            if (apply) *(int32_t *)p = value;
            break;
        }
        case FMU_BOOLEAN: {
            uint32_t value = fmu_read_u32(r);
            if (!r->failed && value > 1) {
                fmu_log(inst, FMU_ERROR, "%s: the FMU state holds Boolean %s = %u", call, var->name, (unsigned)value);
                return false;
            }
            if (apply) *(bool *)p = value == 1;
            break;
        }
        case FMU_STRING: {
            uint32_t length = fmu_read_u32(r);
            if (!r->failed && length > var->max_length) {
                fmu_log(inst, FMU_ERROR, "%s: the FMU state holds a %s of %u bytes (at most %zu)", call, var->name,
                        (unsigned)length, var->max_length);
                return false;
            }
            const uint8_t *bytes = take(r, length);
            if (apply && bytes) {
                memset(p, 0, var->max_length + 1);
                memcpy(p, bytes, length);
            }
            break;
        }
        }
        if (r->failed) goto truncated;
    }
    uint32_t model_size = fmu_read_u32(r);
    const uint8_t *model_part = take(r, model_size);
    if (r->failed) goto truncated;
    if (r->pos != r->size) {
        fmu_log(inst, FMU_ERROR, "%s: the FMU state has %zu bytes after its end", call, r->size - r->pos);
        return false;
    }
    if (apply && fmu_model.load) {
        FmuReader model = {model_part, model_size, 0, false};
        if (fmu_model.load(inst, &model) != FMU_OK) return false;
        if (model.failed || model.pos != model.size) {
            fmu_log(inst, FMU_ERROR, "%s: the model's part of the FMU state has the wrong length", call);
            return false;
        }
    } else if (!fmu_model.load && model_size != 0) {
        fmu_log(inst, FMU_ERROR, "%s: the FMU state has a model part this model does not have", call);
        return false;
    }
    return true;
truncated:
    fmu_log(inst, FMU_ERROR, "%s: the FMU state is truncated", call);
    return false;
}

/* Checks the envelope; on success *payload is the reader over the payload. */
static bool read_envelope(FmuInstance *inst, const char *call, const uint8_t *bytes, size_t size,
                          FmuReader *payload) {
    FmuReader r = {bytes, size, 0, false};
    char magic[8];
    fmu_read_bytes(&r, magic, 8);
    if (r.failed || memcmp(magic, STATE_MAGIC, 8) != 0) {
        fmu_log(inst, FMU_ERROR, "%s: %zu bytes that are not a serialized FMU state of usv-cosim (no USVCOSIM "
                "header): pass bytes from SerializeFMUstate of this FMU", call, size);
        return false;
    }
    uint32_t version = fmu_read_u32(&r);
    if (!r.failed && version != STATE_FORMAT_VERSION) {
        fmu_log(inst, FMU_ERROR, "%s: serialized FMU state format version %u; this FMU reads version %u", call,
                (unsigned)version, STATE_FORMAT_VERSION);
        return false;
    }
    uint32_t token_length = fmu_read_u32(&r);
    const uint8_t *token = take(&r, token_length);
    uint32_t model_length = fmu_read_u32(&r);
    const uint8_t *model = take(&r, model_length);
    uint32_t payload_length = fmu_read_u32(&r);
    const uint8_t *data = take(&r, payload_length);
    uint32_t crc = fmu_read_u32(&r);
    if (r.failed) {
        fmu_log(inst, FMU_ERROR, "%s: the serialized FMU state (%zu bytes) is truncated", call, size);
        return false;
    }
    if (r.pos != size) {
        fmu_log(inst, FMU_ERROR, "%s: the serialized FMU state has %zu bytes after its end", call, size - r.pos);
        return false;
    }
    if (crc != fmu_crc32(bytes, size - 4)) {
        fmu_log(inst, FMU_ERROR, "%s: the serialized FMU state fails its CRC-32 check (damaged)", call);
        return false;
    }
    if (model_length != strlen(MODEL_IDENTIFIER_STRING) || memcmp(model, MODEL_IDENTIFIER_STRING, model_length) != 0) {
        fmu_log(inst, FMU_ERROR, "%s: the serialized FMU state is of model \"%.*s\", not " MODEL_IDENTIFIER_STRING,
                call, (int)(model_length < 64 ? model_length : 64), (const char *)model);
        return false;
    }
    if (token_length != strlen(MODEL_TOKEN) || memcmp(token, MODEL_TOKEN, token_length) != 0) {
        fmu_log(inst, FMU_ERROR, "%s: the serialized FMU state is of another build of " MODEL_IDENTIFIER_STRING
                " (GUID %.*s, this one %s)", call, (int)(token_length < 64 ? token_length : 64),
                (const char *)token, MODEL_TOKEN);
        return false;
    }
    *payload = (FmuReader){data, payload_length, 0, false};
    return true;
}

static bool valid_object(FmuInstance *inst, const char *call, const void *state) {
    if (state && ((const FmuStateObject *)state)->tag == STATE_OBJECT_TAG) return true;
    fmu_log(inst, FMU_ERROR, "%s: not an FMU state of this FMU (NULL or freed)", call);
    return false;
}

static FmuStateObject *new_object(FmuInstance *inst, size_t size) {
    FmuStateObject *object = fmu_calloc(inst, 1, sizeof *object + size);
    if (object) {
        object->tag = STATE_OBJECT_TAG;
        object->size = size;
    }
    return object;
}

FmuStatus fmu_get_fmu_state(FmuInstance *inst, const char *call, void **state) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY & ~FMU_STATE_ERROR)) return FMU_ERROR;
    if (!state) return fmu_unsupported(inst, call, "NULL FMU state pointer");
    FmuWriter count = {NULL, 0, 0};
    write_envelope(inst, &count);
    FmuStateObject *object = *state;
    if (object && !valid_object(inst, call, object)) return FMU_ERROR;
    if (!object || object->size != count.size) {
        FmuStateObject *fresh = new_object(inst, count.size);
        if (!fresh) return FMU_ERROR;
        if (object) {
            object->tag = 0;
            fmu_free(inst, object);
        }
        object = fresh;
    }
    FmuWriter w = {object->bytes, 0, object->size};
    write_envelope(inst, &w);
    *state = object;
    return FMU_OK;
}

FmuStatus fmu_set_fmu_state(FmuInstance *inst, const char *call, const void *state) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY) || !valid_object(inst, call, state)) return FMU_ERROR;
    const FmuStateObject *object = state;
    FmuReader payload;
    if (!read_envelope(inst, call, object->bytes, object->size, &payload)) return FMU_ERROR;
    FmuReader check = payload;
    if (!read_payload(inst, call, &check, false)) return FMU_ERROR;
    struct FmuCore *core = inst->core;
    unsigned saved_state = core->state;
    double saved_time = inst->time;
    core->backup = inst->v;
    bool ok = read_payload(inst, call, &payload, true);
    if (ok && (core->state & FMU_STATES_INITIALIZED) && fmu_model.check_parameters)
        ok = fmu_model.check_parameters(inst, FMU_CHECK_RUNNING) == FMU_OK;
    if (!ok) {
        inst->v = core->backup;
        inst->time = saved_time;
        core->state = saved_state;
        fmu_log(inst, FMU_ERROR, "%s: FMU state not restored; the instance is unchanged", call);
        return FMU_ERROR;
    }
    core->dirty = true;
    return FMU_OK;
}

FmuStatus fmu_free_fmu_state(FmuInstance *inst, const char *call, void **state) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY)) return FMU_ERROR;
    if (!state || !*state) return FMU_OK;
    if (!valid_object(inst, call, *state)) return FMU_ERROR;
    ((FmuStateObject *)*state)->tag = 0;
    fmu_free(inst, *state);
    *state = NULL;
    return FMU_OK;
}

FmuStatus fmu_serialized_size(FmuInstance *inst, const char *call, const void *state, size_t *size) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY) || !valid_object(inst, call, state)) return FMU_ERROR;
    if (!size) return fmu_unsupported(inst, call, "NULL size pointer");
    *size = ((const FmuStateObject *)state)->size;
    return FMU_OK;
}

FmuStatus fmu_serialize(FmuInstance *inst, const char *call, const void *state, uint8_t *out, size_t size) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY) || !valid_object(inst, call, state)) return FMU_ERROR;
    const FmuStateObject *object = state;
    if (!out || size < object->size) {
        fmu_log(inst, FMU_ERROR, "%s: a buffer of %zu bytes for a state of %zu bytes", call, size, object->size);
        return FMU_ERROR;
    }
    memcpy(out, object->bytes, object->size);
    return FMU_OK;
}

FmuStatus fmu_deserialize(FmuInstance *inst, const char *call, const uint8_t *bytes, size_t size, void **state) {
    if (!fmu_allowed(inst, call, FMU_STATES_ANY)) return FMU_ERROR;
    if (!state || (!bytes && size)) return fmu_unsupported(inst, call, "NULL state or byte pointer");
    FmuReader payload;
    if (!read_envelope(inst, call, bytes, size, &payload) || !read_payload(inst, call, &payload, false))
        return FMU_ERROR;
    if (*state && !valid_object(inst, call, *state)) return FMU_ERROR;
    FmuStateObject *object = new_object(inst, size);
    if (!object) return FMU_ERROR;
    memcpy(object->bytes, bytes, size);
    if (*state) fmu_free_fmu_state(inst, call, state);
    *state = object;
    return FMU_OK;
}
