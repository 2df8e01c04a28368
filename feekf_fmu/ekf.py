"""Friction Estimation Extended Kalman Filter (FEEKF), section 3 of the paper.

State, in the paper's notation and in the gate's linear frame (see :mod:`feekf_fmu.params`)::

    x = (x1, x2, x3) = (c, omega_dot, omega)      [N*s/m, m/s2, m/s]
    u = T_m / tau = K_t * i_m / tau                [N]
    z = (z1, z2) = (omega_dot, omega) measured     [m/s2, m/s]

Model (eq. 5)::

    c(k+1)         = c(k)                                + w1
    omega_dot(k+1) = (u(k) - c(k) * omega(k)) / J        + w2
    omega(k+1)     = omega(k) + Ts * omega_dot(k)        + w3

Jacobian F = df/dx (eq. 6), measurement matrix H (eq. 7), diagonal Q and R (eq. 8).
In the linear frame ``omega`` is the leaf speed ``v = tau * omega_m`` and ``omega_dot``
is the leaf acceleration ``a_l`` (eq. 9 is the identity).

Each sample is processed as *update with z(k), then predict x(k+1) with u(k)*, so the
estimate c(k|k) uses the measurement of the same instant and the input is not delayed.

Two implementations are given:

* :class:`FeekfEKF` - hand-written closed-form 3x3 filter in pure Python floats (no
  numpy), the one the FMU runs;
* :func:`make_filterpy_ekf` - the reference built on ``filterpy``'s
  ``ExtendedKalmanFilter``; the tests check both agree to 1e-9.

The force filter of the ``force`` method (:class:`ForceKF`, reference
:func:`make_filterpy_force_kf` on filterpy's ``KalmanFilter``) is the same filter with the
friction term ``c * omega`` replaced by a state ``F_r`` [N]: linear, and defined at standstill.

Both use the Joseph form for the covariance update, so P stays symmetric positive
definite.  When ``use_accelerometer`` is false the measurement is the speed alone
(H = [0 0 1]).
"""
from __future__ import annotations

import math
from typing import Sequence

from . import params as _p

__all__ = ["FeekfEKF", "ForceKF", "make_filterpy_ekf", "make_filterpy_force_kf", "jacobian_F",
           "force_F", "H_MATRIX"]

#: Measurement matrix of eq. 7 (acceleration and speed measured).
H_MATRIX = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def jacobian_F(x: Sequence[float], J: float, Ts: float):
    """Jacobian F = df/dx of eq. 6 at state ``x = (c, omega_dot, omega)``.

    Parameters
    ----------
    x : sequence of 3 float
        State (c [N*s/m], omega_dot [m/s2], omega [m/s]).
    J : float
        Equivalent mass [kg].
    Ts : float
        Sampling time [s].

    Returns
    -------
    tuple of 3 tuples of 3 float
    """
    c, _, omega = x[0], x[1], x[2]
    return ((1.0, 0.0, 0.0),
            (-omega / J, 0.0, -c / J),
            (0.0, Ts, 1.0))


def force_F(J: float, Ts: float):
    """Transition matrix F of the force filter (:class:`ForceKF`), state (F_r, omega_dot, omega).

    Parameters
    ----------
    J : float
        Equivalent mass [kg].
    Ts : float
        Sampling time [s].
    """
    return ((1.0, 0.0, 0.0),
            (-1.0 / J, 0.0, 0.0),
            (0.0, Ts, 1.0))


class _KinematicFilter:
    """What the FEEKF and the force filter share: the state (x1, omega_dot, omega), the
    measurement z = (omega_dot, omega) with H of eq. 7, the Joseph-form update, and the
    defaults of the kinematic states' noise and initial values.

    Subclasses give x1 its meaning, its defaults (:attr:`X1_DEFAULTS`) and the propagation
    (:meth:`predict`). The covariance is kept as its upper triangle, ``cov = [p11, p12, p13,
    p22, p23, p33]``, unpacked in one statement where a step needs it.
    """

    __slots__ = ("K_t", "tau", "J", "Ts", "q1", "q2", "q3", "r1", "r2",
                 "use_accelerometer", "x1", "omega_dot", "omega", "cov", "_u_gain")

    #: x1's process noise variance, initial value and initial variance (the subclass's state)
    X1_DEFAULTS: tuple = ()

    @classmethod
    def defaults(cls):
        """The default diagonals of Q and P0 and the default x0, as ``(Q, x0, P0)``: x1's from
        :attr:`X1_DEFAULTS`, the kinematic states' (omega_dot, omega) the same for every filter.
        """
        q1, x1, p1 = cls.X1_DEFAULTS
        return ((q1, _p.Q_OMEGA_DOT, _p.Q_OMEGA), (x1, 0.0, 0.0),
                (p1, _p.P0_OMEGA_DOT, _p.P0_OMEGA))

    def __init__(self, K_t: float = _p.K_T, tau: float = _p.TAU, J: float = _p.J,
                 Ts: float = _p.TS, Q: Sequence[float] | None = None,
                 R: Sequence[float] = (_p.R_OMEGA_DOT, _p.R_OMEGA),
                 use_accelerometer: bool = True,
                 x0: Sequence[float] | None = None,
                 P0: Sequence[float] | None = None):
        Q_default, x0_default, P0_default = self.defaults()
        Q = Q_default if Q is None else Q
        x0 = x0_default if x0 is None else x0
        P0 = P0_default if P0 is None else P0
        if not (J > 0.0 and Ts > 0.0 and tau > 0.0):
            raise ValueError("J, Ts and tau must be positive")
        if len(Q) != 3 or len(R) != 2 or min(Q) < 0.0 or min(R) <= 0.0:
            raise ValueError("Q needs 3 non-negative and R 2 positive variances")
        self.K_t = float(K_t)
        self.tau = float(tau)
        self.J = float(J)
        self.Ts = float(Ts)
        self.q1, self.q2, self.q3 = (float(q) for q in Q)
        self.r1, self.r2 = (float(r) for r in R)
        self.use_accelerometer = bool(use_accelerometer)
        self._u_gain = self.K_t / self.tau
        self.x1, self.omega_dot, self.omega = (float(v) for v in x0)
        p11, p22, p33 = (float(v) for v in P0)
        self.cov = [p11, 0.0, 0.0, p22, 0.0, p33]

    # -- views in textbook notation ------------------------------------------------
    @property
    def x(self):
        return [self.x1, self.omega_dot, self.omega]

    @property
    def P(self):
        p11, p12, p13, p22, p23, p33 = self.cov
        return ((p11, p12, p13),
                (p12, p22, p23),
                (p13, p23, p33))

    @property
    def Q(self):
        return (self.q1, self.q2, self.q3)

    @property
    def R(self):
        return (self.r1, self.r2)

    def predict(self, u: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def update(self, z_omega_dot: float, z_omega: float) -> bool:
        """Correct with measured acceleration [m/s2] and speed [m/s] (Joseph form).

        Returns False (and leaves the state untouched) if the innovation covariance is
        not positive or the result is not finite.
        """
        if not self.use_accelerometer:
            return self._update_speed_only(z_omega)
        p11, p12, p13, p22, p23, p33 = self.cov
        r1 = self.r1
        r2 = self.r2
        s11 = p22 + r1
        s12 = p23
        s22 = p33 + r2
        det = s11 * s22 - s12 * s12
        if not det > 0.0:
            return False
        i11 = s22 / det
        i12 = -s12 / det
        i22 = s11 / det
        # K = P H^T S^-1, P H^T = columns 2, 3 of P
        k11 = p12 * i11 + p13 * i12
        k12 = p12 * i12 + p13 * i22
        k21 = p22 * i11 + p23 * i12
        k22 = p22 * i12 + p23 * i22
        k31 = p23 * i11 + p33 * i12
        k32 = p23 * i12 + p33 * i22
        y1 = z_omega_dot - self.omega_dot
        y2 = z_omega - self.omega
        # Joseph form: P = A P A^T + K R K^T with A = I - K H
        a22 = 1.0 - k21
        a33 = 1.0 - k32
        # M = A P, row by row (A row 1 = (1, -k11, -k12), etc.)
        m11 = p11 - k11 * p12 - k12 * p13
        m12 = p12 - k11 * p22 - k12 * p23
        m13 = p13 - k11 * p23 - k12 * p33
        m22 = a22 * p22 - k22 * p23
        m23 = a22 * p23 - k22 * p33
        m32 = -k31 * p22 + a33 * p23
        m33 = -k31 * p23 + a33 * p33
        return self._correct(
            self.x1 + k11 * y1 + k12 * y2, k21 * y1 + k22 * y2, k31 * y1 + k32 * y2,
            (m11 - k11 * m12 - k12 * m13 + r1 * k11 * k11 + r2 * k12 * k12,
             a22 * m12 - k22 * m13 + r1 * k11 * k21 + r2 * k12 * k22,
             -k31 * m12 + a33 * m13 + r1 * k11 * k31 + r2 * k12 * k32,
             a22 * m22 - k22 * m23 + r1 * k21 * k21 + r2 * k22 * k22,
             -k31 * m22 + a33 * m23 + r1 * k21 * k31 + r2 * k22 * k32,
             -k31 * m32 + a33 * m33 + r1 * k31 * k31 + r2 * k32 * k32))

    def _update_speed_only(self, z_omega: float) -> bool:
        p11, p12, p13, p22, p23, p33 = self.cov
        r2 = self.r2
        s = p33 + r2
        if not s > 0.0:
            return False
        k1 = p13 / s
        k2 = p23 / s
        k3 = p33 / s
        y = z_omega - self.omega
        a33 = 1.0 - k3
        # A = I - K [0 0 1]; rows (1, 0, -k1), (0, 1, -k2), (0, 0, a33)
        m11 = p11 - k1 * p13
        m12 = p12 - k1 * p23
        m13 = p13 - k1 * p33
        m22 = p22 - k2 * p23
        m23 = p23 - k2 * p33
        m33 = a33 * p33
        return self._correct(
            self.x1 + k1 * y, k2 * y, k3 * y,
            (m11 - k1 * m13 + r2 * k1 * k1,
             m12 - k2 * m13 + r2 * k1 * k2,
             a33 * m13 + r2 * k1 * k3,
             m22 - k2 * m23 + r2 * k2 * k2,
             a33 * m23 + r2 * k2 * k3,
             a33 * m33 + r2 * k3 * k3))

    def _correct(self, x1: float, d_omega_dot: float, d_omega: float, cov: tuple) -> bool:
        """Take the corrected x1 [x1's unit], the corrections of omega_dot [m/s2] and omega
        [m/s] and the new covariance's upper triangle, unless they are not finite (then False
        and nothing changes): one NaN would otherwise stay in the filter for good.
        """
        if not math.isfinite(x1 + cov[0] + cov[3] + cov[5]):
            return False
        self.x1 = x1
        self.omega_dot += d_omega_dot
        self.omega += d_omega
        self.cov[:] = cov
        return True

    def step(self, i_m: float, omega_m: float, a_l: float) -> float:
        """One sample from raw sensor values; returns x1(k|k).

        Parameters
        ----------
        i_m, omega_m, a_l : float
            Motor current [A], motor speed [rad/s] and leaf acceleration [m/s2] (the last
            ignored without accelerometer).
        """
        self.update(a_l, self.tau * omega_m)
        x1 = self.x1
        self.predict(self._u_gain * i_m)
        return x1

    # -- state for FMU get/set ----------------------------------------------------
    def get_state(self) -> tuple:
        """(x1, omega_dot, omega, p11, p12, p13, p22, p23, p33)."""
        return (self.x1, self.omega_dot, self.omega, *self.cov)

    def set_state(self, s: Sequence[float]) -> None:
        """Restore what :meth:`get_state` returned."""
        v = [float(x) for x in s]
        if len(v) != 9:
            raise ValueError(f"a filter's state has 9 values, not {len(v)}")
        self.x1, self.omega_dot, self.omega = v[:3]
        self.cov = v[3:]


class FeekfEKF(_KinematicFilter):
    """FEEKF in closed form, pure Python floats (no numpy in the step).

    Parameters
    ----------
    K_t : float
        Motor torque constant [N*m/A].
    tau : float
        Transmission ratio [m/rad]; leaf speed = tau * motor speed.
    J : float
        Equivalent mass in the linear frame [kg].
    Ts : float
        Sampling time [s].
    Q : sequence of 3 float
        Diagonal of the process noise covariance (eq. 8):
        [(N*s/m)^2, (m/s2)^2, (m/s)^2].
    R : sequence of 2 float
        Diagonal of the measurement noise covariance (eq. 8): [(m/s2)^2, (m/s)^2].
    use_accelerometer : bool
        If false, only the speed is measured (H = [0 0 1]) and z1 is ignored.
    x0 : sequence of 3 float, optional
        Initial state; default (C0, 0, 0).
    P0 : sequence of 3 float, optional
        Diagonal of the initial covariance.

    Attributes
    ----------
    x : list of 3 float
        State estimate (c, omega_dot, omega) after the last :meth:`update` or
        :meth:`predict`.
    P : tuple of 3 tuples of 3 float
        Covariance (read-only view built from the six stored entries).
    """

    __slots__ = ()
    X1_DEFAULTS = (_p.Q_C, _p.C0, _p.P0_C)

    def predict(self, u: float) -> None:
        """Propagate x and P over one sample with drive force ``u`` [N] (eq. 5, 6)."""
        c = self.x1
        wd = self.omega_dot
        w = self.omega
        Ts = self.Ts
        J = self.J
        f21 = -w / J
        f23 = -c / J
        p11, p12, p13, p22, p23, p33 = self.cov
        # N = F P (rows 2 and 3; row 1 is P's first row)
        n20 = f21 * p11 + f23 * p13
        n22 = f21 * p13 + f23 * p33
        n21 = f21 * p12 + f23 * p23
        n31 = Ts * p22 + p23
        n32 = Ts * p23 + p33
        self.cov[:] = (p11 + self.q1, n20, Ts * p12 + p13,
                       f21 * n20 + f23 * n22 + self.q2, Ts * n21 + n22, Ts * n31 + n32 + self.q3)
        # state (eq. 5)
        self.omega_dot = (u - c * w) / J
        self.omega = w + Ts * wd


class ForceKF(_KinematicFilter):
    """Kalman filter on the resisting force F_r, pure Python floats: the FEEKF's model with
    the friction term c*omega replaced by a force state, so nothing divides by the speed.

    State and model, in the FEEKF's notation and frame::

        x = (F_r, omega_dot, omega)                     [N, m/s2, m/s]
        F_r(k+1)       = F_r(k)                          + w1
        omega_dot(k+1) = (u(k) - F_r(k)) / J             + w2
        omega(k+1)     = omega(k) + Ts * omega_dot(k)    + w3

    The model is linear: F = [[1, 0, 0], [-1/J, 0, 0], [0, Ts, 1]] (:data:`force_F`), H as
    eq. 7. The sensitivity of the predicted acceleration to F_r is -1/J at every speed (the
    FEEKF's to c is -omega/J, which vanishes at standstill).

    Parameters
    ----------
    K_t, tau, J, Ts, R, use_accelerometer
        As :class:`FeekfEKF`.
    Q : sequence of 3 float
        Diagonal of the process noise covariance: [N^2, (m/s2)^2, (m/s)^2].
    x0, P0 : sequence of 3 float, optional
        Initial state (default (F0, 0, 0)) and diagonal of its covariance.
    """

    __slots__ = ()
    X1_DEFAULTS = (_p.Q_F, _p.F0, _p.P0_F)

    def predict(self, u: float) -> None:
        """Propagate x and P over one sample with drive force ``u`` [N]: P = F P F^T + Q."""
        Ts = self.Ts
        f21 = -1.0 / self.J
        p11, p12, p13, p22, p23, p33 = self.cov
        # F P F^T with F = [[1, 0, 0], [f21, 0, 0], [0, Ts, 1]]
        self.cov[:] = (p11 + self.q1, f21 * p11, Ts * p12 + p13, f21 * f21 * p11 + self.q2,
                       f21 * (Ts * p12 + p13), Ts * Ts * p22 + 2.0 * Ts * p23 + p33 + self.q3)
        wd = self.omega_dot
        self.omega_dot = (u - self.x1) / self.J
        self.omega += Ts * wd


def make_filterpy_ekf(**params):
    """Reference FEEKF on ``filterpy.kalman.ExtendedKalmanFilter``.

    Parameters
    ----------
    **params
        Those of :class:`FeekfEKF`, with its defaults (a closed-form twin is built from them
        and the reference takes its J, Ts, Q, R, x0 and P0).

    Returns
    -------
    filterpy EKF
        Attributes ``x, P, F, Q, R, K, y, S``, with the nonlinear propagation of eq. 5 in
        ``predict_x`` and a ``step(i_m, omega_m, a_l)`` method that mirrors
        :meth:`FeekfEKF.step`.
    """
    import numpy as np
    from filterpy.kalman import ExtendedKalmanFilter

    twin = FeekfEKF(**params)
    J, Ts = twin.J, twin.Ts
    H = _measurement_matrix(twin)

    class _FilterpyFeekf(ExtendedKalmanFilter):
        def predict_x(self, u=0.0):
            c, wd, w = self.x[:, 0]
            self.x = np.array([[c], [(u - c * w) / J], [w + Ts * wd]])

        def predict(self, u=0.0):
            self.F = np.array(jacobian_F(self.x[:, 0], J, Ts))
            super().predict(u)

        def step(self, i_m, omega_m, a_l):
            self.update(_measurement(twin, omega_m, a_l), lambda x: H, lambda x: H @ x)
            c = float(self.x[0, 0])
            self.predict(twin.K_t * i_m / twin.tau)
            return c

    return _initialised(_FilterpyFeekf(dim_x=3, dim_z=len(H)), twin)


def make_filterpy_force_kf(**params):
    """Reference force filter on ``filterpy.kalman.KalmanFilter`` (F, B, H, Q, R).

    Parameters
    ----------
    **params
        Those of :class:`ForceKF`, with its defaults, as :func:`make_filterpy_ekf`.

    Returns
    -------
    filterpy KalmanFilter
        With a ``step(i_m, omega_m, a_l)`` method that mirrors :meth:`ForceKF.step`
        (update with z(k), then predict with u(k)).
    """
    import numpy as np
    from filterpy.kalman import KalmanFilter

    twin = ForceKF(**params)

    class _FilterpyForce(KalmanFilter):
        def step(self, i_m, omega_m, a_l):
            self.update(_measurement(twin, omega_m, a_l))
            F_r = float(self.x[0, 0])
            self.predict(u=np.array([[twin.K_t * i_m / twin.tau]]))
            return F_r

    kf = _FilterpyForce(dim_x=3, dim_z=len(_measurement_matrix(twin)), dim_u=1)
    kf.F = np.array(force_F(twin.J, twin.Ts))
    kf.B = np.array([[0.0], [1.0 / twin.J], [0.0]])
    kf.H = _measurement_matrix(twin)
    return _initialised(kf, twin)


def _measurement_matrix(twin):
    """H of eq. 7, or its speed row alone when `twin` has no accelerometer (numpy array)."""
    import numpy as np

    return np.array(H_MATRIX if twin.use_accelerometer else (H_MATRIX[1],))


def _measurement(twin, omega_m, a_l):
    """The measurement z as a column (numpy array): (a_l, tau * omega_m), or the speed alone
    when `twin` has no accelerometer; a_l [m/s2], omega_m [rad/s]."""
    import numpy as np

    v = twin.tau * omega_m
    return np.array([[a_l], [v]]) if twin.use_accelerometer else np.array([[v]])


def _initialised(kf, twin):
    """A filterpy filter given the state, covariance and noise of its closed-form `twin`."""
    import numpy as np

    kf.x = np.array(twin.x, dtype=float).reshape(3, 1)
    kf.P = np.array(twin.P, dtype=float)
    kf.Q = np.diag(np.asarray(twin.Q, dtype=float))
    kf.R = np.diag(np.asarray(twin.R if twin.use_accelerometer else twin.R[1:], dtype=float))
    return kf
