/* FeekfDetectorNative: the FEEKF impact detector of feekf_fmu/ in C, on the shared FMI plumbing.
 *
 * The same variables as the pythonfmu build (names, types, units, causality, defaults): the
 * variable table is feekf_fmu/variables.py, from which build_fmu.py generates variables.c and
 * modelDescription.xml; the compiler checks every field named there exists here, with its type.
 * The defaults that are not FMI variables (initial EKF state, plausibility limits, the signature
 * file's format name and version) come from feekf_fmu/params.py and feekf_fmu/signature.py
 * through the generated feekf_params.h. Behaviour: feekf_fmu/detector.py, ekf.py, signature.py
 * and slave.py, transcribed operation by operation (tested sample for sample to 1e-9).
 *
 * The struct is flat (no pointers), so the FMU state is a plain copy. A closing's buffered
 * signals, the signature statistics and the threshold curves are fixed-size arrays of
 * FEEKF_MAX_SAMPLES indices: the start's time-indexed samples and then one per travel bin, so a
 * 14.1 m travel at the default 0.5 mm bins. That makes ModelData about 14.5 MB; fmi2GetFMUstate copies it
 * (about 1.5 ms), fmi2Reset clears only their entries below the fill counters (buffers.c). A
 * longer closing is processed (estimate, flags) but never learned.
 */
#ifndef FEEKF_DETECTOR_NATIVE_MODEL_H
#define FEEKF_DETECTOR_NATIVE_MODEL_H

#include <stdint.h>

#define FMU_HAS_TERMINATE 1     /* model_terminate merges the closing and writes the file */
#define FMU_HAS_BUFFERS 1       /* model_buffers (buffers.c): a reset clears what closings used */
#define FMU_NONFINITE_INPUTS 1  /* NaN / inf inputs reach the detector: a sensor fault */

#define FEEKF_MAX_SAMPLES 30000 /* samples per closing and per signature */
#define FEEKF_MAX_SAMPLES_PER_STEP 10000000LL /* refuse steps that would hang the host */
#define FEEKF_PATH_MAX 4096     /* bytes of signature_file, terminating NUL included */

/* SIG_FEEKF, SIG_MOTOR, ..., N_SIGNALS: the methods of feekf_fmu/methods.py, in its order,
 * generated into feekf_params.h with their names (FEEKF_SIGNAL_NAMES). */
#include "feekf_params.h"

/* The physical bounds of the offset estimate's low-pass, feekf_fmu/params.py's OFFSET_SLOPE_MAX
 * [N/m] and OFFSET_RATE_MAX [N/s] (tests/test_force_safety.py checks they are equal; they belong
 * in the generated feekf_params.h, whose generator, system/build/models.py, is another module's). */
#define FEEKF_OFFSET_SLOPE_MAX 5000.0
#define FEEKF_OFFSET_RATE_MAX 250.0

/* The state and covariance of the FEEKF and of the force filter (feekf_fmu.ekf): x = (x1,
 * omega_dot, omega), x1 = c [N.s/m] or F_r [N]; P symmetric, six entries. */
typedef struct {
    double x1, omega_dot, omega;
    double p11, p12, p13, p22, p23, p33;
} KinematicFilter;

typedef struct {
    /* inputs */
    double i_m;
    double omega_m;
    double a_l;
    /* parameters */
    double K_t;
    double tau;
    double J;
    double Ts;
    double Q_c;
    double Q_omega_dot;
    double Q_omega;
    double R_omega_dot;
    double R_omega;
    double Q_F;
    int use_accelerometer;
    double k_factor[N_SIGNALS]; /* k_<method>, by method (the SIG_* enum) */
    int debounce;
    int std_window;
    double v_min;
    double c_max;
    double F_max;
    double F_drive_min;
    double cut_blanking;
    int n_min;
    double forgetting;
    double signature_resolution;
    double start_duration;
    double dwell_duration;
    double v_still;
    int offset_window;
    double offset_distance;
    double offset_speed_floor;
    double offset_max;
    double spread_time_constant;
    double force_band_max;
    int mode;
    char signature_file[FEEKF_PATH_MAX];
    int signature_write_every;  /* merged closings kept in memory before the file is written */
    double merge_residual_max;  /* detect and update: the fraction of the band that bars learning */
    double drift_step_max;      /* detect and update: move of the mean per closing [bands] */
    double drift_total_max;     /* beyond it the commissioned threshold applies [bands] */
    /* outputs */
    double c_hat;
    double F_hat;
    double travel;
    double F_offset;
    double force_band_factor;
    double gust_level;
    /* threshold_<method>, impact_<method>, t_detect_<method>, armed_<method>, by method (the
     * SIG_* enum); the variable table maps each element to its value reference
     * (feekf_fmu/variables.py C_MEMBERS) */
    double threshold[N_SIGNALS];
    int impact[N_SIGNALS];
    double t_detect[N_SIGNALS];
    int sensor_fault;
    int n_closings;
    int armed[N_SIGNALS];
    int service;                /* drift_total_max passed somewhere (docs/learning.md) */
    int service_method[N_SIGNALS]; /* the same, per method */

    /* ---- internal state ---- */
    /* time: k * Ts since the start time, k the samples processed (the step rule of fmu.h) */
    int warned_step;
    int initialized;
    int terminated;
    char sig_path[FEEKF_PATH_MAX]; /* absolute path of the signature file */
    KinematicFilter ekf;         /* the FEEKF, x1 = c */
    KinematicFilter force;       /* the force filter, x1 = F_r */
    /* detector */
    int64_t k;                   /* samples processed this closing: the time is k * Ts */
    int sig_armed;               /* the signature holds n_min closings or more */
    int n_fault_samples;
    int gate_n;                  /* 0 until the first accepted sample */
    double gate[6];              /* i_m, omega_m the EKF used last; the two previous raw i_m, omega_m */
    int deb_count[N_SIGNALS];
    int deb_flag[N_SIGNALS];
    int overflow;                /* closing longer than FEEKF_MAX_SAMPLES indices */
    /* where the leaf is (feekf_fmu.detector): travel [m] is an output; left the first bin?
     * the bin reached (-1 before), the samples of the current dwell (-1: none) */
    int start_samples;           /* start_duration and dwell_duration in samples (samples_of) */
    int drive_on;                /* the drive pushed at the last sample (|u| >= F_drive_min) */
    int64_t blank;               /* samples of the force method's blanking left after a cut */
    int64_t blank_samples;       /* cut_blanking in samples */
    double offset_gain;          /* Ts / offset_distance: the low-pass's gain per m/s of speed */
    int dwell_samples;
    int moved;
    int64_t bin;
    int64_t dwell;
    int32_t index;               /* index of the last sample in the signature, -1 before */
    int64_t offset_n;            /* samples the estimate of F_offset has seen */
    double spread;               /* the closing's mean squared force residual in signature stds */
    double spread_gain;          /* Ts / spread_time_constant, at most 1 */
    double F_slow;               /* the offset's own low-pass, NAN before it starts */
    /* signature in use: per-sample weighted running statistics of each signal, and the
     * commissioned signature (the learn modes' closings) in the same columns and length */
    int sig_n_closings;
    int com_n_closings;
    int32_t sig_len;
    int64_t sig_generation;      /* which signature of the process's cache sig_* is, 0: none */
    /* threshold curves mean + k*std, NaN where not armed; thr_len 0 when not armed (the
     * outputs never carry the NaN: threshold_* reads FEEKF_THRESHOLD_UNARMED, armed_* 0) */
    int32_t thr_len;
    /* sig_W to mean_use: contiguous rows of doubles below sig_len (one buffer, buffers.c) */
    double sig_W[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double sig_V2[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double sig_mean[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double sig_S[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double sig_within[N_SIGNALS][FEEKF_MAX_SAMPLES]; /* mean variance within the index */
    double com_W[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double com_V2[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double com_mean[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double com_S[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double com_within[N_SIGNALS][FEEKF_MAX_SAMPLES];
    /* the curves in use (feekf_fmu.detector.signature_curves): the mean per index, NaN where
     * none (the commissioned one where drift_total_max is passed); then, below thr_len, the
     * thresholds, the commissioned band threshold - mean (NaN where none) and whether
     * drift_total_max is passed there */
    double mean_use[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double thr[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double band_com[N_SIGNALS][FEEKF_MAX_SAMPLES];
    unsigned char pinned[N_SIGNALS][FEEKF_MAX_SAMPLES];
    /* this closing's signals net of the offset, per index: the samples there (buf_n), their
     * mean (buf) and M2 (Welford): c(k|k), T_m, -a_l, F_r(k|k); indices below buf_len */
    int32_t buf_len;
    int32_t buf_n[FEEKF_MAX_SAMPLES];
    double buf[N_SIGNALS][FEEKF_MAX_SAMPLES];
    double buf_M2[N_SIGNALS][FEEKF_MAX_SAMPLES];
    /* per method whether it watched a sample at the index once the offset estimate had its
     * window (mode 2 learns only those), and the samples in a row at merge_residual_max of the
     * band or more and whether they reached debounce (the method does not learn the closing) */
    unsigned char buf_watched[N_SIGNALS][FEEKF_MAX_SAMPLES];
    int near_count[N_SIGNALS];
    int near[N_SIGNALS];
} ModelData;

#endif
