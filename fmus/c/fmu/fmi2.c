/* FMI 2.0 (co-simulation and model exchange) over the generic layer (fmu_core.h). */
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_core.h"

static void sink(FmuHostLogger logger, void *env, const char *instance_name, FmuStatus status,
                 const char *category, const char *message) {
    /* FMI 2.0 sec. 2.1.5: the message is a printf format; pass it with every '%' doubled */
    char escaped[2600];
    size_t j = 0;
    for (size_t i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    ((fmi2CallbackLogger)logger)(env, instance_name, (fmi2Status)status, category, escaped);
}

#define INST ((FmuInstance *)c)
#define CHECK(c) \
    if (!(c)) return fmi2Error

static FmuValues values(FmuType type, const void *array) {
    FmuValues v = {type, true, (void *)array};
    return v;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK(c);
    return (fmi2Status)fmu_set_debug_logging(INST, loggingOn != fmi2False, nCategories, categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)visible;
    FmuSetup setup = {
        .name = instanceName,
        .interface = fmuType == fmi2ModelExchange ? FMU_MODEL_EXCHANGE : FMU_CO_SIMULATION,
        .token = fmuGUID,
        .logging_on = loggingOn != fmi2False,
        .sink = sink,
        .logger = functions ? (FmuHostLogger)functions->logger : NULL,
        .env = functions ? functions->componentEnvironment : NULL,
        .calloc_fn = functions ? functions->allocateMemory : NULL,
        .free_fn = functions ? functions->freeMemory : NULL,
        .time_variable = false,
        .resource_uri = fmuResourceLocation,
    };
    if (!functions || !functions->allocateMemory != !functions->freeMemory) {
        if (setup.logger)
            sink(setup.logger, setup.env, instanceName ? instanceName : "", FMU_ERROR, "logStatusError",
                 "fmi2Instantiate: give both allocateMemory and freeMemory (or neither)");
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        if (setup.logger)
            sink(setup.logger, setup.env, instanceName ? instanceName : "", FMU_ERROR, "logStatusError",
                 "fmi2Instantiate: fmuType is neither fmi2ModelExchange nor fmi2CoSimulation");
        return NULL;
    }
    return fmu_instantiate(&setup);
}

void fmi2FreeInstance(fmi2Component c) { fmu_free_instance(INST); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    CHECK(c);
    return (fmi2Status)fmu_set_start_time(INST, "fmi2SetupExperiment", startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_enter_initialization(INST, "fmi2EnterInitializationMode");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_exit_initialization(INST, "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_terminate(INST, "fmi2Terminate");
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_reset(INST, "fmi2Reset");
}

/* fmi2Integer is int and fmi2Boolean int: the generic layer reads them as int32_t and int */
typedef char fmi2_integer_is_int32[sizeof(fmi2Integer) == sizeof(int32_t) ? 1 : -1];

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)fmu_get(INST, "fmi2GetReal", vr, nvr, values(FMU_REAL, value));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    CHECK(c);
    return (fmi2Status)fmu_get(INST, "fmi2GetInteger", vr, nvr, values(FMU_INTEGER, value));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    CHECK(c);
    return (fmi2Status)fmu_get(INST, "fmi2GetBoolean", vr, nvr, values(FMU_BOOLEAN, value));
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    CHECK(c);
    return (fmi2Status)fmu_get(INST, "fmi2GetString", vr, nvr, values(FMU_STRING, value));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)fmu_set(INST, "fmi2SetReal", vr, nvr, values(FMU_REAL, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    CHECK(c);
    return (fmi2Status)fmu_set(INST, "fmi2SetInteger", vr, nvr, values(FMU_INTEGER, value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    CHECK(c);
    return (fmi2Status)fmu_set(INST, "fmi2SetBoolean", vr, nvr, values(FMU_BOOLEAN, value));
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    CHECK(c);
    return (fmi2Status)fmu_set(INST, "fmi2SetString", vr, nvr, values(FMU_STRING, value));
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)fmu_get_fmu_state(INST, "fmi2GetFMUstate", FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK(c);
    return (fmi2Status)fmu_set_fmu_state(INST, "fmi2SetFMUstate", FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)fmu_free_fmu_state(INST, "fmi2FreeFMUstate", FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK(c);
    return (fmi2Status)fmu_serialized_size(INST, "fmi2SerializedFMUstateSize", FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    CHECK(c);
    return (fmi2Status)fmu_serialize(INST, "fmi2SerializeFMUstate", FMUstate, (uint8_t *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CHECK(c);
    return (fmi2Status)fmu_deserialize(INST, "fmi2DeSerializeFMUstate", (const uint8_t *)serializedState, size,
                                       FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative is false");
}

/* ---------------------------------------------------------------- model exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_change_mode(INST, "fmi2EnterEventMode", FMU_STATE_EVENT | FMU_STATE_CONTINUOUS,
                                       FMU_STATE_EVENT);
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    CHECK(c);
    FmuStatus status = fmu_change_mode(INST, "fmi2NewDiscreteStates", FMU_STATE_EVENT, FMU_STATE_EVENT);
    if (status == FMU_OK && eventInfo) { /* no events: nothing changes at an event */
        eventInfo->newDiscreteStatesNeeded = fmi2False;
        eventInfo->terminateSimulation = fmi2False;
        eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
        eventInfo->valuesOfContinuousStatesChanged = fmi2False;
        eventInfo->nextEventTimeDefined = fmi2False;
        eventInfo->nextEventTime = 0.0;
    }
    return (fmi2Status)status;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_change_mode(INST, "fmi2EnterContinuousTimeMode", FMU_STATE_EVENT, FMU_STATE_CONTINUOUS);
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(c);
    FmuStatus status = fmu_change_mode(INST, "fmi2CompletedIntegratorStep", FMU_STATE_CONTINUOUS,
                                       FMU_STATE_CONTINUOUS);
    if (status == FMU_OK) {
        if (enterEventMode) *enterEventMode = fmi2False;
        if (terminateSimulation) *terminateSimulation = fmi2False;
    }
    return (fmi2Status)status;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    CHECK(c);
    return (fmi2Status)fmu_set_time(INST, "fmi2SetTime", time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    CHECK(c);
    return (fmi2Status)fmu_set_continuous_states(INST, "fmi2SetContinuousStates", x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    CHECK(c);
    return (fmi2Status)fmu_get_derivatives(INST, "fmi2GetDerivatives", derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    CHECK(c);
    return (fmi2Status)fmu_get_event_indicators(INST, "fmi2GetEventIndicators", ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    CHECK(c);
    return (fmi2Status)fmu_get_continuous_states(INST, "fmi2GetContinuousStates", x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    CHECK(c);
    return (fmi2Status)fmu_get_nominals(INST, "fmi2GetNominalsOfContinuousStates", x_nominal, nx);
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint) {
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    CHECK(c);
    if (INST->interface != FMU_CO_SIMULATION)
        return (fmi2Status)fmu_unsupported(INST, "fmi2DoStep", "this is a model-exchange instance");
    return (fmi2Status)fmu_do_step(INST, "fmi2DoStep", currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2CancelStep", "doStep never returns fmi2Pending");
}

/* fmi2Get*Status: the steps are synchronous; only the last successful time and "terminated"
 * have an answer. */
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2GetStatus", "doStep never returns fmi2Pending");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK(c);
    if (s != fmi2LastSuccessfulTime || !value)
        return (fmi2Status)fmu_unsupported(INST, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime is answered");
    if (!fmu_allowed(INST, "fmi2GetRealStatus", FMU_STATES_READABLE)) return fmi2Error;
    *value = INST->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2GetIntegerStatus", "there is no integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK(c);
    if (s != fmi2Terminated || !value)
        return (fmi2Status)fmu_unsupported(INST, "fmi2GetBooleanStatus", "only fmi2Terminated is answered");
    if (!fmu_allowed(INST, "fmi2GetBooleanStatus", FMU_STATES_READABLE)) return fmi2Error;
    *value = fmi2False; /* the model never asks to end the simulation */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST, "fmi2GetStringStatus", "doStep never returns fmi2Pending");
}
