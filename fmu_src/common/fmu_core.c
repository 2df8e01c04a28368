/* The core of the co-simulation plumbing, written once for both FMI versions (fmu_core.h): the
 * front ends fmi2_cosim.c and fmi3_cosim.c translate the standard's calls onto these functions.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"

struct FmuInstance {
    char name[256];
    const FmuFrontEnd *front;
    FmuHost host;
    int logging_on;
    FmuState state;
    double start_time;
    double step_point;         /* currentCommunicationPoint of the doStep in progress [s] */
    const char *step_function; /* its FMI call, named in fmu_grid_periods' messages */
    ModelData model;
};

/* The FMU state: a copy of everything that evolves. Allocated zeroed and filled with memcpy, so
 * that its serialisation holds no uninitialised padding (the same state, the same bytes). */
typedef struct {
    uint64_t magic;
    FmuState state;
    double start_time;
    ModelData model;
} FmuSnapshot;

/* ---------------------------------------------------------------- logging and checks */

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

static void vlog(const FmuFrontEnd *front, const FmuHost *host, const char *instance_name,
                 fmi2Status status, const char *fmt, va_list args) {
    char message[1024];
    vsnprintf(message, sizeof message, fmt, args);
    front->log(host, instance_name, status, status_category(status), message);
}

void fmu_log_host(const FmuFrontEnd *front, FmuHost host, const char *instance_name,
                  fmi2Status status, const char *fmt, ...) {
    if (!host.logger) return;
    va_list args;
    va_start(args, fmt);
    vlog(front, &host, instance_name ? instance_name : "?", status, fmt, args);
    va_end(args);
}

void fmu_log(const FmuInstance *inst, fmi2Status status, const char *fmt, ...) {
    if (!inst || !inst->host.logger) return;
    /* Errors are always reported; other messages only with debug logging on. */
    if (status < fmi2Discard && !inst->logging_on) return;
    va_list args;
    va_start(args, fmt);
    vlog(inst->front, &inst->host, inst->name, status, fmt, args);
    va_end(args);
}

int fmu_allowed(FmuInstance *inst, const char *function, int states) {
    if (!inst) return 0;
    if ((int)inst->state & states) return 1;
    fmu_log(inst, fmi2Error, "%s must not be called in the current state (%d)", function,
            (int)inst->state);
    return 0;
}

fmi2Status fmu_unsupported(FmuInstance *inst, const char *function, const char *why) {
    if (why)
        fmu_log(inst, fmi2Error, "%s is not supported: %s", function, why);
    else
        fmu_log(inst, fmi2Error, "%s is not supported", function);
    return fmi2Error;
}

/* NULL arrays with nvr > 0, or n_values != nvr (all variables are scalars): a host error. */
static int arrays_given(FmuInstance *inst, const char *function, size_t nvr, const void *vr,
                        const void *values, size_t n_values) {
    if (nvr > 0 && !(vr && values)) {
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

/* A NULL out-pointer is a host error: refused with a message. */
static int pointer_given(FmuInstance *inst, const char *function, const void *pointer,
                         const char *what) {
    if (pointer) return 1;
    fmu_log(inst, fmi2Error, "%s: %s is NULL", function, what);
    return 0;
}

static int is_time(const FmuInstance *inst, fmi2ValueReference vr) {
    return inst->front->time_variable && vr == (fmi2ValueReference)fmu_variable_count;
}

/* The variable of `type` at `vr`, or NULL. Apart from unknown_variable: this part runs for every
 * value a host gets or sets, and the compiler inlines it. */
static const FmuVariable *find_variable(fmi2ValueReference vr, FmuType type) {
    if (vr < fmu_variable_count && fmu_variables[vr].vr == vr && fmu_variables[vr].type == type)
        return &fmu_variables[vr];
    return NULL;
}

/* Why find_variable found none: logged (the cold part of the lookup). */
static void unknown_variable(FmuInstance *inst, fmi2ValueReference vr, FmuType type,
                             const char *function) {
    /* The getter reads time before looking it up: only a setter comes here with it. */
    if (type == FMU_REAL && is_time(inst, vr))
        fmu_log(inst, fmi2Error, "%s: time (value reference %u) is the independent variable and "
                "cannot be set", function, vr);
    else if (vr < fmu_variable_count && fmu_variables[vr].vr == vr)
        fmu_log(inst, fmi2Error, "%s: unknown value reference %u for this type (%s has another "
                "type)", function, vr, fmu_variables[vr].name);
    else
        fmu_log(inst, fmi2Error, "%s: unknown value reference %u for this type", function, vr);
}

static int can_set(FmuInstance *inst, const FmuVariable *v, const char *function) {
    if (v->causality == FMU_OUTPUT) {
        fmu_log(inst, fmi2Error, "%s: %s is an output and cannot be set", function, v->name);
        return 0;
    }
    if (v->causality == FMU_PARAMETER &&
        !(inst->state & (FMU_STATE_INSTANTIATED | FMU_STATE_INITIALIZATION))) {
        fmu_log(inst, fmi2Error, "%s: parameter %s is fixed after initialization", function,
                v->name);
        return 0;
    }
    return 1;
}

static void *field(FmuInstance *inst, const FmuVariable *v) {
    return (char *)&inst->model + v->offset;
}

/* ---------------------------------------------------------------- lifecycle */

FmuInstance *fmu_instantiate(const FmuFrontEnd *front, const char *function, const char *name,
                             const char *token, int logging_on, FmuHost host) {
    if (!token || strcmp(token, fmu_instantiation_token) != 0) {
        fmu_log_host(front, host, name, fmi2Error, "%s: %s %s does not match %s", function,
                     front->token_name, token ? token : "(null)", fmu_instantiation_token);
        return NULL;
    }
    /* calloc, not the host's allocator (canNotUseMemoryManagementFunctions="true" in FMI 2).
     * On the heap from the start: ModelData may be megabytes, too large for a host thread's
     * stack. */
    FmuInstance *inst = calloc(1, sizeof *inst);
    if (!inst) {
        fmu_log_host(front, host, name, fmi2Error, "%s: out of memory", function);
        return NULL;
    }
    snprintf(inst->name, sizeof inst->name, "%s", name ? name : "?");
    inst->front = front;
    inst->host = host;
    inst->logging_on = logging_on;
    inst->state = FMU_STATE_INSTANTIATED;
    fmu_set_start_values(&inst->model);
    return inst;
}

void fmu_free_instance(FmuInstance *inst) { free(inst); }

double fmu_start_time(const FmuInstance *inst) { return inst ? inst->start_time : 0.0; }

double fmu_time(const FmuInstance *inst) { return inst->start_time + model_time(&inst->model); }

fmi2Status fmu_set_debug_logging(FmuInstance *inst, const char *function, int logging_on,
                                 size_t n_categories, const void *categories) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE)) return fmi2Error;
    if (n_categories > 0 && !categories) {
        fmu_log(inst, fmi2Error, "%s: NULL categories for %zu categories", function,
                n_categories);
        return fmi2Error;
    }
    /* One switch for every category: the FMU logs too little to need them. */
    inst->logging_on = logging_on;
    return fmi2OK;
}

fmi2Status fmu_setup_experiment(FmuInstance *inst, const char *function, double start_time) {
    /* The tolerance and the stop time are not used: the model's grid sets its accuracy, and the
     * host stops stepping. */
    if (!fmu_allowed(inst, function, FMU_STATE_INSTANTIATED)) return fmi2Error;
    if (!isfinite(start_time)) {
        fmu_log(inst, fmi2Error, "%s: startTime is not finite", function);
        return fmi2Error;
    }
    inst->start_time = start_time;
    return fmi2OK;
}

/* A transition of the state machine: from one of the states `from` to `to`, through the model's
 * callback `hook` (NULL: none); a refusal by the hook leaves the instance in `if_refused`. */
static fmi2Status transition(FmuInstance *inst, const char *function, int from, FmuState to,
                             fmi2Status (*hook)(FmuInstance *, ModelData *),
                             FmuState if_refused) {
    if (!fmu_allowed(inst, function, from)) return fmi2Error;
    inst->state = to;
    if (hook && hook(inst, &inst->model) != fmi2OK) {
        inst->state = if_refused;
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmu_enter_initialization_mode(FmuInstance *inst, const char *function) {
    return transition(inst, function, FMU_STATE_INSTANTIATED, FMU_STATE_INITIALIZATION, NULL,
                      FMU_STATE_INITIALIZATION);
}

fmi2Status fmu_exit_initialization_mode(FmuInstance *inst, const char *function) {
    /* No event mode (FMI 3): straight to Step Mode. */
    return transition(inst, function, FMU_STATE_INITIALIZATION, FMU_STATE_STEP_COMPLETE,
                      model_initialize, FMU_STATE_ERROR);
}

fmi2Status fmu_terminate(FmuInstance *inst, const char *function) {
    /* Terminated even if the model's terminate fails: the closing is merged at most once. */
#ifdef FMU_HAS_TERMINATE
    return transition(inst, function, FMU_STATE_STEP_COMPLETE, FMU_STATE_TERMINATED,
                      model_terminate, FMU_STATE_TERMINATED);
#else
    return transition(inst, function, FMU_STATE_STEP_COMPLETE, FMU_STATE_TERMINATED, NULL,
                      FMU_STATE_TERMINATED);
#endif
}

/* ModelData back to the zeroed bytes of a new instance (calloc). With FMU_HAS_BUFFERS, each of
 * the model's arrays is cleared only where it may hold data, everything between them (fields,
 * padding) whole: the native detector's 7.7 MB, most of which no closing touches, cost about
 * 0.65 ms a reset cleared whole. A list that is not in order, or overlaps, clears everything. */
static void clear_model(ModelData *m) {
#ifdef FMU_HAS_BUFFERS
    FmuBuffer b[FMU_MAX_BUFFERS];
    const size_t n = model_buffers(m, b);
    char *const base = (char *)m;
    size_t from = 0, i;
    for (i = 0; i < n && i < FMU_MAX_BUFFERS; i++) {
        const size_t end = b[i].offset + b[i].rows * b[i].row_size;
        if (b[i].offset < from || end > sizeof *m || b[i].used > b[i].row_size) break;
        from = end;
    }
    if (n <= FMU_MAX_BUFFERS && i == n) {
        for (from = 0, i = 0; i < n; i++) {
            memset(base + from, 0, b[i].offset - from);
            for (size_t r = 0; r < b[i].rows; r++)
                memset(base + b[i].offset + r * b[i].row_size, 0, b[i].used);
            from = b[i].offset + b[i].rows * b[i].row_size;
        }
        memset(base + from, 0, sizeof *m - from);
        return;
    }
#endif
    memset(m, 0, sizeof *m);
}

fmi2Status fmu_reset(FmuInstance *inst, const char *function) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE)) return fmi2Error;
    clear_model(&inst->model);
    fmu_set_start_values(&inst->model);
    inst->start_time = 0.0;
    inst->state = FMU_STATE_INSTANTIATED;
    return fmi2OK;
}

/* ---------------------------------------------------------------- variables */

fmi2Status fmu_get(FmuInstance *inst, const char *function, FmuType type,
                   const fmi2ValueReference vr[], size_t nvr, void *values, size_t n_values) {
    if (!fmu_allowed(inst, function, FMU_CAN_GET)) return fmi2Error;
    if (!arrays_given(inst, function, nvr, vr, values, n_values)) return fmi2Error;
    /* One loop per type, the type being that of the whole call: the copy is chosen once, not
     * for every value (a host reads many values every step). FMI 3's time is no table variable:
     * it is looked for only where the table has none. */
#define GET_EACH(COPY)                                                                         \
    for (size_t i = 0; i < nvr; i++) {                                                         \
        const FmuVariable *v = find_variable(vr[i], type);                                     \
        if (v) {                                                                               \
            const void *p = field(inst, v);                                                    \
            COPY;                                                                              \
        } else if (type == FMU_REAL && is_time(inst, vr[i])) {                                 \
            ((double *)values)[i] = fmu_time(inst);                                            \
        } else {                                                                               \
            unknown_variable(inst, vr[i], type, function);                                     \
            return fmi2Error;                                                                  \
        }                                                                                      \
    }
    switch (type) {
    case FMU_REAL: GET_EACH(((double *)values)[i] = *(const double *)p); break;
    case FMU_INTEGER: GET_EACH(((int *)values)[i] = *(const int *)p); break;
    case FMU_BOOLEAN: GET_EACH(inst->front->put_boolean(values, i, *(const int *)p != 0)); break;
    case FMU_STRING: GET_EACH(((const char **)values)[i] = p); break;
    }
#undef GET_EACH
    return fmi2OK;
}

/* Whether entry i of a setter's `values` may be written into `v` (fmu_set's checks by type). */
static int value_fits(FmuInstance *inst, const char *function, const FmuVariable *v,
                      const void *values, size_t i) {
    if (v->type == FMU_REAL) {
        const double x = ((const double *)values)[i];
        if (!isfinite(x) && !(FMU_NONFINITE_INPUTS && v->causality == FMU_INPUT)) {
            fmu_log(inst, fmi2Error, "%s: %s = %g is not a finite number", function, v->name, x);
            return 0;
        }
    } else if (v->type == FMU_STRING) {
        const char *s = ((const char *const *)values)[i];
        if (strlen(s ? s : "") >= v->size) {
            fmu_log(inst, fmi2Error, "%s: %s is longer than %zu characters", function, v->name,
                    v->size - 1);
            return 0;
        }
    }
    return 1;
}

fmi2Status fmu_set(FmuInstance *inst, const char *function, FmuType type,
                   const fmi2ValueReference vr[], size_t nvr, const void *values,
                   size_t n_values) {
    if (!fmu_allowed(inst, function, FMU_CAN_SET)) return fmi2Error;
    if (!arrays_given(inst, function, nvr, vr, values, n_values)) return fmi2Error;
    /* Every entry is checked before any is written: a host that gets fmi2Error for one bad
     * entry must not find the entries before it applied. */
    for (size_t i = 0; i < nvr; i++) {
        const FmuVariable *v = find_variable(vr[i], type);
        if (!v) {
            unknown_variable(inst, vr[i], type, function);
            return fmi2Error;
        }
        if (!can_set(inst, v, function) || !value_fits(inst, function, v, values, i))
            return fmi2Error;
    }
    for (size_t i = 0; i < nvr; i++) {
        void *p = field(inst, &fmu_variables[vr[i]]);
        switch (type) {
        case FMU_REAL: *(double *)p = ((const double *)values)[i]; break;
        case FMU_INTEGER: *(int *)p = ((const int *)values)[i]; break;
        case FMU_BOOLEAN: *(int *)p = inst->front->get_boolean(values, i); break;
        case FMU_STRING: {
            const char *s = ((const char *const *)values)[i];
            s = s ? s : "";
            memcpy(p, s, strlen(s) + 1);
            break;
        }
        }
    }
    return fmi2OK;
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmu_do_step(FmuInstance *inst, const char *function, double communication_point,
                       double step_size) {
    if (!fmu_allowed(inst, function, FMU_STATE_STEP_COMPLETE)) return fmi2Error;
    if (!(step_size > 0.0) || !isfinite(step_size)) {
        fmu_log(inst, fmi2Error, "%s: step size %g must be positive and finite", function,
                step_size);
        return fmi2Error;
    }
    const double t = fmu_time(inst);
    if (!(fabs(communication_point - t) <= FMU_TIME_RTOL * fmax(1.0, fabs(t)))) {
        fmu_log(inst, fmi2Error,
                "%s: communication point %.12g differs from the FMU's time %.12g", function,
                communication_point, t);
        return fmi2Error;
    }
    inst->step_point = communication_point;
    inst->step_function = function;
    if (model_do_step(inst, &inst->model, step_size) != fmi2OK) {
        inst->state = FMU_STATE_ERROR;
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
        fmu_log(inst, fmi2Error, "%s: step size %g s exceeds the limit of %g s per call",
                inst->step_function, h, (double)max_periods * grid);
        return -1;
    }
    const int64_t target = (int64_t)llround(periods);
    const double off = fabs((double)target * grid - t_end);
    const double tolerance = FMU_GRID_TOLERANCE(t_end, grid);
    if (target < count || off > tolerance) {
        fmu_log(inst, fmi2Error,
                "%s: step size %.17g s from t = %.17g s is not a multiple of the %s "
                "of %g s: it ends %.3g s off that grid (tolerance %.3g s)",
                inst->step_function, h, inst->step_point, what, grid, off, tolerance);
        return -1;
    }
    return target - count;
}

/* ---------------------------------------------------------------- FMU state */

static int is_snapshot(const FmuInstance *inst, const FmuSnapshot *s) {
    return s && s->magic == inst->front->snapshot_magic;
}

fmi2Status fmu_get_state(FmuInstance *inst, const char *function, void **state) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE) ||
        !pointer_given(inst, function, state, inst->front->state_name))
        return fmi2Error;
    FmuSnapshot *s = *state;
    if (s && !is_snapshot(inst, s)) {
        fmu_log(inst, fmi2Error, "%s: *%s is not a state of this FMU", function,
                inst->front->state_name);
        return fmi2Error;
    }
    if (!s && !(s = calloc(1, sizeof *s))) {
        fmu_log(inst, fmi2Error, "%s: out of memory", function);
        return fmi2Error;
    }
    s->magic = inst->front->snapshot_magic;
    s->state = inst->state;
    s->start_time = inst->start_time;
    memcpy(&s->model, &inst->model, sizeof s->model);
    *state = s;
    return fmi2OK;
}

fmi2Status fmu_set_state(FmuInstance *inst, const char *function, const void *state) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE)) return fmi2Error;
    const FmuSnapshot *s = state;
    if (!is_snapshot(inst, s)) {
        fmu_log(inst, fmi2Error, "%s: not a state of this FMU", function);
        return fmi2Error;
    }
    inst->state = s->state;
    inst->start_time = s->start_time;
    memcpy(&inst->model, &s->model, sizeof inst->model);
    return fmi2OK;
}

fmi2Status fmu_free_state(FmuInstance *inst, const char *function, void **state) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE)) return fmi2Error;
    if (state) {
        free(*state);
        *state = NULL;
    }
    return fmi2OK;
}

fmi2Status fmu_serialized_state_size(FmuInstance *inst, const char *function, size_t *size) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE) ||
        !pointer_given(inst, function, size, "size"))
        return fmi2Error;
    *size = sizeof(FmuSnapshot);
    return fmi2OK;
}

fmi2Status fmu_serialize_state(FmuInstance *inst, const char *function, const void *state,
                               void *bytes, size_t size) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE)) return fmi2Error;
    if (!is_snapshot(inst, state) || !bytes || size < sizeof(FmuSnapshot)) {
        fmu_log(inst, fmi2Error, "%s: invalid state or buffer of %zu bytes", function, size);
        return fmi2Error;
    }
    memcpy(bytes, state, sizeof(FmuSnapshot));
    return fmi2OK;
}

fmi2Status fmu_deserialize_state(FmuInstance *inst, const char *function, const void *bytes,
                                 size_t size, void **state) {
    if (!fmu_allowed(inst, function, FMU_ANY_STATE) ||
        !pointer_given(inst, function, state, inst->front->state_name))
        return fmi2Error;
    if (!bytes || size != sizeof(FmuSnapshot)) {
        fmu_log(inst, fmi2Error, "%s: expected %zu bytes, got %zu", function,
                sizeof(FmuSnapshot), size);
        return fmi2Error;
    }
    /* On the heap: the snapshot may be too large for the host thread's stack. */
    FmuSnapshot *s = malloc(sizeof *s);
    if (!s) {
        fmu_log(inst, fmi2Error, "%s: out of memory", function);
        return fmi2Error;
    }
    memcpy(s, bytes, sizeof *s);
    if (!is_snapshot(inst, s)) {
        free(s);
        fmu_log(inst, fmi2Error, "%s: not a serialised state of this FMU", function);
        return fmi2Error;
    }
    *state = s;
    return fmi2OK;
}
