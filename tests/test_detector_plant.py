"""Detector defaults on GatePlant traces (skipped until dist/GatePlant.fmu is built)."""
from pathlib import Path

import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector

PLANT = Path(__file__).resolve().parents[1] / "dist" / "GatePlant.fmu"
N_VALIDATION = 20
STOP_TIME = 18.0     # a closing takes about 17 s on GatePlant [s]

pytestmark = pytest.mark.skipif(not PLANT.exists(), reason="dist/GatePlant.fmu not built")


def trace(seed, obstacle=0, x_obstacle=1.5):
    from fmpy import simulate_fmu
    return simulate_fmu(str(PLANT), stop_time=STOP_TIME, output_interval=params.TS,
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
def signature():
    sig = Detector().signature
    for seed in range(100, 100 + params.N_MIN):
        assert run(Detector(signature=sig), trace(seed)).merge_into_signature()
    return sig


def test_default_factors_raise_no_false_alarm_on_plant_validation_closings(signature):
    alarms = {"feekf": 0, "motor": 0, "inertial": 0}
    for seed in range(200, 200 + N_VALIDATION):
        det = run(Detector(signature=signature), trace(seed))
        for name in alarms:
            alarms[name] += getattr(det, f"impact_{name}")
    assert alarms == {"feekf": 0, "motor": 0, "inertial": 0}


def test_soft_impact_detected_by_feekf_before_both_baselines(signature):
    r = trace(302, obstacle=2)
    t_contact = r["time"][np.argmax(r["F_contact"] > 0)]
    det = run(Detector(signature=signature), r)
    assert det.impact_feekf and det.t_detect_feekf - t_contact < 0.1
    assert det.t_detect_feekf < det.t_detect_motor
    assert det.t_detect_inertial < 0 or det.t_detect_feekf < det.t_detect_inertial


def test_stiff_impact_detected_by_feekf_within_50_ms(signature):
    r = trace(301, obstacle=1)
    t_contact = r["time"][np.argmax(r["F_contact"] > 0)]
    det = run(Detector(signature=signature), r)
    assert det.impact_feekf and 0 < det.t_detect_feekf - t_contact < 0.05
