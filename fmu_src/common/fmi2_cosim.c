/* FMI 2.0 co-simulation front end of the project's C models.
 *
 * A translation only: each fmi2 call goes to the core (fmu_core.c, written once for both FMI
 * versions: state machine, value references, doStep on the model's grid, FMU state, argument
 * checks, logging). What is FMI 2's own stays here: the fmi2CallbackFunctions logger (with '%'
 * escaped), fmi2Boolean, the fmuType argument, the asynchronous-step status calls. The core's
 * status is fmi2Status already.
 */
#include <stddef.h>

#include "fmi2Functions.h"
#include "fmu_core.h"

/* The message is passed as the format itself (with '%' escaped), because hosts that cannot read
 * variadic arguments, such as Python's ctypes, print the format string. */
static void log_fmi2(const FmuHost *host, const char *instance_name, fmi2Status status,
                     const char *category, const char *message) {
    char escaped[2048];
    size_t j = 0;
    for (size_t i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    ((fmi2CallbackLogger)host->logger)(host->environment, instance_name, status, category,
                                       escaped);
}

static int get_boolean(const void *values, size_t i) {
    return ((const fmi2Boolean *)values)[i] != fmi2False;
}

static void put_boolean(void *values, size_t i, int flag) {
    ((fmi2Boolean *)values)[i] = flag ? fmi2True : fmi2False;
}

static const FmuFrontEnd FMI2 = {
    .log = log_fmi2, .get_boolean = get_boolean, .put_boolean = put_boolean,
    .snapshot_magic = 0x46454b46534e4150ULL /* "FEKFSNAP" */, .time_variable = 0,
    .token_name = "GUID", .state_name = "FMUstate",
};

/* ---------------------------------------------------------------- inquiry and lifecycle */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    return fmu_set_debug_logging(c, __func__, loggingOn, nCategories, categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation, (void)visible;
    if (!functions) return NULL;
    const FmuHost host = {functions->componentEnvironment, (FmuHostFunction)functions->logger};
    if (fmuType != fmi2CoSimulation) {
        fmu_log_host(&FMI2, host, instanceName, fmi2Error,
                     "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    return fmu_instantiate(&FMI2, __func__, instanceName, fmuGUID, loggingOn, host);
}

void fmi2FreeInstance(fmi2Component c) { fmu_free_instance(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    return fmu_setup_experiment(c, __func__, startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return fmu_enter_initialization_mode(c, __func__);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return fmu_exit_initialization_mode(c, __func__);
}

fmi2Status fmi2Terminate(fmi2Component c) { return fmu_terminate(c, __func__); }

fmi2Status fmi2Reset(fmi2Component c) { return fmu_reset(c, __func__); }

/* ---------------------------------------------------------------- getters and setters */

#define ACCESSORS(Type, type)                                                                  \
    fmi2Status fmi2Get##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                             fmi2##Type value[]) {                                             \
        return fmu_get(c, __func__, type, vr, nvr, value, nvr);                                \
    }                                                                                          \
    fmi2Status fmi2Set##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                             const fmi2##Type value[]) {                                       \
        return fmu_set(c, __func__, type, vr, nvr, value, nvr);                                \
    }
ACCESSORS(Real, FMU_REAL)
ACCESSORS(Integer, FMU_INTEGER)
ACCESSORS(Boolean, FMU_BOOLEAN)
ACCESSORS(String, FMU_STRING)

/* ---------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return fmu_get_state(c, __func__, FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    return fmu_set_state(c, __func__, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return fmu_free_state(c, __func__, FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    return fmu_serialized_state_size(c, __func__, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    return fmu_serialize_state(c, __func__, FMUstate, serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    return fmu_deserialize_state(c, __func__, serializedState, size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown,
        (void)dvUnknown;
    return fmu_unsupported(c, __func__, NULL);
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return fmu_unsupported(c, __func__, NULL);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return fmu_unsupported(c, __func__, NULL);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return fmu_do_step(c, __func__, currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    fmu_log(c, fmi2Error, "fmi2CancelStep: doStep never runs asynchronously");
    return fmi2Error;
}

static fmi2Status no_status(fmi2Component c, const char *function) {
    fmu_log(c, fmi2Discard, "%s: no asynchronous step status is available", function);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return no_status(c, __func__);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (c && value && s == fmi2LastSuccessfulTime) {
        *value = fmu_time(c);
        return fmi2OK;
    }
    return no_status(c, __func__);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return no_status(c, __func__);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s, (void)value;
    return no_status(c, __func__);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return no_status(c, __func__);
}
