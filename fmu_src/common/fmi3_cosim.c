/* FMI 3.0 co-simulation interface shared by the project's C models.
 *
 * The FMI 3 twin of fmi2_cosim.c: build_fmu.py compiles one or the other with the same model.c,
 * model.h and generated variables.c (the model callbacks of fmu.h). Same state machine, same
 * value-reference table, same FMU state copy and serialisation, same argument checks; every
 * illegal call logs a message and returns fmi3Error, nothing here aborts the host.
 *
 * What FMI 3 adds, and how this file answers it:
 *   - the independent variable `time` is declared in the model description (FMI 3 requires
 *     exactly one); it takes the value reference right after the generated table
 *     (fmu_variable_count), so the table's references are those of the FMI 2 build;
 *   - no event mode, no early return, no intermediate update, no clocks, no configuration mode,
 *     no Model Exchange or Scheduled Execution: each such call is refused with a message
 *     (hasEventMode, canReturnEarlyAfterIntermediateUpdate, providesIntermediateUpdate are false
 *     in the model description);
 *   - getters and setters take nValues, which must equal the number of references (every
 *     variable is a scalar).
 * The model callbacks keep returning fmi2Status: its values OK..Fatal are those of fmi3Status.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu.h"

typedef enum {
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION = 1 << 1,
    STATE_STEP_COMPLETE = 1 << 2, /* FMI 3 "Step Mode" */
    STATE_TERMINATED = 1 << 3,
    STATE_ERROR = 1 << 4,
} FmuState;

struct FmuInstance {
    char name[256];
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback logger;
    fmi3Boolean logging_on;
    FmuState state;
    double start_time;
    double step_point; /* currentCommunicationPoint of the doStep in progress [s] */
    ModelData model;
};

/* The FMU state of fmi3GetFMUState: a copy of everything that evolves. */
typedef struct {
    uint64_t magic;
    FmuState state;
    double start_time;
    ModelData model;
} FmuSnapshot;

/* Not the FMI 2 build's magic: a state serialised by one build is refused by the other. */
#define SNAPSHOT_MAGIC 0x46454b4633534e50ULL /* "FEKF3SNP" */

#define ANY_STATE (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE | \
                   STATE_TERMINATED | STATE_ERROR)
#define CAN_GET (STATE_INITIALIZATION | STATE_STEP_COMPLETE | STATE_TERMINATED | STATE_ERROR)
#define BEFORE_INIT_DONE (STATE_INSTANTIATED | STATE_INITIALIZATION)

/* The independent variable (time [s]) follows the generated table. */
#define TIME_VR ((fmi3ValueReference)fmu_variable_count)

static const char *status_category(fmi3Status status) {
    switch (status) {
    case fmi3OK: return "logStatusOK";
    case fmi3Warning: return "logStatusWarning";
    case fmi3Discard: return "logStatusDiscard";
    case fmi3Error: return "logStatusError";
    default: return "logStatusFatal";
    }
}

static void log_message(fmi3InstanceEnvironment environment, fmi3LogMessageCallback logger,
                        fmi3Status status, const char *message) {
    /* FMI 3 passes the message as plain text (no format, no variadic arguments). */
    if (logger) logger(environment, status, status_category(status), message);
}

void fmu_log(const FmuInstance *inst, fmi2Status status, const char *fmt, ...) {
    if (!inst || !inst->logger) return;
    /* Errors are always reported; other messages only with debug logging on (as FMI 2). */
    if (status < fmi2Discard && !inst->logging_on) return;
    char message[1024];
    va_list args;
    va_start(args, fmt);
    vsnprintf(message, sizeof message, fmt, args);
    va_end(args);
    log_message(inst->environment, inst->logger, (fmi3Status)status, message);
}

static int allowed(FmuInstance *inst, const char *function, int states) {
    if (!inst) return 0;
    if (inst->state & states) return 1;
    fmu_log(inst, fmi2Error, "%s must not be called in the current state (%d)", function,
            (int)inst->state);
    return 0;
}

/* NULL arrays with nvr > 0, or nValues != nvr (all variables are scalars): a host error. */
static int arrays_given(FmuInstance *inst, const char *function, size_t nvr, const void *vr,
                        const void *value, size_t n_values) {
    if (nvr > 0 && !(vr && value)) {
        fmu_log(inst, fmi2Error, "%s: NULL value-reference or value array for %zu variables",
                function, nvr);
        return 0;
    }
    if (n_values != nvr) {
        fmu_log(inst, fmi2Error, "%s: %zu values for %zu scalar variables", function, n_values,
                nvr);
        return 0;
    }
    return 1;
}

static int pointer_given(FmuInstance *inst, const char *function, const void *pointer,
                         const char *what) {
    if (pointer) return 1;
    fmu_log(inst, fmi2Error, "%s: %s is NULL", function, what);
    return 0;
}

static const FmuVariable *find_variable(FmuInstance *inst, fmi3ValueReference vr, FmuType type,
                                        const char *function) {
    if (vr < fmu_variable_count && fmu_variables[vr].vr == vr && fmu_variables[vr].type == type)
        return &fmu_variables[vr];
    if (vr == TIME_VR && type == FMU_REAL)
        fmu_log(inst, fmi2Error, "%s: time (value reference %u) is the independent variable and "
                "cannot be set", function, vr);
    else
        fmu_log(inst, fmi2Error, "%s: unknown value reference %u for this type", function, vr);
    return NULL;
}

static int can_set(FmuInstance *inst, const FmuVariable *v, const char *function) {
    if (v->causality == FMU_OUTPUT) {
        fmu_log(inst, fmi2Error, "%s: %s is an output and cannot be set", function, v->name);
        return 0;
    }
    if (v->causality == FMU_PARAMETER && !(inst->state & BEFORE_INIT_DONE)) {
        fmu_log(inst, fmi2Error, "%s: parameter %s is fixed after initialization", function,
                v->name);
        return 0;
    }
    return 1;
}

#define FIELD(inst, v, T) ((T *)((char *)&(inst)->model + (v)->offset))

static double current_time(const FmuInstance *inst) {
    return inst->start_time + model_time(&inst->model);
}

/* A call this FMU does not support (its capability flag is false): refused with a message. */
static fmi3Status unsupported(fmi3Instance instance, const char *function, const char *why) {
    fmu_log(instance, fmi2Error, "%s is not supported: %s", function, why);
    return fmi3Error;
}

/* ---------------------------------------------------------------- inquiry and lifecycle */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SetDebugLogging", ANY_STATE)) return fmi3Error;
    if (nCategories > 0 && !categories) {
        fmu_log(inst, fmi2Error, "fmi3SetDebugLogging: NULL categories for %zu categories",
                nCategories);
        return fmi3Error;
    }
    inst->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible,
        (void)loggingOn;
    log_message(instanceEnvironment, logMessage, fmi3Error,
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
    if (eventModeUsed) {
        log_message(instanceEnvironment, logMessage, fmi3Error,
                    "fmi3InstantiateCoSimulation: eventModeUsed, but this FMU has no event mode "
                    "(hasEventMode=\"false\")");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        log_message(instanceEnvironment, logMessage, fmi3Error,
                    "fmi3InstantiateCoSimulation: intermediate variables requested, but this FMU "
                    "provides no intermediate update");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, fmu_instantiation_token) != 0) {
        char message[512];
        snprintf(message, sizeof message,
                 "fmi3InstantiateCoSimulation: instantiation token %s does not match %s",
                 instantiationToken ? instantiationToken : "(null)", fmu_instantiation_token);
        log_message(instanceEnvironment, logMessage, fmi3Error, message);
        return NULL;
    }
    /* On the heap: ModelData may be megabytes, too large for a host thread's stack. */
    FmuInstance *inst = calloc(1, sizeof *inst);
    if (!inst) {
        log_message(instanceEnvironment, logMessage, fmi3Error,
                    "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    snprintf(inst->name, sizeof inst->name, "%s", instanceName ? instanceName : "?");
    inst->environment = instanceEnvironment;
    inst->logger = logMessage;
    inst->logging_on = loggingOn;
    inst->state = STATE_INSTANTIATED;
    fmu_set_start_values(&inst->model);
    return inst;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible,
        (void)loggingOn, (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    log_message(instanceEnvironment, logMessage, fmi3Error,
                "fmi3InstantiateScheduledExecution: this FMU supports co-simulation only");
    return NULL;
}

double fmu_start_time(const FmuInstance *inst) { return inst ? inst->start_time : 0.0; }

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    FmuInstance *inst = instance;
    /* As fmi2SetupExperiment: the tolerance and the stop time are not used. */
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (!allowed(inst, "fmi3EnterInitializationMode", STATE_INSTANTIATED)) return fmi3Error;
    if (!isfinite(startTime)) {
        fmu_log(inst, fmi2Error, "fmi3EnterInitializationMode: startTime is not finite");
        return fmi3Error;
    }
    inst->start_time = startTime;
    inst->state = STATE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3ExitInitializationMode", STATE_INITIALIZATION)) return fmi3Error;
    if (model_initialize(inst, &inst->model) != fmi2OK) {
        inst->state = STATE_ERROR;
        return fmi3Error;
    }
    /* No event mode: the instance goes straight to Step Mode. */
    inst->state = STATE_STEP_COMPLETE;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterEventMode", "this FMU has no event mode");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3Terminate", STATE_STEP_COMPLETE)) return fmi3Error;
    inst->state = STATE_TERMINATED;
#ifdef FMU_HAS_TERMINATE
    if (model_terminate(inst, &inst->model) != fmi2OK) return fmi3Error;
#endif
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3Reset", ANY_STATE)) return fmi3Error;
    memset(&inst->model, 0, sizeof inst->model);
    fmu_set_start_values(&inst->model);
    inst->start_time = 0.0;
    inst->state = STATE_INSTANTIATED;
    return fmi3OK;
}

/* ---------------------------------------------------------------- getters and setters */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3GetFloat64", CAN_GET)) return fmi3Error;
    if (!arrays_given(inst, "fmi3GetFloat64", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == TIME_VR) {
            values[i] = current_time(inst);
            continue;
        }
        const FmuVariable *v = find_variable(inst, vr[i], FMU_REAL, "fmi3GetFloat64");
        if (!v) return fmi3Error;
        values[i] = *FIELD(inst, v, double);
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Int32 values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3GetInt32", CAN_GET)) return fmi3Error;
    if (!arrays_given(inst, "fmi3GetInt32", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_INTEGER, "fmi3GetInt32");
        if (!v) return fmi3Error;
        values[i] = *FIELD(inst, v, int);
    }
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Boolean values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3GetBoolean", CAN_GET)) return fmi3Error;
    if (!arrays_given(inst, "fmi3GetBoolean", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_BOOLEAN, "fmi3GetBoolean");
        if (!v) return fmi3Error;
        values[i] = *FIELD(inst, v, int) != 0;
    }
    return fmi3OK;
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3GetString", CAN_GET)) return fmi3Error;
    if (!arrays_given(inst, "fmi3GetString", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_STRING, "fmi3GetString");
        if (!v) return fmi3Error;
        values[i] = FIELD(inst, v, char);
    }
    return fmi3OK;
}

/* The setters check every entry before writing any: a refused call changes nothing. */

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SetFloat64", BEFORE_INIT_DONE | STATE_STEP_COMPLETE))
        return fmi3Error;
    if (!arrays_given(inst, "fmi3SetFloat64", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_REAL, "fmi3SetFloat64");
        if (!v || !can_set(inst, v, "fmi3SetFloat64")) return fmi3Error;
        if (!isfinite(values[i]) && !(FMU_NONFINITE_INPUTS && v->causality == FMU_INPUT)) {
            fmu_log(inst, fmi2Error, "fmi3SetFloat64: %s = %g is not a finite number", v->name,
                    values[i]);
            return fmi3Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) *FIELD(inst, &fmu_variables[vr[i]], double) = values[i];
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int32 values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SetInt32", BEFORE_INIT_DONE | STATE_STEP_COMPLETE)) return fmi3Error;
    if (!arrays_given(inst, "fmi3SetInt32", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_INTEGER, "fmi3SetInt32");
        if (!v || !can_set(inst, v, "fmi3SetInt32")) return fmi3Error;
    }
    for (size_t i = 0; i < nvr; i++) *FIELD(inst, &fmu_variables[vr[i]], int) = values[i];
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SetBoolean", BEFORE_INIT_DONE | STATE_STEP_COMPLETE))
        return fmi3Error;
    if (!arrays_given(inst, "fmi3SetBoolean", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_BOOLEAN, "fmi3SetBoolean");
        if (!v || !can_set(inst, v, "fmi3SetBoolean")) return fmi3Error;
    }
    for (size_t i = 0; i < nvr; i++)
        *FIELD(inst, &fmu_variables[vr[i]], int) = values[i] ? 1 : 0;
    return fmi3OK;
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String values[], size_t nValues) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SetString", BEFORE_INIT_DONE | STATE_STEP_COMPLETE))
        return fmi3Error;
    if (!arrays_given(inst, "fmi3SetString", nvr, vr, values, nValues)) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_STRING, "fmi3SetString");
        if (!v || !can_set(inst, v, "fmi3SetString")) return fmi3Error;
        if (strlen(values[i] ? values[i] : "") >= v->size) {
            fmu_log(inst, fmi2Error, "fmi3SetString: %s is longer than %zu characters", v->name,
                    v->size - 1);
            return fmi3Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) {
        const char *s = values[i] ? values[i] : "";
        memcpy(FIELD(inst, &fmu_variables[vr[i]], char), s, strlen(s) + 1);
    }
    return fmi3OK;
}

/* The types this FMU has no variable of: a call is legal only with no value reference. */
static fmi3Status no_variable_of_type(fmi3Instance instance, const char *function, int states,
                                      size_t nvr, const fmi3ValueReference vr[]) {
    FmuInstance *inst = instance;
    if (!allowed(inst, function, states)) return fmi3Error;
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
        return no_variable_of_type(instance, "fmi3Get" #Type, CAN_GET, nvr, vr);             \
    }
#define NO_SETTER(Type)                                                                      \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             const fmi3##Type values[], size_t nValues) {                    \
        (void)values, (void)nValues;                                                         \
        return no_variable_of_type(instance, "fmi3Set" #Type,                                \
                                   BEFORE_INIT_DONE | STATE_STEP_COMPLETE, nvr, vr);          \
    }
NO_GETTER(Float32) NO_GETTER(Int8) NO_GETTER(UInt8) NO_GETTER(Int16) NO_GETTER(UInt16)
NO_GETTER(UInt32) NO_GETTER(Int64) NO_GETTER(UInt64)
NO_SETTER(Float32) NO_SETTER(Int8) NO_SETTER(UInt8) NO_SETTER(Int16) NO_SETTER(UInt16)
NO_SETTER(UInt32) NO_SETTER(Int64) NO_SETTER(UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variable_of_type(instance, "fmi3GetBinary", CAN_GET, nvr, vr);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variable_of_type(instance, "fmi3SetBinary", BEFORE_INIT_DONE | STATE_STEP_COMPLETE,
                               nvr, vr);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    (void)values;
    return no_variable_of_type(instance, "fmi3GetClock", CAN_GET, nvr, vr);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    (void)values;
    return no_variable_of_type(instance, "fmi3SetClock", BEFORE_INIT_DONE | STATE_STEP_COMPLETE,
                               nvr, vr);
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
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3GetFMUState", ANY_STATE) ||
        !pointer_given(inst, "fmi3GetFMUState", FMUState, "FMUState"))
        return fmi3Error;
    FmuSnapshot *s = *FMUState ? *FMUState : malloc(sizeof *s);
    if (!s) {
        fmu_log(inst, fmi2Error, "fmi3GetFMUState: out of memory");
        return fmi3Error;
    }
    if (s->magic != SNAPSHOT_MAGIC && *FMUState) {
        fmu_log(inst, fmi2Error, "fmi3GetFMUState: *FMUState is not a state of this FMU");
        return fmi3Error;
    }
    s->magic = SNAPSHOT_MAGIC;
    s->state = inst->state;
    s->start_time = inst->start_time;
    s->model = inst->model;
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SetFMUState", ANY_STATE)) return fmi3Error;
    const FmuSnapshot *s = FMUState;
    if (!s || s->magic != SNAPSHOT_MAGIC) {
        fmu_log(inst, fmi2Error, "fmi3SetFMUState: not a state of this FMU");
        return fmi3Error;
    }
    inst->state = s->state;
    inst->start_time = s->start_time;
    inst->model = s->model;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3FreeFMUState", ANY_STATE)) return fmi3Error;
    if (FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size) {
    FmuInstance *inst = instance;
    (void)FMUState;
    if (!allowed(inst, "fmi3SerializedFMUStateSize", ANY_STATE) ||
        !pointer_given(inst, "fmi3SerializedFMUStateSize", size, "size"))
        return fmi3Error;
    *size = sizeof(FmuSnapshot);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3SerializeFMUState", ANY_STATE)) return fmi3Error;
    const FmuSnapshot *s = FMUState;
    if (!s || s->magic != SNAPSHOT_MAGIC || !serializedState || size < sizeof *s) {
        fmu_log(inst, fmi2Error, "fmi3SerializeFMUState: invalid state or buffer of %zu bytes",
                size);
        return fmi3Error;
    }
    memcpy(serializedState, s, sizeof *s);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    FmuInstance *inst = instance;
    if (!allowed(inst, "fmi3DeserializeFMUState", ANY_STATE) ||
        !pointer_given(inst, "fmi3DeserializeFMUState", FMUState, "FMUState"))
        return fmi3Error;
    if (!serializedState || size != sizeof(FmuSnapshot)) {
        fmu_log(inst, fmi2Error, "fmi3DeserializeFMUState: expected %zu bytes, got %zu",
                sizeof(FmuSnapshot), size);
        return fmi3Error;
    }
    /* On the heap: the snapshot may be too large for the host thread's stack. */
    FmuSnapshot *s = malloc(sizeof *s);
    if (!s) {
        fmu_log(inst, fmi2Error, "fmi3DeserializeFMUState: out of memory");
        return fmi3Error;
    }
    memcpy(s, serializedState, sizeof *s);
    if (s->magic != SNAPSHOT_MAGIC) {
        free(s);
        fmu_log(inst, fmi2Error, "fmi3DeserializeFMUState: not a serialised state of this FMU");
        return fmi3Error;
    }
    *FMUState = s;
    return fmi3OK;
}

/* ---------------------------------------------------------------- derivatives */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed,
        (void)sensitivity, (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative",
                       "providesDirectionalDerivatives=\"false\"");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed,
        (void)sensitivity, (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative",
                       "providesAdjointDerivatives=\"false\"");
}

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

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    return unsupported(instance, "fmi3SetContinuousStates", ME_ONLY);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives, (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStateDerivatives", ME_ONLY);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    (void)eventIndicators, (void)nEventIndicators;
    return unsupported(instance, "fmi3GetEventIndicators", ME_ONLY);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates, (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStates", ME_ONLY);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals, (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNominalsOfContinuousStates", ME_ONLY);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetNumberOfEventIndicators", ME_ONLY);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNumberOfContinuousStates", ME_ONLY);
}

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
    if (!allowed(inst, "fmi3DoStep", STATE_STEP_COMPLETE)) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        fmu_log(inst, fmi2Error, "fmi3DoStep: NULL out-pointer (eventHandlingNeeded, "
                "terminateSimulation, earlyReturn or lastSuccessfulTime)");
        return fmi3Error;
    }
    /* No event, no early return: the step either completes or fails. */
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    const double t = current_time(inst);
    *lastSuccessfulTime = t;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        fmu_log(inst, fmi2Error, "fmi3DoStep: step size %g must be positive and finite",
                communicationStepSize);
        return fmi3Error;
    }
    if (!(fabs(currentCommunicationPoint - t) <= 1e-9 * fmax(1.0, fabs(t)))) {
        fmu_log(inst, fmi2Error,
                "fmi3DoStep: communication point %.12g differs from the FMU's time %.12g",
                currentCommunicationPoint, t);
        return fmi3Error;
    }
    inst->step_point = currentCommunicationPoint;
    if (model_do_step(inst, &inst->model, communicationStepSize) != fmi2OK) {
        inst->state = STATE_ERROR;
        return fmi3Error;
    }
    *lastSuccessfulTime = current_time(inst);
    return fmi3OK;
}

/* The step rule of fmu.h, as fmi2_cosim.c computes it (keep the two in step: the FMI 3 build
 * must advance the same periods for the same host times); only the messages name fmi3DoStep. */
int64_t fmu_grid_periods(FmuInstance *inst, double grid, int64_t count, double h,
                         int64_t max_periods, const char *what) {
    /* The host's time at the end of the step, since the start time. */
    const double t_end = inst->step_point + h - inst->start_time;
    const double periods = t_end / grid;
    /* The limit first: llround of a huge quotient would overflow. */
    if (!(periods <= (double)count + (double)max_periods + 0.5)) {
        fmu_log(inst, fmi2Error, "fmi3DoStep: step size %g s exceeds the limit of %g s per call",
                h, (double)max_periods * grid);
        return -1;
    }
    const int64_t target = (int64_t)llround(periods);
    const double off = fabs((double)target * grid - t_end);
    const double tolerance = FMU_GRID_TOLERANCE(t_end, grid);
    if (target < count || off > tolerance) {
        fmu_log(inst, fmi2Error,
                "fmi3DoStep: step size %.17g s from t = %.17g s is not a multiple of the %s "
                "of %g s: it ends %.3g s off that grid (tolerance %.3g s)",
                h, inst->step_point, what, grid, off, tolerance);
        return -1;
    }
    return target - count;
}

/* ---------------------------------------------------------------- Scheduled Execution (none) */

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition",
                       "this FMU supports co-simulation only");
}
