/* FMI 3.0 co-simulation front end of the project's C models.
 *
 * The FMI 3 twin of fmi2_cosim.c, and like it a translation only: build_fmu.py compiles one or
 * the other with the core (fmu_core.c: state machine, value references, doStep on the model's
 * grid, FMU state, argument checks, logging), the same model.c, model.h and generated
 * variables.c. The core's fmi2Status values OK..Fatal are those of fmi3Status: a cast.
 *
 * What FMI 3 adds, and how this file answers it:
 *   - the independent variable `time` is declared in the model description (FMI 3 requires
 *     exactly one); it takes the value reference right after the generated table
 *     (fmu_variable_count), so the table's references are those of the FMI 2 build; the core
 *     reads it (FmuFrontEnd.time_variable);
 *   - no event mode, no early return, no intermediate update, no clocks, no configuration mode,
 *     no Model Exchange or Scheduled Execution: each such call is refused with a message
 *     (hasEventMode, canReturnEarlyAfterIntermediateUpdate, providesIntermediateUpdate are false
 *     in the model description);
 *   - getters and setters take nValues, which must equal the number of references (every
 *     variable is a scalar);
 *   - the types this FMU has no variable of (Float32, Int8 ... UInt64, Binary, Clock).
 */
#include <stdbool.h>
#include <stddef.h>

#include "fmi3Functions.h"
#include "fmu_core.h"

/* The core reads and writes Int32 values as int. */
typedef char int32_is_int[sizeof(fmi3Int32) == sizeof(int) ? 1 : -1];

static void log_fmi3(const FmuHost *host, const char *instance_name, fmi2Status status,
                     const char *category, const char *message) {
    /* FMI 3 passes the message as plain text (no format, no variadic arguments), and no name. */
    (void)instance_name;
    ((fmi3LogMessageCallback)host->logger)(host->environment, (fmi3Status)status, category,
                                           message);
}

static int get_boolean(const void *values, size_t i) {
    return ((const fmi3Boolean *)values)[i] ? 1 : 0;
}

static void put_boolean(void *values, size_t i, int flag) {
    ((fmi3Boolean *)values)[i] = flag != 0;
}

static const FmuFrontEnd FMI3 = {
    .log = log_fmi3, .get_boolean = get_boolean, .put_boolean = put_boolean, .time_variable = 1,
    .token_name = "instantiation token", .state_name = "FMUState",
    /* Not the FMI 2 build's magic: a state serialised by one build is refused by the other. */
    .snapshot_magic = 0x46454b4633534e50ULL, /* "FEKF3SNP" */
};

/* A call this FMU does not support (its capability flag is false): refused with a message. */
static fmi3Status unsupported(fmi3Instance instance, const char *function, const char *why) {
    return (fmi3Status)fmu_unsupported(instance, function, why);
}

/* ---------------------------------------------------------------- inquiry and lifecycle */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    return (fmi3Status)fmu_set_debug_logging(instance, __func__, loggingOn, nCategories,
                                             categories);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    const FmuHost host = {instanceEnvironment, (FmuHostFunction)logMessage};
    fmu_log_host(&FMI3, host, instanceName, fmi2Error,
                 "fmi3InstantiateModelExchange: this FMU supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath, (void)visible, (void)requiredIntermediateVariables,
        (void)intermediateUpdate;
    /* earlyReturnAllowed is accepted: the FMU is allowed to return early and never does. */
    (void)earlyReturnAllowed;
    const FmuHost host = {instanceEnvironment, (FmuHostFunction)logMessage};
    if (eventModeUsed) {
        fmu_log_host(&FMI3, host, instanceName, fmi2Error,
                     "fmi3InstantiateCoSimulation: eventModeUsed, but this FMU has no event mode "
                     "(hasEventMode=\"false\")");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        fmu_log_host(&FMI3, host, instanceName, fmi2Error,
                     "fmi3InstantiateCoSimulation: intermediate variables requested, but this "
                     "FMU provides no intermediate update");
        return NULL;
    }
    return fmu_instantiate(&FMI3, __func__, instanceName, instantiationToken, loggingOn, host);
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn,
        (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    const FmuHost host = {instanceEnvironment, (FmuHostFunction)logMessage};
    fmu_log_host(&FMI3, host, instanceName, fmi2Error,
                 "fmi3InstantiateScheduledExecution: this FMU supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { fmu_free_instance(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    /* fmi2SetupExperiment and fmi2EnterInitializationMode in one call. */
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (fmu_setup_experiment(instance, __func__, startTime) != fmi2OK) return fmi3Error;
    return (fmi3Status)fmu_enter_initialization_mode(instance, __func__);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    return (fmi3Status)fmu_exit_initialization_mode(instance, __func__);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterEventMode", "this FMU has no event mode");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    return (fmi3Status)fmu_terminate(instance, __func__);
}

fmi3Status fmi3Reset(fmi3Instance instance) { return (fmi3Status)fmu_reset(instance, __func__); }

/* ---------------------------------------------------------------- getters and setters */

#define ACCESSORS(Type, type)                                                                  \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             fmi3##Type values[], size_t nValues) {                            \
        return (fmi3Status)fmu_get(instance, __func__, type, vr, nvr, values, nValues);       \
    }                                                                                          \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             const fmi3##Type values[], size_t nValues) {                      \
        return (fmi3Status)fmu_set(instance, __func__, type, vr, nvr, values, nValues);       \
    }
ACCESSORS(Float64, FMU_REAL)
ACCESSORS(Int32, FMU_INTEGER)
ACCESSORS(Boolean, FMU_BOOLEAN)
ACCESSORS(String, FMU_STRING)

/* The types this FMU has no variable of: a call is legal only with no value reference. */
static fmi3Status no_variable_of_type(fmi3Instance instance, const char *function, int states,
                                      size_t nvr, const fmi3ValueReference vr[]) {
    FmuInstance *inst = instance;
    if (!fmu_allowed(inst, function, states)) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    if (!vr) {
        fmu_log(inst, fmi2Error, "%s: NULL value-reference array for %zu variables", function,
                nvr);
        return fmi3Error;
    }
    fmu_log(inst, fmi2Error, "%s: unknown value reference %u for this type", function, vr[0]);
    return fmi3Error;
}

#define NO_GETTER(Type)                                                                      \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             fmi3##Type values[], size_t nValues) {                          \
        (void)values, (void)nValues;                                                         \
        return no_variable_of_type(instance, "fmi3Get" #Type, FMU_CAN_GET, nvr, vr);         \
    }
#define NO_SETTER(Type)                                                                      \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             const fmi3##Type values[], size_t nValues) {                    \
        (void)values, (void)nValues;                                                         \
        return no_variable_of_type(instance, "fmi3Set" #Type, FMU_CAN_SET, nvr, vr);         \
    }
NO_GETTER(Float32) NO_GETTER(Int8) NO_GETTER(UInt8) NO_GETTER(Int16) NO_GETTER(UInt16)
NO_GETTER(UInt32) NO_GETTER(Int64) NO_GETTER(UInt64)
NO_SETTER(Float32) NO_SETTER(Int8) NO_SETTER(UInt8) NO_SETTER(Int16) NO_SETTER(UInt16)
NO_SETTER(UInt32) NO_SETTER(Int64) NO_SETTER(UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variable_of_type(instance, "fmi3GetBinary", FMU_CAN_GET, nvr, vr);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variable_of_type(instance, "fmi3SetBinary", FMU_CAN_SET, nvr, vr);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    (void)values;
    return no_variable_of_type(instance, "fmi3GetClock", FMU_CAN_GET, nvr, vr);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    (void)values;
    return no_variable_of_type(instance, "fmi3SetClock", FMU_CAN_SET, nvr, vr);
}

/* ---------------------------------------------------------------- dependencies */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies",
                       "the model description lists the dependencies "
                       "(providesPerElementDependencies=\"false\")");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents,
        (void)elementIndicesOfIndependents, (void)dependencyKinds, (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies",
                       "the model description lists the dependencies "
                       "(providesPerElementDependencies=\"false\")");
}

/* ---------------------------------------------------------------- FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    return (fmi3Status)fmu_get_state(instance, __func__, FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    return (fmi3Status)fmu_set_state(instance, __func__, FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    return (fmi3Status)fmu_free_state(instance, __func__, FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size) {
    (void)FMUState;
    return (fmi3Status)fmu_serialized_state_size(instance, __func__, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    return (fmi3Status)fmu_serialize_state(instance, __func__, FMUState, serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    return (fmi3Status)fmu_deserialize_state(instance, __func__, serializedState, size, FMUState);
}

/* ---------------------------------------------------------------- derivatives */

#define DERIVATIVE_CALL(name, why)                                                            \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference unknowns[],               \
                    size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,      \
                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],        \
                    size_t nSensitivity) {                                                    \
        (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, \
            (void)sensitivity, (void)nSensitivity;                                            \
        return unsupported(instance, #name, why);                                            \
    }
DERIVATIVE_CALL(fmi3GetDirectionalDerivative, "providesDirectionalDerivatives=\"false\"")
DERIVATIVE_CALL(fmi3GetAdjointDerivative, "providesAdjointDerivatives=\"false\"")

/* ---------------------------------------------------------------- configuration, clocks, events */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterConfigurationMode", "this FMU has no structural "
                       "parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3ExitConfigurationMode", "this FMU has no structural "
                       "parameters");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)intervals, (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions, (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, const fmi3Float64 intervals[]) {
    (void)vr, (void)nvr, (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return unsupported(instance, "fmi3EvaluateDiscreteStates", "this FMU has no event mode");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate, (void)terminateSimulation,
        (void)nominalsOfContinuousStatesChanged, (void)valuesOfContinuousStatesChanged,
        (void)nextEventTimeDefined, (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates", "this FMU has no event mode");
}

/* ---------------------------------------------------------------- Model Exchange (none) */

#define ME_ONLY "this FMU supports co-simulation only"

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterContinuousTimeMode", ME_ONLY);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep", ME_ONLY);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return unsupported(instance, "fmi3SetTime", ME_ONLY);
}

/* The calls on an array of continuous states, their derivatives, nominals or event indicators,
 * and on their numbers. */
#define ME_ARRAY_CALL(name, qualifier)                                                        \
    fmi3Status name(fmi3Instance instance, qualifier fmi3Float64 values[], size_t n) {       \
        (void)values, (void)n;                                                               \
        return unsupported(instance, #name, ME_ONLY);                                        \
    }
#define ME_COUNT_CALL(name)                                                                   \
    fmi3Status name(fmi3Instance instance, size_t *n) {                                      \
        (void)n;                                                                             \
        return unsupported(instance, #name, ME_ONLY);                                        \
    }
ME_ARRAY_CALL(fmi3SetContinuousStates, const)
ME_ARRAY_CALL(fmi3GetContinuousStateDerivatives, )
ME_ARRAY_CALL(fmi3GetEventIndicators, )
ME_ARRAY_CALL(fmi3GetContinuousStates, )
ME_ARRAY_CALL(fmi3GetNominalsOfContinuousStates, )
ME_COUNT_CALL(fmi3GetNumberOfEventIndicators)
ME_COUNT_CALL(fmi3GetNumberOfContinuousStates)

/* ---------------------------------------------------------------- co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterStepMode",
                       "without event mode the FMU is in Step Mode after initialization");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[],
                                    size_t nvr, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)vr, (void)nvr, (void)orders, (void)values, (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder=\"0\"");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    FmuInstance *inst = instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!fmu_allowed(inst, "fmi3DoStep", FMU_STATE_STEP_COMPLETE)) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        fmu_log(inst, fmi2Error, "fmi3DoStep: NULL out-pointer (eventHandlingNeeded, "
                "terminateSimulation, earlyReturn or lastSuccessfulTime)");
        return fmi3Error;
    }
    /* No event, no early return: the step either completes or fails (and the FMU stays at the
     * time it had). */
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    const double t = fmu_time(inst);
    const fmi2Status status =
        fmu_do_step(inst, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    *lastSuccessfulTime = status == fmi2OK ? fmu_time(inst) : t;
    return (fmi3Status)status;
}

/* ---------------------------------------------------------------- Scheduled Execution (none) */

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition",
                       "this FMU supports co-simulation only");
}
