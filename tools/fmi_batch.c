/* fmi_batch: the master loop of system.simulation.GateSystem.run in C, for whole closings.
 *
 * The FMUs are loaded, instantiated, reset, given their start values, initialised and
 * terminated by the Python side (system.fmu_host.FmuHost on fmpy), exactly as for the fmpy
 * engine; this library only runs the communication steps between initialisation and
 * termination, on the instances and FMI 2.0 functions that the Python side hands over. So the
 * two engines share every call but the per-step ones, and this code needs no model description
 * parser, loader or logger of its own (tools/fmi_host.c has those for standalone use).
 *
 * Everything model-specific is data: the value references of the recorded columns, of the
 * connections and of the flags are resolved by Python from the model descriptions and passed in
 * a BatchPlan; a new detector output only adds a value reference to an array.
 *
 * At every communication point t_k = k h (as system/simulation.py's module docstring says):
 *   row k = [t_k, plant reals, detector reals, detector booleans (0/1)]
 *   the detector gets the plant's sensor samples and steps first over [t_k, t_k + h];
 *   the flag `stop_flag` of the detector (if any) or a contact (if stop_at_contact) sets the
 *   plant's stop input once; a contact (after_contact > 0) or the closed position (closed_vr)
 *   brings the end forward; then the plant steps over [t_k, t_k + h].
 * The arithmetic (k * h, t + after_contact, t >= t_end - 1e-12) is that of the Python loop, in
 * the same IEEE 754 doubles, so the rows are bit for bit those of the fmpy engine.
 *
 * Build (system/batch.py, build_batch_engine; "engine" in system/build/registry.py):
 *   cc -std=c99 -O2 -fPIC -shared -I fmu_src/include -o libfmi_batch.so tools/fmi_batch.c
 */
#include <stddef.h>

#include "fmi2FunctionTypes.h"

#if defined(_WIN32)
#define BATCH_EXPORT __declspec(dllexport)
#else
#define BATCH_EXPORT __attribute__((visibility("default")))
#endif

/* One FMI 2.0 co-simulation instance: its component and the functions the loop calls. */
typedef struct {
    fmi2Component component;
    fmi2GetRealTYPE *getReal;
    fmi2SetRealTYPE *setReal;
    fmi2GetBooleanTYPE *getBoolean;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2DoStepTYPE *doStep;
} BatchFmu;

/* What one closing runs; value references and indices resolved by the Python side. */
typedef struct {
    double step;             /* communication step h [s] */
    double duration;         /* t_end before any contact or closed position [s] */
    double after_contact;    /* simulated after the first contact, if > 0 [s] */
    double closed_margin;    /* simulated after the closed position, if closed_vr is used [s] */
    size_t n_max;            /* rows at most: round(duration / h) + 1 */
    const fmi2ValueReference *plant_real; /* recorded plant Reals */
    size_t n_plant_real;
    size_t i_contact;        /* index of the contact force in plant_real */
    const size_t *sensor;    /* indices in plant_real of the detector's inputs */
    const fmi2ValueReference *detector_input; /* the detector's inputs, as `sensor` */
    size_t n_sensor;
    const fmi2ValueReference *detector_real; /* recorded detector Reals */
    size_t n_detector_real;
    const fmi2ValueReference *detector_boolean; /* recorded detector Booleans (flags first) */
    size_t n_detector_boolean;
    long stop_flag;          /* index in detector_boolean of the flag wired to stop, or -1 */
    int stop_at_contact;     /* the stop is sent at the first contact */
    int end_when_closed;     /* the end comes closed_margin after the plant reports closed */
    fmi2ValueReference stop_vr;   /* the plant's stop input */
    fmi2ValueReference closed_vr; /* the plant's closed output */
} BatchPlan;

/* Which call failed, for the Python side's message (system/batch.py names them). */
enum {
    BATCH_OK = 0,
    BATCH_PLANT_GET_REAL, BATCH_PLANT_GET_BOOLEAN, BATCH_PLANT_SET_STOP, BATCH_PLANT_DO_STEP,
    BATCH_DETECTOR_SET_REAL, BATCH_DETECTOR_DO_STEP, BATCH_DETECTOR_GET_REAL,
    BATCH_DETECTOR_GET_BOOLEAN, BATCH_TOO_MANY_COLUMNS
};

#define MAX_VALUES 256 /* Reals or Booleans of one FMU per row */

/* The detector's part of communication point t: it gets the plant's samples y (the recorded
 * plant Reals), steps over [t, t + h], and its recorded Reals and Booleans fill row (after the
 * time and the plant's columns); flags keeps the Booleans. BATCH_OK or the failed call. */
static int detector_point(const BatchFmu *detector, const BatchPlan *p, const double *y, double t,
                          double *row, fmi2Boolean *flags) {
    const size_t n_plant = p->n_plant_real, n_det = p->n_detector_real;
    double inputs[MAX_VALUES];
    for (size_t i = 0; i < p->n_sensor; i++) inputs[i] = y[p->sensor[i]];
    if (detector->setReal(detector->component, p->detector_input, p->n_sensor, inputs) >
        fmi2Warning)
        return BATCH_DETECTOR_SET_REAL;
    if (detector->doStep(detector->component, t, p->step, fmi2True) > fmi2Warning)
        return BATCH_DETECTOR_DO_STEP;
    if (detector->getReal(detector->component, p->detector_real, n_det, row + 1 + n_plant) >
        fmi2Warning)
        return BATCH_DETECTOR_GET_REAL;
    if (detector->getBoolean(detector->component, p->detector_boolean, p->n_detector_boolean,
                             flags) > fmi2Warning)
        return BATCH_DETECTOR_GET_BOOLEAN;
    for (size_t i = 0; i < p->n_detector_boolean; i++)
        row[1 + n_plant + n_det + i] = (double)flags[i];
    return BATCH_OK;
}

/* Runs one closing into rows (n_max rows of 1 + n_plant_real + n_detector_real +
 * n_detector_boolean doubles, row-major). detector may be NULL (the plant alone). On return,
 * *n_rows is the rows written and *time the time of the last communication point reached (of
 * the failed call, on failure). Returns BATCH_OK, or the BATCH_* code of the failed call. */
BATCH_EXPORT int fmi_batch_closing(const BatchFmu *plant, const BatchFmu *detector,
                                   const BatchPlan *p, double *rows, size_t *n_rows, double *time) {
    const size_t n_plant = p->n_plant_real;
    const size_t n_det = detector ? p->n_detector_real : 0;
    const size_t n_bool = detector ? p->n_detector_boolean : 0;
    const size_t width = 1 + n_plant + n_det + n_bool;
    const double h = p->step;
    double t_end = p->duration;
    int ending = 0, stop_sent = 0;
    double y[MAX_VALUES];
    fmi2Boolean flags[MAX_VALUES], closed;
    const fmi2Boolean on = fmi2True;
    size_t k = 0;
    *n_rows = 0;
    *time = 0.0;
    if (n_plant > MAX_VALUES || n_det > MAX_VALUES || n_bool > MAX_VALUES ||
        p->n_sensor > MAX_VALUES)
        return BATCH_TOO_MANY_COLUMNS;
#define CALL(code, expression) \
    do { if ((expression) > fmi2Warning) { *time = t; *n_rows = k; return (code); } } while (0)
    for (;;) {
        const double t = (double)k * h;
        double *row = rows + k * width;
        CALL(BATCH_PLANT_GET_REAL, plant->getReal(plant->component, p->plant_real, n_plant, y));
        row[0] = t;
        for (size_t i = 0; i < n_plant; i++) row[1 + i] = y[i];
        if (detector) {
            const int status = detector_point(detector, p, y, t, row, flags);
            if (status) {
                *time = t, *n_rows = k;
                return status;
            }
            if (p->stop_flag >= 0 && flags[p->stop_flag] && !stop_sent) {
                CALL(BATCH_PLANT_SET_STOP, plant->setBoolean(plant->component, &p->stop_vr, 1, &on));
                stop_sent = 1;
            }
        }
        if (p->stop_at_contact && !stop_sent && y[p->i_contact] > 0) {
            CALL(BATCH_PLANT_SET_STOP, plant->setBoolean(plant->component, &p->stop_vr, 1, &on));
            stop_sent = 1;
        }
        if (!ending) {
            if (p->after_contact > 0 && y[p->i_contact] > 0) {
                const double end = t + p->after_contact;
                t_end = end < t_end ? end : t_end; /* Python's min(t_end, end) */
                ending = 1;
            } else if (p->end_when_closed) {
                CALL(BATCH_PLANT_GET_BOOLEAN, plant->getBoolean(plant->component, &p->closed_vr, 1,
                                                                &closed));
                if (closed) {
                    const double end = t + p->closed_margin;
                    t_end = end < t_end ? end : t_end;
                    ending = 1;
                }
            }
        }
        if (k + 1 >= p->n_max || t >= t_end - 1e-12) break;
        CALL(BATCH_PLANT_DO_STEP, plant->doStep(plant->component, t, h, fmi2True));
        k++;
    }
#undef CALL
    *n_rows = k + 1;
    *time = (double)k * h;
    return BATCH_OK;
}

/* Replays a recorded open-loop closing into the detector: trace holds n rows of 1 +
 * n_plant_real doubles (time and the plant's recorded Reals, as a plant-only run of
 * fmi_batch_closing writes them); rows gets the n rows a co-simulation of the same closing
 * writes. Valid when no detector flag is wired to the plant's stop: then neither the plant's
 * rows nor where the closing ends depend on the detector, and a sweep of detector parameters
 * records each closing once (system.simulation.TraceCache). Returns as fmi_batch_closing. */
BATCH_EXPORT int fmi_batch_replay(const BatchFmu *detector, const BatchPlan *p, const double *trace,
                                  size_t n, double *rows, size_t *n_rows, double *time) {
    const size_t n_plant = p->n_plant_real, n_det = p->n_detector_real;
    const size_t n_bool = p->n_detector_boolean;
    const size_t width = 1 + n_plant + n_det + n_bool;
    const double h = p->step;
    fmi2Boolean flags[MAX_VALUES];
    size_t k = 0;
    *n_rows = 0;
    *time = 0.0;
    if (n_det > MAX_VALUES || n_bool > MAX_VALUES || p->n_sensor > MAX_VALUES)
        return BATCH_TOO_MANY_COLUMNS;
    for (; k < n; k++) {
        const double t = (double)k * h;
        const double *y = trace + k * (1 + n_plant) + 1;
        double *row = rows + k * width;
        row[0] = t;
        for (size_t i = 0; i < n_plant; i++) row[1 + i] = y[i];
        const int status = detector_point(detector, p, y, t, row, flags);
        if (status) {
            *time = t, *n_rows = k;
            return status;
        }
    }
    *n_rows = n;
    *time = n ? (double)(n - 1) * h : 0.0;
    return BATCH_OK;
}
