/* Counter: the test model of the generic FMI layer (tests/test_native_framework.py). */
#include <string.h>

#include "model.h"

typedef struct {
    uint32_t steps; /* kept outside the variables, to exercise instantiate/free/save/load */
} CounterData;

static FmuStatus instantiate(FmuInstance *inst) {
    inst->model_data = fmu_calloc(inst, 1, sizeof(CounterData));
    return inst->model_data ? FMU_OK : FMU_ERROR;
}

static void release(FmuInstance *inst) { fmu_free(inst, inst->model_data); }

static FmuStatus reset(FmuInstance *inst) {
    ((CounterData *)inst->model_data)->steps = 0;
    return FMU_OK;
}

static FmuStatus check_parameters(FmuInstance *inst, FmuCheckPhase phase) {
    (void)phase;
    if (inst->v.increment < 0) {
        fmu_log(inst, FMU_ERROR, "parameter increment = %d must be >= 0", (int)inst->v.increment);
        return FMU_ERROR;
    }
    if (strlen(inst->v.label) == 0) {
        fmu_log(inst, FMU_ERROR, "parameter label must not be empty");
        return FMU_ERROR;
    }
    return FMU_OK;
}

static FmuStatus evaluate(FmuInstance *inst) {
    inst->v.steps = (int32_t)((const CounterData *)inst->model_data)->steps;
    return FMU_OK;
}

static FmuStatus do_step(FmuInstance *inst, double t, double h) {
    (void)t;
    if (inst->v.enabled) inst->v.count += inst->v.increment;
    inst->v.total += inst->v.u * h;
    ((CounterData *)inst->model_data)->steps++;
    return FMU_OK;
}

static void save(const FmuInstance *inst, FmuWriter *w) {
    fmu_write_u32(w, ((const CounterData *)inst->model_data)->steps);
}

static FmuStatus load(FmuInstance *inst, FmuReader *r) {
    uint32_t steps = fmu_read_u32(r);
    if (r->failed) return FMU_ERROR;
    ((CounterData *)inst->model_data)->steps = steps;
    return FMU_OK;
}

const FmuModel fmu_model = {
    .instantiate = instantiate,
    .free = release,
    .reset = reset,
    .check_parameters = check_parameters,
    .evaluate = evaluate,
    .do_step = do_step,
    .save = save,
    .load = load,
};
