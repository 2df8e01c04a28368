"""Synthetic gate closings for developing and testing the detector (numpy, offline only).

A rigid leaf of equivalent mass J in the linear frame, Coulomb plus viscous friction, a
PI speed controller on the measured speed driving the motor current, and the plant's
sensor models (current noise, quantised noisy resolver, accelerometer with white noise
and speed-dependent coloured rolling vibration).  Several closings are simulated at once
(vectorised over closings).  An obstacle adds a contact force opposing the motion:
``"stiff"`` (500 N/mm), ``"soft"`` (rubber bumper, then rigid stop) or ``"step"``
(a constant external force from ``t_step`` on).

This is a stand-in for the plant FMU, not part of the detector FMU (the FMU never imports
this module).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import params as _p

# nominal plant of the interface brief
M_LEAF = 620.0                  # leaf mass [kg]
G = 9.81                        # gravity [m/s2]
MU_COULOMB = 0.015              # rolling friction coefficient [-]
C_VISCOUS = 150.0               # viscous friction [N*s/m]
V_COULOMB_EPS = 5e-3            # smoothing speed of the Coulomb term [m/s]
V_CRUISE = 0.2                  # cruise speed [m/s]
T_RAMP = 0.5                    # acceleration ramp [s]
A_BRAKE = 0.4                   # deceleration before the closed position [m/s2]
STROKE = 3.0                    # stroke [m]
DURATION = 16.0                 # closing duration [s]
KP_SPEED = 720.0 * 15.0         # speed PI proportional gain [N/(m/s)]
KI_SPEED = 720.0 * 15.0 * 3.0   # speed PI integral gain [N/m]
I_MAX = 40.0                    # current limit [A]
SIGMA_I = 0.05                  # current noise [A]
OMEGA_QUANTUM = 1.5             # resolver speed quantum at 1 ms [rad/s]
SIGMA_OMEGA = 0.2               # resolver speed noise [rad/s]
SIGMA_A_WHITE = 0.02            # accelerometer white noise [m/s2]
A_VIBRATION = 0.1               # rolling vibration std at V_CRUISE [m/s2]
T_VIBRATION = 0.01              # correlation time of the vibration [s]
K_STIFF = 5.0e5                 # stiff obstacle, load cell [N/m]
K_BUMPER = 2.0e4                # soft obstacle: rubber bumper [N/m]
D_BUMPER = 0.02                 # bumper travel before the rigid stop [m]
FRICTION_SPREAD = 0.02          # relative std of friction from closing to closing [-]


@dataclass
class Closings:
    """Sampled signals of ``n`` closings, arrays of shape (n, n_samples)."""
    t: np.ndarray            # time [s], shape (n_samples,)
    i_meas: np.ndarray       # motor current [A]
    omega_meas: np.ndarray   # motor speed [rad/s]
    a_meas: np.ndarray       # leaf acceleration [m/s2]
    v_true: np.ndarray       # true leaf speed [m/s]
    F_contact: np.ndarray    # contact force [N]
    c_true: np.ndarray       # true global viscous coefficient (F_fric + F_c) / v [N*s/m]

    def closing(self, j: int):
        """(i_meas, omega_meas, a_meas) of closing ``j`` as lists of float."""
        return (self.i_meas[j].tolist(), self.omega_meas[j].tolist(),
                self.a_meas[j].tolist())


def simulate_closings(n: int = 1, seed: int = 0, obstacle: str = "none",
                      x_obstacle: float = 1.5, t_step: float = 8.0,
                      F_step: float = 300.0, duration: float = DURATION,
                      stroke: float = STROKE, friction_scale: float = 1.0,
                      Ts: float = _p.TS, K_t: float = _p.K_T, tau: float = _p.TAU,
                      J: float = _p.J, substeps: int = 2) -> Closings:
    """Simulate ``n`` closings from rest.

    Parameters
    ----------
    n : int
        Number of closings (independent noise, slightly different friction).
    seed : int
        Seed of the random generator.
    obstacle : {"none", "stiff", "soft", "step"}
        Kind of impact.
    x_obstacle : float
        Position of the obstacle face [m] (stiff, soft).
    t_step, F_step : float
        Time [s] and size [N] of the external force step (``"step"``).
    duration, stroke : float
        Closing duration [s] and stroke [m].
    friction_scale : float
        Multiplier of both friction terms (to emulate drift).
    """
    rng = np.random.default_rng(seed)
    n_samples = int(round(duration / Ts))
    dt = Ts / substeps
    spread = 1.0 + FRICTION_SPREAD * rng.standard_normal(n)
    Fc = MU_COULOMB * M_LEAF * G * friction_scale * spread
    cv = C_VISCOUS * friction_scale * spread
    x = np.zeros(n)
    v = np.zeros(n)
    integ = np.zeros(n)
    vib = np.zeros(n)
    alpha = np.exp(-Ts / T_VIBRATION)
    out = {k: np.empty((n, n_samples)) for k in
           ("i_meas", "omega_meas", "a_meas", "v_true", "F_contact", "c_true")}
    i_cmd = np.zeros(n)

    def forces(x, v, t):
        F_fric = Fc * np.tanh(v / V_COULOMB_EPS) + cv * v
        if obstacle == "stiff":
            F_ct = K_STIFF * np.maximum(0.0, x - x_obstacle)
        elif obstacle == "soft":
            d = np.maximum(0.0, x - x_obstacle)
            F_ct = K_BUMPER * d + K_STIFF * np.maximum(0.0, d - D_BUMPER)
        elif obstacle == "step":
            F_ct = np.full_like(x, F_step if t >= t_step else 0.0)
        elif obstacle == "none":
            F_ct = np.zeros_like(x)
        else:
            raise ValueError(f"unknown obstacle {obstacle!r}")
        return F_fric, F_ct

    for k in range(n_samples):
        t = k * Ts
        F_fric, F_ct = forces(x, v, t)
        a = (K_t * i_cmd / tau - F_fric - F_ct) / J
        # sensors at the sample instant
        vib = alpha * vib + np.sqrt(1 - alpha * alpha) * rng.standard_normal(n)
        omega = v / tau
        omega_meas = OMEGA_QUANTUM * np.round(
            (omega + SIGMA_OMEGA * rng.standard_normal(n)) / OMEGA_QUANTUM)
        a_meas = (a + SIGMA_A_WHITE * rng.standard_normal(n)
                  + A_VIBRATION * (np.abs(v) / V_CRUISE) * vib)
        i_meas = i_cmd + SIGMA_I * rng.standard_normal(n)
        out["i_meas"][:, k] = i_meas
        out["omega_meas"][:, k] = omega_meas
        out["a_meas"][:, k] = a_meas
        out["v_true"][:, k] = v
        out["F_contact"][:, k] = F_ct
        with np.errstate(divide="ignore", invalid="ignore"):
            out["c_true"][:, k] = np.where(np.abs(v) > 1e-6, (F_fric + F_ct) / v, np.nan)
        # speed controller on the measured speed (new current for the next sample)
        v_ref = min(V_CRUISE * t / T_RAMP, V_CRUISE)
        v_ref = np.minimum(v_ref, np.sqrt(2 * A_BRAKE * np.maximum(stroke - x, 0.0)))
        e = v_ref - tau * omega_meas
        integ += e * Ts
        F_cmd = KP_SPEED * e + KI_SPEED * integ
        i_new = np.clip(F_cmd * tau / K_t, -I_MAX, I_MAX)
        # anti-windup: freeze the integrator while saturated
        sat = np.abs(F_cmd * tau / K_t) > I_MAX
        integ -= np.where(sat, e * Ts, 0.0)
        i_cmd = i_new
        # plant between samples
        for _ in range(substeps):
            F_fric, F_ct = forces(x, v, t)
            a = (K_t * i_cmd / tau - F_fric - F_ct) / J
            v = v + dt * a
            x = x + dt * v
    return Closings(t=np.arange(n_samples) * Ts, **out)
