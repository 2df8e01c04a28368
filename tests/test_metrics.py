"""The campaign's figures from hand-built closings whose answers are known: closing_metrics (the
activation-time definition, alarms before contact, EN 12453 forces) and the summary's counts.

The definitions (docs/campaign.md): the contact starts at the first sample with F_contact > 0;
the activation time of a method is its first flag minus that instant; a flag before contact is an
alarm before contact, not an activation; t_d is counted from contact to the first sample after
the peak below 150 N; F_e is the force at the first sample 5 s or more after contact.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from system.campaign import CampaignConfig, closing_metrics, summarise
from system.en12453 import F_RELEASE, T_END
from system.scenario import Scenario
from system.simulation import FLAGS

TS = 1e-3
T_CONTACT = 1.0            # s, first sample with F > 0
T_FEEKF = 1.034            # s, the FEEKF flag: 34 ms after contact
T_MOTOR = 0.9              # s, the motor-side flag: before contact
F_PEAK, T_PEAK = 600.0, 1.2   # N, s
T_BELOW = 1.5              # s, first sample after the peak with F < 150 N
F_HELD = 20.0              # N, the force left from 2 s on


def closing(contact: bool = True, n: int = 7000) -> np.ndarray:
    """A closing of n samples at 1 ms: the force creeps up from 0.5 N at contact (a soft
    obstacle: 10 ms until it passes 100 N), peaks, falls, and holds F_HELD."""
    t = np.arange(n) * TS
    F = np.zeros(n)
    if contact:
        k0 = round(T_CONTACT / TS)
        for k in range(k0, n):
            tk = t[k]
            if tk < T_PEAK:
                F[k] = 0.5 + (F_PEAK - 0.5) * ((tk - T_CONTACT) / (T_PEAK - T_CONTACT)) ** 2
            elif tk < T_BELOW:
                F[k] = F_PEAK - (F_PEAK - 160.0) * (tk - T_PEAK) / (T_BELOW - T_PEAK - TS)
            elif tk < 2.0:
                F[k] = 100.0
            else:
                F[k] = F_HELD
    v = np.where(t < T_CONTACT, 0.2, 0.05)
    v[round(T_CONTACT / TS)] = 0.173  # speed at the first contact sample
    flags = {name: np.zeros(n) for name in FLAGS.values()}
    flags["impact_feekf"][t >= T_FEEKF - 1e-9] = 1.0
    flags["impact_motor"][t >= T_MOTOR - 1e-9] = 1.0
    columns = {"time": t, "F_contact": F, "v_true": v, **flags}
    return np.rec.fromarrays(list(columns.values()), names=list(columns))


def test_activation_time_is_counted_from_the_first_sample_with_any_contact_force():
    r = closing()
    row = closing_metrics(Scenario(impact="soft", x_obstacle=1.2, seed=3), r)
    assert row["t_contact"] == pytest.approx(T_CONTACT)
    assert row["v_contact"] == pytest.approx(0.173)
    assert row["t_detect_feekf"] == pytest.approx(T_FEEKF)
    assert row["activation_ms_feekf"] == pytest.approx((T_FEEKF - T_CONTACT) * 1e3, abs=1e-9)
    assert not row["alarm_before_contact_feekf"]


def test_a_flag_before_contact_is_an_alarm_not_an_activation():
    row = closing_metrics(Scenario(impact="soft", x_obstacle=1.2, seed=3), closing())
    assert row["alarm_before_contact_motor"]
    assert math.isnan(row["activation_ms_motor"])
    assert row["t_detect_motor"] == pytest.approx(T_MOTOR)


def test_a_method_that_never_flags_has_no_detection_and_no_alarm():
    row = closing_metrics(Scenario(impact="soft", x_obstacle=1.2, seed=3), closing())
    assert math.isnan(row["t_detect_inertial"]) and math.isnan(row["activation_ms_inertial"])
    assert not row["alarm_before_contact_inertial"]


def test_en12453_figures_of_a_closing():
    row = closing_metrics(Scenario(impact="soft", x_obstacle=1.2, seed=3), closing())
    assert row["F_peak"] == pytest.approx(F_PEAK, rel=1e-3)
    assert row["t_release"] == pytest.approx(T_BELOW - T_CONTACT, abs=TS / 2)
    assert row["F_end"] == F_HELD
    assert F_RELEASE > 100.0 and T_END == 5.0  # the figures above assume these limits


def test_an_impact_free_closing_has_no_contact_and_any_flag_is_an_alarm():
    row = closing_metrics(Scenario(impact="none", seed=3), closing(contact=False))
    assert math.isnan(row["t_contact"]) and math.isnan(row["v_contact"])
    assert "F_peak" not in row
    assert row["alarm_before_contact_feekf"] and row["alarm_before_contact_motor"]
    assert not row["alarm_before_contact_inertial"]


# ------------------------------------------------------------------------------ the summary

def impact_row(kind: str, activation: dict, early: tuple = ()) -> dict:
    row = {"phase": kind, "t_end": 2.0}
    for method in FLAGS:
        ms = activation.get(method, math.nan)
        row[f"activation_ms_{method}"] = ms
        row[f"alarm_before_contact_{method}"] = method in early
        row[f"t_detect_{method}"] = 1.0 + ms / 1e3 if ms == ms else (0.5 if method in early else math.nan)
    return row


def validation_row(alarms: tuple = ()) -> dict:
    return {"phase": "validate", "t_end": 17.0,
            **{f"t_detect_{m}": 3.0 if m in alarms else math.nan for m in FLAGS}}


def table_cells(report: str, kind: str, method_name: str) -> list[str]:
    for line in report.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:2] == [kind, method_name]:
            return cells
    raise AssertionError(f"no row {kind} / {method_name} in\n{report}")


def test_summary_counts_misses_alarms_and_false_alarms():
    rows = [
        impact_row("stiff", {"feekf": 30.0, "motor": 180.0, "inertial": 20.0}),
        impact_row("stiff", {"feekf": 40.0, "motor": 200.0}),                # inertial missed
        impact_row("stiff", {"motor": 190.0, "inertial": 24.0}, early=("feekf",)),  # an early alarm
        impact_row("stiff", {"motor": 170.0}),                               # FEEKF, inertial missed
        impact_row("soft", {"feekf": 60.0, "motor": 190.0, "inertial": 380.0}),
        validation_row(), validation_row(("motor",)), validation_row(("motor", "inertial")),
    ]
    report = summarise(rows, CampaignConfig(validate=3, impacts=4), wall=1.0)
    feekf = table_cells(report, "stiff", "FEEKF")
    # columns: impact, algorithm, mean ± std, paper, worst, misses, alarms before contact
    assert feekf[2] == "35 ± 7" and feekf[4] == "40" and feekf[5] == "1/4" and feekf[6] == "1"
    inertial = table_cells(report, "stiff", "Pure inertial")
    assert inertial[2] == "22 ± 3" and inertial[5] == "2/4" and inertial[6] == "0"
    motor = table_cells(report, "stiff", "Motor-side")
    assert motor[2] == "185 ± 13" and motor[4] == "200" and motor[5] == "0/4" and motor[6] == "0"
    assert table_cells(report, "soft", "Motor-side")[5] == "0/1"
    assert table_cells(report, "stiff", "Force")[3] == "-"  # not in the paper
    false_alarms = dict(re.findall(r"^\| (FEEKF|Pure inertial|Motor-side) \| (\d+/\d+) \|$", report, re.M))
    assert false_alarms == {"FEEKF": "0/3", "Pure inertial": "1/3", "Motor-side": "2/3"}


def test_zone_table_counts_a_blind_method_as_a_miss():
    rows = [{**impact_row("stiff", {"force": 15.0}), "phase": "crush_stiff"},
            {**impact_row("stiff", {"force": 25.0, "feekf": 30.0}), "phase": "crush_stiff"}]
    report = summarise(rows, CampaignConfig(validate=0, impacts=2), wall=1.0)
    cells = {c[2]: c for line in report.splitlines()
             if (c := [x.strip() for x in line.strip("|").split("|")])[:2] == ["crush", "stiff"]}
    assert cells["Force"][3:6] == ["20 ± 7", "25", "0/2"]
    assert cells["FEEKF"][5] == "1/2" and cells["Motor-side"][5] == "2/2"


def en12453_row(F_peak: float, t_release: float, F_end: float, activation: float,
                x_obstacle: float = 2.95) -> dict:
    row = impact_row("en12453", {"feekf": activation})
    row.update(impact="soft", x_obstacle=x_obstacle, v_contact=0.07, stop_on="feekf",
               F_peak=F_peak, t_release=t_release, F_end=F_end)
    return row


def en12453_cells(rows: list[dict], x_obstacle: float = 2.95) -> list[str]:
    report = summarise(rows, CampaignConfig(), 1.0)
    line = next(line for line in report.splitlines()
                if line.startswith("| soft | ") and f"| {x_obstacle:.3f} |" in line)
    return [c.strip() for c in line.strip("|").split("|")]


@pytest.mark.parametrize("F_peak, t_release, F_end, activation, verdict", [
    (350.0, 0.2, 0.0, 40.0, "passes"),
    (400.0, 0.75, 25.0, 40.0, "passes"),                        # each limit is inclusive
    (401.0, 0.2, 0.0, 40.0, "FAILS: F_d 401 > 400 N"),          # 50 mm before closed: crush zone
    (1401.0, 0.76, 26.0, 40.0, "FAILS: F_d 1401 > 400 N, t_d 0.76 > 0.75 s, F_e 26 > 25 N"),
    (900.0, math.nan, 1223.0, math.nan, "FAILS: F_d 900 > 400 N, never below 150 N, F_e 1223 > 25 N"),
])
def test_en12453_verdict_against_each_limit(F_peak, t_release, F_end, activation, verdict):
    cells = en12453_cells([en12453_row(F_peak, t_release, F_end, activation)])
    assert cells[-2] == verdict
    assert cells[1] == "EN 12445 50 mm" and cells[3] == "crush zone: 400 N"
    assert cells[7] == ("blind" if activation != activation else f"{activation:.0f} ({activation:.0f})")


@pytest.mark.parametrize("F_peaks, verdict, worst", [
    ((390.0, 395.0, 399.0), "passes", "passes"),
    ((300.0, 350.0, 500.0), "passes", "fails"),      # the mean, 383 N, is what EN 12445 judges
    ((400.0, 400.0, 410.0), "FAILS: F_d 403 > 400 N", "fails"),
])
def test_en12453_judges_the_mean_of_a_points_three_runs_and_shows_the_worst(F_peaks, verdict, worst):
    cells = en12453_cells([en12453_row(F, 0.2, 0.0, 40.0) for F in F_peaks])
    assert cells[5] == "3"
    assert cells[8] == f"{np.mean(F_peaks):.0f} ({max(F_peaks):.0f})"
    assert cells[-2:] == [verdict, worst]


@pytest.mark.parametrize("x_obstacle, zone, limit", [(2.499, "impact zone", "1400"),
                                                      (2.5, "crush zone", "400"),
                                                      (2.951, "closing edge", "400")])
def test_en12453_limit_follows_the_gap_at_contact(x_obstacle, zone, limit):
    """Just outside 500 mm before closed the impact zone's 1400 N applies, at 500 mm the crush
    zone's 400 N, and within 50 mm the stricter 400 N: 755 N is a fail at 500 mm and at 49 mm."""
    cells = en12453_cells([en12453_row(755.0, 0.2, 0.0, 40.0, x_obstacle)], x_obstacle)
    assert cells[3] == f"{zone}: {limit} N"
    assert cells[-2] == ("passes" if zone == "impact zone" else f"FAILS: F_d 755 > {limit} N")
