/* The signature file of feekf_fmu.signature.SignatureSet, read and written in C.
 *
 * JSON: {"format": "feekf-signature", "format_version": 4, "created_by": ...,
 *        "parameters": {"K_t", "tau", "J", "Ts", "Q": [3], "R": [2], "use_accelerometer", "Q_F",
 *                       "signature_resolution", "start_duration", "dwell_duration", "v_still"},
 *        "forgetting": ..., "n_closings": ...,
 *        "signals": {<each method of feekf_fmu/methods.py>:
 *                    {"W": [], "V2": [], "mean": [], "S": [], "within": []}},
 *        "commissioned": {"n_closings": ..., "signals": {<the same, the same length>}}}
 * "signals" are the learned curves, "commissioned" the learn modes' closings only
 * (docs/learning.md). Both loaders refuse the same files (tests/test_signature_corpus.py).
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
    double signature_resolution; /* [m] */
    double start_duration, dwell_duration; /* [s] */
    double v_still; /* [m/s] */
} SignatureParameters;

/* Reads `path` into m->sig_*, m->com_* and their n_closings, checking the format, the version,
 * the parameters (relative tolerance 1e-9) and both records' columns and lengths. Returns 0 with a message naming the file and the
 * problem in `error`. */
int signature_load(const char *path, const SignatureParameters *expected, ModelData *m,
                   char *error, size_t error_size);

/* Writes m->sig_* atomically: a temporary file in the same folder, fsync, rename. The file is
 * created with mode 0666 less the process's umask (0644 under the usual 022), as any file a
 * program writes, not mkstemp's 0600. */
int signature_save(const char *path, const SignatureParameters *p, const ModelData *m,
                   char *error, size_t error_size);

/* The file a learn or relearn mode without signature_file (the default, "") writes:
 * FEEKF_SIGNATURE_NAME in the private folder $TMPDIR/feekf-<uid> (/tmp without TMPDIR; made
 * 0700, refused if it is not this user's), so that a host running the FMU with its defaults
 * (fmpy simulate) writes nothing into its working directory. Each such run starts a new
 * signature (the file may hold another run's, learned with other parameters) and replaces the
 * file. feekf_fmu.signature.
 * temporary_signature_path does the same. Returns 0 (errno set) if the folder cannot be made or
 * is not this user's, or the path does not fit in `size`. */
#define FEEKF_SIGNATURE_NAME "feekf_signature.json"
int signature_temporary_path(char *out, size_t size);

/* The signature cache of this process: the last signature read or written, by absolute path,
 * with the identity of its file as this process last read or wrote it (device, inode, size,
 * mtime in ns) and the closings merged into it since it was last written (write-behind).
 *
 * signature_read: the signature of `path` into m->sig_*: from the cache if the file's identity
 * and the parameters are those it holds, else from the file (signature_load), which then fills
 * the cache. A missing file is an error if `must_exist`, else *found is 0 (learn mode starts a
 * signature). Pending closings of another file or other parameters are written first; those of
 * the same file are dropped if the file changed on disk meanwhile (the file wins).
 *
 * signature_store: after a closing was merged into m->sig_*: into the cache, and into the file
 * (atomically, signature_save) once `write_every` closings are pending; *written says whether
 * it was. signature_flush: writes the pending closings of `path` if `write_every` of them are
 * pending (a closing that merged nothing still ends a chain). Pending closings are also written
 * when the library is unloaded; a crash loses them, never the file. */
int signature_read(const char *path, int must_exist, const SignatureParameters *expected,
                   ModelData *m, int *found, char *error, size_t error_size);
int signature_store(const char *path, const SignatureParameters *p, const ModelData *m,
                    int write_every, int *written, char *error, size_t error_size);
int signature_flush(const char *path, int write_every, int *written, char *error,
                    size_t error_size);

/* The threshold curves (m->thr, m->thr_len) the cache keeps beside its signature: every
 * detect-mode closing of a campaign or a sweep point derives the same curves from the same
 * signature and parameters (about 0.3 ms a closing). signature_read sets m->sig_generation to
 * the cache's signature it gave m (0: none); signature_thresholds copies the curves kept for
 * that signature and for parameters byte for byte m's (every parameter, from K_t to the last
 * before the outputs), and returns 1, else 0; signature_keep_thresholds keeps m's. A closing
 * merged into the cache (signature_store) makes it a new signature. */
int signature_thresholds(ModelData *m);
void signature_keep_thresholds(const ModelData *m);

#endif
