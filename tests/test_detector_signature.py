"""Signature (paper section 4.3): per-sample statistics, update, forgetting, debounce,
file format, and the detector's false-alarm and impact behaviour on synthetic closings."""
import json
import math

import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector, learned_with
from feekf_fmu.signature import (Debouncer, RunningStats, SignatureError, SignatureSet,
                                 FORMAT_VERSION)
from feekf_fmu.synthetic import simulate_closings
from feekf_fmu.methods import NAMES


N_VALIDATION = 20
# The synthetic stand-in plant (AR(1) vibration, 2 % friction spread) is harsher than
# GatePlant: its speed loop's quantisation cycle is locked to the time since the start, so at a
# given travel its c oscillates out of phase from closing to closing; the zero-false-alarm
# factors on it are k = 6 for the FEEKF (4.5 with the time-indexed signature) and 4.5 for the
# inertial. The defaults (params.K_*) were chosen on GatePlant traces (test_detector_plant.py).
SYNTHETIC_K = dict(k_feekf=6.0, k_motor=params.K_MOTOR, k_inertial=4.5)


def test_per_sample_mean_and_std_equal_numpy_over_closings():
    rng = np.random.default_rng(0)
    data = rng.normal(5.0, 2.0, size=(15, 200))
    rs = RunningStats(1.0)
    for row in data:
        rs.add_closing(row.tolist())
    assert np.allclose(rs.mean, data.mean(axis=0), rtol=1e-12)
    assert np.allclose(rs.pooled_std(0), data.std(axis=0, ddof=1), rtol=1e-10)
    assert rs.effective_count(10) == pytest.approx(15.0)


def test_closings_of_different_lengths_extend_the_signature():
    rs = RunningStats(1.0)
    rs.add_closing([1.0, 2.0])
    rs.add_closing([3.0, 4.0, 5.0])
    assert rs.mean == [2.0, 3.0, 5.0]
    assert rs.effective_count(2) == 1.0 and math.isnan(rs.std(2))


def test_forgetting_gives_exponentially_weighted_mean_and_variance():
    lam = 0.9
    rng = np.random.default_rng(1)
    data = rng.normal(0.0, 1.0, size=(30, 50)) + np.linspace(0, 3, 30)[:, None]
    rs = RunningStats(lam)
    for row in data:
        rs.add_closing(row.tolist())
    w = lam ** np.arange(29, -1, -1.0)        # newest closing has weight 1
    mean = (w[:, None] * data).sum(0) / w.sum()
    var = (w[:, None] * (data - mean) ** 2).sum(0) / (w.sum() - (w ** 2).sum() / w.sum())
    assert np.allclose(rs.mean, mean, rtol=1e-12)
    assert np.allclose([rs.var(k) for k in range(50)], var, rtol=1e-10)


def test_forgetting_follows_a_drift_that_equal_weights_lag_behind():
    fast, slow = RunningStats(0.8), RunningStats(1.0)
    for j in range(40):
        level = 0.0 if j < 20 else 10.0
        fast.add_closing([level])
        slow.add_closing([level])
    assert fast.mean[0] > 9.8
    assert slow.mean[0] == pytest.approx(5.0)


def test_pooled_std_averages_the_variance_over_neighbouring_samples():
    rs = RunningStats(1.0)
    for row in ([0.0, 0.0, 0.0], [0.0, 2.0, 0.0]):
        rs.add_closing(row)
    assert rs.pooled_std(0) == [0.0, math.sqrt(2.0), 0.0]
    assert rs.pooled_std(1)[0] == pytest.approx(1.0)
    assert rs.pooled_std(1)[1] == pytest.approx(math.sqrt(2.0 / 3.0))


def test_debounce_needs_N_consecutive_samples_over_the_threshold():
    d = Debouncer(5)
    raised = [d.step(o) for o in [1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1]]
    assert raised.index(True) == 9 and sum(raised) == 1 and d.flag


def _sig_with(n):
    sig = SignatureSet(learned_with(0.12, 1e-3, 720, 1e-3, (1, 2, 3), (4, 5), True))
    for j in range(n):
        sig.add_closing({"feekf": [1.0 + j, 2.0], "motor": [0.1, 0.2],
                         "inertial": [0.0, 0.1 * j], "force": [100.0 - j, 120.0 + 2 * j]})
    return sig


def test_signature_file_round_trip_is_exact(tmp_path):
    sig = _sig_with(3)
    path = tmp_path / "sig.json"
    sig.save(str(path))
    assert [p.name for p in tmp_path.iterdir()] == ["sig.json"]   # no temp left
    doc = json.loads(path.read_text())
    assert doc["format_version"] == FORMAT_VERSION
    assert doc["parameters"]["Q"] == [1.0, 2.0, 3.0]
    back = SignatureSet.load(str(path), sig.learned_with, 1.0)
    assert back.n_closings == 3
    assert back.stats["feekf"].to_dict() == sig.stats["feekf"].to_dict()


@pytest.mark.parametrize("damage, words", [
    (None, "does not exist"),
    ("{not json", "not readable JSON"),
    ('{"format": "other"}', "is not a feekf-signature"),
    ("version", "format_version"),
    ("params", "K_t=0.2"),
    ("arrays", "corrupt"),
])
def test_bad_signature_file_names_the_file_and_the_problem(tmp_path, damage, words):
    sig = _sig_with(2)
    path = tmp_path / "sig.json"
    if damage is not None:
        sig.save(str(path))
        doc = json.loads(path.read_text())
        if damage == "version":
            doc["format_version"] = 99
        elif damage == "params":
            doc["parameters"]["K_t"] = 0.2
        elif damage == "arrays":
            doc["signals"]["motor"]["mean"] = [1.0]
        text = json.dumps(doc) if damage in ("version", "params", "arrays") else damage
        path.write_text(text)
    with pytest.raises(SignatureError) as e:
        SignatureSet.load(str(path), sig.learned_with, 1.0)
    assert str(path) in str(e.value) and words in str(e.value)


# --- detector on synthetic closings ------------------------------------------------
def run_closing(det, closings, j, until_flag: bool = False):
    """Steps `det` through closing j; with `until_flag`, only until its FEEKF flag rises (it stays
    raised to the end of the closing)."""
    i, w, a = closings.closing(j)
    for k in range(len(i)):
        det.step(i[k], w[k], a[k], k * params.TS)
        if until_flag and det.impact_feekf:
            break
    return det


@pytest.fixture(scope="module")
def learned():
    learn = simulate_closings(params.N_MIN, seed=10)
    sig = Detector().signature
    for j in range(params.N_MIN):
        det = run_closing(Detector(signature=sig), learn, j)
        assert det.merge_into_signature()
    return sig


def test_synthetic_factors_raise_no_false_alarm_on_validation_closings(learned):
    val = simulate_closings(N_VALIDATION, seed=11)
    alarms = dict.fromkeys(NAMES, 0)
    for j in range(N_VALIDATION):
        det = run_closing(Detector(signature=learned, **SYNTHETIC_K), val, j)
        for name in NAMES:
            alarms[name] += getattr(det, f"impact_{name}")
    assert alarms == dict.fromkeys(NAMES, 0)


def test_papers_k_equal_one_alarms_on_nearly_every_closing(learned):
    val = simulate_closings(5, seed=12)
    alarms = sum(run_closing(Detector(signature=learned, k_feekf=1.0), val, j, until_flag=True)
                 .impact_feekf for j in range(5))
    assert alarms >= 4


@pytest.mark.parametrize("obstacle", ["stiff", "soft"])
def test_impact_is_detected_by_feekf_and_kept_out_of_the_signature(learned, obstacle):
    cl = simulate_closings(1, seed=20, obstacle=obstacle, x_obstacle=1.5)
    det = run_closing(Detector(signature=learned), cl, 0)
    t_contact = cl.t[np.argmax(cl.F_contact[0] > 0)]
    assert det.impact_feekf
    assert 0.0 < det.t_detect_feekf - t_contact < 0.2
    assert not det.merge_into_signature()
    assert learned.n_closings == params.N_MIN


def test_feekf_detects_a_soft_impact_before_the_motor_side_baseline(learned):
    cl = simulate_closings(1, seed=21, obstacle="soft", x_obstacle=1.5)
    det = run_closing(Detector(signature=learned), cl, 0)
    assert det.impact_feekf
    assert det.t_detect_motor < 0 or det.t_detect_feekf < det.t_detect_motor


def test_before_arming_an_absolute_limit_on_c_catches_a_stiff_impact():
    cl = simulate_closings(1, seed=22, obstacle="stiff", x_obstacle=1.0)
    det = run_closing(Detector(), cl, 0)
    assert not det.armed and det.impact_feekf
    assert not det.merge_into_signature()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e9])
@pytest.mark.parametrize("channel", [0, 1, 2])
def test_bad_input_holds_the_estimate_and_raises_sensor_fault(learned, bad, channel):
    cl = simulate_closings(1, seed=30, duration=3.0)
    i, w, a = cl.closing(0)
    det = Detector(signature=learned, **SYNTHETIC_K)
    for k in range(2000):
        det.step(i[k], w[k], a[k], k * params.TS)
    c_before = det.c_hat
    x = [i[2000], w[2000], a[2000]]
    x[channel] = bad
    msg = det.step(*x, 2.0)
    assert det.sensor_fault and msg and "sensor fault" in msg
    assert det.c_hat == c_before and not det.any_impact
    for k in range(2001, 3000):     # later samples: no second warning, still runs
        assert det.step(i[k], w[k], a[k], k * params.TS) is None
    assert math.isfinite(det.c_hat) and not det.any_impact
    assert not det.merge_into_signature()


def test_bad_acceleration_is_ignored_without_accelerometer():
    det = Detector(use_accelerometer=False)
    det.step(1.0, 10.0, float("nan"), 0.0)
    assert not det.sensor_fault


def test_state_restore_replays_identically(learned):
    cl = simulate_closings(1, seed=31, obstacle="stiff", x_obstacle=1.5)
    i, w, a = cl.closing(0)
    det = Detector(signature=learned)
    for k in range(5000):
        det.step(i[k], w[k], a[k], k * params.TS)
    snap = json.loads(json.dumps(det.get_state()))

    def tail():
        out = []
        for k in range(5000, len(i)):
            det.step(i[k], w[k], a[k], k * params.TS)
            out.append((det.c_hat, det.impact_feekf, det.t_detect_feekf, det.F_offset,
                        det.force_band_factor, det.gust_level, det.threshold_force))
        return out

    first = tail()
    det.set_state(snap)
    assert tail() == first
