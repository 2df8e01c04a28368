"""The envelope's planning at its edges (system/envelope.py), without FMUs: the cases mutation
testing found untested (docs/testing.md): the configuration's bounds, the search's ends, the
profile's fallbacks and checks, and the profile file's text as a reader gets it."""
from __future__ import annotations

import math

import pytest

from system.envelope import (CRUISE, STOPS, EnvelopeConfig, Profile, _reasons, bracket,
                             check_profile_geometry, check_profile_speeds, envelope_limits,
                             largest_compliant, plan_profiles, profile_toml, reference_speed,
                             suggested_profile, worst_over_seeds)
from system.plant import DEFAULTS


# ------------------------------------------------------------------------- configuration

@pytest.mark.parametrize("settings, accepted", [
    ({"points": (CRUISE, 4.99)}, True), ({"points": (CRUISE, 5.0)}, False),
    ({"points": (0.0,)}, False), ({"points": ("far",)}, False),
    ({"approach": 0.1}, True), ({"approach": 5.0}, True), ({"approach": 5.01}, False),
    ({"approach": 0.099}, False),
    ({"speeds": (0.0, 0.1)}, False), ({"speeds": (0.01, 0.1)}, True),
    ({"plant": {"stroke": 1.0}}, True),  # an impact-free closing of any stroke is a gate
])
def test_the_envelope_config_bounds(settings, accepted):
    if accepted:
        EnvelopeConfig(**settings)
    else:
        with pytest.raises(ValueError, match=f"^{next(iter(settings))}: "):
            EnvelopeConfig(**settings)


def test_the_envelope_config_names_the_choices_of_a_bad_stop():
    with pytest.raises(ValueError) as error:
        EnvelopeConfig(stops=("radar",))
    assert str(error.value) == f"stops: 'radar' is not one of {', '.join(STOPS)}"
    with pytest.raises(ValueError, match=r"^speeds: give positive speeds in ascending order \[m/s\]$"):
        EnvelopeConfig(speeds=(0.2, 0.1))


# -------------------------------------------------------------------------------- search

def test_worst_over_seeds_gives_the_slowest_contact_and_the_five_figures():
    rows = [{"v_contact": v, "F_peak": 100.0, "t_release": 0.1, "F_end": 0.0} for v in (0.3, 0.1, 0.2)]
    worst = worst_over_seeds(CRUISE, rows)
    assert worst == {"v_contact": 0.1, "F_peak": 100.0, "t_release": 0.1, "F_end": 0.0,
                     "compliant": True}


def test_bracket_returns_the_fastest_grid_speed_when_all_comply():
    assert bracket(lambda v: True, [0.1, 0.2, 0.3], 2) == (0.3, pytest.approx(math.nan, nan_ok=True))


def _row(point, speed, compliant, obstacle="stiff", stop="force"):
    return {"point": point, "obstacle": obstacle, "stop": stop, "speed": speed,
            "compliant": compliant}


def test_largest_compliant_is_the_top_passing_speed_and_the_first_failing_above_it():
    rows = [_row(0.3, v, ok) for v, ok in ((0.02, False), (0.05, True), (0.1, True),
                                           (0.3, False), (0.2, False))]
    rows.append(_row(0.5, 0.15, False))  # another point: not this one's
    assert largest_compliant(rows, 0.3, "stiff", "force") == (0.1, 0.2)
    ok, bad = largest_compliant([_row(0.3, 0.1, True), _row(0.3, 0.05, True)], 0.3, "stiff", "force")
    assert ok == 0.1 and bad != bad


# ------------------------------------------------------------------------ the profile

def _rows(speeds: dict, stop="force"):
    return ([_row(p, v, True, o, stop) for (p, o), v in speeds.items()]
            + [_row(p, 1.5 * v, False, o, stop) for (p, o), v in speeds.items()])


@pytest.mark.parametrize("plant, v_max", [({}, DEFAULTS["v_max"]), ({"v_max": 0.15}, 0.15)])
def test_without_a_cruise_point_the_profile_keeps_the_gates_cruise_speed(plant, v_max):
    config = EnvelopeConfig(stops=("force",), points=(0.5, 0.3), obstacles=("stiff",), plant=plant)
    profile, covered = suggested_profile(config, _rows({(0.5, "stiff"): 0.06, (0.3, "stiff"): 0.04}),
                                         "force")
    assert covered == ["stiff"] and profile["v_max"] == v_max and profile["v_creep"] == 0.04


def test_the_envelopes_limits_are_the_slowest_obstacles_at_each_point():
    config = EnvelopeConfig(stops=("force",), points=(CRUISE, 0.5))
    rows = _rows({(CRUISE, "stiff"): 0.1, (CRUISE, "soft"): 0.2, (0.5, "stiff"): 0.08,
                  (0.5, "soft"): 0.03})
    assert envelope_limits(config, rows, "force", ["stiff", "soft"]) == {CRUISE: 0.1, 0.5: 0.03}
    assert envelope_limits(config, rows, "force", ["soft"]) == {CRUISE: 0.2, 0.5: 0.03}


def test_the_reference_speed_on_the_ramp_down():
    plant = {"v_max": 0.2, "a_decel": 0.05, "v_creep": 0.02, "creep_distance": 0.1}
    assert reference_speed(plant, 0.2) == pytest.approx(math.sqrt(2 * 0.05 * 0.1), rel=1e-12)
    assert reference_speed(plant, 0.05) == 0.02 and reference_speed(plant, 3.0) == 0.2
    assert reference_speed(plant, CRUISE) == 0.2


def test_a_profile_at_its_limit_passes_and_one_over_it_is_named_where():
    plant = {"v_max": 0.2, "a_decel": 0.05, "v_creep": 0.04, "creep_distance": 0.5}
    assert check_profile_speeds(plant, {CRUISE: 0.2, 0.4201: 0.04}) == []
    assert check_profile_speeds(plant, {CRUISE: 0.15, 0.4201: 0.03}) == [
        "at cruise it runs at 0.200 m/s, above the 0.150 m/s that complies there",
        "420 mm before closed it runs at 0.040 m/s, above the 0.030 m/s that complies there"]
    assert len(check_profile_speeds(plant, {CRUISE: 0.11})) == 1  # nearly twice the limit


EXACT = {"v_max": 0.25, "t_ramp": 0.5, "a_decel": 0.125, "v_creep": 0.0, "creep_distance": 0.5}


def test_the_geometry_check_at_its_edges_and_in_its_words():
    assert check_profile_geometry({**EXACT, "stroke": 0.8125}) == []  # the ramps fill it exactly
    assert check_profile_geometry({**EXACT, "stroke": 0.8}) == [
        "its ramps need 0.81 m of a 0.80 m stroke (ramp-up 0.06 m, ramp-down 0.25 m, creep "
        "0.50 m): it would reach about 0.244 m/s, not the 0.250 m/s it states"]
    assert check_profile_geometry({"v_max": 0.2, "t_ramp": 1.0, "a_decel": 0.05, "v_creep": 0.1,
                                   "creep_distance": 0.3, "stroke": 0.5}) == [
        "its ramps need 0.70 m of a 0.50 m stroke (ramp-up 0.10 m, ramp-down 0.30 m, creep "
        "0.30 m): it would reach about 0.141 m/s, not the 0.200 m/s it states"]
    equal = {"v_max": 0.1, "v_creep": 0.1, "creep_distance": 0.5}
    assert check_profile_geometry(equal) == []  # creeping at the cruise speed is no contradiction
    assert check_profile_geometry({**equal, "v_creep": 0.11}) == [
        "its creep speed 0.110 m/s exceeds its cruise speed 0.100 m/s"]


# ---------------------------------------------------------------------- the profile file

PLANT = {"v_max": 0.2, "v_creep": 0.05, "creep_distance": 0.52}


def test_a_verified_profile_file_says_what_it_covers_what_not_and_how_it_was_checked():
    config = EnvelopeConfig(stops=("force",))
    text = profile_toml(Profile("force", dict(PLANT), ["stiff", "soft"], {}, True), config)
    assert text == (
        "# Suggested closing profile, stop on force: within the limits for stiff and soft "
        "obstacles.\n"
        "# Cruise at v_max, ramp down at a_decel, creep at v_creep from creep_distance before "
        "closed.\n"
        "# Checked before it was written: its geometry, and the campaign's closed-loop set "
        "(mid-travel, EN 12445's 500/300/50 mm and 20/5 mm before closed, three runs each, "
        "fresh seeds) with the stop on this method: every run within the limits.\n"
        "# Check it yourself:  feekf campaign --plant THIS_FILE\n"
        "[plant]\nv_max = 0.2\nv_creep = 0.05\ncreep_distance = 0.52\n")


def test_an_unverified_partial_profile_file_says_so():
    config = EnvelopeConfig(stops=("force",), verify=False)
    reason = _reasons([("extra 5 mm", "F_d 450 > 400 N"), ("EN 12445 300 mm", "t_d 1.13 > 0.75 s")])
    assert reason == "fails at extra 5 mm: F_d 450 > 400 N; at EN 12445 300 mm: t_d 1.13 > 0.75 s"
    text = profile_toml(Profile("force", dict(PLANT), ["soft"], {"stiff": reason}, False), config)
    lines = text.splitlines()
    assert lines[0] == ("# Suggested closing profile, stop on force: within the limits for soft "
                        "obstacles; NOT for the others:")
    assert lines[1] == f"#   stiff: {reason}"
    assert lines[3] == "# NOT checked by the campaign's closed-loop set (EnvelopeConfig.verify false)."


# ------------------------------------------------------------------------------ planning

def test_every_stop_is_planned_and_replanned_on_its_own():
    """Two stops: the first passes its check, the second loses an obstacle and is replanned;
    each profile keeps its own stop, and the refused grid says why."""
    config = EnvelopeConfig(stops=("force", "feekf"), points=(CRUISE, 0.5))
    speeds = {(CRUISE, "stiff"): 0.1, (0.5, "stiff"): 0.05, (CRUISE, "soft"): 0.2,
              (0.5, "soft"): 0.1}
    rows = _rows(speeds, "force") + _rows(speeds, "feekf")
    calls = []

    def verify(profiles):
        calls.append([(stop, list(obstacles)) for stop, _, obstacles in profiles])
        return [{o: [("extra 5 mm", "F_d 450 > 400 N")] if stop == "feekf" and o == "stiff" else []
                 for o in obstacles} for stop, _, obstacles in profiles]

    force, feekf = plan_profiles(config, rows, verify)
    assert (force.stop, feekf.stop) == ("force", "feekf")
    assert force.covered == ["stiff", "soft"] and feekf.covered == ["soft"]
    assert calls == [[("force", ["stiff", "soft"]), ("feekf", ["stiff", "soft"])],
                     [("feekf", ["soft"])]]
    assert feekf.plant["v_max"] == 0.2 and force.plant["v_max"] == 0.1
    none = plan_profiles(EnvelopeConfig(stops=("force",), points=(CRUISE,), obstacles=("stiff",)),
                         [_row(CRUISE, 0.1, False)], verify)[0]
    assert none.rejected == {"stiff": "no speed of the grid complies at some point (envelope.md)"}


def test_an_unverified_envelope_never_calls_the_check():
    config = EnvelopeConfig(stops=("force",), points=(CRUISE, 0.5), verify=False)
    rows = _rows({(CRUISE, "stiff"): 0.1, (0.5, "stiff"): 0.05, (CRUISE, "soft"): 0.2,
                  (0.5, "soft"): 0.1})

    def verify(profiles):
        raise AssertionError("verify=False must not run the closed-loop check")

    (profile,) = plan_profiles(config, rows, verify)
    assert profile.covered == ["stiff", "soft"] and not profile.verified


def test_a_plan_that_does_not_fit_its_gate_is_refused():
    """Fast cruise and creep from 520 mm on a 0.6 m gate: the ramps need more than its stroke."""
    config = EnvelopeConfig(stops=("force",), points=(CRUISE, 0.5), obstacles=("stiff",),
                            plant={"stroke": 0.6})
    rows = _rows({(CRUISE, "stiff"): 0.5, (0.5, "stiff"): 0.05})
    with pytest.raises(RuntimeError, match="the profile planned for force is not what it states"):
        plan_profiles(config, rows, lambda profiles: [{} for _ in profiles])
