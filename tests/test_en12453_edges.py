"""EN 12453's verdicts at their edges (system/en12453.py): the cases that mutation testing found
untested (docs/testing.md): the zones' boundaries at the gap tolerance, the release and end-force
samples taken exactly, the messages a report prints, and the worst run's end force."""
from __future__ import annotations

import math

import numpy as np
import pytest

from system import en12453
from system.en12453 import (CLOSING_EDGE, CRUSH_ZONE, IMPACT_ZONE, _GAP_TOLERANCE, assess_point,
                            force_figures, judge, limits_markdown, point_label, zone)


def test_the_zone_boundaries_hold_at_the_gap_tolerance_exactly():
    assert zone(0.5 + _GAP_TOLERANCE) is CRUSH_ZONE
    assert zone(math.nextafter(0.5 + _GAP_TOLERANCE, 1.0)) is IMPACT_ZONE
    assert zone(0.05 - _GAP_TOLERANCE) is CRUSH_ZONE
    assert zone(math.nextafter(0.05 - _GAP_TOLERANCE, 0.0)) is CLOSING_EDGE


def _record(F, dt=1e-3):
    F = np.asarray(F, float)
    return np.arange(len(F)) * dt, F


def test_release_is_the_first_sample_strictly_below_150_N_after_the_peak():
    # contact at 0; peak 900 N at 2 ms; exactly 150 N at 4 ms (not released), 149 N at 5 ms
    t, F = _record([10, 500, 900, 400, 150, 149, 100, 0, 0])
    figures = force_figures(t, F, 0.0)
    assert figures["t_release"] == pytest.approx(0.005, abs=1e-12)
    assert figures["F_peak"] == 900.0


def test_the_end_force_is_the_sample_at_5_s_exactly_and_not_the_last():
    dt = 0.01
    n = int(round(6.0 / dt)) + 1  # a record a second longer than T_END
    F = np.linspace(400.0, 0.0, n)
    F[500] = 42.0  # the sample at exactly 5 s after the contact at 0
    F[501] = 17.0
    t = np.arange(n) * dt
    t[500] = 5.0  # exactly contact + T_END
    assert force_figures(t, F, 0.0)["F_end"] == 42.0


def test_a_record_shorter_than_5_s_ends_on_its_last_sample():
    t, F = _record([10, 500, 300, 100, 60, 30])
    assert force_figures(t, F, 0.0)["F_end"] == 30.0


@pytest.mark.parametrize("F_d, t_d, F_e, text", [
    (300.0, 0.3, 3.0, "passes"),
    (300.0, math.nan, 3.0, "FAILS: never below 150 N"),
    (300.0, 1.0, 3.0, "FAILS: t_d 1.00 > 0.75 s"),
    (500.0, 0.3, 30.0, "FAILS: F_d 500 > 400 N, F_e 30 > 25 N"),
])
def test_a_verdict_says_what_fails_in_the_words_of_a_report(F_d, t_d, F_e, text):
    verdict = judge(0.3, F_d, t_d, F_e)
    assert str(verdict) == text
    assert verdict.failures() == ([] if text == "passes" else text[len("FAILS: "):].split(", "))


def test_the_worst_run_of_a_passing_point_is_judged_on_its_own_end_force():
    contacts = [{"F_peak": 300.0, "t_release": 0.3, "F_end": F_e} for F_e in (3.0, 5.0, 30.0)]
    result = assess_point(0.3, contacts)
    assert result.worst.F_e == 30.0 and not result.worst.passes
    assert result.mean.F_e == pytest.approx(38.0 / 3) and result.mean.passes
    assert result.n == 3


def test_a_point_without_contacts_is_refused_in_one_sentence():
    with pytest.raises(ValueError, match=r"^a measuring point needs at least one contact$"):
        assess_point(0.3, [])


@pytest.mark.parametrize("gap, label", [
    (math.inf, "mid-travel"), (1.5, "mid-travel"), (0.5, "EN 12445 500 mm"),
    (0.3, "EN 12445 300 mm"), (0.05, "EN 12445 50 mm"), (0.3 + 5e-7, "EN 12445 300 mm"),
    (0.02, "extra 20 mm"), (0.005, "extra 5 mm"), (0.4, "extra 400 mm"),
    (0.4201, "extra 420 mm"),  # millimetres: 420.1 rounds down, a scale off by 0.1 % rounds up
])
def test_a_point_is_labelled_as_a_reader_says_it(gap, label):
    assert point_label(gap) == label


def test_the_limits_paragraph_of_a_report():
    """The report's paragraph, written out: a change of a limit or of its wording is a change of
    what every report says, made here on purpose."""
    assert limits_markdown() == (
        "Limits (trade bodies' summaries of EN 12453, not the standard's text; a model, not a "
        "certification): peak dynamic force by the gap at contact: impact zone (gap > 500 mm) "
        "F_d <= 1400 N; crush zone (gap 50-500 mm) F_d <= 400 N; closing edge (gap < 50 mm, the "
        "stricter limit) F_d <= 400 N; below 150 N within 0.75 s of contact (t_d); end force "
        "F_e <= 25 N 5 s after contact. Each point is measured 3 times on independent seeds and, "
        "as in EN 12445, the mean of the three is judged; the worst of the three is shown beside "
        "it.")
    assert en12453.ZONES == (IMPACT_ZONE, CRUSH_ZONE, CLOSING_EDGE)
