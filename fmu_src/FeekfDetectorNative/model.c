/* FeekfDetectorNative: FEEKF estimator, signatures, baselines and flags (see model.h).
 *
 * Each sample (one doStep), as feekf_fmu.detector.Detector.step:
 *   plausibility of (i_m, omega_m, a_l), else a sensor fault (estimate held, counters reset);
 *   FEEKF update with z(k) = (a_l, tau*omega_m), then predict with u(k) = K_t*i_m/tau (eq. 5-8);
 *   the force filter on the same samples (x1 = F_r instead of c, linear);
 *   the sample's signature index from the integrated speed (start, dwell, travel bins);
 *   the closing's resisting-force offset F_offset, removed from every signal through the model;
 *   signals c(k|k), T_m = K_t*i_m, -a_l, F_r(k|k) net of it accumulated per index and compared
 *   with mean + k*std of their signature at that index, masked below v_min (all but the force
 *   method, which is blanked while the drive is cut instead), debounced, latched.
 * fmi2Terminate merges a clean closing into the learned and the commissioned signature (modes 0
 * and 3), or in mode 2 per method into the learned one within the bounds of docs/learning.md
 * (merge_closing), and rewrites the
 * file atomically every signature_write_every merged closings (1: every one); the process's
 * signature cache (signature_file.h) holds the closings merged in between. The signature file
 * is feekf_fmu.signature's JSON format, read and written by
 * signature_file.c.
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifndef _WIN32
#include <unistd.h>
#endif

#include "feekf_params.h"
#include "fmu.h"
#include "signature_file.h"


/* The time is the integer sample count times Ts (fmu.h's step rule), so detection times are
 * startTime + k * Ts in every host, also in hosts that add up their time in floating point. */
double model_time(const ModelData *m) { return (double)m->k * m->Ts; }

/* ----------------------------------------------------------------------- threshold curves */

/* RunningStats.var of a signature's columns (the learned or the commissioned ones). */
static double stats_var(const double *W, const double *V2, const double *S, const double *U,
                        int32_t k) {
    double w = W[k];
    if (w <= 0.0) return NAN;
    double denom = w - V2[k] / w;
    if (denom <= 1e-12) return NAN;
    double Sk = S[k];
    return (Sk < 0.0 ? 0.0 : Sk) / denom + U[k];
}

typedef double Rows[FEEKF_MAX_SAMPLES];

/* feekf_fmu.detector.threshold_curves of one signature's columns into out[s][0, n): mean +
 * k*pooled_std, NaN where fewer than n_min closings reached the sample (the caller checks the
 * signature's own count). var, acc, cnt: scratch of n, n + 1 and n + 1 entries. */
static void threshold_rows(const ModelData *m, const Rows *W, const Rows *V2, const Rows *mean,
                           const Rows *S, const Rows *U, int32_t n, Rows *out, double *var,
                           double *acc, int32_t *cnt) {
    const double *k_factor = m->k_factor;
    int window = m->std_window;
    for (int s = 0; s < N_SIGNALS; s++) {
        for (int32_t k = 0; k < n; k++) var[k] = stats_var(W[s], V2[s], S[s], U[s], k);
        acc[0] = 0.0;
        cnt[0] = 0;
        for (int32_t k = 0; k < n; k++) {
            int ok = var[k] == var[k];
            acc[k + 1] = acc[k] + (ok ? var[k] : 0.0);
            cnt[k + 1] = cnt[k] + (ok ? 1 : 0);
        }
        /* the parts of the index (start, dwell, travel): the pooling stays within each */
        const int64_t parts[3] = {0, m->start_samples,
                                  (int64_t)m->start_samples + m->dwell_samples};
        for (int32_t k = 0; k < n; k++) {
            int64_t part_lo = 0, part_hi = n;
            for (int p = 0; p < 3; p++)
                if (k >= parts[p]) part_lo = parts[p], part_hi = p < 2 ? parts[p + 1] : n;
            if (part_hi > n) part_hi = n;
            double sd;
            if (var[k] != var[k]) {
                sd = NAN;
            } else if (window <= 0) {
                sd = sqrt(var[k]);
            } else {
                int64_t lo = k - window > part_lo ? k - window : part_lo;
                int64_t hi = k + window + 1 < part_hi ? k + window + 1 : part_hi;
                sd = sqrt((acc[hi] - acc[lo]) / (double)(cnt[hi] - cnt[lo]));
            }
            double thr = sd == sd ? mean[s][k] + k_factor[s] * sd : NAN;
            double w = W[s][k];
            double n_eff = V2[s][k] > 0.0 ? w * w / V2[s][k] : 0.0;
            out[s][k] = n_eff >= m->n_min - 1e-9 ? thr : NAN;
        }
    }
}

/* Whether the learned columns are the commissioned ones (no adaptation since). */
static int commissioned_is_learned(const ModelData *m) {
    if (m->com_n_closings != m->sig_n_closings) return 0;
    const size_t bytes = sizeof(double) * (size_t)m->sig_len;
    for (int s = 0; s < N_SIGNALS; s++)
        if (memcmp(m->sig_W[s], m->com_W[s], bytes) || memcmp(m->sig_V2[s], m->com_V2[s], bytes) ||
            memcmp(m->sig_mean[s], m->com_mean[s], bytes) ||
            memcmp(m->sig_S[s], m->com_S[s], bytes) ||
            memcmp(m->sig_within[s], m->com_within[s], bytes))
            return 0;
    return 1;
}

/* feekf_fmu.detector.signature_curves: the learned thresholds and means, the commissioned band,
 * and where the learned mean or threshold is more than drift_total_max bands from the
 * commissioned one, the commissioned threshold and mean (pinned; service raised). No threshold
 * curve at all while the signature holds fewer than n_min closings. */
static int compute_thresholds(FmuInstance *inst, ModelData *m) {
    int32_t n = m->sig_len;
    m->thr_len = 0;
    m->service = 0;
    for (int s = 0; s < N_SIGNALS; s++)
        for (int32_t k = 0; k < n; k++)
            m->mean_use[s][k] = m->sig_W[s][k] > 0.0 ? m->sig_mean[s][k] : NAN;
    if (m->sig_n_closings < m->n_min || n == 0) return 1;
    double *var = malloc(sizeof(double) * (size_t)n);
    double *acc = malloc(sizeof(double) * ((size_t)n + 1));
    int32_t *cnt = malloc(sizeof(int32_t) * ((size_t)n + 1));
    if (!var || !acc || !cnt) {
        free(var), free(acc), free(cnt);
        fmu_log(inst, fmi2Error, "out of memory computing the threshold curves");
        return 0;
    }
    threshold_rows(m, m->sig_W, m->sig_V2, m->sig_mean, m->sig_S, m->sig_within, n, m->thr, var,
                   acc, cnt);
    m->thr_len = n;
    if (commissioned_is_learned(m)) {
        for (int s = 0; s < N_SIGNALS; s++)
            for (int32_t k = 0; k < n; k++) {
                m->band_com[s][k] = m->thr[s][k] - m->mean_use[s][k];
                m->pinned[s][k] = 0;
            }
    } else if (m->com_n_closings < m->n_min) { /* commissioning unfinished: no band */
        for (int s = 0; s < N_SIGNALS; s++)
            for (int32_t k = 0; k < n; k++) m->band_com[s][k] = NAN, m->pinned[s][k] = 0;
    } else {
        /* the commissioned thresholds into band_com, then each index against them */
        threshold_rows(m, m->com_W, m->com_V2, m->com_mean, m->com_S, m->com_within, n,
                       m->band_com, var, acc, cnt);
        for (int s = 0; s < N_SIGNALS; s++)
            for (int32_t k = 0; k < n; k++) {
                const double thr_c = m->band_com[s][k];
                const double mean_c = m->com_W[s][k] > 0.0 ? m->com_mean[s][k] : NAN;
                const double b = thr_c - mean_c;
                m->pinned[s][k] = 0;
                if (b == b) {
                    const double bound = m->drift_total_max * b;
                    if (fabs(m->mean_use[s][k] - mean_c) > bound || m->thr[s][k] - thr_c > bound) {
                        m->pinned[s][k] = 1;
                        m->thr[s][k] = thr_c, m->mean_use[s][k] = mean_c;
                        m->service = 1;
                    }
                }
                m->band_com[s][k] = b;
            }
    }
    free(var), free(acc), free(cnt);
    return 1;
}

/* The threshold outputs at this sample: finite always (hosts reject NaN outputs); where a
 * method has no threshold, armed_<method> is 0 and threshold_<method> FEEKF_THRESHOLD_UNARMED. */
static void set_threshold_output(double thr, double *threshold, int *armed) {
    *armed = isfinite(thr);
    *threshold = *armed ? thr : FEEKF_THRESHOLD_UNARMED;
}

static void set_threshold_outputs(ModelData *m, const double thr[N_SIGNALS]) {
    for (int s = 0; s < N_SIGNALS; s++) set_threshold_output(thr[s], &m->threshold[s], &m->armed[s]);
}

/* ------------------------------------------------------------------------ initialization */

static const char *const signal_names[N_SIGNALS] = FEEKF_SIGNAL_NAMES;

#define FAIL(...)                                 \
    do {                                          \
        fmu_log(inst, fmi2Error, __VA_ARGS__);    \
        return fmi2Error;                         \
    } while (0)

/* x limited to [-limit, limit] */
static inline double clamp_abs(double x, double limit) {
    return x > limit ? limit : (x < -limit ? -limit : x);
}

/* feekf_fmu.params.samples_of: the whole samples of Ts in a duration, at least 1 */
static int samples_of(double duration, double Ts) {
    double n = floor(duration / Ts + 0.5);
    return n < 1.0 ? 1 : (n > FEEKF_MAX_SAMPLES ? FEEKF_MAX_SAMPLES : (int)n);
}

static int absolute_path(const char *path, char *out, size_t size) {
    if (path[0] == '/'
#ifdef _WIN32
        || (path[0] && path[1] == ':') || path[0] == '\\'
#endif
    )
        return snprintf(out, size, "%s", path) < (int)size;
#ifndef _WIN32
    char cwd[FEEKF_PATH_MAX];
    if (!getcwd(cwd, sizeof cwd)) return 0;
    return snprintf(out, size, "%s/%s", cwd, path) < (int)size;
#else
    return snprintf(out, size, "%s", path) < (int)size;
#endif
}

static void learned_with(const ModelData *m, SignatureParameters *p) {
    p->K_t = m->K_t;
    p->tau = m->tau;
    p->J = m->J;
    p->Ts = m->Ts;
    p->Q[0] = m->Q_c, p->Q[1] = m->Q_omega_dot, p->Q[2] = m->Q_omega;
    p->R[0] = m->R_omega_dot, p->R[1] = m->R_omega;
    p->use_accelerometer = m->use_accelerometer != 0;
    p->Q_F = m->Q_F;
    p->signature_resolution = m->signature_resolution;
    p->start_duration = m->start_duration;
    p->dwell_duration = m->dwell_duration;
    p->v_still = m->v_still;
}

fmi2Status model_initialize(FmuInstance *inst, ModelData *m) {
    /* the checks of feekf_fmu.slave.FeekfDetector.exit_initialization_mode, in its order */
    if (m->mode < 0 || m->mode >= FEEKF_MODE_COUNT)
        FAIL("parameter mode=%d is not " FEEKF_MODE_CHOICES, m->mode);
    const struct { const char *name; double value; } positive[] = {
        {"K_t", m->K_t}, {"tau", m->tau}, {"J", m->J}, {"Ts", m->Ts},
        {"R_omega_dot", m->R_omega_dot}, {"R_omega", m->R_omega}};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; i++)
        if (!(isfinite(positive[i].value) && positive[i].value > 0.0))
            FAIL("parameter %s=%.17g must be positive and finite", positive[i].name,
                 positive[i].value);
    if (!(m->forgetting > 0.0 && m->forgetting <= 1.0))
        FAIL("parameter forgetting=%.17g must be in (0, 1]", m->forgetting);
    if (m->debounce < 1 || m->n_min < 1) FAIL("parameters debounce and n_min must be >= 1");
    if (!(m->Q_c >= 0.0 && m->Q_omega_dot >= 0.0 && m->Q_omega >= 0.0 && m->Q_F >= 0.0))
        FAIL("invalid parameters: Q needs 3 non-negative and R 2 positive variances");
    if (!(isfinite(m->signature_resolution) && m->signature_resolution > 0.0))
        FAIL("invalid parameters: signature_resolution=%.17g must be positive and finite",
             m->signature_resolution);
    if (!(isfinite(m->start_duration) && m->start_duration > 0.0 &&
          isfinite(m->dwell_duration) && m->dwell_duration > 0.0))
        FAIL("invalid parameters: start_duration=%.17g and dwell_duration=%.17g must be positive "
             "and finite", m->start_duration, m->dwell_duration);
    if (!(m->v_still >= 0.0)) FAIL("invalid parameters: v_still=%.17g must be >= 0", m->v_still);
    if (!(isfinite(m->cut_blanking) && m->cut_blanking >= 0.0))
        FAIL("invalid parameters: cut_blanking=%.17g must be >= 0 and finite", m->cut_blanking);
    m->start_samples = samples_of(m->start_duration, m->Ts);
    m->dwell_samples = samples_of(m->dwell_duration, m->Ts);
    m->blank_samples = (int64_t)floor(m->cut_blanking / m->Ts + 0.5);
    if (m->offset_window < 0 || !(isfinite(m->offset_distance) && m->offset_distance > 0.0))
        FAIL("invalid parameters: offset_window must be >= 0 and offset_distance positive and "
             "finite");
    m->offset_gain = m->Ts / m->offset_distance;
    if (!(isfinite(m->offset_speed_floor) && m->offset_speed_floor >= 0.0))
        FAIL("invalid parameters: offset_speed_floor=%.17g must be >= 0 and finite",
             m->offset_speed_floor);
    if (!(isfinite(m->spread_time_constant) && m->spread_time_constant > 0.0 &&
          isfinite(m->force_band_max) && m->force_band_max >= 1.0))
        FAIL("invalid parameters: spread_time_constant=%.17g must be positive and finite and "
             "force_band_max=%.17g at least 1 and finite", m->spread_time_constant,
             m->force_band_max);
    m->spread_gain = fmin(1.0, m->Ts / m->spread_time_constant);
    /* the default: learn into a temporary file (signature_file.h), a new signature every run */
    int fresh = !m->signature_file[0];
    if (fresh) {
        if (m->mode != FEEKF_MODE_LEARN && m->mode != FEEKF_MODE_RELEARN)
            FAIL("parameter signature_file is empty: mode=%d reads a learned signature; give "
                 "its path", m->mode);
        if (!signature_temporary_path(m->sig_path, sizeof m->sig_path))
            FAIL("cannot create a temporary folder for the signature file: %s", strerror(errno));
        fmu_log(inst, fmi2OK, "learn mode without signature_file: the signature goes to '%s'",
                m->sig_path);
    } else if (!absolute_path(m->signature_file, m->sig_path, sizeof m->sig_path))
        FAIL("signature file '%s': path too long or working directory unknown",
             m->signature_file);

    if (m->signature_write_every < 1)
        FAIL("parameter signature_write_every=%d must be >= 1", m->signature_write_every);
    if (!(m->merge_residual_max >= 0.0))
        FAIL("parameter merge_residual_max=%.17g must be >= 0", m->merge_residual_max);
    if (!(m->drift_step_max >= 0.0))
        FAIL("parameter drift_step_max=%.17g must be >= 0", m->drift_step_max);
    if (!(m->drift_total_max >= 0.0))
        FAIL("parameter drift_total_max=%.17g must be >= 0", m->drift_total_max);

    m->sig_n_closings = m->com_n_closings = 0;
    m->sig_len = 0;
    /* through the process's signature cache (signature_file.h): a file read or written before
     * is not parsed again, and closings not yet written are read from memory */
    SignatureParameters expected;
    learned_with(m, &expected);
    char error[1024];
    int found = 0;
    /* a relearn starts a new signature: the file's is not read */
    if (m->mode != FEEKF_MODE_RELEARN && !fresh &&
        !signature_read(m->sig_path, m->mode != FEEKF_MODE_LEARN, &expected, m, &found, error,
                        sizeof error))
        FAIL("%s (mode=%d)", error, m->mode);
    if (found && m->mode != FEEKF_MODE_LEARN && m->sig_n_closings < m->n_min)
        fmu_log(inst, fmi2Warning,
                "signature file '%s' holds %d closings, fewer than n_min=%d: detection not "
                "armed (absolute limits c_max and F_max only)",
                m->sig_path, m->sig_n_closings, m->n_min);
    /* curves computed before on this signature with these parameters: from the cache */
    if (!signature_thresholds(m)) {
        if (!compute_thresholds(inst, m)) return fmi2Error;
        signature_keep_thresholds(m);
    }
    m->sig_armed = m->sig_n_closings >= m->n_min;
    for (int s = 0; s < N_SIGNALS; s++) {
        m->service_method[s] = 0;
        for (int32_t k = 0; k < m->thr_len && !m->service_method[s]; k++)
            m->service_method[s] = m->pinned[s][k];
    }
    if (m->service) {
        char where[160] = "";
        for (int s = 0; s < N_SIGNALS; s++) {
            int32_t count = 0;
            for (int32_t k = 0; k < m->thr_len; k++) count += m->pinned[s][k];
            size_t len = strlen(where);
            if (count)
                snprintf(where + len, sizeof where - len, "%s%s at %ld", len ? ", " : "",
                         signal_names[s], (long)count);
        }
        fmu_log(inst, fmi2Warning,
                "signature '%s' has drifted more than drift_total_max=%g bands from its "
                "commissioned curves (%s indices): service; the commissioned threshold applies "
                "there and is not adapted; relearn (mode 3)",
                m->sig_path, m->drift_total_max, where);
    }
    for (int s = 0; s < N_SIGNALS; s++) m->near_count[s] = m->near[s] = 0;

    /* FeekfEKF: x0 = (C0, 0, 0), P0 = diag(P0_C, P0_OMEGA_DOT, P0_OMEGA); ForceKF: F0, P0_F */
    m->ekf = (KinematicFilter){FEEKF_C0, 0.0, 0.0, FEEKF_P0_C, 0.0, 0.0, FEEKF_P0_OMEGA_DOT, 0.0,
                               FEEKF_P0_OMEGA};
    m->force = (KinematicFilter){FEEKF_F0, 0.0, 0.0, FEEKF_P0_F, 0.0, 0.0, FEEKF_P0_OMEGA_DOT, 0.0,
                                 FEEKF_P0_OMEGA};
    m->k = 0;
    m->n_fault_samples = 0;
    m->gate_n = 0;
    m->overflow = 0;
    m->buf_len = 0;
    m->travel = 0.0;
    m->moved = 0;
    m->drive_on = 0;
    m->blank = 0;
    m->bin = -1;
    m->dwell = -1;
    m->index = -1;
    for (int s = 0; s < N_SIGNALS; s++) m->deb_count[s] = m->deb_flag[s] = 0;
    m->F_offset = 0.0;
    m->offset_n = 0;
    m->spread = FEEKF_SPREAD_CALM;
    m->force_band_factor = 1.0;
    m->F_slow = NAN;
    m->gust_level = 0.0;
    m->warned_step = 0;
    m->terminated = 0;

    m->c_hat = m->ekf.x1;
    m->F_hat = m->force.x1;
    double none[N_SIGNALS];
    for (int s = 0; s < N_SIGNALS; s++) none[s] = NAN;
    set_threshold_outputs(m, none);
    for (int s = 0; s < N_SIGNALS; s++) m->impact[s] = 0, m->t_detect[s] = -1.0;
    m->sensor_fault = 0;
    m->n_closings = m->sig_n_closings;
    m->initialized = 1;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------ the EKF */

/* FeekfEKF.predict: x and P over one sample with drive force u [N] (eq. 5, 6). */
static void ekf_predict(ModelData *m, double u) {
    KinematicFilter *f = &m->ekf;
    double c = f->x1, wd = f->omega_dot, w = f->omega, Ts = m->Ts, J = m->J;
    double f21 = -w / J;
    double f23 = -c / J;
    double p11 = f->p11, p12 = f->p12, p13 = f->p13, p22 = f->p22, p23 = f->p23, p33 = f->p33;
    double n20 = f21 * p11 + f23 * p13;
    double n22 = f21 * p13 + f23 * p33;
    double n21 = f21 * p12 + f23 * p23;
    double n31 = Ts * p22 + p23;
    double n32 = Ts * p23 + p33;
    f->p12 = n20;
    f->p13 = Ts * p12 + p13;
    f->p22 = f21 * n20 + f23 * n22 + m->Q_omega_dot;
    f->p23 = Ts * n21 + n22;
    f->p33 = Ts * n31 + n32 + m->Q_omega;
    f->p11 = p11 + m->Q_c;
    f->omega_dot = (u - c * w) / J;
    f->omega = w + Ts * wd;
}

/* ForceKF.predict: P = F P F^T + Q with F = [[1, 0, 0], [-1/J, 0, 0], [0, Ts, 1]]. */
static void force_predict(ModelData *m, double u) {
    KinematicFilter *f = &m->force;
    double Ts = m->Ts, f21 = -1.0 / m->J;
    double p11 = f->p11, p12 = f->p12, p13 = f->p13, p22 = f->p22, p23 = f->p23;
    f->p22 = f21 * f21 * p11 + m->Q_omega_dot;
    f->p33 = Ts * Ts * p22 + 2.0 * Ts * p23 + f->p33 + m->Q_omega;
    f->p23 = f21 * (Ts * p12 + p13);
    f->p12 = f21 * p11;
    f->p13 = Ts * p12 + p13;
    f->p11 = p11 + m->Q_F;
    double wd = f->omega_dot;
    f->omega_dot = (u - f->x1) / m->J;
    f->omega += Ts * wd;
}

/* _KinematicFilter._update_speed_only: H = [0 0 1]. */
static int update_speed_only(const ModelData *m, KinematicFilter *f, double z_omega) {
    double p11 = f->p11, p12 = f->p12, p13 = f->p13, p22 = f->p22, p23 = f->p23, p33 = f->p33;
    double r2 = m->R_omega;
    double s = p33 + r2;
    if (!(s > 0.0)) return 0;
    double k1 = p13 / s, k2 = p23 / s, k3 = p33 / s;
    double y = z_omega - f->omega;
    double a33 = 1.0 - k3;
    double m11 = p11 - k1 * p13;
    double m12 = p12 - k1 * p23;
    double m13 = p13 - k1 * p33;
    double m22 = p22 - k2 * p23;
    double m23 = p23 - k2 * p33;
    double m33 = a33 * p33;
    double n11 = m11 - k1 * m13 + r2 * k1 * k1;
    double n12 = m12 - k2 * m13 + r2 * k1 * k2;
    double n13 = a33 * m13 + r2 * k1 * k3;
    double n22 = m22 - k2 * m23 + r2 * k2 * k2;
    double n23 = a33 * m23 + r2 * k2 * k3;
    double n33 = a33 * m33 + r2 * k3 * k3;
    double x1 = f->x1 + k1 * y;
    if (!isfinite(x1 + n11 + n22 + n33)) return 0;
    f->x1 = x1;
    f->omega_dot += k2 * y;
    f->omega += k3 * y;
    f->p11 = n11, f->p12 = n12, f->p13 = n13, f->p22 = n22, f->p23 = n23, f->p33 = n33;
    return 1;
}

/* _KinematicFilter.update: correct with measured acceleration [m/s2] and speed [m/s], Joseph
 * form; the same for the FEEKF and the force filter (same H, same R). */
static int filter_update(const ModelData *m, KinematicFilter *f, double z_omega_dot,
                         double z_omega) {
    if (!m->use_accelerometer) return update_speed_only(m, f, z_omega);
    double p11 = f->p11, p12 = f->p12, p13 = f->p13, p22 = f->p22, p23 = f->p23, p33 = f->p33;
    double r1 = m->R_omega_dot, r2 = m->R_omega;
    double s11 = p22 + r1;
    double s12 = p23;
    double s22 = p33 + r2;
    double det = s11 * s22 - s12 * s12;
    if (!(det > 0.0)) return 0;
    double i11 = s22 / det;
    double i12 = -s12 / det;
    double i22 = s11 / det;
    double k11 = p12 * i11 + p13 * i12;
    double k12 = p12 * i12 + p13 * i22;
    double k21 = p22 * i11 + p23 * i12;
    double k22 = p22 * i12 + p23 * i22;
    double k31 = p23 * i11 + p33 * i12;
    double k32 = p23 * i12 + p33 * i22;
    double y1 = z_omega_dot - f->omega_dot;
    double y2 = z_omega - f->omega;
    double a22 = 1.0 - k21;
    double a33 = 1.0 - k32;
    double m11 = p11 - k11 * p12 - k12 * p13;
    double m12 = p12 - k11 * p22 - k12 * p23;
    double m13 = p13 - k11 * p23 - k12 * p33;
    double m22 = a22 * p22 - k22 * p23;
    double m23 = a22 * p23 - k22 * p33;
    double m32 = -k31 * p22 + a33 * p23;
    double m33 = -k31 * p23 + a33 * p33;
    double n11 = m11 - k11 * m12 - k12 * m13 + r1 * k11 * k11 + r2 * k12 * k12;
    double n12 = a22 * m12 - k22 * m13 + r1 * k11 * k21 + r2 * k12 * k22;
    double n13 = -k31 * m12 + a33 * m13 + r1 * k11 * k31 + r2 * k12 * k32;
    double n22 = a22 * m22 - k22 * m23 + r1 * k21 * k21 + r2 * k22 * k22;
    double n23 = -k31 * m22 + a33 * m23 + r1 * k21 * k31 + r2 * k22 * k32;
    double n33 = -k31 * m32 + a33 * m33 + r1 * k31 * k31 + r2 * k32 * k32;
    double x1 = f->x1 + k11 * y1 + k12 * y2;
    if (!isfinite(x1 + n11 + n22 + n33)) return 0;
    f->x1 = x1;
    f->omega_dot += k21 * y1 + k22 * y2;
    f->omega += k31 * y1 + k32 * y2;
    f->p11 = n11, f->p12 = n12, f->p13 = n13, f->p22 = n22, f->p23 = n23, f->p33 = n33;
    return 1;
}

/* ------------------------------------------------------------------------- the detector */

/* Detector.step's per-index statistics of the closing: the bins skipped in travel from
 * fill_from take this sample's value; the sample enters its index (Welford). Returns 0 past the
 * buffer (the closing is then not learned). */
static int buffer_sample(FmuInstance *inst, ModelData *m, int64_t fill_from, int64_t idx,
                         const double e[N_SIGNALS], const int watched[N_SIGNALS]) {
    if (idx >= FEEKF_MAX_SAMPLES) {
        if (!m->overflow)
            fmu_log(inst, fmi2Warning,
                    "closing longer than %d signature indices: the rest is not buffered and the "
                    "closing will not enter the signature",
                    FEEKF_MAX_SAMPLES);
        m->overflow = 1;
        return 0;
    }
    for (int64_t i = m->buf_len; i <= idx; i++) {
        m->buf_n[i] = 0;
        for (int s = 0; s < N_SIGNALS; s++) m->buf[s][i] = m->buf_M2[s][i] = 0.0;
        for (int s = 0; s < N_SIGNALS; s++) m->buf_watched[s][i] = 0;
    }
    if (idx >= m->buf_len) m->buf_len = (int32_t)idx + 1;
    if (fill_from >= 0) {
        const int64_t base = (int64_t)m->start_samples + m->dwell_samples;
        for (int64_t i = base + fill_from; i < idx; i++)
            if (!m->buf_n[i]) {
                m->buf_n[i] = 1;
                for (int s = 0; s < N_SIGNALS; s++)
                    m->buf[s][i] = e[s], m->buf_watched[s][i] = (unsigned char)watched[s];
            }
    }
    const int32_t n = ++m->buf_n[idx];
    for (int s = 0; s < N_SIGNALS; s++)
        if (watched[s]) m->buf_watched[s][idx] = 1;
    for (int s = 0; s < N_SIGNALS; s++) {
        double d = e[s] - m->buf[s][idx];
        double mb = m->buf[s][idx] + d / (double)n;
        m->buf[s][idx] = mb;
        m->buf_M2[s][idx] += d * (e[s] - mb);
    }
    return 1;
}

static void sensor_fault(FmuInstance *inst, ModelData *m, int64_t k, double t, const char *why) {
    int first = !m->sensor_fault;
    m->sensor_fault = 1;
    m->n_fault_samples++;
    for (int s = 0; s < N_SIGNALS; s++) m->deb_count[s] = 0;
    if (first)
        fmu_log(inst, fmi2Warning,
                "sensor fault at t=%.6g s (sample %lld): %s (i_m=%.17g A, omega_m=%.17g rad/s, "
                "a_l=%.17g m/s2); estimate held, closing excluded from the signature",
                t, (long long)k, why, m->i_m, m->omega_m, m->a_l);
}

/* Debouncer.step on an unlatched flag: returns 1 on the sample where the flag is raised. */
static int debounce(ModelData *m, int s, int over) {
    if (over) {
        if (++m->deb_count[s] >= m->debounce) {
            m->deb_flag[s] = 1;
            return 1;
        }
    } else {
        m->deb_count[s] = 0;
    }
    return 0;
}

/* ------------------------------------------------------------- the stages of detector_step */

/* The stages of Detector.step (feekf_fmu/detector.py: Detector._stage_<name>), in its order,
 * under the same names: validity, glitch gate, filters, index, drive cut, offset, spread, net,
 * statistics, residuals (mode 2), flags. */

/* Validity: whether the sample's inputs are plausible. An input outside its absolute range (or
 * not finite: NaN fails every comparison) is a sensor fault: no sensor of the gate reads it. */
static int stage_validity(const ModelData *m) {
    const double i_m = m->i_m, omega_m = m->omega_m, a_l = m->a_l;
    return -FEEKF_I_ABS_MAX <= i_m && i_m <= FEEKF_I_ABS_MAX && -FEEKF_OMEGA_ABS_MAX <= omega_m &&
           omega_m <= FEEKF_OMEGA_ABS_MAX &&
           (!m->use_accelerometer || (-FEEKF_A_ABS_MAX <= a_l && a_l <= FEEKF_A_ABS_MAX));
}

/* Glitch gate: the current and speed the filters take. A one-sample glitch would enter the EKF
 * as a force or speed impulse and hold c over its band longer than the debounce: a sample that
 * jumps beyond the slew limit from the value used last and from each of the two previous raw
 * samples is replaced by the value used last, for that sample only (a real step passes one
 * sample late; the return after a glitch small enough to pass is not held). The baselines keep
 * the raw signals. */
static void stage_glitch_gate(ModelData *m, double *i_ekf, double *omega_ekf) {
    const double i_m = m->i_m, omega_m = m->omega_m;
    double *g = m->gate;
    if (!m->gate_n) {
        g[0] = g[2] = g[4] = i_m, g[1] = g[3] = g[5] = omega_m;
        m->gate_n = 1;
    }
    const double di = FEEKF_I_SLEW_MAX * m->Ts, dw = FEEKF_OMEGA_SLEW_MAX * m->Ts;
    *i_ekf =
        (fabs(i_m - g[0]) > di && fabs(i_m - g[2]) > di && fabs(i_m - g[4]) > di) ? g[0] : i_m;
    *omega_ekf =
        (fabs(omega_m - g[1]) > dw && fabs(omega_m - g[3]) > dw && fabs(omega_m - g[5]) > dw)
            ? g[1] : omega_m;
    g[4] = g[2], g[5] = g[3];
    g[0] = *i_ekf, g[1] = *omega_ekf, g[2] = i_m, g[3] = omega_m;
}

/* Filters: the FEEKF and the force filter update with z(k) = (a_l, tau*omega_m), then predict
 * with u(k) = K_t*i_m/tau (eq. 5-7); c(k|k) and F_r(k|k) become c_hat and F_hat. Returns why
 * the sample is a sensor fault (an update not finite), else NULL. */
static const char *stage_filters(ModelData *m, double u, double z_omega, double a_l) {
    if (!filter_update(m, &m->ekf, a_l, z_omega)) return "EKF update not finite";
    if (!filter_update(m, &m->force, a_l, z_omega)) return "force filter update not finite";
    m->c_hat = m->ekf.x1;
    m->F_hat = m->force.x1;
    ekf_predict(m, u);
    force_predict(m, u);
    return NULL;
}

/* Index: where the leaf is, the index of sample k in the signature. The travel is the raw speed
 * integrated (the resolver angle); the bin never goes back; where position does not advance,
 * time does: the start, then a dwell once the leaf stands still in a bin. *fill_from: the first
 * travel bin this sample reached where it skipped bins, -1: none. */
static int64_t stage_index(ModelData *m, int64_t k, double omega_m, double v, int64_t *fill_from) {
    double travel = m->travel + m->tau * omega_m * m->Ts;
    m->travel = travel;
    int64_t idx;
    *fill_from = -1;
    if (!m->moved && travel >= m->signature_resolution) m->moved = 1;
    if (k < m->start_samples || !m->moved) {
        idx = k < m->start_samples ? k : m->start_samples - 1;
    } else {
        double bins = travel / m->signature_resolution;
        int64_t b = bins < 1e15 ? (int64_t)bins : (int64_t)1e15;
        if (b > m->bin) {
            *fill_from = m->bin >= 0 ? m->bin + 1 : b;
            m->bin = b;
            m->dwell = -1;
        } else if (m->dwell < 0 && -m->v_still < v && v < m->v_still) {
            m->dwell = 0;
        }
        if (m->dwell >= 0) {
            int64_t dwell = m->dwell;
            idx = m->start_samples + (dwell < m->dwell_samples ? dwell : m->dwell_samples - 1);
            m->dwell = dwell + 1;
        } else {
            idx = (int64_t)m->start_samples + m->dwell_samples + m->bin;
        }
    }
    if (idx > INT32_MAX - 1) idx = INT32_MAX - 1;
    m->index = (int32_t)idx;
    return idx;
}

/* Drive cut: returns whether the force method is blanked; *held: whether the leaf is held. The
 * blanking is believed only while the drive stays cut: at most cut_blanking, and no longer than
 * the second sample in a row on which the drive pushes again (a drive braking against a
 * tailwind passes through zero at a contact and pushes on; a cut drive does not). A leaf
 * standing still with its drive cut holds the weather on its brake and end stop: the drive sees
 * none of the offset there, nor does the force method look at it (a drive that does not push
 * crushes nothing; detector.py). */
static int stage_drive_cut(ModelData *m, double u, double v, int *held) {
    const int drive_on = u >= m->F_drive_min || u <= -m->F_drive_min;
    if (drive_on) {
        if (m->drive_on) m->blank = 0;
    } else if (m->drive_on && -m->v_min < v && v < m->v_min) { /* cut where it is cut: crawling */
        m->blank = m->blank_samples;
    }
    m->drive_on = drive_on;
    const int blank = m->blank > 0;
    if (blank) m->blank--;
    *held = !drive_on && -m->v_still < v && v < m->v_still;
    return blank;
}

/* Offset: the closing's own resisting force dF [N] (F_offset) after this sample, estimated from
 * the force method's residual F_r - mean once the leaf moves, removed from every method through
 * the model (stage_net). thr_F, mean_F: the force signature at this index (NaN: none). */
static double stage_offset(ModelData *m, double F, double v, double thr_F, double mean_F) {
    double dF = m->F_offset;
    if (m->offset_window && m->moved && mean_F == mean_F) {
        int64_t n = ++m->offset_n;
        double d = F - mean_F - dF;
        if (n <= m->offset_window) { /* the mean residual of the first samples */
            dF += d / (double)n;
        } else { /* then slowly, clipped to part of the band: an impact barely moves it */
            if (thr_F == thr_F) d = clamp_abs(d, FEEKF_OFFSET_CLIP * (thr_F - mean_F));
            if (v > m->v_still) { /* in travel, and in time below the floor; not standing */
                /* the floor as far as the closing is gusty: none in calm weather */
                const double w_level = m->gust_level / FEEKF_GUST_LEVEL_FULL;
                const double w = w_level < 1.0 ? w_level : 1.0;
                const double floor_v = m->offset_speed_floor * w;
                const double g = (v > floor_v ? v : floor_v) * m->offset_gain;
                const double step = (g < 1.0 ? g : 1.0) * d;
                /* the physical bounds: what the weather can change per travel, and per time in
                 * gusts (feekf_fmu.params OFFSET_SLOPE_MAX, OFFSET_RATE_MAX), whatever the gain */
                double lim = FEEKF_OFFSET_SLOPE_MAX * v * m->Ts;
                const double lim_t = FEEKF_OFFSET_RATE_MAX * w * m->Ts;
                if (lim_t > lim) lim = lim_t;
                dF += clamp_abs(step, lim);
            }
        }
        dF = clamp_abs(dF, m->offset_max);
        m->F_offset = dF;
    }
    return dF;
}

/* Spread: what the offset does not follow of a gust widens the force band: the low-pass spread
 * of the squared residual k*(F_r - dF - mean)/band puts sqrt(spread/SPREAD_CALM), at most
 * force_band_max, on the band; gust_level is that of the offset's own wander. Returns the force
 * method's threshold at this index, mean + factor*(threshold - mean). */
static double stage_spread(ModelData *m, double F, double dF, double thr_F, double mean_F,
                           int moving, int blank) {
    double factor = m->force_band_factor;
    if (moving && !blank && m->moved && thr_F == thr_F && mean_F == mean_F) {
        const double band = thr_F - mean_F;
        if (band > 0.0) {
            const double z = m->k_factor[SIG_FORCE] * (F - dF - mean_F) / band;
            const double z2_max = m->k_factor[SIG_FORCE] * m->k_factor[SIG_FORCE];
            const double z2 = z * z > z2_max ? z2_max : z * z;
            m->spread += m->spread_gain * (z2 - m->spread);
            factor = m->spread > FEEKF_SPREAD_CALM ? sqrt(m->spread / FEEKF_SPREAD_CALM) : 1.0;
            if (factor > m->force_band_max) factor = m->force_band_max;
            m->force_band_factor = factor;
            if (m->offset_n > m->offset_window) { /* the gust level: the offset's own wander */
                m->F_slow = m->F_slow != m->F_slow ? dF : m->F_slow + m->spread_gain * (dF - m->F_slow);
                const double zw = m->k_factor[SIG_FORCE] * (dF - m->F_slow) / band;
                const double zw2 = zw * zw > z2_max ? z2_max : zw * zw;
                m->gust_level += m->spread_gain * (zw2 - m->gust_level);
            }
        }
    }
    return factor != 1.0 && thr_F == thr_F && mean_F == mean_F
               ? mean_F + factor * (thr_F - mean_F) : thr_F;
}

/* Net: each method's signal net of the offset dF, one resisting force seen through each model
 * (c by dF/v, T_m by dF*tau, F_r by dF; the deceleration of a speed-controlled leaf does not see
 * it); a held leaf has none (stage_drive_cut). */
static void stage_net(const ModelData *m, double c, double F, double dF, double v, int moving,
                      int held, double net[N_SIGNALS]) {
    if (held) dF = 0.0;
    const double T_m = m->K_t * m->i_m;
    const double dec = m->use_accelerometer ? -m->a_l : NAN;
    net[SIG_FEEKF] = moving && v > 0.0 ? c - dF / v : c;
    net[SIG_MOTOR] = T_m - dF * m->tau;
    net[SIG_INERTIAL] = dec;
    net[SIG_FORCE] = F - dF;
}

/* Statistics: watched[s], whether each method watches this sample, for learning: as its flag
 * does (the speed mask, the blanking, the FEEKF once armed), once the offset estimate has its
 * window; then the sample enters this closing's per-index buffer (buffer_sample, Welford). */
static void stage_statistics(FmuInstance *inst, ModelData *m, int64_t fill_from, int64_t idx,
                             const double net[N_SIGNALS], int moving, int blank,
                             int watched[N_SIGNALS]) {
    const int settled = m->moved && (!m->offset_window || m->offset_n > m->offset_window);
    watched[SIG_FEEKF] = settled && moving && m->sig_armed;
    watched[SIG_MOTOR] = settled && moving;
    watched[SIG_INERTIAL] = settled && moving;
    watched[SIG_FORCE] = settled && !blank;
    if (!m->overflow) buffer_sample(inst, m, fill_from, idx, net, watched);
}

/* Residuals (Detector._stage_residuals, mode 2): each method's samples in a row at
 * merge_residual_max of its band or more, where it compares with its signature's threshold as
 * the flag does; once they reach debounce the method does not learn the closing. */
static void stage_residuals(ModelData *m, int64_t idx, const double net[N_SIGNALS], double thr_F,
                            const int watched[N_SIGNALS], int blank) {
    const int in_thr = idx < m->thr_len, in_sig = idx < m->sig_len;
    for (int s = 0; s < N_SIGNALS; s++) {
        if (m->near[s]) continue;
        double thr;
        if (s == SIG_FORCE) {
            if (blank) continue; /* not looked at: neither counts nor resets */
            thr = thr_F;
        } else {
            thr = in_thr ? m->thr[s][idx] : NAN;
        }
        const double mean = in_sig ? m->mean_use[s][idx] : NAN;
        const int near = watched[s] && thr == thr && mean == mean && thr > mean &&
                         fabs(net[s] - mean) / (thr - mean) >= m->merge_residual_max;
        if (near) {
            if (++m->near_count[s] >= m->debounce) m->near[s] = 1;
        } else {
            m->near_count[s] = 0;
        }
    }
}

/* Flags: each method's signal against mean + k*std at this index, and the debounce; still: the
 * force method does not look at this sample (blanked or held, stage_drive_cut). */
static void stage_flags(ModelData *m, int64_t idx, const double net[N_SIGNALS], double thr_F,
                        double c, double F, int moving, int still, double t) {
    const int in_thr = idx < m->thr_len;
    double thr[N_SIGNALS];
    for (int s = 0; s < N_SIGNALS; s++) {
        const double t_s = s == SIG_FORCE ? thr_F : (in_thr ? m->thr[s][idx] : NAN);
        const double e = net[s];
        thr[s] = t_s;
        if (m->deb_flag[s]) continue;
        int over;
        if (s == SIG_FORCE) { /* no speed mask; F_max wherever there is no threshold */
            if (still) {
                continue; /* the drive is cut: not looked at (debounce held) */
            } else if (t_s != t_s) {
                over = F > m->F_max;
            } else if (m->moved || !m->offset_window) {
                over = e > t_s;
            } else { /* before the leaf moves: up to offset_max over, at most up to F_max */
                double raised = t_s + m->offset_max;
                over = e > (t_s > m->F_max ? t_s : (raised < m->F_max ? raised : m->F_max));
            }
        }
        else if (s == SIG_FEEKF && !m->sig_armed) /* before arming: c against c_max */
            over = moving && c > m->c_max;
        else
            over = moving && e > t_s;
        if (debounce(m, s, over)) m->impact[s] = 1, m->t_detect[s] = t;
    }
    set_threshold_outputs(m, thr);
}

/* Detector.step: one sample through the stages above. */
static void detector_step(FmuInstance *inst, ModelData *m, double t) {
    const int64_t k = m->k;
    m->k = k + 1;
    if (!stage_validity(m)) {
        sensor_fault(inst, m, k, t, "input not finite or outside plausible range");
        return;
    }
    double i_ekf, omega_ekf;
    stage_glitch_gate(m, &i_ekf, &omega_ekf);
    const double u = m->K_t * i_ekf / m->tau; /* the drive's force u(k) on the leaf [N] */
    const char *why = stage_filters(m, u, m->tau * omega_ekf, m->a_l);
    if (why) {
        sensor_fault(inst, m, k, t, why);
        return;
    }
    /* Valid samples after a sensor fault are still watched, as in feekf_fmu.detector. */
    const double c = m->c_hat, F = m->F_hat, v = m->tau * m->omega_m;
    int64_t fill_from;
    const int64_t idx = stage_index(m, k, m->omega_m, v, &fill_from);
    const int moving = v >= m->v_min;
    int held;
    const int blank = stage_drive_cut(m, u, v, &held);
    const double thr_F = idx < m->thr_len ? m->thr[SIG_FORCE][idx] : NAN;
    const double mean_F = idx < m->sig_len ? m->mean_use[SIG_FORCE][idx] : NAN;
    const double dF = stage_offset(m, F, v, thr_F, mean_F);
    const double thr_F_band = stage_spread(m, F, dF, thr_F, mean_F, moving, blank);
    double net[N_SIGNALS];
    stage_net(m, c, F, dF, v, moving, held, net);
    int watched[N_SIGNALS];
    stage_statistics(inst, m, fill_from, idx, net, moving, blank, watched);
    if (m->mode == FEEKF_MODE_DETECT_AND_UPDATE)
        stage_residuals(m, idx, net, thr_F_band, watched, blank);
    stage_flags(m, idx, net, thr_F_band, c, F, moving, blank || held, t);
}

fmi2Status model_do_step(FmuInstance *inst, ModelData *m, double h) {
    if (!m->initialized) FAIL("doStep before initialisation");
    /* The shared step rule (fmu.h) on the Ts grid: a step of n Ts processes n samples, each on
     * the inputs the host set before the step (held, as the host holds them); a sub-tolerance
     * step processes none; a step off the grid is refused. */
    const int64_t n = fmu_grid_periods(inst, m->Ts, m->k, h, FEEKF_MAX_SAMPLES_PER_STEP,
                                       "sample period Ts");
    if (n < 0) return fmi2Error;
    if (n == 0) {
        fmu_log(inst, fmi2OK, "step of %.3g s ends on the current sample (t = %.17g s): no sample",
                h, fmu_start_time(inst) + model_time(m));
        return fmi2OK;
    }
    if (n != 1 && !m->warned_step) {
        m->warned_step = 1;
        fmu_log(inst, fmi2Warning,
                "communication step %.17g s is %lld samples of Ts=%.17g s; they are processed on "
                "the inputs held over the step",
                h, (long long)n, m->Ts);
    }
    for (int64_t j = 0; j < n; j++)
        detector_step(inst, m, fmu_start_time(inst) + model_time(m));
    return fmi2OK;
}

/* ------------------------------------------------------------------------------ terminate */

/* Welford/West update of one index of a signature's columns with the closing's x, v (x NaN: the
 * index keeps its statistics; past the old length a new index starts, weight 0 for NaN). */
static void merge_index(double *W, double *V2, double *mean, double *S, double *U, int32_t k,
                        int32_t n_old, double x, double v, double lam) {
    if (k >= n_old) {
        int ok = x == x;
        W[k] = ok ? 1.0 : 0.0, V2[k] = ok ? 1.0 : 0.0, mean[k] = ok ? x : 0.0;
        S[k] = 0.0, U[k] = ok ? v : 0.0;
        return;
    }
    if (x != x) return;
    double w = lam * W[k] + 1.0;
    W[k] = w;
    V2[k] = lam * lam * V2[k] + 1.0;
    double mk = mean[k];
    double d = x - mk;
    mk += d / w;
    mean[k] = mk;
    S[k] = lam * S[k] + d * (x - mk);
    U[k] += (v - U[k]) / w;
}

/* Detector.merge_into_signature (the index being filled finished first): in the learn modes
 * (adapt 0) every signal into the learned and the commissioned columns; in detect and update
 * (adapt 1) the methods that may learn it (learner): where the commissioned signature has a
 * threshold, only at indices the method watched and not pinned, the mean's move limited to
 * drift_step_max bands, into the learned columns only; where it has none yet, commissioning
 * goes on, into both. The commissioned columns' entries past sig_len are zero, so they grow
 * with the learned ones. Then n_closings + 1, the commissioned one if it took anything. */
static void merge_closing(ModelData *m, int adapt, const int learner[N_SIGNALS]) {
    double lam = m->forgetting;
    int32_t n_old = m->sig_len, n_new = m->buf_len;
    int commissioned = !adapt;
    for (int s = 0; s < N_SIGNALS; s++) {
        for (int32_t k = 0; k < n_new; k++) {
            const int32_t n = m->buf_n[k];
            double x = n ? m->buf[s][k] : NAN, v = n ? m->buf_M2[s][k] / (double)n : NAN;
            int commission = !adapt;
            if (adapt && !learner[s]) {
                x = NAN;
            } else if (adapt && x == x) {
                const double b = k < m->thr_len ? m->band_com[s][k] : NAN;
                if (b != b) { /* no commissioned threshold here yet: commissioning */
                    commission = commissioned = 1;
                } else if (!m->buf_watched[s][k] || m->pinned[s][k]) {
                    x = NAN;
                } else { /* the mean moves by (x - m) / w: x limited to m +- step * w */
                    const double mk = m->sig_mean[s][k];
                    const double lim = m->drift_step_max * b * (lam * m->sig_W[s][k] + 1.0);
                    const double hi = mk + lim, lo = mk - lim;
                    x = x > hi ? hi : (x < lo ? lo : x);
                }
            }
            if (commission)
                merge_index(m->com_W[s], m->com_V2[s], m->com_mean[s], m->com_S[s],
                            m->com_within[s], k, n_old, x, v, lam);
            merge_index(m->sig_W[s], m->sig_V2[s], m->sig_mean[s], m->sig_S[s],
                        m->sig_within[s], k, n_old, x, v, lam);
        }
    }
    if (n_new > n_old) m->sig_len = n_new;
    m->sig_n_closings++;
    if (commissioned) m->com_n_closings++;
}

fmi2Status model_terminate(FmuInstance *inst, ModelData *m) {
    if (!m->initialized || m->terminated || m->mode == FEEKF_MODE_DETECT) return fmi2OK;
    m->terminated = 1; /* a closing enters the signature at most once */
    char error[1024];
    int written = 0;
    int impact = 0;
    for (int s = 0; s < N_SIGNALS; s++) impact = impact || m->impact[s];
    /* detect and update merges per method (merge_closing) */
    const int adapt = m->mode == FEEKF_MODE_DETECT_AND_UPDATE;
    int learner[N_SIGNALS], learners = 0;
    for (int s = 0; s < N_SIGNALS; s++)
        learners += learner[s] = !m->deb_flag[s] && !m->near[s];
    if (m->k == 0 || m->sensor_fault || (adapt ? !learners : impact) || m->overflow) {
        if (m->k == 0)
            fmu_log(inst, fmi2OK, "no sample processed: signature not updated");
        else
            fmu_log(inst, fmi2Warning, "closing with %s: signature '%s' not updated",
                    m->sensor_fault ? "a sensor fault"
                    : m->overflow   ? "more samples than the native build buffers"
                    : adapt         ? "no method that may learn it (each flagged it or came "
                                      "within merge_residual_max of its threshold)"
                                    : "an impact",
                    m->sig_path);
        /* it still ends a chain: closings merged before it are written as due */
        if (!signature_flush(m->sig_path, m->signature_write_every, &written, error,
                             sizeof error))
            FAIL("%s", error);
        if (written) fmu_log(inst, fmi2OK, "signature '%s' written", m->sig_path);
        return fmi2OK;
    }
    merge_closing(m, adapt, learner);
    SignatureParameters p;
    learned_with(m, &p);
    /* a relearn is written at once: the old signature is gone from the file */
    if (!signature_store(m->sig_path, &p, m,
                         m->mode == FEEKF_MODE_RELEARN ? 1 : m->signature_write_every, &written,
                         error, sizeof error))
        FAIL("%s", error);
    m->n_closings = m->sig_n_closings; /* only a stored closing is counted, as the Python build */
    fmu_log(inst, fmi2OK, "signature '%s' updated: %d closings%s", m->sig_path, m->n_closings,
            written ? "" : " (in memory; the file is written every signature_write_every)");
    return fmi2OK;
}
