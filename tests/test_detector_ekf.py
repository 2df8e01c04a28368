"""FEEKF estimator (paper section 3): reference equality, convergence, covariance."""
import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.ekf import (FeekfEKF, ForceKF, force_F, jacobian_F, make_filterpy_ekf,
                           make_filterpy_force_kf)
from feekf_fmu.synthetic import simulate_closings

T_STEP = 8.0          # time of the external force step [s]
F_STEP = 300.0        # size of the step [N]
CONVERGENCE_TIME = 0.05   # stated convergence time of c after a step [s]


@pytest.fixture(scope="module")
def step_closing():
    return simulate_closings(1, seed=3, obstacle="step", t_step=T_STEP, F_step=F_STEP)


def run(ekf, closing):
    i, w, a = closing.closing(0)
    return np.array([ekf.step(i[k], w[k], a[k]) for k in range(len(i))])


@pytest.mark.parametrize("use_accelerometer", [True, False])
def test_closed_form_step_equals_filterpy_over_a_whole_closing(step_closing,
                                                               use_accelerometer):
    fast = run(FeekfEKF(use_accelerometer=use_accelerometer), step_closing)
    ref = run(make_filterpy_ekf(use_accelerometer=use_accelerometer), step_closing)
    rel = np.abs(fast - ref) / np.abs(ref)
    assert rel.max() <= 1e-9


def test_covariance_stays_symmetric_positive_definite(step_closing):
    ekf = FeekfEKF()
    ref = make_filterpy_ekf()
    i, w, a = step_closing.closing(0)
    for k in range(len(i)):
        ekf.step(i[k], w[k], a[k])
        ref.step(i[k], w[k], a[k])
        if k % 500 == 0:
            P = np.array(ekf.P)
            assert np.allclose(P, P.T, rtol=0, atol=0)
            assert np.linalg.eigvalsh(P).min() > 0.0
            assert np.allclose(P, ref.P, rtol=1e-8, atol=0)


def test_jacobian_is_the_derivative_of_the_model():
    J, Ts, u = params.J, params.TS, 130.0
    x = np.array([600.0, 0.01, 0.2])

    def f(x):
        return np.array([x[0], (u - x[0] * x[2]) / J, x[2] + Ts * x[1]])

    num = np.column_stack([(f(x + h) - f(x - h)) / (2 * 1e-6)
                           for h in np.eye(3) * 1e-6])
    assert np.allclose(np.array(jacobian_F(x, J, Ts)), num, rtol=1e-6, atol=1e-12)


def test_c_converges_within_50_ms_after_a_step_of_external_force(step_closing):
    c = run(FeekfEKF(), step_closing)
    c_true = step_closing.c_true[0]
    k0 = int(T_STEP / params.TS)
    kc = k0 + int(CONVERGENCE_TIME / params.TS)
    # before the step: unbiased within 5 % during cruise
    assert abs(c[k0 - 4000:k0].mean() / c_true[k0 - 4000:k0].mean() - 1) < 0.05
    # after CONVERGENCE_TIME: every 10 ms average within 10 % of the new c
    err = (c[kc:kc + 1000] - c_true[kc:kc + 1000]).reshape(-1, 10).mean(axis=1)
    assert np.all(np.abs(err) < 0.10 * c_true[kc])
    # and not before: it is a real transient, not an instantaneous jump
    assert c[k0 + 2] < c_true[k0 + 2] * 0.9


def test_without_accelerometer_c_still_follows_cruise_friction(step_closing):
    c = run(FeekfEKF(use_accelerometer=False), step_closing)
    c_true = step_closing.c_true[0]
    sl = slice(3000, 7900)
    assert abs(c[sl].mean() / c_true[sl].mean() - 1) < 0.05


def test_rejects_nonsense_parameters():
    with pytest.raises(ValueError):
        FeekfEKF(J=0.0)
    with pytest.raises(ValueError):
        FeekfEKF(R=(0.0, 1e-6))


# ---------------------------------------------------------------- the force filter (ForceKF)

@pytest.mark.parametrize("use_accelerometer", [True, False])
def test_force_filter_equals_filterpy_kalman_filter_over_a_whole_closing(step_closing,
                                                                          use_accelerometer):
    fast = run(ForceKF(use_accelerometer=use_accelerometer), step_closing)
    ref = run(make_filterpy_force_kf(use_accelerometer=use_accelerometer), step_closing)
    assert np.abs(fast - ref).max() <= 1e-9 * np.abs(ref).max()


def test_force_filter_transition_is_the_derivative_of_its_model():
    J, Ts = params.J, params.TS
    x, u = np.array([120.0, 0.3, 0.15]), 250.0

    def f(x):
        return np.array([x[0], (u - x[0]) / J, x[2] + Ts * x[1]])

    numeric = np.column_stack([(f(x + e) - f(x - e)) / 2e-6 for e in np.eye(3) * 1e-6])
    assert np.allclose(numeric, force_F(J, Ts), rtol=1e-7, atol=1e-12)


def test_force_estimate_follows_a_force_step_at_every_speed(step_closing):
    """F_r is F = c*v seen without dividing by v: after the step it settles F_STEP above its
    value before the step, within the FEEKF's stated convergence time."""
    F_r = run(ForceKF(), step_closing)
    k = int(T_STEP / params.TS)
    before = F_r[k - 200:k].mean()
    after = F_r[k + int(CONVERGENCE_TIME / params.TS):k + 400].mean()
    assert after - before == pytest.approx(F_STEP, rel=0.1)


def test_force_estimate_at_standstill_is_the_drive_force():
    """Pinned: the leaf does not move, so every newton of drive force is resisting force. The
    force filter reports it; the FEEKF's c = F/v has no finite value there and runs away."""
    kf, feekf = ForceKF(), FeekfEKF()
    i_m = 8.0  # A, u = K_t*i_m/tau = 960 N
    for _ in range(500):
        F = kf.step(i_m, 0.0, 0.0)
        c = feekf.step(i_m, 0.0, 0.0)
    assert F == pytest.approx(params.K_T * i_m / params.TAU, rel=1e-3)
    assert c > 100 * params.C0
