"""The scale campaign's machinery: its plan, its statistics and one short installation."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from system import plant
from system.reliability import (CONDITIONS, ReliabilityConfig, chain_plan, condition_plan,
                                run_reliability, upper_bound)


def test_upper_bound_is_the_exact_binomial_bound():
    # zero failures in n trials: 1 - 0.05**(1/n), the "rule of three" ~ 3/n
    assert upper_bound(0, 1000) == pytest.approx(1 - 0.05 ** (1 / 1000), rel=1e-9)
    assert upper_bound(0, 1000) < 3.1 / 1000
    assert upper_bound(5, 100) > 5 / 100
    assert upper_bound(3, 3) == 1.0


def test_installations_are_drawn_within_their_spreads_from_the_seed():
    config = ReliabilityConfig(chains=50)
    plan = chain_plan(config)
    assert plan == chain_plan(config)  # reproducible
    assert all(abs(c["m_leaf"] / 620 - 1) <= 0.10 for c in plan)
    assert all(abs(c["friction_level"] - 1) <= 0.30 for c in plan)
    assert all(0.12 <= c["v_max"] <= 0.20 for c in plan)
    assert len({c["m_leaf"] for c in plan}) == 50


def test_a_short_installation_learns_updates_and_detects(plant_fmu, native_fmu, engine_library,
                                                         tmp_path):
    """On the native engine, the CLI's default (the fmpy engine gives the same chain byte for
    byte: tests/test_engine.py)."""
    config = ReliabilityConfig(chains=1, free=2, impacts=1, workers=1, engine="native")
    report = run_reliability(config, tmp_path, plant_fmu, native_fmu, progress=False)
    assert "False alarms on 2 impact-free closings" in report
    rows = (tmp_path / "runs.csv").read_text().splitlines()
    assert len(rows) == 1 + 15 + 2 + 1 + 1
    header = rows[0].split(",")
    impacts = [dict(zip(header, r.split(","))) for r in rows[-2:]]
    for row in impacts:
        if float(row["v_contact"]) >= 0.05:
            assert math.isfinite(float(row["activation_ms_feekf"]))
    assert Path(tmp_path / "summary.md").read_text() == report


# ------------------------------------------------------------------- step changes of the world

def test_the_condition_table_names_each_change_once_in_plant_parameters():
    names = [c.name for c in CONDITIONS]
    assert len(set(names)) == len(names) and names[0] == "baseline" and CONDITIONS[0].plant == {}
    parameters = {v.name for v in plant.PARAMETERS}
    for c in CONDITIONS[1:]:
        changes = [c.plant] if c.weather is None else c.weather.plants(np.random.default_rng(1), 50)
        for changed in changes:
            assert changed and set(changed) <= parameters and c.description
            assert any(changed[k] != plant.DEFAULTS[k] for k in changed)
        assert c.weather is None or not c.plant, "a weather condition draws its plant per closing"
    with pytest.raises(ValueError, match="no reliability condition 'ice'; the conditions are baseline"):
        ReliabilityConfig(conditions=("ice",))


def test_every_condition_and_method_gets_the_same_closings():
    config = ReliabilityConfig(chains=2, conditions=("baseline", "mass_+10%"), methods=("feekf", "force"))
    plan = condition_plan(config)
    assert plan == condition_plan(config)
    assert [(c["condition"], c["stop_on"], c["replicate"]) for c in plan] == [
        (n, m, r) for n in ("baseline", "mass_+10%") for m in ("feekf", "force") for r in (0, 1)]
    assert all(c["seeds"] == plan[c["replicate"]]["seeds"] for c in plan)
    assert plan[0]["seeds"] != plan[1]["seeds"]
    assert ReliabilityConfig(conditions=("baseline",)).methods == ()  # all of METHODS


def test_a_short_step_change_campaign_applies_each_change_and_reports_it(plant_fmu, native_fmu,
                                                                          engine_library, tmp_path):
    """Learn on the default plant, change it, update with the stop wired: the rows' measured
    cruise shows each change (the headwind's current, the slower speed), the learning closings
    are the same in every condition, and the report has a row per condition and method."""
    conditions = ("baseline", "stress_headwind_200N", "speed_-30%")
    config = ReliabilityConfig(chains=1, free=2, impacts=1, workers=1, engine="native",
                               conditions=conditions, methods=("feekf",))
    report = run_reliability(config, tmp_path, plant_fmu, native_fmu, progress=False)
    with open(tmp_path / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(conditions) * (15 + 2 + 1 + 1)
    by = {c: [r for r in rows if r["condition"] == c] for c in conditions}
    learned = {c: [r["i_cruise"] for r in by[c] if r["phase"] == "learn"] for c in conditions}
    assert learned["baseline"] == learned["stress_headwind_200N"] == learned["speed_-30%"]

    def free_mean(c, key):  # over the closings after the change that reached a cruise
        return np.nanmean([float(r[key]) for r in by[c] if r["phase"] != "learn"])

    per_newton = plant.transmission_ratio() / (plant.DEFAULTS["efficiency"] * plant.DEFAULTS["K_t"])
    assert free_mean("stress_headwind_200N", "i_cruise") - free_mean("baseline", "i_cruise") == pytest.approx(
        200 * per_newton, rel=0.15)
    assert free_mean("speed_-30%", "v_cruise") == pytest.approx(0.14, rel=0.01)
    assert free_mean("baseline", "v_cruise") == pytest.approx(0.20, rel=0.01)
    free = [r for r in rows if r["phase"] == "free"]
    assert all(r["stop_on"] == "feekf" and r["armed_feekf"] == "True" for r in free)
    table = [line for line in report.splitlines() if line.startswith("| ") and " | feekf | " in line]
    assert [line.split(" | ")[0][2:] for line in table] == list(conditions)
    assert all(line.split(" | ")[3].endswith("/2") for line in table)  # false alarms of 2 closings
    assert (tmp_path / "summary.md").read_text() == report


def test_cli_refuses_an_unknown_condition_in_one_line(capsys):
    from system.cli import main

    assert main(["reliability", "--conditions", "baseline,ice", "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no condition 'ice'" in err[0] and "friction_x1.4" in err[0]


def test_weather_changes_slowly_within_its_stated_ranges_and_from_the_seed_alone():
    """The weather condition's draws: friction within its range and by at most its stated step
    per closing, the wind clipped and correlated from closing to closing, the gusts within their
    range; the same plants for every method of a replicate, other plants for another."""
    from system.reliability import Weather, condition

    weather = Weather()
    plants = weather.plants(np.random.default_rng(3), 400)
    f = np.array([p["b_leaf"] / plant.DEFAULTS["b_leaf"] for p in plants])
    wind = np.array([p["wind_speed"] for p in plants])
    gust = np.array([p["gust_rms"] for p in plants])
    low, high = weather.friction
    assert low - 1e-9 <= f.min() and f.max() <= high + 1e-9 and f.max() - f.min() > 0.9 * (high - low)
    assert np.abs(np.diff(f)).max() <= np.pi * (high - low) / weather.period + 1e-6
    assert np.abs(wind).max() <= weather.wind_max and wind.std() > 0.5 * weather.wind_sd
    assert np.corrcoef(wind[:-1], wind[1:])[0, 1] > 0.5, "the wind forgets from closing to closing"
    assert 0.0 <= gust.min() and gust.max() <= weather.gust_rms_max
    config = ReliabilityConfig(chains=2, free=30, impacts=2, conditions=("weather_mixed",),
                               methods=("feekf", "force"))
    plan = condition_plan(config)
    assert condition("weather_mixed").weather is not None
    by = {(c["stop_on"], c["replicate"]): c["plants"] for c in plan}
    assert by["feekf", 0] == by["force", 0] and by["feekf", 0] != by["feekf", 1]
    assert len(by["feekf", 0]) == 30 + 2 * len(plant.IMPACT_KINDS)


def test_the_force_method_keeps_its_latency_and_stops_nothing_in_a_changing_weather_chain(
        plant_fmu, native_fmu, engine_library, tmp_path):
    """A hundred closings of mode 2 in weather that changes from closing to closing, the stop
    wired to force: no false stop, no miss, and the calm latencies of the baseline (within 2 ms
    stiff, 5 ms soft, medians). Before the force method stopped looking at a leaf held closed
    with its drive cut, such chains false-stopped on 2 to 4 % of their closings."""
    from system.reliability import run_reliability

    rows = {}
    for name in ("baseline", "weather_mixed"):
        config = ReliabilityConfig(chains=1, free=100, impacts=6, engine="native",
                                   conditions=(name,), methods=("force",), workers=1)
        run_reliability(config, tmp_path / name, plant_fmu, native_fmu, progress=False)
        rows[name] = list(csv.DictReader(open(tmp_path / name / "runs.csv")))
    from system.reliability import impact_stats

    weather = rows["weather_mixed"]
    alarms = [r["closing"] for r in weather if r["phase"] == "free" and r["t_detect_force"] not in ("", "nan")]
    assert not alarms, f"force false-stopped closings {alarms} in the changing weather"
    for kind, margin in (("stiff", 2.0), ("soft", 5.0)):
        calm = impact_stats([r for r in rows["baseline"] if r["phase"] == kind], "force")
        windy = impact_stats([r for r in weather if r["phase"] == kind], "force")
        assert windy.misses == 0 and windy.live == calm.live
        assert np.median(windy.latency) <= np.median(calm.latency) + margin, kind
