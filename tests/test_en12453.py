"""The force rules of system.en12453: zones by the gap at contact, the figures of a contact, and
the EN 12445 verdict on the mean of a measuring point's runs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from system import en12453
from system.en12453 import (CLOSING_EDGE, CRUSH_ZONE, IMPACT_ZONE, assess_point, force_figures,
                            judge, zone)


@pytest.mark.parametrize("gap, expected", [
    (math.inf, IMPACT_ZONE), (2.0, IMPACT_ZONE), (0.5001, IMPACT_ZONE),   # just outside 500 mm: the impact zone
    (0.5, CRUSH_ZONE), (0.4999, CRUSH_ZONE),     # at and just inside 500 mm: the crush zone
    (0.3, CRUSH_ZONE), (0.05, CRUSH_ZONE),
    (0.0499, CLOSING_EDGE), (0.005, CLOSING_EDGE), (0.0, CLOSING_EDGE),
])
def test_zone_follows_the_gap_between_closing_edge_and_opposite_edge(gap, expected):
    assert zone(gap) is expected


def test_the_limit_applied_just_inside_and_just_outside_500_mm():
    assert judge(0.501, 1300.0, 0.2, 0.0).passes
    inside = judge(0.499, 1300.0, 0.2, 0.0)
    assert not inside.passes and inside.zone.F_d_max == 400.0
    assert str(inside) == "FAILS: F_d 1300 > 400 N"


def test_a_gap_computed_from_positions_rounded_to_a_tenth_of_a_millimetre_is_500_mm():
    assert zone(3.0 - round(3.0 - 0.5, 4)) is CRUSH_ZONE
    assert zone(3.1 - round(3.1 - 0.5, 4)) is CRUSH_ZONE


@pytest.mark.parametrize("gap", [-0.001, math.nan, "0.5"])
def test_a_gap_that_is_no_distance_is_refused(gap):
    with pytest.raises(ValueError, match="gap"):
        zone(gap)


@pytest.mark.parametrize("gap", [0.6, 0.5, 0.3, 0.05, 0.02, 0.005])
@pytest.mark.parametrize("F_d", [100.0, 399.0, 400.0, 401.0, 1399.0, 1400.0, 1401.0, 3000.0])
def test_no_verdict_passes_a_force_above_its_zones_limit(gap, F_d):
    verdict = judge(gap, F_d, 0.1, 0.0)
    assert verdict.passes == (F_d <= verdict.zone.F_d_max)
    assert ("passes" in str(verdict)) == verdict.passes


@pytest.mark.parametrize("t_d, F_e, passes", [(0.75, 25.0, True), (0.751, 0.0, False),
                                              (0.1, 25.1, False), (math.nan, 0.0, False)])
def test_release_and_end_force_limits(t_d, F_e, passes):
    assert judge(1.5, 500.0, t_d, F_e).passes is passes


def test_force_figures_of_a_recorded_contact():
    t = np.arange(0, 7.0, 1e-3)
    contact = 1.0
    F = np.where(t < contact, 0.0, np.interp(t, [1.0, 1.1, 1.4, 2.0, 7.0], [1.0, 900.0, 140.0, 30.0, 30.0]))
    figures = force_figures(t, F, contact)
    assert figures["F_peak"] == pytest.approx(900.0, rel=1e-3)
    # below 150 N from the first sample after 1.1 + 0.3 * 750 / 760 s
    assert figures["t_release"] == pytest.approx(0.1 + 0.3 * 750 / 760, abs=2e-3)
    assert figures["F_end"] == pytest.approx(30.0)


def test_force_figures_of_a_contact_never_released_and_a_record_shorter_than_5_s():
    t = np.arange(0, 3.0, 1e-3)
    F = np.where(t < 1.0, 0.0, 500.0)
    figures = force_figures(t, F, 1.0)
    assert math.isnan(figures["t_release"])
    assert figures["F_end"] == 500.0  # the last sample: the force still on the body


def test_a_point_is_judged_on_the_mean_of_its_runs_and_its_worst_run_is_reported():
    runs = [{"F_peak": F, "t_release": 0.3, "F_end": 5.0} for F in (300.0, 350.0, 500.0)]
    point = assess_point(0.3, runs)
    assert point.n == 3
    assert point.mean.F_d == pytest.approx(383.333, abs=1e-3) and point.mean.passes
    assert point.worst.F_d == 500.0 and not point.worst.passes


def test_a_run_never_released_fails_the_mean_too():
    runs = [{"F_peak": 200.0, "t_release": t, "F_end": 0.0} for t in (0.2, 0.3, math.nan)]
    point = assess_point(0.3, runs)
    assert not point.mean.passes and not point.worst.passes
    assert "never below 150 N" in str(point.mean)


def test_measuring_points_are_en_12445s_and_lie_in_the_crush_zone():
    assert en12453.MEASURING_POINTS == (0.5, 0.3, 0.05)
    assert all(zone(d) is CRUSH_ZONE for d in en12453.MEASURING_POINTS)
    assert en12453.REPETITIONS == 3


def test_the_campaign_runs_each_closed_loop_point_three_times_on_independent_seeds(tmp_path):
    from system.campaign import CampaignConfig, plan
    from feekf_fmu.methods import METHODS

    runs = plan(CampaignConfig(learn=0, validate=0, impacts=0, zone_impacts=0), tmp_path / "s.json")
    cases = runs["en12453"]
    by_point = {}
    for scenario, _ in cases:
        by_point.setdefault((scenario.impact, scenario.x_obstacle, scenario.stop_on), []).append(scenario.seed)
    gaps = sorted({round(3.0 - x, 4) for _, x, _ in by_point})
    assert gaps == [0.005, 0.02, 0.05, 0.3, 0.5, 1.5]
    assert len(by_point) == 2 * len(gaps) * len(METHODS)
    assert all(len(seeds) == 3 for seeds in by_point.values())
    assert len({s for seeds in by_point.values() for s in seeds}) == len(cases)


def test_without_the_zones_the_campaign_runs_no_closing_edge_point(tmp_path):
    from system.campaign import CampaignConfig, plan, summarise

    config = CampaignConfig(learn=0, validate=0, impacts=0, zones=False)
    runs = plan(config, tmp_path / "s.json")
    gaps = {round(3.0 - s.x_obstacle, 4) for s, _ in runs["en12453"]}
    assert gaps == {0.05, 0.3, 0.5, 1.5}
    assert not any(runs[phase] for phase in runs if phase.startswith(("crush_", "ramp_", "start_")))
    assert "The rest of the travel" not in summarise([], config, 1.0)
