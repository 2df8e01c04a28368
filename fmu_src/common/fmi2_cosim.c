/* FMI 2.0 co-simulation interface shared by the project's C models.
 *
 * Written once for every model: the state machine of the standard, value-reference lookup through
 * the generated variable table, FMU state copy and serialisation, and argument checks. Every
 * illegal call logs a message and returns fmi2Error; nothing here aborts the host.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu.h"

typedef enum {
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION = 1 << 1,
    STATE_STEP_COMPLETE = 1 << 2,
    STATE_TERMINATED = 1 << 3,
    STATE_ERROR = 1 << 4,
} FmuState;

struct FmuInstance {
    char name[256];
    fmi2CallbackFunctions cb;
    fmi2Boolean logging_on;
    FmuState state;
    double start_time;
    double step_point; /* currentCommunicationPoint of the doStep in progress [s] */
    ModelData model;
};

/* The FMU state of fmi2GetFMUstate: a copy of everything that evolves. */
typedef struct {
    uint64_t magic;
    FmuState state;
    double start_time;
    ModelData model;
} FmuSnapshot;

#define SNAPSHOT_MAGIC 0x46454b46534e4150ULL /* "FEKFSNAP" */

#define ANY_STATE (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE | \
                   STATE_TERMINATED | STATE_ERROR)
#define CAN_GET (STATE_INITIALIZATION | STATE_STEP_COMPLETE | STATE_TERMINATED | STATE_ERROR)
#define BEFORE_INIT_DONE (STATE_INSTANTIATED | STATE_INITIALIZATION)

static const char *status_category(fmi2Status status) {
    switch (status) {
    case fmi2OK: return "logStatusOK";
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logStatusPending";
    }
}

void fmu_log(const FmuInstance *inst, fmi2Status status, const char *fmt, ...) {
    if (!inst || !inst->cb.logger) return;
    /* Errors are always reported; other messages only with debug logging on. */
    if (status < fmi2Discard && !inst->logging_on) return;
    char message[1024];
    va_list args;
    va_start(args, fmt);
    vsnprintf(message, sizeof message, fmt, args);
    va_end(args);
    /* The message is passed as the format itself (with '%' escaped), because hosts that cannot
     * read variadic arguments, such as Python's ctypes, print the format string. */
    char escaped[2 * sizeof message];
    size_t j = 0;
    for (size_t i = 0; message[i] && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, status_category(status),
                    escaped);
}

static int allowed(FmuInstance *inst, const char *function, int states) {
    if (!inst) return 0;
    if (inst->state & states) return 1;
    fmu_log(inst, fmi2Error, "%s must not be called in the current state (%d)", function,
            (int)inst->state);
    return 0;
}

/* A NULL value-reference or value array with nvr > 0 is a host error: refused with a message. */
static int arrays_given(FmuInstance *inst, const char *function, size_t nvr, const void *vr,
                        const void *value) {
    if (nvr == 0 || (vr && value)) return 1;
    fmu_log(inst, fmi2Error, "%s: NULL value-reference or value array for %zu variables",
            function, nvr);
    return 0;
}

/* A NULL out-pointer is a host error: refused with a message. */
static int pointer_given(FmuInstance *inst, const char *function, const void *pointer,
                         const char *what) {
    if (pointer) return 1;
    fmu_log(inst, fmi2Error, "%s: %s is NULL", function, what);
    return 0;
}

static const FmuVariable *find_variable(FmuInstance *inst, fmi2ValueReference vr, FmuType type,
                                        const char *function) {
    if (vr < fmu_variable_count && fmu_variables[vr].vr == vr && fmu_variables[vr].type == type)
        return &fmu_variables[vr];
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

/* ---------------------------------------------------------------- inquiry and lifecycle */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    FmuInstance *inst = c;
    (void)nCategories;
    (void)categories;
    if (!allowed(inst, "fmi2SetDebugLogging", ANY_STATE)) return fmi2Error;
    inst->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    /* calloc, not functions->allocateMemory: canNotUseMemoryManagementFunctions="true".
     * The instance is built on the heap from the start: ModelData may be large (megabytes),
     * too large for a host thread's stack. */
    FmuInstance *inst = calloc(1, sizeof *inst);
    if (!inst) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "?",
                              fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->cb = *functions;
    inst->logging_on = fmi2True;
    snprintf(inst->name, sizeof inst->name, "%s", instanceName ? instanceName : "?");
    if (fmuType != fmi2CoSimulation) {
        fmu_log(inst, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only");
        free(inst);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, fmu_instantiation_token) != 0) {
        fmu_log(inst, fmi2Error, "fmi2Instantiate: GUID %s does not match %s",
                fmuGUID ? fmuGUID : "(null)", fmu_instantiation_token);
        free(inst);
        return NULL;
    }
    inst->logging_on = loggingOn;
    inst->state = STATE_INSTANTIATED;
    fmu_set_start_values(&inst->model);
    return inst;
}

double fmu_start_time(const FmuInstance *inst) { return inst ? inst->start_time : 0.0; }

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
    FmuInstance *inst = c;
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!allowed(inst, "fmi2SetupExperiment", STATE_INSTANTIATED)) return fmi2Error;
    if (!isfinite(startTime)) {
        fmu_log(inst, fmi2Error, "fmi2SetupExperiment: startTime is not finite");
        return fmi2Error;
    }
    inst->start_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2EnterInitializationMode", STATE_INSTANTIATED)) return fmi2Error;
    inst->state = STATE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2ExitInitializationMode", STATE_INITIALIZATION)) return fmi2Error;
    if (model_initialize(inst, &inst->model) != fmi2OK) {
        inst->state = STATE_ERROR;
        return fmi2Error;
    }
    inst->state = STATE_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2Terminate", STATE_STEP_COMPLETE)) return fmi2Error;
    inst->state = STATE_TERMINATED;
#ifdef FMU_HAS_TERMINATE
    if (model_terminate(inst, &inst->model) != fmi2OK) return fmi2Error;
#endif
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2Reset", ANY_STATE)) return fmi2Error;
    memset(&inst->model, 0, sizeof inst->model);
    fmu_set_start_values(&inst->model);
    inst->start_time = 0.0;
    inst->state = STATE_INSTANTIATED;
    return fmi2OK;
}

/* ---------------------------------------------------------------- getters and setters */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2GetReal", CAN_GET)) return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_REAL, "fmi2GetReal");
        if (!v) return fmi2Error;
        value[i] = *FIELD(inst, v, double);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2GetInteger", CAN_GET)) return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_INTEGER, "fmi2GetInteger");
        if (!v) return fmi2Error;
        value[i] = *FIELD(inst, v, int);
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2GetBoolean", CAN_GET)) return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_BOOLEAN, "fmi2GetBoolean");
        if (!v) return fmi2Error;
        value[i] = *FIELD(inst, v, int) ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2GetString", CAN_GET)) return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_STRING, "fmi2GetString");
        if (!v) return fmi2Error;
        value[i] = FIELD(inst, v, char);
    }
    return fmi2OK;
}

/* The setters check every entry before writing any: a refused call changes nothing (a host that
 * gets fmi2Error for one bad entry must not find the entries before it applied). */

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2SetReal", BEFORE_INIT_DONE | STATE_STEP_COMPLETE)) return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_REAL, "fmi2SetReal");
        if (!v || !can_set(inst, v, "fmi2SetReal")) return fmi2Error;
        if (!isfinite(value[i]) && !(FMU_NONFINITE_INPUTS && v->causality == FMU_INPUT)) {
            fmu_log(inst, fmi2Error, "fmi2SetReal: %s = %g is not a finite number", v->name,
                    value[i]);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) *FIELD(inst, &fmu_variables[vr[i]], double) = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2SetInteger", BEFORE_INIT_DONE | STATE_STEP_COMPLETE))
        return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_INTEGER, "fmi2SetInteger");
        if (!v || !can_set(inst, v, "fmi2SetInteger")) return fmi2Error;
    }
    for (size_t i = 0; i < nvr; i++) *FIELD(inst, &fmu_variables[vr[i]], int) = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2SetBoolean", BEFORE_INIT_DONE | STATE_STEP_COMPLETE))
        return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_BOOLEAN, "fmi2SetBoolean");
        if (!v || !can_set(inst, v, "fmi2SetBoolean")) return fmi2Error;
    }
    for (size_t i = 0; i < nvr; i++)
        *FIELD(inst, &fmu_variables[vr[i]], int) = value[i] != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2SetString", BEFORE_INIT_DONE | STATE_STEP_COMPLETE))
        return fmi2Error;
    if (!arrays_given(inst, __func__, nvr, vr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(inst, vr[i], FMU_STRING, "fmi2SetString");
        if (!v || !can_set(inst, v, "fmi2SetString")) return fmi2Error;
        if (strlen(value[i] ? value[i] : "") >= v->size) {
            fmu_log(inst, fmi2Error, "fmi2SetString: %s is longer than %zu characters", v->name,
                    v->size - 1);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) {
        const char *s = value[i] ? value[i] : "";
        memcpy(FIELD(inst, &fmu_variables[vr[i]], char), s, strlen(s) + 1);
    }
    return fmi2OK;
}

/* ---------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2GetFMUstate", ANY_STATE) ||
        !pointer_given(inst, "fmi2GetFMUstate", FMUstate, "FMUstate"))
        return fmi2Error;
    FmuSnapshot *s = *FMUstate ? *FMUstate : malloc(sizeof *s);
    if (!s) {
        fmu_log(inst, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    s->magic = SNAPSHOT_MAGIC;
    s->state = inst->state;
    s->start_time = inst->start_time;
    s->model = inst->model;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2SetFMUstate", ANY_STATE)) return fmi2Error;
    const FmuSnapshot *s = FMUstate;
    if (!s || s->magic != SNAPSHOT_MAGIC) {
        fmu_log(inst, fmi2Error, "fmi2SetFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    inst->state = s->state;
    inst->start_time = s->start_time;
    inst->model = s->model;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2FreeFMUstate", ANY_STATE)) return fmi2Error;
    if (FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    FmuInstance *inst = c;
    (void)FMUstate;
    if (!allowed(inst, "fmi2SerializedFMUstateSize", ANY_STATE) ||
        !pointer_given(inst, "fmi2SerializedFMUstateSize", size, "size"))
        return fmi2Error;
    *size = sizeof(FmuSnapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2SerializeFMUstate", ANY_STATE)) return fmi2Error;
    const FmuSnapshot *s = FMUstate;
    if (!s || s->magic != SNAPSHOT_MAGIC || !serializedState || size < sizeof *s) {
        fmu_log(inst, fmi2Error, "fmi2SerializeFMUstate: invalid state or buffer of %zu bytes",
                size);
        return fmi2Error;
    }
    memcpy(serializedState, s, sizeof *s);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    FmuInstance *inst = c;
    if (!allowed(inst, "fmi2DeSerializeFMUstate", ANY_STATE) ||
        !pointer_given(inst, "fmi2DeSerializeFMUstate", FMUstate, "FMUstate"))
        return fmi2Error;
    /* On the heap: the snapshot may be too large for the host thread's stack. */
    if (!serializedState || size != sizeof(FmuSnapshot)) {
        fmu_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: expected %zu bytes, got %zu",
                sizeof(FmuSnapshot), size);
        return fmi2Error;
    }
    FmuSnapshot *s = malloc(sizeof *s);
    if (!s) {
        fmu_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(s, serializedState, sizeof *s);
    if (s->magic != SNAPSHOT_MAGIC) {
        free(s);
        fmu_log(inst, fmi2Error, "fmi2DeSerializeFMUstate: not a serialised state of this FMU");
        return fmi2Error;
    }
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown,
        (void)dvUnknown;
    fmu_log(c, fmi2Error, "fmi2GetDirectionalDerivative is not supported");
    return fmi2Error;
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    fmu_log(c, fmi2Error, "fmi2SetRealInputDerivatives is not supported");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    fmu_log(c, fmi2Error, "fmi2GetRealOutputDerivatives is not supported");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    FmuInstance *inst = c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(inst, "fmi2DoStep", STATE_STEP_COMPLETE)) return fmi2Error;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        fmu_log(inst, fmi2Error, "fmi2DoStep: step size %g must be positive and finite",
                communicationStepSize);
        return fmi2Error;
    }
    const double t = inst->start_time + model_time(&inst->model);
    if (!(fabs(currentCommunicationPoint - t) <= 1e-9 * fmax(1.0, fabs(t)))) {
        fmu_log(inst, fmi2Error, "fmi2DoStep: communication point %.12g differs from the FMU's time %.12g",
                currentCommunicationPoint, t);
        return fmi2Error;
    }
    inst->step_point = currentCommunicationPoint;
    if (model_do_step(inst, &inst->model, communicationStepSize) != fmi2OK) {
        inst->state = STATE_ERROR;
        return fmi2Error;
    }
    return fmi2OK;
}

int64_t fmu_grid_periods(FmuInstance *inst, double grid, int64_t count, double h,
                         int64_t max_periods, const char *what) {
    /* The host's time at the end of the step, since the start time. */
    const double t_end = inst->step_point + h - inst->start_time;
    const double periods = t_end / grid;
    /* The limit first: llround of a huge quotient would overflow. */
    if (!(periods <= (double)count + (double)max_periods + 0.5)) {
        fmu_log(inst, fmi2Error, "fmi2DoStep: step size %g s exceeds the limit of %g s per call",
                h, (double)max_periods * grid);
        return -1;
    }
    const int64_t target = (int64_t)llround(periods);
    const double off = fabs((double)target * grid - t_end);
    const double tolerance = FMU_GRID_TOLERANCE(t_end, grid);
    if (target < count || off > tolerance) {
        fmu_log(inst, fmi2Error,
                "fmi2DoStep: step size %.17g s from t = %.17g s is not a multiple of the %s "
                "of %g s: it ends %.3g s off that grid (tolerance %.3g s)",
                h, inst->step_point, what, grid, off, tolerance);
        return -1;
    }
    return target - count;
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
    return no_status(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    FmuInstance *inst = c;
    if (inst && value && s == fmi2LastSuccessfulTime) {
        *value = inst->start_time + model_time(&inst->model);
        return fmi2OK;
    }
    return no_status(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetStringStatus");
}
