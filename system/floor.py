"""The detection floor: how soon any detector on this gate's sensors could tell a contact.

A contact adds a force to the leaf's resisting force. Whatever a detector computes, it sees the
contact only through the measurements (the drive current, the resolver speed, the leaf
acceleration), and these are noisy. Of all tests that look at the measurements of the first
``T`` seconds after the onset, the likelihood-ratio test of the contact's known force profile
against no contact separates the two best (Neyman-Pearson). Its log-likelihood ratio is Gaussian
with mean ``D(T)``, the Kullback-Leibler divergence of the two hypotheses' measurement
distributions, and variance ``2 D(T)``: the test reaches a threshold ``h`` at its median delay
when ``D(T) = h``. A detector that does not know the contact's profile, its onset or the
closing's own offset (every real one) can only be slower; this is the floor (Basseville and
Nikiforov 1993, ch. 7: the known-signature test as the bound of GLR and CUSUM schemes).

The measurements' model is GatePlant's, linearised at a contact speed ``v`` over the first tens
of milliseconds (:func:`divergence`): per 1 ms sample,

* the leaf's speed ``v(k+1) = v(k) + Ts a(k)``, its acceleration ``a(k) = (u(k) - F_r - F_c(k)) / J``
  with the drive force ``u`` known to the detector from the measured current, whose noise
  (``sigma_current``) enters as a random force;
* the resolver's speed ``v + n_v`` (``sigma_speed`` times ``tau``);
* the accelerometer's ``a + vibration + n_a``, the rolling vibration a resonance driven by white
  noise (``vibration_rms`` times ``v / v_max`` at ``vibration_frequency``, ``vibration_damping``),
  the white noise ``sigma_accel``;
* the contact's force ``F_c(k) = k_contact v k Ts`` (the leaf's slowing, which lowers the force
  after some penetration, is left out: it would only delay the contact, so the floor is low).

The threshold: a detector that tests each of a closing's ``N`` samples as a possible onset and
raises a false alarm in at most a fraction ``alpha`` of the closings needs ``h`` of about
``ln(N / alpha)`` (the union bound over the onsets, Lorden 1971).

Usage::

    from system.floor import detection_floor
    detection_floor("stiff", 0.2)     # [s], at 0.2 m/s, alpha 1e-3 per closing
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from system.plant import DEFAULTS, transmission_ratio

#: The false-alarm rate per closing the floor is computed for, and the samples of a closing.
ALPHA = 1.0e-3
CLOSING_SAMPLES = 17_000  # a closing on defaults, about 17 s at 1 ms
#: Samples of the vibration's own dynamics simulated before the onset (its stationary state).
BURN_IN = 400


@dataclass(frozen=True)
class Sensors:
    """What a detector reads and how noisy it is (SI units; GatePlant's parameters)."""

    J: float            # equivalent mass in the linear frame [kg]
    Ts: float           # sampling time [s]
    sigma_force: float  # noise of the drive force from the current, K_t sigma_current / tau [N]
    sigma_speed: float  # noise of the leaf speed from the resolver, tau sigma_speed [m/s]
    sigma_accel: float  # white noise of the accelerometer [m/s2]
    vibration: float    # rms of the rolling vibration at this speed [m/s2]
    vibration_frequency: float  # [Hz]
    vibration_damping: float    # [1]

    @classmethod
    def of_plant(cls, v: float, params: dict | None = None) -> "Sensors":
        """The sensors of GatePlant with `params` over its defaults, at leaf speed `v` [m/s]."""
        p = {**DEFAULTS, **(params or {})}
        tau = transmission_ratio(p)
        J = p["m_leaf"] + p["J_motor"] / tau ** 2
        return cls(J=J, Ts=p["Ts"], sigma_force=p["K_t"] * p["sigma_current"] / tau,
                   sigma_speed=tau * p["sigma_speed"], sigma_accel=p["sigma_accel"],
                   vibration=p["vibration_rms"] * abs(v) / p["v_max"],
                   vibration_frequency=p["vibration_frequency"],
                   vibration_damping=p["vibration_damping"])


def _vibration_map(s: Sensors, n: int) -> np.ndarray:
    """The vibration's samples 0..n-1 as a linear map of its white driving noise (BURN_IN + n
    unit sources), scaled to its rms: a discrete resonance y(k) = b1 y(k-1) + b2 y(k-2) + e(k)."""
    if s.vibration == 0.0:
        return np.zeros((n, BURN_IN + n))
    w0, z = 2.0 * math.pi * s.vibration_frequency, s.vibration_damping
    r = math.exp(-z * w0 * s.Ts)
    b1, b2 = 2.0 * r * math.cos(w0 * s.Ts * math.sqrt(1.0 - z * z)), -r * r
    m = BURN_IN + n
    impulse = np.zeros(m)
    impulse[0] = 1.0
    for k in range(1, m):
        impulse[k] = b1 * impulse[k - 1] + (b2 * impulse[k - 2] if k > 1 else 0.0)
    gain = np.sqrt(np.sum(impulse ** 2))  # stationary rms of a unit-driven resonance
    rows = np.zeros((n, m))
    for k in range(n):
        j = BURN_IN + k
        rows[k, : j + 1] = impulse[j::-1]
    return rows * (s.vibration / gain)


def _model(s: Sensors, force: np.ndarray, use_accelerometer: bool):
    """The stacked measurements' sources map G (measurements = G w, w unit white noise) and the
    mean difference m the contact `force` [N] makes, measurement rows speed then acceleration."""
    n = len(force)
    dv_per_force = -s.Ts / s.J  # speed change per sample of a force [m/s per N]
    integrate = np.tril(np.ones((n, n)), -1)  # v(k) = sum over j < k of Ts a(j)
    blank = np.zeros((n, n))
    # sources: the drive force's noise, the resolver's, the accelerometer's, the vibration's
    blocks = [np.hstack([integrate * (dv_per_force * s.sigma_force), np.eye(n) * s.sigma_speed,
                         blank, np.zeros((n, BURN_IN + n))])]
    mean = [integrate @ (dv_per_force * force)]
    if use_accelerometer:
        blocks.append(np.hstack([np.eye(n) * (-s.sigma_force / s.J), blank,
                                 np.eye(n) * s.sigma_accel, _vibration_map(s, n)]))
        mean.append(-force / s.J)
    return np.vstack(blocks), np.concatenate(mean)


def divergence(s: Sensors, force: np.ndarray, T: int, use_accelerometer: bool = True) -> float:
    """``D(T)``: the Kullback-Leibler divergence between the first `T` samples' measurements with
    the contact force ``force[k]`` [N] at sample k and without it [1]. The two hypotheses
    differ in the measurements' mean only, so ``D = m^T S^-1 m / 2``, with ``m`` the mean
    difference of the stacked measurements and ``S`` their covariance."""
    if not 1 <= T <= len(force):
        raise ValueError(f"T={T!r} must be in [1, {len(force)}]")
    G, m = _model(s, np.asarray(force[:T], dtype=float), use_accelerometer)
    S = G @ G.T
    return 0.5 * float(m @ np.linalg.solve(S, m))


def threshold(alpha: float = ALPHA, samples: int = CLOSING_SAMPLES) -> float:
    """The log-likelihood threshold of a test over a closing's onsets at false-alarm rate
    `alpha` per closing: ln(samples / alpha) [1]."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha!r} must be in (0, 1)")
    return math.log(samples / alpha)


#: The contacts' stiffness [N/m]: GatePlant's load cell and its rubber bumper.
STIFFNESS = {"stiff": DEFAULTS["k_stiff"], "soft": DEFAULTS["k_bumper"]}


def detection_floor(kind: str, v: float, alpha: float = ALPHA, params: dict | None = None,
                    use_accelerometer: bool = True, horizon: float = 0.4) -> float:
    """The median delay [s] of the best test of a contact of `kind` ("stiff", "soft") at
    contact speed `v` [m/s], at false-alarm rate `alpha` per closing; inf beyond `horizon` [s]."""
    if kind not in STIFFNESS:
        raise ValueError(f"kind={kind!r}: one of {', '.join(STIFFNESS)}")
    if not v > 0.0:
        raise ValueError(f"v={v!r} must be > 0 m/s")
    s = Sensors.of_plant(v, params)
    h = threshold(alpha)
    n = int(round(horizon / s.Ts))
    force = STIFFNESS[kind] * v * np.arange(n) * s.Ts
    if divergence(s, force, n, use_accelerometer) < h:
        return math.inf
    lo, hi = 0, n  # D(lo) < h <= D(hi); D grows with T (more measurements, a growing force)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if divergence(s, force, mid, use_accelerometer) >= h:
            hi = mid
        else:
            lo = mid
    return hi * s.Ts
