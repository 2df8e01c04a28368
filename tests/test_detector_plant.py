"""Detector defaults on GatePlant traces (the session's plant, recorded on the native engine)."""
import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector
from system.scenario import Scenario

N_VALIDATION = 20
STOP_TIME = 18.0     # a closing takes about 17 s on GatePlant [s]


def trace(plant_alone, seed, impact="none", x_obstacle=1.5):
    """One closing of the plant alone, as the campaign runs it (it ends once closed)."""
    return plant_alone.run(Scenario(impact=impact, seed=seed, x_obstacle=x_obstacle,
                                    duration=STOP_TIME))


def run(det, r):
    i, w, a, t = (r[n].tolist() for n in ("i_meas", "omega_meas", "a_meas", "time"))
    for k in range(len(i)):
        det.step(i[k], w[k], a[k], t[k])
    return det


@pytest.fixture(scope="module")
def signature(plant_alone):
    sig = Detector().signature
    for seed in range(100, 100 + params.N_MIN):
        assert run(Detector(signature=sig), trace(plant_alone, seed)).merge_into_signature()
    return sig


def test_default_factors_raise_no_false_alarm_on_plant_validation_closings(plant_alone, signature):
    alarms = {"feekf": 0, "motor": 0, "inertial": 0}
    for seed in range(200, 200 + N_VALIDATION):
        det = run(Detector(signature=signature), trace(plant_alone, seed))
        for name in alarms:
            alarms[name] += getattr(det, f"impact_{name}")
    assert alarms == {"feekf": 0, "motor": 0, "inertial": 0}


def test_soft_impact_detected_by_feekf_before_both_baselines(plant_alone, signature):
    r = trace(plant_alone, 302, impact="soft")
    t_contact = r["time"][np.argmax(r["F_contact"] > 0)]
    det = run(Detector(signature=signature), r)
    assert det.impact_feekf and det.t_detect_feekf - t_contact < 0.1
    assert det.t_detect_feekf < det.t_detect_motor
    assert det.t_detect_inertial < 0 or det.t_detect_feekf < det.t_detect_inertial


def test_stiff_impact_detected_by_feekf_within_50_ms(plant_alone, signature):
    r = trace(plant_alone, 301, impact="stiff")
    t_contact = r["time"][np.argmax(r["F_contact"] > 0)]
    det = run(Detector(signature=signature), r)
    assert det.impact_feekf and 0 < det.t_detect_feekf - t_contact < 0.05
