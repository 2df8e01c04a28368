"""The detection floor (system/floor.py): the divergence against closed forms, and the floor's
dependence on what it must depend on."""
import math

import numpy as np
import pytest

from system.floor import Sensors, detection_floor, divergence, threshold

WHITE = dict(J=720.0, Ts=1e-3, sigma_force=0.0, sigma_speed=1e6, sigma_accel=0.05, vibration=0.0,
             vibration_frequency=25.0, vibration_damping=0.2)


def test_with_white_accelerometer_noise_alone_the_divergence_is_the_sum_of_squared_snr():
    """No speed information (a resolver of huge noise) and a white accelerometer: the samples
    are independent, so D(T) = sum over k < T of (F_k / J)^2 / (2 sigma_a^2)."""
    s = Sensors(**WHITE)
    force = 100.0 * np.arange(30)
    for T in (1, 5, 30):
        expected = float(np.sum((force[:T] / s.J) ** 2)) / (2 * s.sigma_accel ** 2)
        assert divergence(s, force, T) == pytest.approx(expected, rel=1e-6)


def test_the_speed_alone_sees_the_integrated_force():
    """Without the accelerometer, a step force F is seen as the speed's ramp Ts F k / J in white
    resolver noise: D(T) = sum over k < T of (Ts F k / J)^2 / (2 sigma_v^2)."""
    s = Sensors(**{**WHITE, "sigma_speed": 2e-4})
    force = np.full(40, 50.0)
    T = 40
    expected = sum((s.Ts * 50.0 * k / s.J) ** 2 for k in range(T)) / (2 * s.sigma_speed ** 2)
    assert divergence(s, force, T, use_accelerometer=False) == pytest.approx(expected, rel=1e-6)


def test_the_floor_falls_with_the_contact_s_rate_and_rises_with_the_noise_and_the_threshold():
    stiff, soft = detection_floor("stiff", 0.2), detection_floor("soft", 0.2)
    assert 0 < stiff < soft < math.inf
    assert detection_floor("soft", 0.05) > soft  # a slower contact rises more slowly
    assert detection_floor("soft", 0.2, alpha=1e-6) > soft  # fewer false alarms cost delay
    noisy = detection_floor("soft", 0.2, params={"sigma_current": 0.5, "vibration_rms": 0.5})
    assert noisy > soft
    assert detection_floor("soft", 0.2, use_accelerometer=False) >= soft


def test_no_method_beats_the_floor(native_signature, plant_fmu, native_fmu, engine_library):
    """No detector can beat the best test of the measurements: every method's latency on cruise
    impacts is at or above its floor (a detector faster than the floor would mean the floor is
    wrong, e.g. a noise left out that the plant does not have)."""
    from feekf_fmu import params
    from feekf_fmu.methods import NAMES
    from system.campaign import closing_metrics
    from system.scenario import Scenario
    from system.simulation import GateSystem

    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        for kind in ("stiff", "soft"):
            floor = detection_floor(kind, 0.2)
            for j, x in enumerate((0.9, 1.4, 1.9)):
                scenario = Scenario(impact=kind, x_obstacle=x, seed=700 + j)
                row = closing_metrics(scenario, system.run(
                    scenario, {"mode": params.MODE_DETECT, "signature_file": str(native_signature)}))
                for m in NAMES:
                    t = row[f"activation_ms_{m}"]
                    assert not t * 1e-3 < floor, (kind, x, m, t, floor)


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValueError, match="kind='wood'"):
        detection_floor("wood", 0.2)
    with pytest.raises(ValueError, match="v=0"):
        detection_floor("soft", 0.0)
    with pytest.raises(ValueError, match="alpha=1.5"):
        threshold(1.5)
