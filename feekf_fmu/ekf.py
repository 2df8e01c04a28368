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

Both use the Joseph form for the covariance update, so P stays symmetric positive
definite.  When ``use_accelerometer`` is false the measurement is the speed alone
(H = [0 0 1]).
"""
from __future__ import annotations

import math
from typing import Sequence

from . import params as _p

__all__ = ["FeekfEKF", "make_filterpy_ekf", "jacobian_F", "H_MATRIX"]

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


class FeekfEKF:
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

    __slots__ = ("K_t", "tau", "J", "Ts", "q1", "q2", "q3", "r1", "r2",
                 "use_accelerometer", "c", "wd", "w",
                 "p11", "p12", "p13", "p22", "p23", "p33", "_u_gain")

    def __init__(self, K_t: float = _p.K_T, tau: float = _p.TAU, J: float = _p.J,
                 Ts: float = _p.TS,
                 Q: Sequence[float] = (_p.Q_C, _p.Q_OMEGA_DOT, _p.Q_OMEGA),
                 R: Sequence[float] = (_p.R_OMEGA_DOT, _p.R_OMEGA),
                 use_accelerometer: bool = True,
                 x0: Sequence[float] | None = None,
                 P0: Sequence[float] | None = None):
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
        x0 = (_p.C0, 0.0, 0.0) if x0 is None else x0
        P0 = (_p.P0_C, _p.P0_OMEGA_DOT, _p.P0_OMEGA) if P0 is None else P0
        self.c, self.wd, self.w = (float(v) for v in x0)
        self.p11, self.p22, self.p33 = (float(v) for v in P0)
        self.p12 = self.p13 = self.p23 = 0.0

    # -- views in textbook notation ------------------------------------------------
    @property
    def x(self):
        return [self.c, self.wd, self.w]

    @property
    def P(self):
        return ((self.p11, self.p12, self.p13),
                (self.p12, self.p22, self.p23),
                (self.p13, self.p23, self.p33))

    @property
    def Q(self):
        return (self.q1, self.q2, self.q3)

    @property
    def R(self):
        return (self.r1, self.r2)

    # -- filter steps --------------------------------------------------------------
    def predict(self, u: float) -> None:
        """Propagate x and P over one sample with drive force ``u`` [N] (eq. 5, 6)."""
        c = self.c
        wd = self.wd
        w = self.w
        Ts = self.Ts
        J = self.J
        f21 = -w / J
        f23 = -c / J
        p11 = self.p11
        p12 = self.p12
        p13 = self.p13
        p22 = self.p22
        p23 = self.p23
        p33 = self.p33
        # N = F P (rows 2 and 3; row 1 is P's first row)
        n20 = f21 * p11 + f23 * p13
        n22 = f21 * p13 + f23 * p33
        n21 = f21 * p12 + f23 * p23
        n31 = Ts * p22 + p23
        n32 = Ts * p23 + p33
        self.p12 = n20
        self.p13 = Ts * p12 + p13
        self.p22 = f21 * n20 + f23 * n22 + self.q2
        self.p23 = Ts * n21 + n22
        self.p33 = Ts * n31 + n32 + self.q3
        self.p11 = p11 + self.q1
        # state (eq. 5)
        self.wd = (u - c * w) / J
        self.w = w + Ts * wd

    def update(self, z_omega_dot: float, z_omega: float) -> bool:
        """Correct with measured acceleration [m/s2] and speed [m/s] (Joseph form).

        Returns False (and leaves the state untouched) if the innovation covariance is
        not positive or the result is not finite.
        """
        if not self.use_accelerometer:
            return self._update_speed_only(z_omega)
        p11 = self.p11
        p12 = self.p12
        p13 = self.p13
        p22 = self.p22
        p23 = self.p23
        p33 = self.p33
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
        y1 = z_omega_dot - self.wd
        y2 = z_omega - self.w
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
        n11 = m11 - k11 * m12 - k12 * m13 + r1 * k11 * k11 + r2 * k12 * k12
        n12 = a22 * m12 - k22 * m13 + r1 * k11 * k21 + r2 * k12 * k22
        n13 = -k31 * m12 + a33 * m13 + r1 * k11 * k31 + r2 * k12 * k32
        n22 = a22 * m22 - k22 * m23 + r1 * k21 * k21 + r2 * k22 * k22
        n23 = -k31 * m22 + a33 * m23 + r1 * k21 * k31 + r2 * k22 * k32
        n33 = -k31 * m32 + a33 * m33 + r1 * k31 * k31 + r2 * k32 * k32
        c = self.c + k11 * y1 + k12 * y2
        if not math.isfinite(c + n11 + n22 + n33):
            return False
        self.c = c
        self.wd += k21 * y1 + k22 * y2
        self.w += k31 * y1 + k32 * y2
        self.p11 = n11
        self.p12 = n12
        self.p13 = n13
        self.p22 = n22
        self.p23 = n23
        self.p33 = n33
        return True

    def _update_speed_only(self, z_omega: float) -> bool:
        p11 = self.p11
        p12 = self.p12
        p13 = self.p13
        p22 = self.p22
        p23 = self.p23
        p33 = self.p33
        r2 = self.r2
        s = p33 + r2
        if not s > 0.0:
            return False
        k1 = p13 / s
        k2 = p23 / s
        k3 = p33 / s
        y = z_omega - self.w
        a33 = 1.0 - k3
        # A = I - K [0 0 1]; rows (1, 0, -k1), (0, 1, -k2), (0, 0, a33)
        m11 = p11 - k1 * p13
        m12 = p12 - k1 * p23
        m13 = p13 - k1 * p33
        m22 = p22 - k2 * p23
        m23 = p23 - k2 * p33
        m33 = a33 * p33
        n11 = m11 - k1 * m13 + r2 * k1 * k1
        n12 = m12 - k2 * m13 + r2 * k1 * k2
        n13 = a33 * m13 + r2 * k1 * k3
        n22 = m22 - k2 * m23 + r2 * k2 * k2
        n23 = a33 * m23 + r2 * k2 * k3
        n33 = a33 * m33 + r2 * k3 * k3
        c = self.c + k1 * y
        if not math.isfinite(c + n11 + n22 + n33):
            return False
        self.c = c
        self.wd += k2 * y
        self.w += k3 * y
        self.p11 = n11
        self.p12 = n12
        self.p13 = n13
        self.p22 = n22
        self.p23 = n23
        self.p33 = n33
        return True

    def step(self, i_m: float, omega_m: float, a_l: float) -> float:
        """One sample from raw sensor values; returns c(k|k) [N*s/m].

        Parameters
        ----------
        i_m : float
            Motor current [A].
        omega_m : float
            Motor speed [rad/s].
        a_l : float
            Leaf acceleration [m/s2] (ignored without accelerometer).
        """
        self.update(a_l, self.tau * omega_m)
        c = self.c
        self.predict(self._u_gain * i_m)
        return c

    # -- state for FMU get/set ----------------------------------------------------
    def get_state(self) -> tuple:
        return (self.c, self.wd, self.w, self.p11, self.p12, self.p13,
                self.p22, self.p23, self.p33)

    def set_state(self, s: Sequence[float]) -> None:
        (self.c, self.wd, self.w, self.p11, self.p12, self.p13,
         self.p22, self.p23, self.p33) = (float(v) for v in s)


def make_filterpy_ekf(K_t: float = _p.K_T, tau: float = _p.TAU, J: float = _p.J,
                      Ts: float = _p.TS,
                      Q: Sequence[float] = (_p.Q_C, _p.Q_OMEGA_DOT, _p.Q_OMEGA),
                      R: Sequence[float] = (_p.R_OMEGA_DOT, _p.R_OMEGA),
                      use_accelerometer: bool = True,
                      x0: Sequence[float] | None = None,
                      P0: Sequence[float] | None = None):
    """Reference FEEKF on ``filterpy.kalman.ExtendedKalmanFilter``.

    Same parameters as :class:`FeekfEKF`.  The returned object is a filterpy EKF
    (attributes ``x, P, F, Q, R, K, y, S``) with the nonlinear propagation of eq. 5
    in ``predict_x`` and a ``step(i_m, omega_m, a_l)`` method that mirrors
    :meth:`FeekfEKF.step`.
    """
    import numpy as np
    from filterpy.kalman import ExtendedKalmanFilter

    dim_z = 2 if use_accelerometer else 1
    H = np.array(H_MATRIX if use_accelerometer else (H_MATRIX[1],))

    class _FilterpyFeekf(ExtendedKalmanFilter):
        def predict_x(self, u=0.0):
            c, wd, w = self.x[:, 0]
            self.x = np.array([[c], [(u - c * w) / J], [w + Ts * wd]])

        def predict(self, u=0.0):
            self.F = np.array(jacobian_F(self.x[:, 0], J, Ts))
            super().predict(u)

        def step(self, i_m, omega_m, a_l):
            z = np.array([[a_l], [tau * omega_m]]) if use_accelerometer \
                else np.array([[tau * omega_m]])
            self.update(z, lambda x: H, lambda x: H @ x)
            c = float(self.x[0, 0])
            self.predict(K_t * i_m / tau)
            return c

    ekf = _FilterpyFeekf(dim_x=3, dim_z=dim_z)
    x0 = (_p.C0, 0.0, 0.0) if x0 is None else x0
    P0 = (_p.P0_C, _p.P0_OMEGA_DOT, _p.P0_OMEGA) if P0 is None else P0
    ekf.x = np.array(x0, dtype=float).reshape(3, 1)
    ekf.P = np.diag(np.asarray(P0, dtype=float))
    ekf.Q = np.diag(np.asarray(Q, dtype=float))
    ekf.R = np.diag(np.asarray(R if use_accelerometer else R[1:], dtype=float))
    return ekf
