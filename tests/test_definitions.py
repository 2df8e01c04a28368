"""One fact, one place: the facts that cross Python and C, or the plant and the detector, are
defined once and the other places are derived from them or checked against them here."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from feekf_fmu import params, variables
from feekf_fmu.signature import SIGNALS
from system import plant, reliability, scenario, simulation, ssp
from system.scenario import Scenario, ScenarioError

NATIVE = Path(__file__).resolve().parent.parent / "fmu_src" / "FeekfDetectorNative"


def test_the_detection_methods_are_the_detectors_signals_everywhere():
    assert scenario.DETECTORS == ssp.METHODS == reliability.METHODS == SIGNALS
    assert list(simulation.FLAGS) == list(SIGNALS)
    for method in SIGNALS:
        for output in (f"impact_{method}", f"threshold_{method}", f"t_detect_{method}"):
            assert output in variables.NAMES, output


def test_the_native_build_orders_its_signals_as_the_python_build():
    header = (NATIVE / "model.h").read_text()
    enum = re.search(r"enum \{ ([^}]*)\};", header).group(1)
    assert [e.strip() for e in enum.split(",")][:-1] == [f"SIG_{m.upper()}" for m in SIGNALS]
    names = re.search(r"SIGNALS\[N_SIGNALS\] = \{([^}]*)\}", (NATIVE / "signature_file.c").read_text())
    assert [n.strip().strip('"') for n in names.group(1).split(",")] == list(SIGNALS)


def test_modes_are_one_enumeration():
    assert [int(m) for m in params.Mode] == [0, 1, 2]
    assert (params.MODE_LEARN, params.MODE_DETECT, params.MODE_DETECT_AND_UPDATE) == tuple(params.Mode)
    mode = next(v for v in variables.VARIABLES if v[0] == "mode")
    assert mode[-1] == params.Mode.LEARN


def test_the_detector_defaults_are_the_plants_drive():
    """K_t, tau and J of the detector's model are the plant's own, in the one linear frame."""
    assert params.K_T == plant.DEFAULTS["K_t"]
    assert params.TAU == pytest.approx(plant.transmission_ratio(), rel=1e-12)
    assert params.J == pytest.approx(plant.equivalent_mass(), rel=1e-12)
    assert params.TS == plant.DEFAULTS["Ts"]


def test_scenario_detector_keys_are_detector_parameters():
    with pytest.raises(ScenarioError, match=r"\[detector\] k_feek is not a FeekfDetector parameter"):
        Scenario(detector={"k_feek": 3.0})
    with pytest.raises(ScenarioError, match=r"\[detector\] c_hat is not a FeekfDetector parameter"):
        Scenario(detector={"c_hat": 3.0})
    Scenario(detector={"k_feekf": 3.0, "mode": params.Mode.DETECT})
