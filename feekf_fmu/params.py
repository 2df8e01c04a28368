"""Default parameters of the FEEKF detector, in SI units, in the gate's linear frame.

One reference frame is used throughout: the gate's linear frame, ``x`` positive in the
closing direction, speed positive while closing.  The paper's rotational quantities map
onto it as follows (the transmission ratio ``tau`` is in m/rad):

* ``omega``      (paper)  -> leaf speed ``v = tau * omega_m``            [m/s]
* ``omega_dot``  (paper)  -> leaf acceleration ``a = a_l``               [m/s2]
  (eq. 9, ``omega_dot = a_l / tau``, becomes the identity in this frame)
* ``u = T_m / tau``       -> drive force, ``T_m = K_t * i_m`` (eq. 1/10)  [N]
* ``J``                   -> equivalent mass ``m_leaf + J_m / tau**2``     [kg]
* ``c``                   -> global viscous coefficient (eq. 4)          [N*s/m]

Every number below has a name; the FMU parameters, the tests and the docs take their
defaults from here.
"""
from __future__ import annotations

import math
from enum import IntEnum

# --- drive and plant (fixed interface with the plant FMU) ---------------------------
K_T = 0.12                 # motor torque constant [N*m/A]
TAU = 1.0e-3               # transmission ratio, pinion radius / gear ratio [m/rad]
J = 720.0                  # equivalent mass in the linear frame [kg]
TS = 1.0e-3                # sampling time [s]

# --- EKF noise covariances (eq. 8), diagonal ------------------------------------------
# Process noise: random walk of c lets the estimate follow c = F_coulomb / v + c_visc
# through the speed ramp and jump on an impact; acceleration and speed model errors.
Q_C = 1.0e3                # variance of w1, c random walk [(N*s/m)^2 per step]
Q_OMEGA_DOT = 1.0e-3       # variance of w2, acceleration model error [(m/s2)^2]
Q_OMEGA = 1.0e-9           # variance of w3, speed model error [(m/s)^2]
# Measurement noise: the accelerometer carries coloured rolling vibration of about
# 0.1 m/s2, so its variance is set well above the 0.02 m/s2 white noise.
R_OMEGA_DOT = 0.1          # variance of v1, acceleration channel [(m/s2)^2]
R_OMEGA = 4.0e-7           # variance of v2, speed channel [(m/s)^2]; resolver
                           # quantisation 1.5 rad/s * tau / sqrt(12) plus noise

# --- initial EKF state and covariance -------------------------------------------------
C0 = 600.0                 # initial c [N*s/m], nominal cruise value
P0_C = 1.0e6               # initial variance of c [(N*s/m)^2]
P0_OMEGA_DOT = 1.0         # initial variance of the acceleration [(m/s2)^2]
P0_OMEGA = 1.0e-6          # initial variance of the speed [(m/s)^2]

# --- force filter (the `force` method, ekf.ForceKF): x = (F_r, omega_dot, omega) -------------
# It shares Q22, Q33 and R with the FEEKF (same model errors, same sensors). Its random walk of
# F_r plays the part of the FEEKF's Q_C (at the cruise speed 0.2 m/s, Q_C = 1e3 (N*s/m)^2 is
# (sqrt(1e3) * 0.2)^2 = 40 N^2 of force per step). Chosen by replaying the campaign's closings
# (bench/tune_force.py, docs/detector.md): 600 N^2 gives 0 false alarms in 100 validation
# closings at K_FORCE = 4 with cruise latencies of about 9 ms (stiff) and 26 ms (soft); 40 N^2
# alarms on 3 of them, 4000 N^2 on 2, and is slower on soft contacts.
Q_F = 600.0                # variance of w1, F_r random walk [N^2 per step]
F0 = 0.0                   # initial F_r [N]: the leaf at rest, the drive off
P0_F = 1.0e6               # initial variance of F_r [N^2]

# --- signature and detection (section 4.3) --------------------------------------------
K_FEEKF = 5.0              # threshold = mean + k * std, FEEKF (c); see docs/detector.md
K_MOTOR = 2.5              # motor-side baseline (motor torque)
K_INERTIAL = 5.5           # pure-inertial baseline (deceleration -a_l)
K_FORCE = 4.0              # force method (resisting force F_r); see docs/detector.md
F_MAX = 600.0              # absolute limit on F_r where the force signature has no threshold [N]
# The drive's cut (the limit switch at the closed position, the drive switched off at rest after a
# reversal) makes the force filter's estimate swing by some 300 N, more when a headwind made the
# drive push harder: the force method does not look at the samples of the cut, for at most
# CUT_BLANKING. What the detector sees of the drive is its force |K_t*i_m/tau| (the detector has no
# other input from the drive), and the world can take that force to zero too: a drive braking
# against a tailwind or a person pushing the leaf along the closing passes through zero at every
# contact. So a cut is believed only where the drive is cut, and only while it stays cut:
# * it begins where the drive's force falls below F_DRIVE_MIN while the leaf crawls (measured speed
#   below v_min: the limit switch cuts at the 0.01 m/s creep, the reversal's end at rest); in the
#   cruise a fall of the drive's force is the world's, never blanked;
# * it ends on the second sample in a row on which the drive pushes F_DRIVE_MIN or more again (a
#   drive that pushes is not cut; two samples, so that the current's noise, 6 N rms as a force,
#   does not end it: 4 std on two samples in a row, 1e-9), and after CUT_BLANKING at the latest.
# A blanked sample is not looked at: the force method's debounce neither counts nor resets on it.
# A contact in the crawl while the drive's force is within +-F_DRIVE_MIN (a tailwind balancing the
# friction) is blanked only until the drive pushes against it, at most CUT_BLANKING; it watches
# again after that, so a body trapped at the closing edge is still flagged (the stop reverses the
# leaf and releases it). A leaf held still with its drive's force within +-F_DRIVE_MIN is not
# looked at by the force method for as long as both hold, with no time limit: a drive that does
# not push crushes nothing, and one that pushes against a body (the speed loop winding up) is
# looked at again on that sample (detector.py, "held"). 25 N is 4 std of the current noise (0.05 A) as a force; the drive holds
# about 90 N at the creep speed.
F_DRIVE_MIN = 25.0         # [N]
CUT_BLANKING = 0.1         # [s]
DEBOUNCE = 5               # consecutive samples over the threshold to raise a flag
V_MIN = 0.05               # detection masked below this leaf speed [m/s]
N_MIN = 15                 # impact-free closings in the signature before arming
STD_WINDOW = 25            # half-width of the variance-pooling window [samples]
FORGETTING = 1.0           # forgetting factor of the running statistics (1: Welford)

# --- the signature's index: the measured travel (docs/detector.md, "Signature index") -----------
# A sample is compared with the signature where the leaf is, not when: the travel is the measured
# speed integrated, tau * omega_m * Ts per sample (the resolver angle, as the plant's x_meas), in
# bins of SIGNATURE_RESOLUTION. Time is the index where position does not advance or where the
# closing is a transient in time:
# * the start: the first START_DURATION of samples (and longer, while the leaf has not travelled one
#   bin) are indexed by the sample count: the drive's start, a leaf pinned at the open position,
#   and the speed ramp-up of t_ramp = 0.5 s, whose end excites the drivetrain at a time, not at a
#   place: indexed by travel, a cruise 15-30 % slower or faster alarms there on every closing
#   (bench/tune_signature.py);
# * a standstill: once the leaf has moved, a sample slower than V_STILL that has not reached a
#   new bin starts a dwell, indexed by the samples since it began, for at most DWELL_DURATION (the
#   stop at the closed position, where the limit switch cuts the drive at the 0.01 m/s creep
#   speed); the dwell ends in the next bin.
# The index space, in samples of Ts (samples_of): [0, S) start, [S, S + D) dwell, then one index per
# bin; the variance pooling (STD_WINDOW) stays within each part.
SIGNATURE_RESOLUTION = 0.5e-3  # width of a travel bin [m]; 1 mm doubles the FEEKF's spread at the start
START_DURATION = 0.8       # time-indexed start of a closing [s]
DWELL_DURATION = 1.0       # time-indexed standstill after motion, at most [s]
V_STILL = 0.005            # a slower leaf stands still [m/s]


def samples_of(duration: float, Ts: float) -> int:
    """The whole samples of period `Ts` [s] in `duration` [s], at least 1 (both builds)."""
    return max(1, int(math.floor(duration / Ts + 0.5)))


START_SAMPLES = samples_of(START_DURATION, TS)   # at the default Ts
DWELL_SAMPLES = samples_of(DWELL_DURATION, TS)

# --- the closing's own offset (docs/detector.md, "Offsets") -------------------------------------
# A slowly varying extra resisting force of the closing (wind, temperature, wear, this closing's
# friction) is estimated online from the force method's residual F_r - mean and removed from
# every method through the model (c by dF/v, T_m by dF*tau) before the comparison: the mean
# residual of the first OFFSET_WINDOW samples after the leaf has travelled one bin (before the
# speed-masked methods watch, at v_min), then a first-order low-pass in travel (gain
# v*Ts/OFFSET_DISTANCE, at OFFSET_SPEED_FLOOR's below it, none at standstill) whose every update
# is clipped to OFFSET_CLIP times the force threshold band (k_force * std), so an impact moves it
# by at most OFFSET_CLIP*k*std*dx/OFFSET_DISTANCE over a travel dx. It never exceeds
# OFFSET_MAX and starts from 0 in every closing (an obstacle is never carried over); before the
# leaf moves, the force method allows up to OFFSET_MAX over its threshold (at most up to F_MAX).
# OFFSET_WINDOW = 0 switches the estimate off.
OFFSET_WINDOW = 50         # samples of the running-mean start of the offset estimate [samples]
OFFSET_DISTANCE = 0.02      # travel over which the offset's low-pass settles after the window [m]
OFFSET_SPEED_FLOOR = 0.1    # below it (and above V_STILL) the low-pass runs at this speed's gain [m/s]
OFFSET_MAX = 400.0         # largest offset accepted [N] (wind of 200 N and 40 % more friction)
OFFSET_CLIP = 0.5          # each update of the low-pass clipped to this part of the force band [1]
# The physical bounds of what the offset may follow (docs/detector.md, "Safety argument of every
# adaptation"), enforced on every update of the low-pass whatever offset_distance, the band and
# offset_speed_floor are: the weather changes along the rail by at most OFFSET_SLOPE_MAX per metre
# of travel (gusts of 50 N rms at 0.5 Hz through the leaf's admittance: 222 N/s rms, 1.1 N/mm rms
# at the 0.2 m/s cruise; the rail's friction ripple 0.11 N/mm), a quarter of the soft bumper's
# 20 N/mm (EN 12453's test bodies: 25 N/mm and less), so a contact rising at s is flagged within
# s / (s - OFFSET_SLOPE_MAX) of its calm latency, 1.33 at most; in time, where the speed floor of a
# gusty closing runs it below offset_speed_floor, by at most OFFSET_RATE_MAX times
# min(1, gust_level / GUST_LEVEL_FULL) (none in calm weather), the gusts' rms rate at 0.5 Hz. On
# defaults neither binds (0.5 band / 20 mm: 2.25 N/mm in the cruise, 1.6 N/mm in the crawl; the
# floor 160 N/s): they hold the argument when a parameter makes the low-pass faster.
OFFSET_SLOPE_MAX = 5.0e3   # largest change of the offset per metre of travel [N/m], 5 N/mm
OFFSET_RATE_MAX = 250.0    # largest change of the offset per second in gusts, at the floor [N/s]

# --- the closing's own spread (docs/detector.md, "Gusts") ----------------------------------------
# What the offset estimate cannot follow of a gusty wind widens the force residual of the closing
# against its signature. Its mean square in units of the signature's std, z^2 = (k (F - dF - mean)
# / band)^2 clipped to k^2 (a contact counts at most as much as the band), is low-passed with
# SPREAD_TIME_CONSTANT while the leaf moves at v_min or more (not in the crush zone's crawl, not
# in the blanking) from SPREAD_CALM at the start of every closing; the force band (threshold -
# mean) is multiplied by sqrt(spread / SPREAD_CALM) when above 1, at most by FORCE_BAND_MAX.
# How gusty the closing is, its gust level, is how far the offset estimate itself wanders: the
# mean square of dF less its own low-pass (both over SPREAD_TIME_CONSTANT, with the spread's gating),
# in units of the signature's std and clipped as z^2 is. A calm closing's offset stands still (the
# closing's friction), a gust moves it, even where the offset follows the gust so well that the
# spread does not grow. In the slow approach the offset's speed floor applies as far as the closing
# is gusty, in full from GUST_LEVEL_FULL on: none in calm weather, where a contact in the crawl must
# not be followed.
SPREAD_TIME_CONSTANT = 2.0  # time constant of the spread's low-pass [s]
FORCE_BAND_MAX = 1.5        # largest factor on the force method's band [1]
SPREAD_CALM = 1.1           # a calm closing's spread: impact-free closings of the default plant
#                             read 1.03-1.11 (10th-90th percentile) at the slow approach [1]
GUST_LEVEL_FULL = 1.0       # gust level from which a closing counts as gusty in full: the offset
#                             wanders by one signature std rms [1]

# --- what detect-and-update may learn (docs/learning.md) -----------------------------------------
# Mode 2 merges a closing into a method's curves only where that method raised no flag and its
# residual |e - mean| / (threshold - mean) never stayed at or above MERGE_RESIDUAL_MAX on `debounce`
# consecutive samples (the flag's own rule at a fraction of the band), and only from the samples
# taken after the closing's offset estimate has its window (the closing's uniform weather is then
# removed). Position by position, against the commissioned signature (the closings of the learn
# modes, 0 and 3), with band = the commissioned threshold - the commissioned mean:
# * each closing moves the learned mean by at most DRIFT_STEP_MAX band;
# * where the learned mean or threshold has moved more than DRIFT_TOTAL_MAX band from the
#   commissioned one, the commissioned threshold (and mean) apply, that index is not adapted any
#   more, and the output `service` is raised: a maintainer relearns (mode 3).
# Their physical justification (the plant's weather and wear models, measured): docs/learning.md.
MERGE_RESIDUAL_MAX = 0.7   # [1] of the band
DRIFT_STEP_MAX = 0.05      # [1] of the commissioned band, per closing
DRIFT_TOTAL_MAX = 1.5      # [1] of the commissioned band

# --- sensor plausibility limits (beyond them a sample is a sensor fault) ---------------
I_ABS_MAX = 1.0e3          # motor current [A]
OMEGA_ABS_MAX = 1.0e4      # motor speed [rad/s]
A_ABS_MAX = 1.0e3          # leaf acceleration [m/s2]

# --- glitch gate of the EKF's inputs (detector.py): larger sample-to-sample jumps are held ------
# The motor speed jumps by at most 9.6 rad/s per sample, impacts included, and the current by at
# most 1.2 A per sample from both the previous and the second previous sample (the gate's test),
# before any flag, impacts included (speed loops of 5-60 rad/s crossover; bench/measure_speed_slew.py,
# docs/generated/speed_slew.md). The speed's limit is twice its jump, so a resolver glitch of more
# than 0.02 rad never reaches the EKF. The current's, about three times its jump, is set by what
# passes under it: a spike the gate lets through kicks the FEEKF's c by about 30 N.s/m per
# ampere (the sensor_fault_scan block of docs/reliability.md), and at the former 5 A a spike just
# under the gate raised a false FEEKF impact. A real step larger than a limit passes one sample
# late.
I_SLEW_MAX = 3.5e3         # motor current [A/s], 3.5 A per 1 ms sample
OMEGA_SLEW_MAX = 2.0e4     # motor speed [rad/s^2], 20 rad/s (0.02 m/s) per 1 ms sample

# --- outputs where a method is not armed ------------------------------------------------
# Where a method has no learned threshold at the current sample (signature of fewer than n_min
# closings, or past the samples n_min closings reached), its armed_<method> output is false and
# its threshold_<method> output reads this value: hosts reject non-finite outputs (NaN before).
THRESHOLD_UNARMED = 0.0    # [unit of the threshold]

# --- the step rule of the FMU, as fmu_src/common/fmu.h (docs/toolchains.md, "Step sizes") ---
# A doStep ends on the sample (k * Ts) nearest the host's time t_c + h; hosts that add up their
# time in floating point land within a tolerance of it, a step ending farther off is refused.
TIME_RTOL = 1.0e-9             # relative tolerance on the host's time [1], FMU_TIME_RTOL
GRID_TOLERANCE_MAX = 1.0e-3    # the tolerance never exceeds this fraction of Ts [1]
MAX_SAMPLES_PER_STEP = 10_000_000  # refuse steps that would hang the host


def grid_tolerance(t: float, grid: float) -> float:
    """Tolerance on a host's time `t` [s] against a grid of period `grid` [s] (FMU_GRID_TOLERANCE)."""
    return min(TIME_RTOL * max(1.0, abs(t)), GRID_TOLERANCE_MAX * grid)


# --- modes of the FMU -----------------------------------------------------------------
class Mode(IntEnum):
    """The FMU's ``mode`` parameter (docs/detector.md)."""

    LEARN = 0                # learn: every clean closing is merged into the signature file
    DETECT = 1               # detect with a fixed signature
    DETECT_AND_UPDATE = 2    # detect, and merge every closing without a flag or a fault
    RELEARN = 3              # maintenance: forget the file's signature, learn this closing as
                             # the first of a new one (then learn, mode 0)


MODE_LEARN, MODE_DETECT, MODE_DETECT_AND_UPDATE, MODE_RELEARN = Mode  # the names the C header and the FMU use


#: What the ``mode`` parameter's description adds to a mode's name (:func:`mode_description`).
MODE_NOTES = {Mode.DETECT_AND_UPDATE: " the signature",
              Mode.RELEARN: " (maintenance: this closing starts a new signature, then learn)"}


def _mode_name(mode: Mode) -> str:
    return mode.name.lower().replace("_", " ")


def mode_choices() -> str:
    """The modes as both builds' error message lists them: "0 (learn), 1 (detect), ... or 3
    (relearn)"."""
    items = [f"{int(m)} ({_mode_name(m)})" for m in Mode]
    return ", ".join(items[:-1]) + " or " + items[-1]


def mode_description() -> str:
    """The ``mode`` parameter's description: every mode of :class:`Mode`, its value and name."""
    return ", ".join(f"{int(m)} {_mode_name(m)}{MODE_NOTES.get(m, '')}" for m in Mode)
