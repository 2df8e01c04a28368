"""The detector at its own sampling period, beside a plant whose drive reports every 10 ms
(GatePlant's sensor_period): the co-simulation steps it every Ts, its outputs hold in between,
and its signature records the period it was learned at."""
import json

import numpy as np
import pytest

from feekf_fmu import params
from system.fmu_host import FmuError
from system.plant import DEFAULTS
from system.scenario import Scenario
from system.simulation import GateSystem, detector_ratio

PERIOD = 0.01  # s: the drive electronics' sample period, and the detector's
PLANT = {"sensor_period": PERIOD}
DETECTOR = {"Ts": PERIOD, "debounce": 3}


@pytest.fixture(scope="module")
def learned(plant_fmu, native_fmu, tmp_path_factory):
    path = tmp_path_factory.mktemp("period") / "signature.json"
    with GateSystem(plant_fmu, native_fmu) as system:
        for seed in range(700, 700 + params.N_MIN):
            system.run(Scenario(impact="none", seed=seed, plant=PLANT, detector=DETECTOR),
                       {"mode": params.MODE_LEARN, "signature_file": str(path)})
    return path


def test_the_signature_records_the_period_it_was_learned_at(learned):
    stored = json.loads(learned.read_text())
    assert stored["parameters"]["Ts"] == PERIOD and stored["n_closings"] == params.N_MIN
    # the index: the start and the dwell in samples of the detector's own period, then travel
    time_indexed = round((params.START_DURATION + params.DWELL_DURATION) / PERIOD)
    bins = DEFAULTS["stroke"] / params.SIGNATURE_RESOLUTION
    assert len(stored["signals"]["feekf"]["mean"]) == pytest.approx(time_indexed + bins, abs=3)


@pytest.mark.parametrize("build", ["native_fmu", "detector_fmu"])
def test_a_10_ms_detector_detects_on_its_own_grid_and_holds_between(request, plant_fmu, learned,
                                                                     build):
    with GateSystem(plant_fmu, request.getfixturevalue(build)) as system:
        r = system.run(Scenario(impact="stiff", x_obstacle=1.5, seed=9, after_contact=0.5,
                                plant=PLANT, detector=DETECTOR),
                       {"mode": params.MODE_DETECT, "signature_file": str(learned)})
    contact = r["time"][np.argmax(r["F_contact"] > 0)]
    for method in ("feekf", "force"):
        hits = np.flatnonzero(r[f"impact_{method}"] > 0.5)
        assert hits.size, method
        t = r["time"][hits[0]]
        assert abs(t / PERIOD - round(t / PERIOD)) < 1e-6, (method, t)  # on the 10 ms grid
        assert 0 < t - contact < 0.1, (method, t - contact)
    c = r["c_hat"]
    assert np.all(c[1:10] == c[0]) and c[10] != c[0]  # held over the period, new at its sample


def test_a_signature_learned_at_another_period_is_refused(plant_fmu, native_fmu, learned):
    with GateSystem(plant_fmu, native_fmu) as system, pytest.raises(FmuError, match="Ts"):
        system.run(Scenario(impact="none", seed=3, plant=PLANT),  # the detector at 1 ms
                   {"mode": params.MODE_DETECT, "signature_file": str(learned)})


def test_a_period_that_is_no_whole_multiple_of_the_step_is_refused():
    assert detector_ratio(0.01, 0.001) == 10 and detector_ratio(0.001, 0.001) == 1
    with pytest.raises(ValueError, match="not a whole multiple"):
        detector_ratio(0.0025, 0.001)

