"""Speed-controller design for the gate drive, with python-control.

The PI controller runs in the plant FMU at the sample time ``Ts`` on the *measured* motor speed
(rad/s) and commands the motor current (A). It is designed here on the loop the C code runs:

    i_cmd --z^-1--> ZOH --> current lag 1/(T_current s + 1) --> eta K_t / tau  [N]
          --> 1/(J s + b) [m/s] --> 1/tau [rad/s] --> 1/s [rad] --> resolver difference (1 - z^-1)/Ts

with J = m_leaf + J_motor/tau^2 the rigid-body mass and b the viscous friction. The controller is

    C(z) = Kp + Ki Ts z / (z - 1)        (backward-Euler integrator, as in model.c)

and the gains are solved so that the open loop ``L = C P`` crosses 0 dB at ``crossover`` with the
requested phase margin, then checked with ``control.stability_margins``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # for the annotations only: each function imports it where it designs
    import control as ct

from system.plant import (DEFAULTS, DESIGN_CROSSOVER, DESIGN_PHASE_MARGIN, equivalent_mass,
                          transmission_ratio)


@dataclass(frozen=True)
class SpeedControllerDesign:
    """Result of :func:`design_speed_controller`.

    Attributes
    ----------
    Kp : float
        Proportional gain [A.s/rad] (current per motor-speed error).
    Ki : float
        Integral gain [A/rad].
    crossover : float
        Achieved gain-crossover frequency [rad/s].
    phase_margin : float
        Achieved phase margin [deg].
    gain_margin : float
        Gain margin [-] (ratio, not dB).
    loop : control.TransferFunction
        Discrete open loop L(z) = C(z) P(z), sample time Ts.
    """

    Kp: float
    Ki: float
    crossover: float
    phase_margin: float
    gain_margin: float
    loop: ct.TransferFunction


def speed_loop_plant(params: dict | None = None) -> ct.TransferFunction:
    """Discrete plant P(z) from current command [A] to measured motor speed [rad/s].

    Parameters
    ----------
    params : dict, optional
        Plant parameters (names as in :mod:`system.plant`); missing ones take their defaults.

    Returns
    -------
    control.TransferFunction
        P(z) with sample time ``Ts``, including the current-loop lag, the rigid-body mechanics,
        the resolver's position difference and one sample of computation delay.
    """
    import control as ct  # here, not at the top: its import (scipy.signal) costs every verb ~2 s

    p = {**DEFAULTS, **(params or {})}
    tau = transmission_ratio(p)
    J = equivalent_mass(p)
    b = p["b_leaf"] + p["b_motor"]
    gain = p["efficiency"] * p["K_t"] / tau**2  # rad/s^2 per A, times J
    s = ct.tf("s")
    motor_angle = gain / ((p["T_current"] * s + 1) * (J * s + b) * s)  # rad per A
    Ts = p["Ts"]
    angle_sampled = ct.sample_system(motor_angle, Ts, method="zoh")
    z = ct.tf([1, 0], [1], Ts)
    resolver_speed = (z - 1) / (z * Ts)
    computation_delay = 1 / z
    return ct.minreal(angle_sampled * resolver_speed * computation_delay, verbose=False)


def pi_controller(Kp: float, Ki: float, Ts: float) -> ct.TransferFunction:
    """C(z) = Kp + Ki Ts z/(z-1) [A per rad/s], the PI law of the plant FMU."""
    import control as ct

    z = ct.tf([1, 0], [1], Ts)
    return Kp + Ki * Ts * z / (z - 1)


def design_speed_controller(params: dict | None = None, crossover: float = DESIGN_CROSSOVER,
                            phase_margin: float = DESIGN_PHASE_MARGIN) -> SpeedControllerDesign:
    """Discrete PI speed-controller gains for a crossover frequency and phase margin.

    Parameters
    ----------
    params : dict, optional
        Plant parameters; missing ones take the defaults of :mod:`system.plant`.
    crossover : float
        Gain-crossover frequency of the open loop [rad/s]; must be below the Nyquist frequency.
    phase_margin : float
        Phase margin [deg], in (0, 90).

    Returns
    -------
    SpeedControllerDesign
        Gains and the margins checked with ``control.stability_margins``.

    Raises
    ------
    ValueError
        If the specification is out of range or cannot be met with positive gains.

    Examples
    --------
    >>> d = design_speed_controller(crossover=30.0, phase_margin=60.0)
    >>> round(d.phase_margin, 1)
    60.0
    """
    p = {**DEFAULTS, **(params or {})}
    Ts = p["Ts"]
    if not (0 < crossover < math.pi / Ts):
        raise ValueError(f"crossover = {crossover} rad/s must lie in (0, pi/Ts = {math.pi / Ts:.0f})")
    if not (0 < phase_margin < 90):
        raise ValueError(f"phase_margin = {phase_margin} deg must lie in (0, 90)")
    plant = speed_loop_plant(p)
    zc = np.exp(1j * crossover * Ts)
    P = complex(plant(zc))
    # C must place L = C P at |L| = 1, arg L = -180 deg + phase_margin.
    C_target = np.exp(1j * math.radians(phase_margin - 180.0)) / P
    D = Ts * zc / (zc - 1)  # the integrator's frequency response
    Ki = C_target.imag / D.imag
    Kp = C_target.real - Ki * D.real
    if Kp <= 0 or Ki <= 0:
        raise ValueError(
            f"crossover = {crossover} rad/s with phase_margin = {phase_margin} deg needs "
            f"Kp = {Kp:.3g}, Ki = {Ki:.3g}: not reachable by a PI controller on this plant")
    import control as ct

    loop = pi_controller(Kp, Ki, Ts) * plant
    with warnings.catch_warnings():
        # python-control falls back from its polynomial to its frequency-response method on
        # this high-order discrete loop, and says so; the fallback is the accurate one here.
        warnings.simplefilter("ignore", UserWarning)
        gm, pm, _, _, wgc, _ = ct.stability_margins(loop)
    return SpeedControllerDesign(Kp=float(Kp), Ki=float(Ki), crossover=float(wgc),
                                 phase_margin=float(pm), gain_margin=float(gm), loop=loop)
