/* The signature file of feekf_fmu.signature.SignatureSet, read and written in C.
 *
 * JSON: {"format": "feekf-signature", "format_version": 2, "created_by": ...,
 *        "parameters": {"K_t", "tau", "J", "Ts", "Q": [3], "R": [2], "use_accelerometer", "Q_F"},
 *        "forgetting": ..., "n_closings": ...,
 *        "signals": {<each method of feekf_fmu/methods.py>: {"W": [], "V2": [], "mean": [], "S": []}}}
 * Numbers are written with the fewest digits that read back to the same double (like Python's
 * repr), so a file round-trips exactly between the two builds.
 */
#ifndef FEEKF_SIGNATURE_FILE_H
#define FEEKF_SIGNATURE_FILE_H

#include <stddef.h>
#include "model.h"

/* The parameters a signature is learned with (feekf_fmu.detector.learned_with). */
typedef struct {
    double K_t, tau, J, Ts;
    double Q[3];
    double R[2];
    int use_accelerometer;
    double Q_F;
} SignatureParameters;

/* Reads `path` into m->sig_* and m->sig_n_closings, checking the format, the version and the
 * parameters (relative tolerance 1e-9). Returns 0 with a message naming the file and the
 * problem in `error`. */
int signature_load(const char *path, const SignatureParameters *expected, ModelData *m,
                   char *error, size_t error_size);

/* Writes m->sig_* atomically: a temporary file in the same folder, fsync, rename. */
int signature_save(const char *path, const SignatureParameters *p, const ModelData *m,
                   char *error, size_t error_size);

#endif
