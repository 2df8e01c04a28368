"""Signatures that survive a changing world, through the real FMUs (native detector, fmpy master):
a slower cruise compared where the leaf is, an offset of the whole closing removed, gusts followed,
an obstacle that stays where it is never learned, and the relearn mode.

The signature is the session's ``native_signature``: 15 impact-free closings of the default plant.
"""
import json
import shutil

import numpy as np
import pytest

from feekf_fmu import params
from system.campaign import closing_metrics
from system.plant import DEFAULTS
from system.reliability import condition
from system.scenario import Scenario
from system.simulation import GateSystem

SLOW = {"v_max": 0.7 * DEFAULTS["v_max"]}  # a cruise 30 % slower: 0.14 m/s
COLD = {name: 1.4 * DEFAULTS[name] for name in ("mu_roll", "b_leaf", "b_motor")}  # +40 % friction
GUSTS = condition("gusts_100N").plant  # +-100 N at 0.1 Hz, as feekf reliability runs them


@pytest.fixture(scope="module")
def system(plant_fmu, native_fmu):
    with GateSystem(plant_fmu, native_fmu) as s:
        yield s


@pytest.fixture
def signature(native_signature, tmp_path):
    path = tmp_path / "signature.json"
    shutil.copy(native_signature, path)
    return path


def run(system, signature, mode=params.MODE_DETECT, **scenario):
    sc = Scenario(duration=30.0, **scenario)
    result = system.run(sc, {"mode": mode, "signature_file": str(signature)})
    return result, closing_metrics(sc, result)


def test_a_slower_cruise_is_watched_to_the_end_of_its_travel_without_relearning(system, signature):
    """At 0.14 m/s the closing lasts some 5 s longer than the 17 s the signature was learned on.
    Indexed by time, its last part had no threshold at all; indexed by travel every method is armed
    to the closed position, the force method raises no alarm, and a contact 0.3 m before the end
    is flagged by force. (The FEEKF alarms in the slower ramp-up, where c = F/v differs at the
    same travel: docs/reliability.md gives its rate; a new speed is a relearn for it.)"""
    result, row = run(system, signature, impact="none", seed=801, plant=SLOW)
    assert row["t_detect_force"] != row["t_detect_force"], row
    learned_duration = 17.3  # s, a default closing
    late = result["time"] > learned_duration + 1.0
    moving = result["v_true"] > params.V_MIN
    assert np.all(result["armed_force"][late & moving]) and np.all(result["armed_feekf"][late & moving])
    _, hit = run(system, signature, impact="stiff", seed=802, x_obstacle=2.7, after_contact=0.5,
                 plant=SLOW)
    assert hit["t_contact"] > learned_duration
    assert 0 <= hit["activation_ms_force"] < 50, hit


def test_a_closing_offset_is_removed_and_an_impact_on_top_of_it_still_flags(system, signature):
    """40 % more friction (cold grease): without the offset estimate the force method alarms on
    an impact-free closing; with it, neither force nor motor-side does, F_offset reads the extra
    force, and a soft impact is still flagged."""
    result, row = run(system, signature, impact="none", seed=803, plant=COLD)
    assert not any(row[f"t_detect_{m}"] == row[f"t_detect_{m}"] for m in ("motor", "force")), row
    cruise = (result["x_leaf"] > 1.0) & (result["x_leaf"] < 2.0)
    warm, _ = run(system, signature, impact="none", seed=803)
    warm_cruise = (warm["x_leaf"] > 1.0) & (warm["x_leaf"] < 2.0)
    extra = np.median(result["F_hat"][cruise]) - np.median(warm["F_hat"][warm_cruise])
    assert extra > 30.0  # N: the cold closing's extra resisting force, as the filter sees it
    assert np.median(result["F_offset"][cruise]) == pytest.approx(extra, rel=0.2)
    sc = Scenario(duration=30.0, impact="none", seed=803, plant=COLD)
    off = closing_metrics(sc, system.run(sc, {"mode": params.MODE_DETECT, "offset_window": 0,
                                              "force_band_max": 1.0,  # nor the band's widening
                                              "signature_file": str(signature)}))
    assert off["t_detect_force"] == off["t_detect_force"], off  # the offset is what it takes
    _, hit = run(system, signature, impact="soft", seed=804, x_obstacle=1.5, after_contact=0.5,
                 plant=COLD)
    assert 0 <= hit["activation_ms_force"] < 60, hit


def force_alarm_time(system, signature, seed, **detector):
    sc = Scenario(duration=30.0, impact="none", seed=seed, plant=GUSTS)
    row = closing_metrics(sc, system.run(sc, {"mode": params.MODE_DETECT,
                                             "signature_file": str(signature), **detector}))
    return row["t_detect_force"]


def test_gusts_are_followed_in_travel_and_in_the_slow_approach(system, signature):
    """Gusts of +-100 N at 0.1 Hz on the leaf (its aerodynamic admittance included): the force
    method raises no alarm on these closings. Each part of the treatment is what it takes on some
    of them: without the offset estimate (and the band's widening) they alarm before the slow
    approach;
    without the widening by the closing's spread one alarms in the slow approach of the last
    100 mm; without the speed floor that the gust level scales, three do. The gust level reads the
    gusts, and near 0 on a calm closing. A soft contact in the gusts is still flagged within 40 ms."""
    for seed in (900, 901, 913, 917, 946, 961):
        t = force_alarm_time(system, signature, seed)
        assert t != t, (seed, t)
    plain = {"force_band_max": 1.0}  # no widening
    slow_approach = 15.5  # s: it begins some 15 s into the closing
    for seed in (900, 901):
        t = force_alarm_time(system, signature, seed, offset_window=0, **plain)
        # before the slow approach: in the cruise, or for seed 901 already in the ramp-up (0.12 s),
        # where its gust meets the leaf's breakaway from rest (docs/plant.md, the stick state)
        assert 0.0 < t < 14.0, (seed, t)
    assert force_alarm_time(system, signature, 917, **plain) > slow_approach
    for seed in (913, 915, 946):
        assert force_alarm_time(system, signature, seed, offset_speed_floor=0.0) > slow_approach
    gusty, _ = run(system, signature, impact="none", seed=913, plant=GUSTS)
    calm, _ = run(system, signature, impact="none", seed=913)
    slow = {name: r["x_leaf"] > 2.9 for name, r in (("gusty", gusty), ("calm", calm))}
    assert np.min(gusty["gust_level"][slow["gusty"]]) > 0.3  # the floor at a third or more
    # calm: at most a tenth in the slow approach, where the floor acts (0.1 m/s times the level:
    # below v_creep); over the whole closing it stays apart from the gusty third (with the
    # drive's limits on, docs/plant.md, it reaches 0.13 once, at 1.7 s in the cruise)
    assert np.max(calm["gust_level"][slow["calm"]]) < 0.1
    assert np.max(calm["gust_level"]) < 0.2
    _, hit = run(system, signature, impact="soft", seed=920, x_obstacle=1.5, after_contact=0.5,
                 plant=GUSTS)
    assert 0 <= hit["activation_ms_force"] < 40, hit


def test_an_obstacle_that_stays_where_it_is_is_never_learned(system, signature):
    """Detect and update with the stop on force, a stiff obstacle at the same place every closing:
    every closing stops on it, none is merged, the signature file keeps its 15 closings."""
    before = json.loads(signature.read_text())
    for seed in (805, 806, 807):
        _, row = run(system, signature, mode=params.MODE_DETECT_AND_UPDATE, impact="stiff",
                     x_obstacle=2.0, seed=seed, stop_on="force", after_contact=1.0)
        assert 0 <= row["activation_ms_force"] < 50, row
    after = json.loads(signature.read_text())
    assert after["n_closings"] == before["n_closings"] == params.N_MIN
    assert after["signals"] == before["signals"]
    # and an impact-free closing after it is merged: the file was not frozen
    run(system, signature, mode=params.MODE_DETECT_AND_UPDATE, impact="none", seed=808)
    assert json.loads(signature.read_text())["n_closings"] == params.N_MIN + 1


def test_relearn_starts_a_new_signature_from_this_closing(system, signature):
    run(system, signature, mode=params.MODE_RELEARN, impact="none", seed=809, plant=SLOW)
    relearned = json.loads(signature.read_text())
    assert relearned["n_closings"] == 1
    run(system, signature, mode=params.MODE_LEARN, impact="none", seed=810, plant=SLOW)
    assert json.loads(signature.read_text())["n_closings"] == 2
    # a relearn closing that hits something leaves the file as it was
    run(system, signature, mode=params.MODE_RELEARN, impact="stiff", x_obstacle=0.001, seed=811,
        stop_on="force", after_contact=0.5)
    assert json.loads(signature.read_text())["n_closings"] == 2


def test_a_headwind_step_keeps_the_gate_closing_with_the_stop_on_force(system, signature):
    """After learning on a calm day, a 200 N headwind (GatePlant F_external) from one closing to the
    next: with the stop on force the gate still closes every time (no false stop), F_offset reads
    the wind, and a stiff impact in the wind is still flagged and released."""
    wind = {"F_external": -200.0}
    for seed in (812, 813, 814):
        result, row = run(system, signature, mode=params.MODE_DETECT_AND_UPDATE, impact="none",
                          seed=seed, stop_on="force", plant=wind)
        assert row["t_detect_force"] != row["t_detect_force"], row
        assert result["x_leaf"][-1] > DEFAULTS["stroke"] - 1e-3  # it closed
        cruise = (result["x_leaf"] > 1.0) & (result["x_leaf"] < 2.0)
        # the drive's force as its current shows it: the wind through the gear's efficiency
        seen = 200.0 / DEFAULTS["efficiency"]
        assert np.median(result["F_offset"][cruise]) == pytest.approx(seen, rel=0.1)
    _, hit = run(system, signature, impact="stiff", seed=815, x_obstacle=1.8, stop_on="force",
                 after_contact=1.0, plant=wind)
    assert 0 <= hit["activation_ms_force"] < 30, hit
