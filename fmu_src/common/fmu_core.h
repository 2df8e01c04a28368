/* The FMI-version-independent core of the co-simulation plumbing (fmu_core.c), shared by the two
 * front ends fmi2_cosim.c (FMI 2.0) and fmi3_cosim.c (FMI 3.0); build_fmu.py compiles the core
 * with one of them, the model's model.c and its generated variables.c.
 *
 * The core holds everything the two standards have in common: the instance and its lifecycle,
 * the state machine, access to the variables by value reference through the generated table,
 * the doStep on the model's grid (fmu_grid_periods), FMU state copy and serialisation, argument
 * checks and logging. A front end only translates: the standard's signatures onto these calls,
 * their fmi2Status onto its own status type, the host's logger and Boolean type (FmuFrontEnd),
 * and what one standard has and the other not (FMI 3's `time` variable, its refused modes).
 * Every function below that takes `function` names the FMI call in the messages it logs; every
 * illegal call logs a message and returns fmi2Error, nothing aborts the host.
 *
 * Models do not include this header: their contract is fmu.h.
 */
#ifndef FMU_CORE_H
#define FMU_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "fmu.h"

/* The states of the standard's state machine (FMI 3 calls STEP_COMPLETE "Step Mode"), as bits so
 * that a call names the set of states it is allowed in. */
typedef enum {
    FMU_STATE_INSTANTIATED = 1 << 0,
    FMU_STATE_INITIALIZATION = 1 << 1,
    FMU_STATE_STEP_COMPLETE = 1 << 2,
    FMU_STATE_TERMINATED = 1 << 3,
    FMU_STATE_ERROR = 1 << 4,
} FmuState;

#define FMU_ANY_STATE (FMU_STATE_INSTANTIATED | FMU_STATE_INITIALIZATION | \
                       FMU_STATE_STEP_COMPLETE | FMU_STATE_TERMINATED | FMU_STATE_ERROR)
#define FMU_CAN_GET (FMU_STATE_INITIALIZATION | FMU_STATE_STEP_COMPLETE | FMU_STATE_TERMINATED | \
                     FMU_STATE_ERROR)
#define FMU_CAN_SET (FMU_STATE_INSTANTIATED | FMU_STATE_INITIALIZATION | FMU_STATE_STEP_COMPLETE)

/* Any function pointer: the host's logger is kept in this type and cast back to its own by the
 * front end that stored it (a round trip C allows between function pointer types). */
typedef void (*FmuHostFunction)(void);

/* What the host handed over at instantiation for logging. */
typedef struct {
    void *environment;      /* componentEnvironment (FMI 2), instanceEnvironment (FMI 3) */
    FmuHostFunction logger; /* fmi2CallbackLogger or fmi3LogMessageCallback; NULL: no logging */
} FmuHost;

/* One front end: a static constant of fmi2_cosim.c or fmi3_cosim.c. */
typedef struct {
    /* Hands one formatted message to the host's logger (host->logger is not NULL). */
    void (*log)(const FmuHost *host, const char *instance_name, fmi2Status status,
                const char *category, const char *message);
    /* Entry i of the host's Boolean array, as 0 or 1; and the reverse. */
    int (*get_boolean)(const void *values, size_t i);
    void (*put_boolean)(void *values, size_t i, int flag);
    /* Opens every FMU state: one version's serialised state is refused by the other's build. */
    uint64_t snapshot_magic;
    const char *token_name; /* "GUID", "instantiation token": in messages */
    const char *state_name; /* "FMUstate", "FMUState": the argument, in messages */
    /* FMI 3: value reference fmu_variable_count is the independent variable `time` [s], read as
     * a Real and never set. FMI 2 has no such variable. */
    int time_variable;
} FmuFrontEnd;

/* ---------------------------------------------------------------- logging and checks */

/* A message for a host without an instance yet (refused instantiation): always passed on. */
void fmu_log_host(const FmuFrontEnd *front, FmuHost host, const char *instance_name,
                  fmi2Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 5, 6)))
#endif
    ;

/* 1 if `inst` is in one of `states`; else 0, after logging why (nothing for a NULL instance). */
int fmu_allowed(FmuInstance *inst, const char *function, int states);

/* A call this FMU does not support: logged (with `why`, if not NULL), fmi2Error. */
fmi2Status fmu_unsupported(FmuInstance *inst, const char *function, const char *why);

/* ---------------------------------------------------------------- lifecycle */

/* A new instance in the Instantiated state with the start values, or NULL after logging why
 * (`token` is not fmu_instantiation_token, out of memory). `name` may be NULL ("?"). */
FmuInstance *fmu_instantiate(const FmuFrontEnd *front, const char *function, const char *name,
                             const char *token, int logging_on, FmuHost host);
void fmu_free_instance(FmuInstance *inst);
fmi2Status fmu_set_debug_logging(FmuInstance *inst, const char *function, int logging_on,
                                 size_t n_categories, const void *categories);
/* The start time [s] (fmi2SetupExperiment; part of fmi3EnterInitializationMode). */
fmi2Status fmu_setup_experiment(FmuInstance *inst, const char *function, double start_time);
fmi2Status fmu_enter_initialization_mode(FmuInstance *inst, const char *function);
/* Calls model_initialize; a refusal leaves the instance in its error state. */
fmi2Status fmu_exit_initialization_mode(FmuInstance *inst, const char *function);
fmi2Status fmu_terminate(FmuInstance *inst, const char *function);
/* Back to the start values in the Instantiated state. */
fmi2Status fmu_reset(FmuInstance *inst, const char *function);

/* ---------------------------------------------------------------- variables */

/* Reads the `nvr` variables of `type` at `vr` into `values`: double (FMU_REAL), int
 * (FMU_INTEGER), the front end's Boolean type (FMU_BOOLEAN) or const char * (FMU_STRING).
 * `n_values` must equal `nvr` (every variable is a scalar; FMI 2 passes nvr). */
fmi2Status fmu_get(FmuInstance *inst, const char *function, FmuType type,
                   const fmi2ValueReference vr[], size_t nvr, void *values, size_t n_values);
/* Writes them, after checking every entry (a refused call changes nothing): no output, no
 * parameter after initialisation, finite Reals (except inputs with FMU_NONFINITE_INPUTS),
 * Strings that fit their field. */
fmi2Status fmu_set(FmuInstance *inst, const char *function, FmuType type,
                   const fmi2ValueReference vr[], size_t nvr, const void *values,
                   size_t n_values);

/* ---------------------------------------------------------------- co-simulation */

/* The doStep from `communication_point` [s] of `step_size` [s]: checks both, then calls
 * model_do_step (which applies fmu_grid_periods); a refusal by the model leaves the instance in
 * its error state. */
fmi2Status fmu_do_step(FmuInstance *inst, const char *function, double communication_point,
                       double step_size);
/* The time of the current communication point [s]: start time + model_time. */
double fmu_time(const FmuInstance *inst);

/* ---------------------------------------------------------------- FMU state */

/* A copy of everything that evolves, into *state (reused if not NULL, else allocated). */
fmi2Status fmu_get_state(FmuInstance *inst, const char *function, void **state);
fmi2Status fmu_set_state(FmuInstance *inst, const char *function, const void *state);
fmi2Status fmu_free_state(FmuInstance *inst, const char *function, void **state);
fmi2Status fmu_serialized_state_size(FmuInstance *inst, const char *function, size_t *size);
fmi2Status fmu_serialize_state(FmuInstance *inst, const char *function, const void *state,
                               void *bytes, size_t size);
fmi2Status fmu_deserialize_state(FmuInstance *inst, const char *function, const void *bytes,
                                 size_t size, void **state);

#endif
