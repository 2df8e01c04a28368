"""The studies' contracts (system/envelope.py, system/ssp.py, system/sweep.py), on adversarial inputs.

Each contract is stated once in the docstring of the function it belongs to; these tests feed it
what a plausible bug gets wrong: several seeds with one that never releases, in every place;
several crush-zone points with the suggested profile's speed checked at each, in every order;
configuration sources that overlap, with the precedence asserted key by key. No FMU runs here
but for the SSP archive, which is written, not simulated.
"""
from __future__ import annotations

import itertools
import math
import zipfile
import xml.etree.ElementTree as ET

import pytest

from system import en12453
from system.envelope import (CREEP_MARGIN, CRUISE, EnvelopeConfig, check_profile_speeds,
                             plan_profiles, reference_speed, suggested_profile, worst_over_seeds)
from system.plant import DEFAULTS

NAN = math.nan


# ------------------------------------------------------------------ envelope: seeds, NaN

def _seed_rows(n, never_released, figure="t_release", F_peak=300.0):
    """n seeds' figures, all compliant at any crush point, but seed `never_released` whose
    `figure` is NaN (t_release: it never fell below 150 N)."""
    rows = [{"v_contact": 0.05, "F_peak": F_peak + i, "t_release": 0.3 + 0.01 * i, "F_end": 1.0}
            for i in range(n)]
    if never_released is not None:
        rows[never_released][figure] = NAN
    return rows


CASES = [(n, i, figure) for n in (2, 3, 5) for i in range(n)
         for figure in ("t_release", "F_peak", "F_end")]


@pytest.mark.parametrize("point", [CRUISE, 0.5, 0.05, 0.005])
@pytest.mark.parametrize("n, nan_seed, figure", CASES,
                         ids=[f"{n}seeds-seed{i}-{f}" for n, i, f in CASES])
def test_one_seed_with_a_nan_figure_makes_the_speed_non_compliant_wherever_it_is(
        point, n, nan_seed, figure):
    worst = worst_over_seeds(point, _seed_rows(n, nan_seed, figure))
    assert worst["compliant"] is False
    assert worst[figure] != worst[figure], f"the worst {figure} must be NaN"
    clean = worst_over_seeds(point, _seed_rows(n, None))
    assert clean["compliant"] is True  # the same seeds released: the NaN alone fails it


@pytest.mark.parametrize("order", list(itertools.permutations(range(3))))
def test_the_worst_seed_decides_in_every_order(order):
    """One seed over 400 N at a crush point: the speed fails wherever that seed is."""
    base = [{"v_contact": 0.05, "F_peak": F, "t_release": t, "F_end": 1.0}
            for F, t in ((390.0, 0.3), (410.0, 0.2), (100.0, 0.7))]
    rows = [base[i] for i in order]
    worst = worst_over_seeds(0.3, rows)
    assert worst["F_peak"] == 410.0 and worst["t_release"] == 0.7 and worst["compliant"] is False
    assert worst_over_seeds(CRUISE, rows)["compliant"] is True  # 1400 N mid-travel


# -------------------------------------------------- envelope: the profile at every crush point

def _speed_at(plant, gap):
    """The plant's reference speed at `gap` before closed, from docs/plant.md's profile
    ``min(v_max, max(sqrt(2 a_decel (remaining - creep_distance)), v_creep))``, written again
    here so that the test does not lean on the code it checks."""
    p = {**DEFAULTS, **plant}
    return min(p["v_max"], max(math.sqrt(2 * p["a_decel"] * max(gap - p["creep_distance"], 0)),
                               p["v_creep"]))


def _rows(speeds: dict, stop="force") -> list[dict]:
    """Envelope rows where each (point, obstacle) complies up to the speed given, not above."""
    return ([{"point": p, "obstacle": o, "stop": stop, "speed": v, "compliant": True}
             for (p, o), v in speeds.items()]
            + [{"point": p, "obstacle": o, "stop": stop, "speed": 1.5 * v, "compliant": False}
               for (p, o), v in speeds.items()])


# Crush-zone speeds that make each point the slowest in turn, given in every order of the points:
# a profile that creeps from the wrong point, or at the wrong point's speed, is too fast at one.
CRUSH = (0.5, 0.3, 0.05, 0.02)
SLOWEST = [dict(zip(CRUSH, speeds)) for speeds in
           ((0.03, 0.06, 0.09, 0.12), (0.12, 0.03, 0.09, 0.06), (0.12, 0.09, 0.06, 0.03),
            (0.09, 0.12, 0.03, 0.06), (0.05, 0.05, 0.05, 0.05))]
ORDERS = [CRUSH, tuple(reversed(CRUSH)), (0.05, 0.5, 0.02, 0.3)]


@pytest.mark.parametrize("order", ORDERS, ids=["far-first", "near-first", "shuffled"])
@pytest.mark.parametrize("crush", SLOWEST, ids=[f"slowest{i}" for i in range(len(SLOWEST))])
def test_the_suggested_profile_is_within_the_envelope_at_every_crush_point(order, crush):
    config = EnvelopeConfig(stops=("force",), points=(CRUISE, *order))
    soft = {p: v * 1.3 for p, v in crush.items()}  # the other obstacle: faster everywhere
    rows = _rows({(CRUISE, "stiff"): 0.15, (CRUISE, "soft"): 0.2,
                  **{(p, "stiff"): v for p, v in crush.items()},
                  **{(p, "soft"): v for p, v in soft.items()}})
    plant, covered = suggested_profile(config, rows, "force")
    assert covered == ["stiff", "soft"]
    for point in order:
        v = _speed_at(plant, point)
        assert v <= min(crush[point], soft[point]) * (1 + 1e-12), \
            f"{point * 1e3:.0f} mm before closed: {v:.4f} m/s over {crush[point]} m/s"
        assert reference_speed(plant, point) == pytest.approx(v, rel=1e-12)
    assert _speed_at(plant, 1.0) <= 0.15  # cruise: the slower obstacle's
    # the creep begins before the farthest point, with the lag's margin
    assert plant["creep_distance"] == pytest.approx(max(order) + CREEP_MARGIN)
    assert check_profile_speeds(plant, {p: crush[p] for p in order}) == []


def test_a_profile_too_fast_at_one_crush_point_is_named():
    """The check the planner runs: a creep begun after the 500 mm point arrives there at the
    ramp's speed, and the check names that point and only it."""
    plant = {"v_max": 0.2, "a_decel": 0.05, "v_creep": 0.03, "creep_distance": 0.32}
    problems = check_profile_speeds(plant, {CRUISE: 0.2, 0.5: 0.05, 0.3: 0.05, 0.05: 0.05})
    assert len(problems) == 1 and problems[0].startswith("500 mm before closed"), problems
    assert check_profile_speeds({**plant, "creep_distance": 0.52}, {0.5: 0.05, 0.3: 0.05}) == []


def test_a_replanned_profile_is_within_the_envelope_of_what_it_still_covers():
    """After an obstacle fails the closed-loop check, the new plan keeps to the others' points."""
    config = EnvelopeConfig(stops=("force",), points=(CRUISE, 0.05, 0.5))
    rows = _rows({(CRUISE, "stiff"): 0.07, (0.5, "stiff"): 0.02, (0.05, "stiff"): 0.04,
                  (CRUISE, "soft"): 0.2, (0.5, "soft"): 0.06, (0.05, "soft"): 0.15})
    (profile,) = plan_profiles(config, rows, lambda profiles: [
        {o: [("extra 5 mm", "F_d 450 > 400 N")] if o == "stiff" else [] for o in obstacles}
        for _, _, obstacles in profiles])
    assert profile.covered == ["soft"]
    assert _speed_at(profile.plant, 0.5) <= 0.06 and _speed_at(profile.plant, 0.05) <= 0.15
    assert profile.plant["v_max"] == 0.2


# ------------------------------------------------------------------------ SSP: precedence

def _bindings(ssp) -> dict:
    """component -> {parameter: value text} of the archive's SystemStructure.ssd."""
    with zipfile.ZipFile(ssp) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    out = {}
    for component in root.iter("{http://ssp-standard.org/SSP1/SystemStructureDescription}Component"):
        values = {}
        for parameter in component.iter("{http://ssp-standard.org/SSP1/SystemStructureParameterValues}Parameter"):
            value = next(iter(parameter))
            values[parameter.get("name")] = value.get("value")
        out[component.get("name")] = values
    return out


# (key, scenario's [detector] value, explicit value): every combination of the two sources
OVERLAP = [("k_feekf", 4.5, 5.5), ("debounce", 7, None), ("forgetting", None, 0.95),
           ("mode", 2, 1), ("std_window", None, None)]


@pytest.mark.parametrize("explicit_given", [True, False], ids=["explicit", "no-explicit"])
def test_ssp_binds_explicit_values_over_the_scenarios_table_over_the_default(
        fmu_dir, plant_fmu, native_fmu, tmp_path, explicit_given):
    from feekf_fmu.variables import VARIABLES, PARAMETER
    from system.scenario import Scenario
    from system.ssp import build_ssp

    names = {row[0] for row in VARIABLES if row[2] == PARAMETER}
    keys = [k for k, *_ in OVERLAP if k in names]
    assert len(keys) == len(OVERLAP), f"not detector parameters: {set(k for k, *_ in OVERLAP) - names}"
    table = {k: s for k, s, _ in OVERLAP if s is not None}
    explicit = {k: e for k, _, e in OVERLAP if e is not None} if explicit_given else None
    ssp = build_ssp(fmu_dir, Scenario(impact="stiff", detector=table), explicit,
                    target=tmp_path / "g.ssp", plant_fmu=plant_fmu, detector_fmu=native_fmu)
    bound = _bindings(ssp)["detector"]
    for key, from_table, from_explicit in OVERLAP:
        want = (from_explicit if explicit_given and from_explicit is not None else from_table)
        if want is None:
            assert key not in bound, key
        else:
            assert float(bound[key]) == float(want), f"{key}: bound {bound[key]}, want {want}"
    # neither source sets the mode: the default, learn
    plain = build_ssp(fmu_dir, Scenario(impact="stiff", detector={"k_feekf": 4.5}), None,
                      target=tmp_path / "p.ssp", plant_fmu=plant_fmu, detector_fmu=native_fmu)
    assert int(_bindings(plain)["detector"]["mode"]) == 0


def test_gate_system_run_merges_the_same_way_as_the_ssp_writer():
    """One precedence for both consumers of a scenario's [detector] table: the SSP writer's
    (above) and GateSystem.run's, read from its source."""
    import inspect

    from system import simulation

    assert "{**scenario.detector, **(detector_values or {})}" in inspect.getsource(simulation)


def test_the_contract_of_en12453_limits_at_the_points_tested():
    """The zones the envelope applies at its default points: a crush point's limit is 400 N, the
    cruise point's 1400 N (a wrong zone at one point would pass a speed that fails)."""
    for point in EnvelopeConfig().points:
        gap = en12453.IMPACT_ZONE_GAP if point == CRUISE else point
        limit = en12453.zone(gap).F_d_max
        assert limit == (en12453.F_DYNAMIC_IMPACT if point == CRUISE else en12453.F_DYNAMIC_CRUSH)


# ------------------------------------------------- campaign and sweep: overlapping sources

def test_the_campaigns_phases_set_mode_and_signature_file_over_a_user_detector_table(tmp_path):
    """A [detector] table that sets mode and signature_file (a copy-pasted scenario) must not
    make learning detect, nor write the user's file: each phase's own values come last, every
    other key of the table reaches every run."""
    from feekf_fmu.params import Mode
    from system.campaign import CampaignConfig, plan

    user = {"mode": Mode.DETECT, "signature_file": "/elsewhere/theirs.json", "k_feekf": 5.5,
            "debounce": 7}
    signature = tmp_path / "sig.json"
    runs = plan(CampaignConfig(learn=3, validate=2, impacts=1, detector=user), signature)
    assert runs["learn"] and runs["validate"]
    for phase, pairs in runs.items():
        for scenario, values in pairs:
            merged = {**scenario.detector, **values}  # as GateSystem.run merges them
            assert merged["mode"] == (Mode.LEARN if phase == "learn" else Mode.DETECT), phase
            assert merged["signature_file"] == str(signature), phase
            assert merged["k_feekf"] == 5.5 and merged["debounce"] == 7, phase


def test_a_sweep_point_wins_over_nothing_else_and_meets_no_second_source():
    """A sweep point's settings reach its campaign unchanged, and a setting given by two
    sources of a sweep (the gains by [controller] and by [plant]) is refused, not resolved."""
    from system.sweep import SweepConfig, SweepError, point_id

    sweep = SweepConfig(Kp=(10.0, 20.0), Ki=(30.0, 40.0), detector={"k_feekf": (5.0, 6.0)},
                        plant={"v_max": (0.1, 0.2)}, learn=3, validate=1, impacts=1, en12453=())
    points = sweep.points()
    assert len(points) == 2 ** 4  # each list an axis of the product, Kp and Ki too
    ids = set()
    for point in points:
        campaign = sweep.campaign(point)
        assert campaign.plant_values == {"v_max": point["plant.v_max"], "Kp": point["Kp"],
                                         "Ki": point["Ki"]}
        assert campaign.detector == {"k_feekf": point["detector.k_feekf"]}
        ids.add(point_id(sweep, point))
    assert len(ids) == len(points)  # every setting is in a point's name: no reuse across them
    for bad in (SweepConfig(Kp=(1.0,), Ki=(1.0,), plant={"Kp": (2.0,)}),
                SweepConfig(crossover=(10.0,), plant={"Ki": (2.0,)}),
                SweepConfig(crossover=(10.0,), Kp=(1.0,), Ki=(1.0,))):
        with pytest.raises(SweepError):
            bad.points()


def test_a_campaign_refuses_designed_and_given_gains_together():
    from system.campaign import CampaignConfig

    with pytest.raises(ValueError, match="not both"):
        CampaignConfig(crossover=10.0, plant={"Kp": 1.0})
    designed = CampaignConfig(crossover=10.0, plant={"v_max": 0.15})
    assert designed.plant_values["v_max"] == 0.15 and "Kp" in designed.plant_values


def test_reliability_chains_take_their_installation_over_the_defaults_and_nothing_else():
    """A drifting installation's plant: its own mass, speed and friction at each closing, the
    friction drifting from its level by the chain's rate; the same seed, the same chains."""
    from system.reliability import ReliabilityConfig, _plant, chain_plan

    config = ReliabilityConfig(chains=3, learn=2, free=3, impacts=1, seed=11)
    chains = chain_plan(config)
    assert chains == chain_plan(config)
    assert len({c["m_leaf"] for c in chains}) == 3
    for chain in chains:
        for closing in (0, 4):
            plant = _plant(chain, closing)
            f = chain["friction_level"] * (1 + chain["drift_per_closing"] * closing)
            assert plant["m_leaf"] == chain["m_leaf"] and plant["v_max"] == chain["v_max"]
            for key in ("mu_roll", "b_leaf", "b_motor"):
                assert plant[key] == pytest.approx(DEFAULTS[key] * f, rel=1e-12), key
            assert config.v_range[0] <= plant["v_max"] <= config.v_range[1]
