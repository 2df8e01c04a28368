"""Standstill is learned: an impact-free closing goes on at the closed position for the detector's
whole dwell index, so a signature gives every method a threshold wherever a leaf can stand still
after moving (a body that stalls the leaf mid-travel is indexed by that same dwell)."""

import json

import pytest

from feekf_fmu import params
from feekf_fmu.detector import index_parts, threshold_curves
from feekf_fmu.methods import METHODS
from feekf_fmu.signature import SignatureSet


@pytest.fixture(scope="module")
def learned(native_signature):
    stored = json.loads(native_signature.read_text())
    signature = SignatureSet.load(str(native_signature), stored["parameters"], 1.0)
    k_factors = {method.name: method.k for method in METHODS}
    curves = threshold_curves(signature, k_factors, params.STD_WINDOW, params.N_MIN)
    return signature, curves


def test_every_method_has_a_threshold_over_the_whole_dwell(learned):
    signature, curves = learned
    _, dwell_start, dwell_end = index_parts(signature.learned_with)
    assert dwell_end - dwell_start == params.DWELL_SAMPLES
    for method in (m.name for m in METHODS):
        dwell = curves[method][dwell_start:dwell_end]
        unarmed = [k for k, thr in enumerate(dwell) if thr != thr]
        assert not unarmed, (f"{method}: no threshold at {len(unarmed)} of {len(dwell)} dwell "
                             f"samples, from {unarmed[0] * params.TS:.3f} s of standstill on")



@pytest.mark.parametrize("condition_name", ["tailwind_20mps", "stress_push_200N", "headwind_20mps"])
def test_no_flag_while_the_leaf_stands_closed_in_the_weather(condition_name, native_signature,
                                                            plant_fmu, native_fmu, engine_library):
    """The weather the offset followed in travel is held by the brake and the end stop once the
    leaf stands closed with its drive cut: the force method (the one to wire; the others are not
    weather-proof, docs/reliability.md) must not read it as a body there,
    over the whole watched standstill (a tailwind flagged 80 ms after closing, before the rule)."""
    from system.reliability import condition
    from system.scenario import Scenario
    from system.simulation import CLOSED_MARGIN, FLAGS, GateSystem

    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        run = system.run(Scenario(impact="none", seed=42, plant=condition(condition_name).plant),
                         {"mode": params.MODE_DETECT, "signature_file": str(native_signature)})
    standing = run["time"] >= run["time"][-1] - CLOSED_MARGIN + 0.1
    assert abs(run["v_true"][standing]).max() < params.V_STILL, "the leaf is not standing closed"
    assert not run[FLAGS["force"]].any(), f"force flagged an impact-free closing in {condition_name}"


def test_no_flag_from_the_leaf_s_stick_slip_on_its_stop_in_gusts(native_signature, plant_fmu,
                                                                native_fmu, engine_library):
    """A leaf standing closed, its drive cut, pressed on its end stop by a tailwind in gusts,
    slips and sticks there by micrometres: the accelerometer reads a few tenths of m/s2 that the
    force filter takes for force. A drive that does not push crushes nothing, so the force method
    does not look at a leaf standing still with its drive cut; before the rule it flagged 4 of 100
    closings of the gusts_100N condition there (docs/reliability.md)."""
    from system.reliability import condition
    from system.scenario import Scenario
    from system.simulation import FLAGS, GateSystem

    plant = {**condition("gusts_100N").plant, "wind_speed": 15.0}
    flagged = []
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        for seed in range(12):
            run = system.run(Scenario(impact="none", seed=seed, plant=plant),
                             {"mode": params.MODE_DETECT, "signature_file": str(native_signature)})
            if run[FLAGS["force"]].any():
                flagged.append((seed, float(run["time"][run[FLAGS["force"]] > 0.5][0])))
    assert not flagged, f"force flagged impact-free closings at (seed, t [s]) {flagged}"


def test_mode_2_guards_what_the_closed_standstill_learns_of_a_stick_slip(plant_fmu, native_fmu,
                                                                         engine_library, tmp_path):
    """The force method does not flag a leaf held closed (the test above), but in detect and
    update it still guards what it learns there: a closing whose residual at the closed standstill
    stays near the band (the leaf's stick-slip on its stop in gusts) does not teach it, for that
    standstill's threshold is also the one a pinned leaf is compared with. 20 gusty tailwind
    closings after 15 calm ones: the force method learned at most 5 at the standstill with the
    guard, 9 when held samples were left out of the guard."""
    from feekf_fmu.detector import index_parts
    from system.reliability import condition
    from system.scenario import Scenario
    from system.simulation import GateSystem

    path = tmp_path / "signature.json"
    plant = {**condition("gusts_100N").plant, "wind_speed": 15.0}
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        for j in range(params.N_MIN):
            system.run(Scenario(impact="none", seed=100 + j),
                       {"mode": params.MODE_LEARN, "signature_file": str(path)})
        for j in range(20):
            system.run(Scenario(impact="none", seed=300 + j, plant=plant, stop_on="force"),
                       {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(path)})
    stored = json.loads(path.read_text())
    signature = SignatureSet.load(str(path), stored["parameters"], 1.0)
    _, start, end = index_parts(signature.learned_with)
    learned = [a - b for a, b in zip(signature.stats["force"].W[start:end],
                                     signature.commissioned.stats["force"].W[start:end])]
    assert max(learned) <= 6, f"the force method learned {max(learned)} of 20 stick-slip closings"
