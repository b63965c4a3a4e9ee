/* FMI 3.0 (co-simulation and model exchange) over the generic layer (fmu_core.h). */
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_core.h"

static void sink(FmuHostLogger logger, void *env, const char *instance_name, FmuStatus status,
                 const char *category, const char *message) {
    (void)instance_name; /* FMI 3.0 passes no instance name: the message starts with it */
    ((fmi3LogMessageCallback)logger)(env, (fmi3Status)status, category, message);
}

#define INST ((FmuInstance *)instance)
#define CHECK \
    if (!instance) return fmi3Error

static FmuValues values(FmuType type, const void *array) {
    FmuValues v = {type, false, (void *)array};
    return v;
}

/* Scalars only: one value per value reference. */
static bool scalar_counts(FmuInstance *inst, const char *call, size_t nvr, size_t nValues) {
    if (nvr == nValues) return true;
    fmu_log(inst, FMU_ERROR, "%s: %zu values for %zu value references (all variables are scalars)", call, nValues,
            nvr);
    return false;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    CHECK;
    return (fmi3Status)fmu_set_debug_logging(INST, loggingOn, nCategories, categories);
}

static fmi3Instance instantiate(fmi3String instanceName, FmuInterface interface, fmi3String token, bool loggingOn,
                                fmi3String resourcePath, fmi3InstanceEnvironment env,
                                fmi3LogMessageCallback logMessage) {
    FmuSetup setup = {
        .name = instanceName,
        .interface = interface,
        .token = token,
        .logging_on = loggingOn,
        .sink = sink,
        .logger = (FmuHostLogger)logMessage,
        .env = env,
        .calloc_fn = NULL,
        .free_fn = NULL,
        .time_variable = true,
        .resources = resourcePath,
    };
    return fmu_instantiate(&setup);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)visible;
    return instantiate(instanceName, FMU_MODEL_EXCHANGE, instantiationToken, loggingOn, resourcePath,
                       instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables,
        (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    if (eventModeUsed) { /* hasEventMode="false" */
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: eventModeUsed = true, but the FMU has no event mode "
                       "(hasEventMode=\"false\"): instantiate with eventModeUsed = false");
        return NULL;
    }
    return instantiate(instanceName, FMU_CO_SIMULATION, instantiationToken, loggingOn, resourcePath,
                       instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn,
        (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: " MODEL_IDENTIFIER_STRING
                   " offers co-simulation and model exchange, not scheduled execution");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { fmu_free_instance(INST); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    CHECK;
    FmuStatus status = fmu_set_start_time(INST, "fmi3EnterInitializationMode", startTime);
    return (fmi3Status)(status == FMU_OK ? fmu_enter_initialization(INST, "fmi3EnterInitializationMode") : status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_exit_initialization(INST, "fmi3ExitInitializationMode");
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_change_mode(INST, "fmi3EnterEventMode", FMU_STATE_EVENT | FMU_STATE_CONTINUOUS,
                                       FMU_STATE_EVENT);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_terminate(INST, "fmi3Terminate");
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_reset(INST, "fmi3Reset");
}

/* ---------------------------------------------------------------- variables */

#define GET_SET(Name, ctype, kind)                                                                                   \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],                     \
                             size_t nValueReferences, ctype values_[], size_t nValues) {                            \
        CHECK;                                                                                                     \
        if (!scalar_counts(INST, "fmi3Get" #Name, nValueReferences, nValues)) return fmi3Error;                     \
        return (fmi3Status)fmu_get(INST, "fmi3Get" #Name, valueReferences, nValueReferences, values(kind, values_)); \
    }                                                                                                              \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],                     \
                             size_t nValueReferences, const ctype values_[], size_t nValues) {                      \
        CHECK;                                                                                                     \
        if (!scalar_counts(INST, "fmi3Set" #Name, nValueReferences, nValues)) return fmi3Error;                     \
        return (fmi3Status)fmu_set(INST, "fmi3Set" #Name, valueReferences, nValueReferences, values(kind, values_)); \
    }

GET_SET(Float64, fmi3Float64, FMU_REAL)
GET_SET(Int32, fmi3Int32, FMU_INTEGER)
GET_SET(Boolean, fmi3Boolean, FMU_BOOLEAN)
GET_SET(String, fmi3String, FMU_STRING)
GET_SET(Int64, fmi3Int64, FMU_ENUMERATION) /* FMI 3.0 sec. 2.4.7.4: Enumerations are read and set as Int64 */

/* Types the model has no variables of: only an empty call succeeds. */
#define NO_VARIABLES(Name, ctype)                                                                                  \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],                     \
                             size_t nValueReferences, ctype values_[], size_t nValues) {                            \
        (void)values_, (void)nValues;                                                                              \
        CHECK;                                                                                                     \
        return (fmi3Status)fmu_no_variables_of_type(INST, "fmi3Get" #Name, valueReferences, nValueReferences, #Name); \
    }                                                                                                              \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],                     \
                             size_t nValueReferences, const ctype values_[], size_t nValues) {                      \
        (void)values_, (void)nValues;                                                                              \
        CHECK;                                                                                                     \
        return (fmi3Status)fmu_no_variables_of_type(INST, "fmi3Set" #Name, valueReferences, nValueReferences, #Name); \
    }

NO_VARIABLES(Float32, fmi3Float32)
NO_VARIABLES(Int8, fmi3Int8)
NO_VARIABLES(UInt8, fmi3UInt8)
NO_VARIABLES(Int16, fmi3Int16)
NO_VARIABLES(UInt16, fmi3UInt16)
NO_VARIABLES(UInt32, fmi3UInt32)
NO_VARIABLES(UInt64, fmi3UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values_[], size_t nValues) {
    (void)valueSizes, (void)values_, (void)nValues;
    CHECK;
    return (fmi3Status)fmu_no_variables_of_type(INST, "fmi3GetBinary", valueReferences, nValueReferences, "Binary");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values_[], size_t nValues) {
    (void)valueSizes, (void)values_, (void)nValues;
    CHECK;
    return (fmi3Status)fmu_no_variables_of_type(INST, "fmi3SetBinary", valueReferences, nValueReferences, "Binary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values_[]) {
    (void)values_;
    CHECK;
    return (fmi3Status)fmu_no_variables_of_type(INST, "fmi3GetClock", valueReferences, nValueReferences, "Clock");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values_[]) {
    (void)values_;
    CHECK;
    return (fmi3Status)fmu_no_variables_of_type(INST, "fmi3SetClock", valueReferences, nValueReferences, "Clock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3GetNumberOfVariableDependencies",
                                       "the model description lists no dependencies (every output may depend on "
                                       "every input)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents,
        (void)dependencyKinds, (void)nDependencies;
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3GetVariableDependencies",
                                       "the model description lists no dependencies");
}

/* ---------------------------------------------------------------- FMU states */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK;
    return (fmi3Status)fmu_get_fmu_state(INST, "fmi3GetFMUState", FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CHECK;
    return (fmi3Status)fmu_set_fmu_state(INST, "fmi3SetFMUState", FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK;
    return (fmi3Status)fmu_free_fmu_state(INST, "fmi3FreeFMUState", FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    CHECK;
    return (fmi3Status)fmu_serialized_size(INST, "fmi3SerializedFMUStateSize", FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    CHECK;
    return (fmi3Status)fmu_serialize(INST, "fmi3SerializeFMUState", FMUState, serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    CHECK;
    return (fmi3Status)fmu_deserialize(INST, "fmi3DeserializeFMUState", serializedState, size, FMUState);
}

/* ---------------------------------------------------------------- not offered */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity,
        (void)nSensitivity;
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3GetDirectionalDerivative", "providesDirectionalDerivatives is false");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity,
        (void)nSensitivity;
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3GetAdjointDerivative", "providesAdjointDerivatives is false");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3EnterConfigurationMode", "the model has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3ExitConfigurationMode", "the model has no structural parameters");
}

#define NO_CLOCKS(call) (void)valueReferences, (void)nValueReferences;                                \
    CHECK;                                                                                              \
    return (fmi3Status)fmu_unsupported(INST, call, "the model has no clocks")

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)intervals, (void)qualifiers;
    NO_CLOCKS("fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)counters, (void)resolutions, (void)qualifiers;
    NO_CLOCKS("fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)shifts;
    NO_CLOCKS("fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)counters, (void)resolutions;
    NO_CLOCKS("fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)intervals;
    NO_CLOCKS("fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)counters, (void)resolutions;
    NO_CLOCKS("fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)shifts;
    NO_CLOCKS("fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)counters, (void)resolutions;
    NO_CLOCKS("fmi3SetShiftFraction");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3ActivateModelPartition", "no scheduled execution");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values_[],
                                    size_t nValues) {
    (void)valueReferences, (void)nValueReferences, (void)orders, (void)values_, (void)nValues;
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

/* ---------------------------------------------------------------- events (there are none) */

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3EvaluateDiscreteStates", "the model has no clocks");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    CHECK;
    FmuStatus status = fmu_change_mode(INST, "fmi3UpdateDiscreteStates", FMU_STATE_EVENT, FMU_STATE_EVENT);
    if (status != FMU_OK) return (fmi3Status)status;
    fmi3Boolean *flags[] = {discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged,
                            valuesOfContinuousStatesChanged, nextEventTimeDefined};
    for (size_t i = 0; i < sizeof flags / sizeof flags[0]; i++)
        if (flags[i]) *flags[i] = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---------------------------------------------------------------- model exchange */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_change_mode(INST, "fmi3EnterContinuousTimeMode", FMU_STATE_EVENT, FMU_STATE_CONTINUOUS);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK;
    FmuStatus status = fmu_change_mode(INST, "fmi3CompletedIntegratorStep", FMU_STATE_CONTINUOUS,
                                       FMU_STATE_CONTINUOUS);
    if (status == FMU_OK) {
        if (enterEventMode) *enterEventMode = fmi3False;
        if (terminateSimulation) *terminateSimulation = fmi3False;
    }
    return (fmi3Status)status;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    CHECK;
    return (fmi3Status)fmu_set_time(INST, "fmi3SetTime", time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    CHECK;
    return (fmi3Status)fmu_set_continuous_states(INST, "fmi3SetContinuousStates", continuousStates,
                                                 nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    CHECK;
    return (fmi3Status)fmu_get_derivatives(INST, "fmi3GetContinuousStateDerivatives", derivatives,
                                           nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators;
    CHECK;
    return (fmi3Status)fmu_get_event_indicators(INST, "fmi3GetEventIndicators", nEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    CHECK;
    return (fmi3Status)fmu_get_continuous_states(INST, "fmi3GetContinuousStates", continuousStates,
                                                 nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    CHECK;
    return (fmi3Status)fmu_get_nominals(INST, "fmi3GetNominalsOfContinuousStates", nominals, nContinuousStates);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    CHECK;
    if (!nEventIndicators) return (fmi3Status)fmu_unsupported(INST, "fmi3GetNumberOfEventIndicators", "NULL pointer");
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    CHECK;
    if (!nContinuousStates)
        return (fmi3Status)fmu_unsupported(INST, "fmi3GetNumberOfContinuousStates", "NULL pointer");
    *nContinuousStates = MODEL_N_STATES;
    return fmi3OK;
}

/* ---------------------------------------------------------------- co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    CHECK;
    return (fmi3Status)fmu_unsupported(INST, "fmi3EnterStepMode", "hasEventMode is false: the instance is in step "
                                       "mode after fmi3ExitInitializationMode");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK;
    if (INST->interface != FMU_CO_SIMULATION)
        return (fmi3Status)fmu_unsupported(INST, "fmi3DoStep", "this is a model-exchange instance");
    FmuStatus status = fmu_do_step(INST, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = INST->time;
    return (fmi3Status)status;
}
