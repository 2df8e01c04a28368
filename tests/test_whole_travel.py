"""The force method on the whole travel, through the real FMUs: the crush zone at the closing edge,
a leaf pinned at the start, a leaf pinned before any signature exists (F_max), both builds.

The other methods are masked below v_min = 0.05 m/s: in the last ~25 mm before the closed position
and in the first samples of motion they cannot flag, and a drive that keeps pushing holds about
1.2 kN on the obstacle. The force method has no speed mask.
"""
import pytest

from feekf_fmu import params
from system.campaign import closing_metrics
from system.en12453 import F_END, F_RELEASE, T_END, T_RELEASE
from system.plant import DEFAULTS
from system.scenario import Scenario
from system.simulation import GateSystem

STROKE = DEFAULTS["stroke"]
PINNED_AT_START = 0.001                # m: the obstacle 1 mm in front of the open leaf
CLOSING_EDGE = STROKE - 0.005          # m: 5 mm before the closed position, v ~ 0.02 m/s
MASKED = ("feekf", "motor", "inertial")


@pytest.fixture(scope="module", params=["native", "python"])
def system(request, plant_fmu, native_fmu, detector_fmu):
    with GateSystem(plant_fmu, native_fmu if request.param == "native" else detector_fmu) as s:
        yield s


def run(system, signature, **scenario):
    sc = Scenario(duration=25.0, **scenario)
    return sc, closing_metrics(sc, system.run(sc, {"mode": params.MODE_DETECT,
                                                   "signature_file": str(signature)}))


@pytest.mark.parametrize("kind", ["stiff", "soft"])
def test_a_crush_zone_contact_is_detected_by_force_where_the_masked_methods_are_blind(
        system, native_signature, kind):
    _, row = run(system, native_signature, impact=kind, x_obstacle=CLOSING_EDGE, seed=41,
                 after_contact=1.0)
    assert row["v_contact"] < params.V_MIN
    assert 0 <= row["activation_ms_force"] < 300, row
    for method in MASKED:  # what the speed mask costs: no flag at all
        assert row[f"t_detect_{method}"] != row[f"t_detect_{method}"], (method, row)


@pytest.mark.parametrize("x", [PINNED_AT_START, CLOSING_EDGE], ids=["at-start", "at-closing-edge"])
def test_a_pinned_leaf_is_detected_and_released_with_the_stop_on_force(system, native_signature, x):
    _, row = run(system, native_signature, impact="stiff", x_obstacle=x, seed=43, stop_on="force",
                 after_contact=T_END + 0.05)
    assert row["activation_ms_force"] >= 0, row
    assert row["t_release"] <= T_RELEASE and row["F_end"] <= F_END, row
    # the same contact with the stop on the FEEKF is never released: the drive keeps pushing
    _, blind = run(system, native_signature, impact="stiff", x_obstacle=x, seed=43, stop_on="feekf",
                   after_contact=T_END + 0.05)
    assert blind["F_end"] > 1000.0 > F_RELEASE, blind


def test_before_any_signature_the_absolute_limit_catches_a_pinned_leaf_and_the_closing_is_not_learned(
        system, tmp_path):
    signature = tmp_path / "new.json"
    sc = Scenario(impact="stiff", x_obstacle=PINNED_AT_START, seed=44, stop_on="force",
                  duration=25.0, after_contact=T_END + 0.05)
    row = closing_metrics(sc, system.run(sc, {"mode": params.MODE_LEARN,
                                              "signature_file": str(signature)}))
    assert row["activation_ms_force"] >= 0 and row["F_end"] <= F_END, row
    assert not signature.exists()
