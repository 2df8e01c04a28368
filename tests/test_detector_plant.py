"""Detector defaults on GatePlant traces (the plant FMU built by the session fixture)."""
import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector

N_VALIDATION = 20
STOP_TIME = 18.0     # a closing takes about 17 s on GatePlant [s]

def trace(plant_fmu, seed, obstacle=0, x_obstacle=1.5):
    from fmpy import simulate_fmu
    return simulate_fmu(str(plant_fmu), stop_time=STOP_TIME, output_interval=params.TS,
                        step_size=params.TS,
                        start_values={"seed": seed, "obstacle": obstacle,
                                      "x_obstacle": x_obstacle},
                        output=["i_meas", "omega_meas", "a_meas", "F_contact"])


def run(det, r):
    i, w, a, t = (r[n].tolist() for n in ("i_meas", "omega_meas", "a_meas", "time"))
    for k in range(len(i)):
        det.step(i[k], w[k], a[k], t[k])
    return det


@pytest.fixture(scope="module")
def signature(plant_fmu):
    sig = Detector().signature
    for seed in range(100, 100 + params.N_MIN):
        assert run(Detector(signature=sig), trace(plant_fmu, seed)).merge_into_signature()
    return sig


def test_default_factors_raise_no_false_alarm_on_plant_validation_closings(plant_fmu, signature):
    alarms = {"feekf": 0, "motor": 0, "inertial": 0}
    for seed in range(200, 200 + N_VALIDATION):
        det = run(Detector(signature=signature), trace(plant_fmu, seed))
        for name in alarms:
            alarms[name] += getattr(det, f"impact_{name}")
    assert alarms == {"feekf": 0, "motor": 0, "inertial": 0}


def test_soft_impact_detected_by_feekf_before_both_baselines(plant_fmu, signature):
    r = trace(plant_fmu, 302, obstacle=2)
    t_contact = r["time"][np.argmax(r["F_contact"] > 0)]
    det = run(Detector(signature=signature), r)
    assert det.impact_feekf and det.t_detect_feekf - t_contact < 0.1
    assert det.t_detect_feekf < det.t_detect_motor
    assert det.t_detect_inertial < 0 or det.t_detect_feekf < det.t_detect_inertial


def test_stiff_impact_detected_by_feekf_within_50_ms(plant_fmu, signature):
    r = trace(plant_fmu, 301, obstacle=1)
    t_contact = r["time"][np.argmax(r["F_contact"] > 0)]
    det = run(Detector(signature=signature), r)
    assert det.impact_feekf and 0 < det.t_detect_feekf - t_contact < 0.05
