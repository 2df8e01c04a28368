"""Detector core: FEEKF, the two baselines, signatures, debounce and sensor faults.

One :class:`Detector` runs one closing, one sample per :meth:`Detector.step`, in pure
Python floats (this is what the FMU's doStep calls).  Signals compared with their
signature, sample by sample (section 4.3 and 5):

* ``feekf``    - the friction estimate c(k|k) of the FEEKF            [N*s/m]
* ``motor``    - motor torque T_m = K_t * i_m (motor-side baseline)   [N*m]
* ``inertial`` - leaf deceleration -a_l (pure-inertial baseline)      [m/s2]
* ``force``    - the force filter's estimate F_r(k|k) of the resisting force  [N]

(the table of methods is :mod:`feekf_fmu.methods`). The signature is indexed by where the leaf
is: its measured travel in bins of ``signature_resolution``, time only in the start (the ramp-up)
and in a standstill (:meth:`Detector.step`, docs/detector.md). Each signal, net of the closing's
own resisting-force offset ``F_offset``, is flagged after ``debounce`` consecutive samples above
``mean + k * std`` of its signature, where the signature holds at least ``n_min`` closings at
that index, and, for every method but ``force``, only where the measured leaf speed is at least
``v_min``.  Before the FEEKF signature is armed, an absolute
plausibility limit ``c_max`` on c stands in for it (so a learning closing that hits something
is still recognised and kept out of the signature). The force method has no speed mask: it
watches from the first sample to a leaf pinned at standstill, and wherever its signature has no
threshold (before arming, past the samples the signature reaches) the absolute limit ``F_max``
on F_r stands in for it.

In detect and update (mode 2) a closing is learned per method, only where that method watched it
and stayed away from its threshold, and within bounds on the learned curves' drift from the
commissioned ones (:func:`signature_curves`, :meth:`Detector.merge_into_signature`,
docs/learning.md); where the total bound is passed the commissioned threshold applies and
``service`` is raised.

A sample with a non-finite or absurd input is a sensor fault: the estimate is held (no
EKF step), debounce counters are reset, no impact is raised from it, and the closing is
marked faulty (it never enters the signature).
"""
from __future__ import annotations

import math
from math import sqrt as _sqrt
from typing import Optional, Sequence

from . import params as _p
from .ekf import FeekfEKF, ForceKF
from .methods import METHODS as _METHODS, NAMES as _NAMES
from .signature import Debouncer, SignatureSet

_NAN = float("nan")
_METHOD_INDICES = tuple(range(len(_NAMES)))
_FEEKF, _FORCE = _NAMES.index("feekf"), _NAMES.index("force")  # the methods with own rules
_OFFSET_CLIP, _SPREAD_CALM, _GUST_LEVEL_FULL = _p.OFFSET_CLIP, _p.SPREAD_CALM, _p.GUST_LEVEL_FULL
_OFFSET_SLOPE_MAX, _OFFSET_RATE_MAX = _p.OFFSET_SLOPE_MAX, _p.OFFSET_RATE_MAX
_I_ABS_MAX, _OMEGA_ABS_MAX, _A_ABS_MAX = _p.I_ABS_MAX, _p.OMEGA_ABS_MAX, _p.A_ABS_MAX
_N_METHODS = len(_NAMES)

#: Absolute limit on c before the FEEKF signature is armed [N*s/m].
C_MAX = 2.0e4


def learned_with(K_t, tau, J, Ts, Q, R, use_accelerometer, Q_F=_p.Q_F,
                 resolution=_p.SIGNATURE_RESOLUTION, start_duration=_p.START_DURATION,
                 dwell_duration=_p.DWELL_DURATION, v_still=_p.V_STILL) -> dict:
    """The parameter record a signature is learned with (checked when loading): the model,
    the filters and the layout of the signature's index."""
    return {"K_t": float(K_t), "tau": float(tau), "J": float(J), "Ts": float(Ts),
            "Q": [float(q) for q in Q], "R": [float(r) for r in R],
            "use_accelerometer": bool(use_accelerometer), "Q_F": float(Q_F),
            "signature_resolution": float(resolution), "start_duration": float(start_duration),
            "dwell_duration": float(dwell_duration), "v_still": float(v_still)}


def index_parts(learned: dict) -> tuple:
    """Where the parts of a signature's index begin: start, dwell, travel bins."""
    Ts = learned["Ts"]
    start = _p.samples_of(learned["start_duration"], Ts)
    return (0, start, start + _p.samples_of(learned["dwell_duration"], Ts))


def threshold_curves(signature: SignatureSet, k_factors: dict, std_window: int,
                     n_min: int) -> dict:
    """Per-index thresholds ``mean + k*std`` of each signal, NaN where not armed.

    An index is armed only where ``n_min`` closings reached it; a signature of fewer
    than ``n_min`` closings gives empty curves (not armed anywhere).
    """
    curves = {}
    for name in _NAMES:
        st = signature.stats[name]
        if signature.n_closings >= n_min:
            curve = st.threshold_curve(k_factors[name], std_window,
                                       index_parts(signature.learned_with))
            curves[name] = [thr if st.effective_count(k) >= n_min - 1e-9 else _NAN
                            for k, thr in enumerate(curve)]
        else:
            curves[name] = []
    return curves


def signature_curves(signature: SignatureSet, k_factors: dict, std_window: int, n_min: int,
                     drift_total_max: float = _p.DRIFT_TOTAL_MAX,
                     thresholds: Optional[dict] = None) -> dict:
    """The curves a closing compares with, the learned signature bounded by the commissioned one
    (docs/learning.md).

    Parameters
    ----------
    signature : SignatureSet
        The signature in use, with its commissioned curves.
    k_factors, std_window, n_min
        As :func:`threshold_curves`.
    drift_total_max : float
        Largest move of the learned mean or threshold from the commissioned one at an index, in
        commissioned bands (threshold - mean) [1].
    thresholds : dict, optional
        ``threshold_curves(signature, ...)`` computed beforehand.

    Returns
    -------
    dict
        ``thresholds`` and ``means`` (per method, NaN where none; the commissioned ones where the
        bound is passed), ``bands`` (the commissioned band per index, NaN where the commissioned
        signature has no threshold; empty while it is not armed), ``pinned`` (per method, whether
        the bound is passed at each index), ``services`` (per method, passed anywhere) and
        ``service`` (passed anywhere by any method).
    """
    if thresholds is None:
        thresholds = threshold_curves(signature, k_factors, std_window, n_min)
    thresholds = {name: list(curve) for name, curve in thresholds.items()}
    means = {name: signature.stats[name].mean_curve() for name in _NAMES}
    com = signature.commissioned
    same = signature.commissioned_is_learned()
    if same:
        com_thresholds, com_means = thresholds, means
    else:
        com_thresholds = threshold_curves(com, k_factors, std_window, n_min)
        com_means = {name: com.stats[name].mean_curve() for name in _NAMES}
    bands, pinned, services = {}, {}, {}
    for name in _NAMES:
        thr_c, mean_c = com_thresholds[name], com_means[name]
        band = [t - m for t, m in zip(thr_c, mean_c)]  # NaN where there is no threshold
        pin = [False] * len(band)
        if not same:
            thr, mean = thresholds[name], means[name]
            for k, b in enumerate(band):
                if b == b:  # a commissioned threshold: the learned one has it too
                    bound = drift_total_max * b
                    if abs(mean[k] - mean_c[k]) > bound or thr[k] - thr_c[k] > bound:
                        pin[k] = True
                        thr[k], mean[k] = thr_c[k], mean_c[k]
        bands[name], pinned[name], services[name] = band, pin, any(pin)
    return {"thresholds": thresholds, "means": means, "bands": bands, "pinned": pinned,
            "services": services, "service": any(services.values())}


class Detector:
    """Impact detector for one closing.

    Parameters
    ----------
    K_t, tau, J, Ts, Q, R, use_accelerometer
        As :class:`feekf_fmu.ekf.FeekfEKF` (SI units, linear frame).
    Q_F : float
        Variance of the random walk of the force filter's F_r [N^2 per step]
        (:class:`feekf_fmu.ekf.ForceKF`; it shares Q[1:] and R with the FEEKF).
    **k_factors : float
        ``k_<name>``: the threshold factor k of ``mean + k * std`` of each method of
        :data:`feekf_fmu.methods.METHODS` (``k_feekf``, ``k_motor``, ...), its table's k where
        not given [-].
    debounce : int
        Consecutive samples over the threshold before a flag is raised [-].
    v_min : float
        Detection is masked while the measured leaf speed is below this [m/s].
    n_min : int
        Closings needed in a signature before it is armed [-].
    signature : SignatureSet, optional
        Signature in use (fixed during the closing); a new empty one if None.
    c_max : float
        Absolute limit on c before the FEEKF signature is armed [N*s/m].
    F_max : float
        Absolute limit on F_r wherever the force signature has no threshold [N].
    F_drive_min : float
        The drive is cut when its force ``|K_t*i_m/tau|`` falls below this while the measured
        leaf speed is below v_min; it pushes again (the cut ends) when its force is this or more
        on two samples in a row [N].
    cut_blanking : float
        The force method does not look at the samples of a cut while the drive stays cut, for
        at most this long [s].
    std_window : int
        Half-width of the window over which the per-sample variance is averaged
        for the threshold [samples] (see ``RunningStats.pooled_std``).
    thresholds : dict, optional
        ``threshold_curves(signature, ...)`` computed beforehand for these settings
        (a host running many closings on one signature computes them once).
    resolution : float
        Width of the signature's travel bins [m].
    start_duration : float
        Time indexed by time at the start of a closing (and longer, until the leaf has travelled
        one bin) [s].
    dwell_duration : float
        Longest time indexed by time in a standstill after motion (since it began) [s].
    v_still : float
        Below this measured speed a leaf that has not reached a new bin stands still [m/s].
    offset_window : int
        Samples of the running-mean start of the closing's resisting-force offset estimate;
        0: no offset estimate [samples].
    offset_distance : float
        Travel constant of the offset estimate's low-pass after the window: its gain per sample
        is v*Ts/offset_distance, so it settles over this travel at any speed [m].
    offset_speed_floor : float
        In gusts, below this speed (above v_still) the low-pass's gain is that of this speed, so
        it settles within offset_distance/offset_speed_floor in the slow approach; scaled by
        gust_level/GUST_LEVEL_FULL (at most 1), so none in calm weather [m/s].
    offset_max : float
        Largest resisting-force offset accepted [N].
    spread_time_constant : float
        Time constant of the low-pass of the closing's squared force residual in units of the
        signature's std, while the leaf moves at v_min or more [s].
    force_band_max : float
        Largest factor on the force band (threshold - mean), the spread's square root [1].
    adapt : bool
        Detect and update (mode 2): :meth:`merge_into_signature` merges per method, bounded by
        the commissioned signature (docs/learning.md); else (learn modes) the whole clean closing
        into the learned and the commissioned curves.
    merge_residual_max : float
        In mode 2 a method whose residual (e - mean)/(threshold - mean) stays at or above this on
        ``debounce`` consecutive samples does not learn the closing [1].
    drift_step_max : float
        In mode 2 a closing moves the learned mean at an index by at most this many commissioned
        bands (threshold - mean) [1].
    drift_total_max : float
        Where the learned mean or threshold is more than this many commissioned bands from the
        commissioned one, the commissioned threshold applies, the index is not adapted, and
        ``service`` is raised [1].
    curves : dict, optional
        ``signature_curves(signature, ...)`` computed beforehand for these settings (overrides
        ``thresholds``).
    """

    def __init__(self, K_t: float = _p.K_T, tau: float = _p.TAU, J: float = _p.J,
                 Ts: float = _p.TS,
                 Q: Sequence[float] = (_p.Q_C, _p.Q_OMEGA_DOT, _p.Q_OMEGA),
                 R: Sequence[float] = (_p.R_OMEGA_DOT, _p.R_OMEGA),
                 use_accelerometer: bool = True, *,
                 Q_F: float = _p.Q_F, F_max: float = _p.F_MAX,
                 F_drive_min: float = _p.F_DRIVE_MIN, cut_blanking: float = _p.CUT_BLANKING,
                 debounce: int = _p.DEBOUNCE,
                 v_min: float = _p.V_MIN, n_min: int = _p.N_MIN,
                 forgetting: float = _p.FORGETTING,
                 signature: Optional[SignatureSet] = None, c_max: float = C_MAX,
                 std_window: int = _p.STD_WINDOW, thresholds: Optional[dict] = None,
                 resolution: float = _p.SIGNATURE_RESOLUTION,
                 start_duration: float = _p.START_DURATION,
                 dwell_duration: float = _p.DWELL_DURATION, v_still: float = _p.V_STILL,
                 offset_window: int = _p.OFFSET_WINDOW,
                 offset_distance: float = _p.OFFSET_DISTANCE,
                 offset_speed_floor: float = _p.OFFSET_SPEED_FLOOR,
                 offset_max: float = _p.OFFSET_MAX,
                 spread_time_constant: float = _p.SPREAD_TIME_CONSTANT,
                 force_band_max: float = _p.FORCE_BAND_MAX, adapt: bool = False,
                 merge_residual_max: float = _p.MERGE_RESIDUAL_MAX,
                 drift_step_max: float = _p.DRIFT_STEP_MAX,
                 drift_total_max: float = _p.DRIFT_TOTAL_MAX, curves: Optional[dict] = None,
                 **k_factors: float):
        self.ekf = FeekfEKF(K_t, tau, J, Ts, Q, R, use_accelerometer)
        self.force_kf = ForceKF(K_t, tau, J, Ts, (Q_F, Q[1], Q[2]), R, use_accelerometer)
        self.K_t = float(K_t)
        self.tau = float(tau)
        self.Ts = float(Ts)
        self.use_accelerometer = bool(use_accelerometer)
        unknown = sorted(set(k_factors) - {f"k_{m.name}" for m in _METHODS})
        if unknown:
            raise TypeError(f"Detector() got an unexpected keyword argument {unknown[0]!r}")
        self.k_factors = {m.name: float(k_factors.get(f"k_{m.name}", m.k)) for m in _METHODS}
        self.v_min = float(v_min)
        self.n_min = int(n_min)
        self.c_max = float(c_max)
        self.F_max = float(F_max)
        self.F_drive_min = float(F_drive_min)
        if not 0.0 <= cut_blanking < float("inf"):
            raise ValueError(f"cut_blanking={cut_blanking!r} must be >= 0 and finite")
        self.cut_blanking = int(math.floor(cut_blanking / self.Ts + 0.5))  # [samples]
        self._drive_on = False
        self._blank = 0  # samples of blanking left
        if not (resolution > 0.0 and resolution < float("inf")):
            raise ValueError(f"signature_resolution={resolution!r} must be positive and finite")
        if not (0.0 < start_duration < float("inf") and 0.0 < dwell_duration < float("inf")):
            raise ValueError(f"start_duration={start_duration!r} and dwell_duration="
                             f"{dwell_duration!r} must be positive and finite")
        if offset_window < 0 or not 0.0 < offset_distance < float("inf"):
            raise ValueError("offset_window must be >= 0 and offset_distance positive and finite")
        if not 0.0 <= offset_speed_floor < float("inf"):
            raise ValueError(f"offset_speed_floor={offset_speed_floor!r} must be >= 0 and finite")
        self.offset_speed_floor = float(offset_speed_floor)
        if not v_still >= 0.0:
            raise ValueError(f"v_still={v_still!r} must be >= 0")
        self.resolution = float(resolution)
        self.start_samples = _p.samples_of(start_duration, self.Ts)
        self.dwell_samples = _p.samples_of(dwell_duration, self.Ts)
        self.v_still = float(v_still)
        self._travel_base = self.start_samples + self.dwell_samples
        self.offset_window = int(offset_window)
        self.offset_gain = self.Ts / float(offset_distance)  # per m/s of the leaf's speed
        self.offset_max = float(offset_max)
        if not (0.0 < spread_time_constant < float("inf") and 1.0 <= force_band_max < float("inf")):
            raise ValueError(f"spread_time_constant={spread_time_constant!r} must be positive and "
                             f"finite and force_band_max={force_band_max!r} at least 1 and finite")
        self.spread_gain = min(1.0, self.Ts / float(spread_time_constant))
        self.force_band_max = float(force_band_max)
        self._k_force = self.k_factors["force"]
        self._z2_max = self._k_force * self._k_force
        self.learned_with = learned_with(K_t, tau, J, Ts, Q, R, use_accelerometer, Q_F,
                                         resolution, start_duration, dwell_duration, v_still)
        if signature is None:
            signature = SignatureSet(self.learned_with, forgetting)
        self.signature = signature
        self.n_closings = signature.n_closings
        self.armed = signature.n_closings >= self.n_min
        for name, value in (("merge_residual_max", merge_residual_max),
                            ("drift_step_max", drift_step_max),
                            ("drift_total_max", drift_total_max)):
            if not value >= 0.0:  # inf allowed: the bound switched off
                raise ValueError(f"{name}={value!r} must be >= 0")
        self.adapt = bool(adapt)
        self.merge_residual_max = float(merge_residual_max)
        self.drift_step_max = float(drift_step_max)
        self.drift_total_max = float(drift_total_max)
        if curves is None:
            curves = signature_curves(signature, self.k_factors, std_window, self.n_min,
                                      self.drift_total_max, thresholds)
        self._curves = curves
        self.service = bool(curves["service"])
        for name in _NAMES:  # the FMU's service_<method>: wire the one of the method wired
            setattr(self, f"service_{name}", bool(curves["services"][name]))
        self._thr_list = tuple(curves["thresholds"][n] for n in _NAMES)
        self._mean_list = tuple(curves["means"][n] for n in _NAMES)
        self._mean_F = self._mean_list[_FORCE]  # what the offset is measured from
        self.deb = {name: Debouncer(debounce) for name in _NAMES}
        # mode 2: consecutive samples of each method at or above merge_residual_max of its band,
        # and whether that lasted debounce samples (the method then does not learn the closing)
        self._near_count = [0] * len(_NAMES)
        self._near = [False] * len(_NAMES)
        self._debounce = int(debounce)
        self._deb_list = tuple(self.deb[n] for n in _NAMES)
        # this closing per index, net of the offset: samples, their mean and M2 (Welford), and
        # per method whether it watched a sample there once the offset estimate had its window
        # (mode 2 learns only those: an index a method never watches cannot move its threshold)
        self._cnt = []
        self._watched = tuple([] for _ in _NAMES)
        self.buf = {name: [] for name in _NAMES}
        self.buf_M2 = {name: [] for name in _NAMES}
        self._buf_list = tuple(self.buf[n] for n in _NAMES)
        self._var_list = tuple(self.buf_M2[n] for n in _NAMES)
        # where the leaf is: the travel [m], whether it has left the first bin, the bin
        # reached, the samples of the current dwell (-1: none), the index of the last sample
        self.travel = 0.0
        self._moved = False
        self.bin = -1
        self.dwell = -1
        self.index = -1
        # the closing's resisting-force offset [N] and the samples its estimate has seen
        self.F_offset = 0.0
        self._offset_n = 0
        # the closing's spread: its mean squared force residual in signature stds, and the
        # factor it puts on the force band
        self.spread = _p.SPREAD_CALM
        self.force_band_factor = 1.0
        # how gusty the closing is: the offset's wander about its own low-pass _F_slow
        self._F_slow = _NAN
        self.gust_level = 0.0
        # outputs
        self.k = 0
        self.c_hat = self.ekf.x1
        self.F_hat = self.force_kf.x1
        # per method, in the table's order (feekf_fmu.methods): the threshold at the last sample
        # (NaN: none), the latched flag and the time of its first detection [s] (-1: none)
        self.threshold = [_NAN] * len(_NAMES)
        self.impact = [False] * len(_NAMES)
        self.t_detect = [-1.0] * len(_NAMES)
        self.sensor_fault = False
        self.n_fault_samples = 0
        self._gate = None  # i_m, omega_m the EKF used last; previous raw i_m, omega_m
        self._i_jump = _p.I_SLEW_MAX * self.Ts  # [A per sample]
        self._omega_jump = _p.OMEGA_SLEW_MAX * self.Ts  # [rad/s per sample]

    # ------------------------------------------------------------------------------
    def step(self, i_m: float, omega_m: float, a_l: float, t: float) -> Optional[str]:
        """Process the sample taken at time ``t`` [s].

        The sample passes the named stages below in this order, the same stages under the same
        names as ``detector_step`` in fmu_src/FeekfDetectorNative/model.c (``stage_<name>``):
        validity, glitch gate, filters, index, drive cut, offset, spread, net, statistics,
        residuals (mode 2), flags.

        Parameters
        ----------
        i_m : float
            Motor current [A].
        omega_m : float
            Motor speed [rad/s].
        a_l : float
            Leaf acceleration [m/s2].
        t : float
            Time of the sample [s] (reported as detection time).

        Returns
        -------
        str or None
            A warning message on the first faulty sample of the closing, else None.
        """
        k = self.k
        self.k = k + 1
        if not self._stage_validity(i_m, omega_m, a_l):
            return self._fault(k, i_m, omega_m, a_l, t)
        i_ekf, omega_ekf = self._stage_glitch_gate(i_m, omega_m)
        u = self.K_t * i_ekf / self.tau  # the drive's force u(k) on the leaf [N]
        why = self._stage_filters(u, self.tau * omega_ekf, a_l)
        if why is not None:
            return self._fault(k, i_m, omega_m, a_l, t, why)
        # A faulty sample was skipped above; the valid samples after it are still watched (the
        # closing stays out of the signature): a sensor fault must not leave the gate blind.
        c, F = self.c_hat, self.F_hat
        v = self.tau * omega_m
        idx, fill_from = self._stage_index(k, omega_m, v)
        moving = v >= self.v_min
        blank, held = self._stage_drive_cut(u, v)
        thr_F = self._thr_list[_FORCE]
        thr_F = thr_F[idx] if idx < len(thr_F) else _NAN
        mean_F = self._mean_F[idx] if idx < len(self._mean_F) else _NAN
        dF = self._stage_offset(F, v, thr_F, mean_F)
        thr_F = self._stage_spread(F, dF, thr_F, mean_F, moving, blank)
        net = self._stage_net(c, F, i_m, a_l, dF, v, moving, held)
        watched = self._stage_statistics(idx, fill_from, net, moving, blank)
        if self.adapt:
            self._stage_residuals(idx, net, thr_F, watched, blank)
        self._stage_flags(idx, net, thr_F, c, F, moving, blank or held, t)
        return None

    # -- the stages of step, in its order -----------------------------------------
    def _stage_validity(self, i_m: float, omega_m: float, a_l: float) -> bool:
        """Validity: whether the sample's inputs are plausible.

        An input outside its absolute range (``params.I_ABS_MAX``, ``OMEGA_ABS_MAX`` and, where
        the accelerometer is used, ``A_ABS_MAX``) or not finite (NaN fails every comparison) is a
        sensor fault: no sensor of the gate reads it, so it must not enter the filters.
        """
        return (-_I_ABS_MAX <= i_m <= _I_ABS_MAX and -_OMEGA_ABS_MAX <= omega_m <= _OMEGA_ABS_MAX
                and (not self.use_accelerometer or -_A_ABS_MAX <= a_l <= _A_ABS_MAX))

    def _stage_glitch_gate(self, i_m: float, omega_m: float) -> tuple:
        """Glitch gate: the current and speed the filters take from i_m and omega_m.

        A one-sample glitch (a current spike, a resolver jump) enters the EKF as a force or speed
        impulse and holds c over its band for longer than the debounce. A sample that jumps by
        more than the slew limit (``params.I_SLEW_MAX``, ``OMEGA_SLEW_MAX`` per Ts) from the value
        the EKF used last and from each of the two previous raw samples is replaced by the value
        used last, for that sample only: a real step is confirmed by the next sample and passes
        one sample late, a glitch never passes. The sample after a glitch small enough to pass is
        a return to the sample before it, so it is not held (holding it would repeat the glitch).
        The baselines keep the raw signals (their debounce ignores one sample).

        Returns
        -------
        i_ekf, omega_ekf : float
            The current [A] and motor speed [rad/s] the filters take.
        """
        g = self._gate
        if g is None:
            g = self._gate = [i_m, omega_m, i_m, omega_m, i_m, omega_m]
        di, dw = self._i_jump, self._omega_jump
        i_ekf = (g[0] if abs(i_m - g[0]) > di and abs(i_m - g[2]) > di and abs(i_m - g[4]) > di
                 else i_m)
        omega_ekf = (g[1] if abs(omega_m - g[1]) > dw and abs(omega_m - g[3]) > dw
                     and abs(omega_m - g[5]) > dw else omega_m)
        g[:] = i_ekf, omega_ekf, i_m, omega_m, g[2], g[3]
        return i_ekf, omega_ekf

    def _stage_filters(self, u: float, z_omega: float, a_l: float) -> Optional[str]:
        """Filters: the FEEKF and the force filter update with z(k) = (a_l, tau*omega_m), then
        predict with u(k) = K_t*i_m/tau (eq. 5-7); c(k|k) and F_r(k|k) become ``c_hat`` and
        ``F_hat``.

        Returns
        -------
        str or None
            Why the sample is a sensor fault (an update not finite), else None.
        """
        ekf, fkf = self.ekf, self.force_kf
        if not ekf.update(a_l, z_omega):
            return "EKF update not finite"
        if not fkf.update(a_l, z_omega):
            return "force filter update not finite"
        self.c_hat = ekf.x1
        self.F_hat = fkf.x1
        ekf.predict(u)
        fkf.predict(u)
        return None

    def _stage_index(self, k: int, omega_m: float, v: float) -> tuple:
        """Index: where the leaf is, the index of sample ``k`` in the signature.

        The travel is the raw speed integrated, as the resolver angle (the plant's x_meas). The
        bin never goes back (a reversal stays in the bin reached); where position does not
        advance, time does: the start, then a dwell once the leaf stands still (|v| < v_still)
        in a bin.

        Returns
        -------
        idx : int
            The index of the sample (also ``index``).
        fill_from : int
            The first travel bin this sample reached, where it skipped bins; -1: none.
        """
        travel = self.travel + self.tau * omega_m * self.Ts
        self.travel = travel
        fill_from = -1
        if not self._moved and travel >= self.resolution:
            self._moved = True
        if k < self.start_samples or not self._moved:
            idx = k if k < self.start_samples else self.start_samples - 1
        else:
            b = int(travel / self.resolution)
            if b > self.bin:
                fill_from = self.bin + 1 if self.bin >= 0 else b
                self.bin = b
                self.dwell = -1
            elif self.dwell < 0 and -self.v_still < v < self.v_still:
                self.dwell = 0
            if self.dwell >= 0:
                dwell = self.dwell
                idx = self.start_samples + (dwell if dwell < self.dwell_samples
                                            else self.dwell_samples - 1)
                self.dwell = dwell + 1
            else:
                idx = self._travel_base + self.bin
        self.index = idx
        return idx, fill_from

    def _stage_drive_cut(self, u: float, v: float) -> tuple:
        """Drive cut: whether the force method is blanked, and whether the leaf is held.

        A cut is what the detector sees of the drive, its force |u| = |K_t*i/tau|, falling below
        F_drive_min; it is believed only while the drive stays cut: the blanking ends on the
        second sample in a row on which the drive pushes again (a drive braking against a
        tailwind or a push passes through zero at a contact and pushes on: a cut drive does
        not), and it never lasts longer than cut_blanking. A blanked sample is not looked at:
        the force method's debounce neither counts nor resets on it.

        A leaf standing still with its drive cut (the closed position, the limit switch) is
        held: it holds the weather on its brake and end stop, not on the drive, so the drive sees
        none of the offset there (:meth:`_stage_net`), and the force method does not look at it
        (a drive that does not push crushes nothing; what the filter reads there is the leaf's
        stick-slip on its stop in the gusts). A push cannot hold it so: a pushing drive (a
        pinned leaf) or a moving leaf is looked at. Its samples are still learned, and mode 2's
        residual guard still sees them (:meth:`_stage_residuals`): the standstill's threshold is
        also the one a pinned leaf is compared with.

        Returns
        -------
        blank, held : bool
        """
        drive_on = u >= self.F_drive_min or u <= -self.F_drive_min
        if drive_on:
            if self._drive_on:
                self._blank = 0  # pushing on two samples in a row: the drive was not cut
        elif self._drive_on and -self.v_min < v < self.v_min:  # cut where it is cut: crawling
            self._blank = self.cut_blanking
        self._drive_on = drive_on
        blank = self._blank > 0
        if blank:
            self._blank -= 1
        return blank, not drive_on and -self.v_still < v < self.v_still

    def _stage_offset(self, F: float, v: float, thr_F: float, mean_F: float) -> float:
        """Offset: the closing's own resisting-force offset dF (``F_offset``) after this sample.

        A slowly varying extra force dF (wind, cold grease, wear, this closing's friction) is
        estimated from the force method's residual F_r - mean once the leaf has travelled one
        bin, and removed from every method through the model (:meth:`_stage_net`).

        Parameters
        ----------
        F : float
            F_r(k|k) [N].
        v : float
            Measured leaf speed [m/s].
        thr_F, mean_F : float
            The force signature's threshold and mean at this index [N] (NaN: none).

        Returns
        -------
        float
            dF [N].
        """
        dF = self.F_offset
        window = self.offset_window
        if window and self._moved and mean_F == mean_F:
            n = self._offset_n = self._offset_n + 1
            d = F - mean_F - dF
            if n <= window:  # the closing's offset: the mean residual of its first samples
                dF += d / n
            else:  # then slowly, each update clipped to part of the band: an impact barely
                if thr_F == thr_F:  # moves it
                    band = _OFFSET_CLIP * (thr_F - mean_F)
                    d = band if d > band else (-band if d < -band else d)
                if v > self.v_still:  # in travel, and in time below the floor; not standing
                    # the floor as far as the closing is gusty: none in calm weather, where a
                    # contact in the crawl to the closed position must not be followed
                    w = self.gust_level / _GUST_LEVEL_FULL
                    w = w if w < 1.0 else 1.0
                    floor = self.offset_speed_floor * w
                    g = (v if v > floor else floor) * self.offset_gain
                    step = (g if g < 1.0 else 1.0) * d
                    # the physical bounds: what the weather can change per travel, and per time
                    # in gusts (params.OFFSET_SLOPE_MAX, OFFSET_RATE_MAX), whatever the gain
                    lim = _OFFSET_SLOPE_MAX * v * self.Ts
                    lim_t = _OFFSET_RATE_MAX * w * self.Ts
                    if lim_t > lim:
                        lim = lim_t
                    dF += lim if step > lim else (-lim if step < -lim else step)
            cap = self.offset_max
            dF = cap if dF > cap else (-cap if dF < -cap else dF)
            self.F_offset = dF
        return dF

    def _stage_spread(self, F: float, dF: float, thr_F: float, mean_F: float, moving: bool,
                      blank: bool) -> float:
        """Spread: the force threshold widened by the closing's spread; the gust level.

        What the offset does not follow of a gust widens the band: the low-pass ``spread`` of
        the squared residual z = k*(F_r - dF - mean)/band (in signature stds) puts the factor
        sqrt(spread/SPREAD_CALM), at most force_band_max, on the band. ``gust_level`` is the same
        low-pass of the offset's own wander about its slow low-pass (it sets the offset's floor).

        Returns
        -------
        float
            The force method's threshold at this index [N], mean + factor*(threshold - mean).
        """
        factor = self.force_band_factor
        if moving and not blank and self._moved and thr_F == thr_F and mean_F == mean_F:
            band = thr_F - mean_F
            if band > 0.0:
                z = self._k_force * (F - dF - mean_F) / band
                z2 = z * z
                if z2 > self._z2_max:
                    z2 = self._z2_max
                spread = self.spread + self.spread_gain * (z2 - self.spread)
                self.spread = spread
                factor = _sqrt(spread / _SPREAD_CALM) if spread > _SPREAD_CALM else 1.0
                if factor > self.force_band_max:
                    factor = self.force_band_max
                self.force_band_factor = factor
                if self._offset_n > self.offset_window:  # the gust level: the offset's wander
                    slow = self._F_slow
                    slow = dF if slow != slow else slow + self.spread_gain * (dF - slow)
                    self._F_slow = slow
                    z = self._k_force * (dF - slow) / band
                    z2 = z * z
                    if z2 > self._z2_max:
                        z2 = self._z2_max
                    self.gust_level += self.spread_gain * (z2 - self.gust_level)
        if factor != 1.0 and thr_F == thr_F and mean_F == mean_F:
            thr_F = mean_F + factor * (thr_F - mean_F)
        return thr_F

    def _stage_net(self, c: float, F: float, i_m: float, a_l: float, dF: float, v: float,
                   moving: bool, held: bool) -> tuple:
        """Net: each method's signal net of the offset dF, in the table's order.

        The offset is one resisting force seen through each method's model: c by dF/v, T_m by
        dF*tau, F_r by dF; the deceleration of a speed-controlled leaf does not see it. A held
        leaf (:meth:`_stage_drive_cut`) has none.
        """
        if held:
            dF = 0.0
        T_m = self.K_t * i_m
        dec = -a_l if self.use_accelerometer else _NAN
        return (c - dF / v if moving and v > 0.0 else c, T_m - dF * self.tau, dec, F - dF)

    def _stage_statistics(self, idx: int, fill_from: int, net: tuple, moving: bool,
                          blank: bool) -> tuple:
        """Statistics: the sample enters this closing's per-index mean and M2 (Welford).

        Bins skipped in travel (from ``fill_from``) take this sample's value.

        Returns
        -------
        tuple of bool
            Per method, whether it watches this sample, for learning (``_watched``): as its flag
            does (the speed mask, the blanking, the FEEKF once armed), once the offset estimate
            has its window.
        """
        cnt = self._cnt
        watched_lists = self._watched
        if idx >= len(cnt):
            grow = idx + 1 - len(cnt)
            cnt.extend([0] * grow)
            for mu, M2, wl in zip(self._buf_list, self._var_list, watched_lists):
                mu.extend([0.0] * grow)
                M2.extend([0.0] * grow)
                wl.extend([False] * grow)
        window = self.offset_window
        settled = self._moved and (not window or self._offset_n > window)
        watched = (settled and moving and self.armed, settled and moving, settled and moving,
                   settled and not blank)
        if fill_from >= 0:
            base = self._travel_base
            for i in range(base + fill_from, idx):
                if not cnt[i]:
                    cnt[i] = 1
                    for mu, e, wl, w in zip(self._buf_list, net, watched_lists, watched):
                        mu[i] = e
                        wl[i] = w
        n = cnt[idx] + 1
        cnt[idx] = n
        for e, mu, M2, wl, w in zip(net, self._buf_list, self._var_list, watched_lists, watched):
            if w:
                wl[idx] = True
            mi = mu[idx]
            d = e - mi
            m = mi + d / n
            mu[idx] = m
            M2[idx] += d * (e - m)
        return watched

    def _stage_residuals(self, idx, net, thr_F, watched, blank) -> None:
        """Residuals (mode 2): counts each method's samples at or above merge_residual_max of its
        band where it watches (``watched``, as for learning); any other sample resets the count,
        but for the force method's blanked samples, which neither count nor reset (as its flag's
        debounce)."""
        for j in _METHOD_INDICES:
            if self._near[j]:
                continue
            if j == _FORCE:
                if blank:
                    continue
                thr = thr_F
            else:
                curve = self._thr_list[j]
                thr = curve[idx] if idx < len(curve) else _NAN
            means = self._mean_list[j]
            mean = means[idx] if idx < len(means) else _NAN
            near = (watched[j] and thr == thr and mean == mean and thr > mean
                    and abs(net[j] - mean) / (thr - mean) >= self.merge_residual_max)
            if near:
                self._near_count[j] += 1
                if self._near_count[j] >= self._debounce:
                    self._near[j] = True
            else:
                self._near_count[j] = 0

    def _stage_flags(self, idx: int, net: tuple, thr_F: float, c: float, F: float,
                     moving: bool, still: bool, t: float) -> None:
        """Flags: each method's signal against its threshold mean + k*std at this index, and the
        debounce; sets ``threshold``, and ``impact`` and ``t_detect`` where a flag is raised.

        ``still``: the force method does not look at this sample (blanked or held,
        :meth:`_stage_drive_cut`).
        """
        thresholds = [_NAN] * _N_METHODS
        for j, e, thr_j, deb in zip(_METHOD_INDICES, net, self._thr_list, self._deb_list):
            thr = thr_F if j == _FORCE else (thr_j[idx] if idx < len(thr_j) else _NAN)
            thresholds[j] = thr
            if deb.flag:
                continue
            if j == _FORCE:  # the force method: no speed mask; F_max wherever there is no threshold
                if still:
                    continue  # the drive is cut: not looked at (debounce held)
                elif thr != thr:
                    over = F > self.F_max
                elif self._moved or not self.offset_window:
                    over = e > thr
                else:  # before the leaf moves its offset is unknown: up to offset_max (and at
                    # most up to F_max) is allowed
                    raised = thr + self.offset_max
                    over = e > (thr if thr > self.F_max else
                                (raised if raised < self.F_max else self.F_max))
            elif j == _FEEKF and not self.armed:  # before arming, the FEEKF watches c against c_max
                over = moving and c > self.c_max
            else:
                over = moving and e > thr
            if over:  # Debouncer.step, inline: this loop is the FMU's doStep
                deb.count += 1
                if deb.count >= deb.N:
                    deb.flag = True
                    self.impact[j] = True
                    self.t_detect[j] = t
            else:
                deb.count = 0
        self.threshold = thresholds

    def _fault(self, k, i_m, omega_m, a_l, t, why=None) -> Optional[str]:
        first = not self.sensor_fault
        self.sensor_fault = True
        self.n_fault_samples += 1
        for d in self.deb.values():
            d.count = 0
        if first:
            why = why or "input not finite or outside plausible range"
            return (f"sensor fault at t={t:.6g} s (sample {k}): {why} "
                    f"(i_m={i_m!r} A, omega_m={omega_m!r} rad/s, a_l={a_l!r} m/s2); "
                    f"estimate held, closing excluded from the signature")
        return None

    # ------------------------------------------------------------------------------
    # lists in the table's order; <what>_<method> (the FMU's names): properties, below the class
    _PER_METHOD = ("threshold", "impact", "t_detect")

    @property
    def any_impact(self) -> bool:
        return any(self.impact)

    def closing_is_clean(self) -> bool:
        """True if this closing may enter the signature (no impact, no fault)."""
        return self.k > 0 and not self.sensor_fault and not self.any_impact

    def closing_statistics(self):
        """This closing's per-index means and variances of its samples (NaN: not visited)."""
        cnt = self._cnt
        means, variances = {}, {}
        for j, name in enumerate(_NAMES):
            means[name] = [m if n else _NAN for m, n in zip(self._buf_list[j], cnt)]
            variances[name] = [M2 / n if n else _NAN for M2, n in zip(self._var_list[j], cnt)]
        return means, variances

    def merge_into_signature(self) -> bool:
        """Add this closing to the signature; returns whether it was (into any method's curves).

        Learn modes (``adapt`` false): a clean closing (no flag, no fault) enters the learned and
        the commissioned curves whole. Detect and update (docs/learning.md), per method: a method
        with no flag whose residual did not stay at merge_residual_max of its band learns the
        closing; at an index where the commissioned signature has a threshold it learns only
        what it watched there, if the index is not pinned (``drift_total_max`` passed), the
        mean's move limited to ``drift_step_max`` bands, into the learned curves only; where the
        commissioned signature has no threshold yet, commissioning goes on: the closing enters
        both, as in learn mode."""
        com = self.signature.commissioned
        if not self.adapt or com is None:
            if not self.closing_is_clean():
                return False
            self.signature.add_closing(*self.closing_statistics())
            self.n_closings = self.signature.n_closings
            return True
        if self.k == 0 or self.sensor_fault:
            return False
        learners = [j for j in _METHOD_INDICES
                    if not self._deb_list[j].flag and not self._near[j]]
        if not learners:
            return False
        means, variances = self.closing_statistics()
        commissioning = {}
        lam = self.signature.forgetting
        for j, name in enumerate(_NAMES):
            x_list = means[name]
            if j not in learners:
                means[name] = commissioning[name] = [_NAN] * len(x_list)
                continue
            st = self.signature.stats[name]
            band, pinned = self._curves["bands"][name], self._curves["pinned"][name]
            watched = self._watched[j]
            out, first = [], []
            for k, x in enumerate(x_list):
                b = band[k] if k < len(band) else _NAN
                if x == x and b != b:  # no commissioned threshold here yet: commissioning
                    out.append(x)
                    first.append(x)
                    continue
                first.append(_NAN)
                if x != x or not watched[k] or pinned[k]:
                    out.append(_NAN)
                    continue
                # the mean moves by (x - m) / w: x limited to m +- step * w
                m = st.mean[k]
                lim = self.drift_step_max * b * (lam * st.W[k] + 1.0)
                hi, lo = m + lim, m - lim
                out.append(hi if x > hi else (lo if x < lo else x))
            means[name], commissioning[name] = out, first
        self.signature.add_closing(means, variances, commission=False)
        if any(x == x for xs in commissioning.values() for x in xs):
            com.add_closing(commissioning, variances)
        self.n_closings = self.signature.n_closings
        return True

    # -- whole internal state, JSON-able (FMU get/set state) ------------------------
    _SCALARS = ("k", "c_hat", "F_hat", "sensor_fault", "n_fault_samples", "n_closings", "travel", "_moved", "bin",
                "dwell", "index", "F_offset", "_offset_n", "_drive_on", "_blank", "spread",
                "force_band_factor", "_F_slow", "gust_level", "service",
                *(f"service_{name}" for name in _NAMES))

    def get_state(self) -> dict:
        s = {name: getattr(self, name) for name in self._SCALARS}
        for what in self._PER_METHOD:
            s[what] = list(getattr(self, what))
        s["ekf"] = list(self.ekf.get_state())
        s["force_kf"] = list(self.force_kf.get_state())
        s["deb"] = {n: [d.count, d.flag] for n, d in self.deb.items()}
        s["buf"] = {n: list(b) for n, b in self.buf.items()}
        s["buf_M2"] = {n: list(b) for n, b in self.buf_M2.items()}
        s["cnt"] = list(self._cnt)
        s["watched"] = [list(w) for w in self._watched]
        s["near"] = [list(self._near_count), list(self._near)]
        s["sig_n"] = self.signature.n_closings
        s["gate"] = None if self._gate is None else list(self._gate)
        return s

    def set_state(self, s: dict) -> None:
        if s["sig_n"] != self.signature.n_closings:
            raise ValueError("state was taken with another signature")
        for name in self._SCALARS:
            setattr(self, name, s[name])
        for what in self._PER_METHOD:
            setattr(self, what, list(s[what]))
        self.ekf.set_state(s["ekf"])
        self.force_kf.set_state(s["force_kf"])
        for n, (count, flag) in s["deb"].items():
            self.deb[n].count = int(count)
            self.deb[n].flag = bool(flag)
        for n, values in s["buf"].items():
            self.buf[n][:] = values
        for n, values in s["buf_M2"].items():
            self.buf_M2[n][:] = values
        self._cnt[:] = s["cnt"]
        for mine, theirs in zip(self._watched, s["watched"]):
            mine[:] = theirs
        self._near_count[:], self._near[:] = s["near"]
        self._gate = None if s.get("gate") is None else list(s["gate"])


def _per_method(what: str, j: int) -> property:
    """``<what>_<method>``: the entry of method ``j`` in ``Detector.<what>`` (the FMU's names)."""
    return property(lambda self: self.__dict__[what][j],
                    doc=f"The entry of {_NAMES[j]} in :attr:`Detector.{what}`.")


# Class attributes, not a __getattr__: a class with __getattr__ is not specialised by CPython
# 3.11's attribute caches, and every self.<name> of Detector.step then costs about four times.
for _j, _name in enumerate(_NAMES):
    for _what in Detector._PER_METHOD:
        setattr(Detector, f"{_what}_{_name}", _per_method(_what, _j))

del _j, _name, _what
