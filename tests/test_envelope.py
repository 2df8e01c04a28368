"""The EN 12453 envelope (system/envelope.py): the search, the runs through the real FMUs, and the
suggested closing profile checked by the campaign."""
from __future__ import annotations

import math
import tomllib

import pytest

from system.en12453 import F_DYNAMIC_IMPACT
from system.campaign import CampaignConfig
from system.envelope import (CREEP_MARGIN, CRUISE, EnvelopeConfig, bracket, check_profile_geometry,
                             plan_profiles, profile_toml, run_envelope, suggested_profile,
                             worst_over_seeds)
from system.plant import equivalent_mass, DEFAULTS


# ------------------------------------------------------------------------------- the search

@pytest.mark.parametrize("crossing", [0.021, 0.0738, 0.14])
def test_bracket_encloses_a_known_crossing_within_the_refined_step(crossing):
    speeds = (0.01, 0.02, 0.04, 0.08, 0.16, 0.32)
    tried = []

    def compliant(v):
        tried.append(v)
        return v <= crossing

    lo, hi = bracket(compliant, speeds, refine=4)
    assert lo <= crossing < hi
    assert hi / lo == pytest.approx(2 ** (1 / 16), rel=1e-9)  # grid ratio 2, halved 4 times
    assert len(tried) == len(speeds) + 4


def test_bracket_finds_the_top_of_a_window_of_compliant_speeds():
    """Too slow is masked (nothing detected), too fast is too hard: compliant only in between."""
    lo, hi = bracket(lambda v: 0.05 <= v <= 0.07, (0.02, 0.04, 0.06, 0.08, 0.1), refine=3)
    assert lo <= 0.07 < hi and hi / lo < (0.08 / 0.06) ** (1 / 4) + 1e-9


def test_bracket_reports_no_compliant_speed_and_an_unbounded_one():
    assert all(math.isnan(v) for v in bracket(lambda v: False, (0.1, 0.2), refine=3))
    lo, hi = bracket(lambda v: True, (0.1, 0.2), refine=3)
    assert lo == 0.2 and math.isnan(hi)


def test_config_rejects_bad_settings_naming_them():
    with pytest.raises(ValueError, match="stops"):
        EnvelopeConfig(stops=("feekff",))
    with pytest.raises(ValueError, match="speeds"):
        EnvelopeConfig(speeds=(0.2, 0.1))
    with pytest.raises(Exception, match="m_leaff"):
        EnvelopeConfig(plant={"m_leaff": 600.0})


# --------------------------------------------------------------------- through the real FMUs

def test_ideal_stop_on_a_stiff_body_crosses_1400_N_where_the_kinetic_energy_says(plant_fmu, native_fmu,
                                                                                  tmp_path):
    """Stopped at the first sample of contact, the peak is still about v*sqrt(k*m): the impact-zone
    limit is crossed near 1400 N / sqrt(k*m) = 0.074 m/s."""
    config = EnvelopeConfig(stops=("contact",), obstacles=("stiff",), points=(CRUISE,),
                            speeds=(0.04, 0.16), refine=4, seeds=1, workers=1, verify=False)
    run_envelope(config, tmp_path, plant_fmu, native_fmu, progress=False)
    import csv

    rows = list(csv.DictReader(open(tmp_path / "envelope.csv")))
    assert len(rows) == 2 + 4
    ok = [r for r in rows if r["compliant"] == "True"]
    bad = [r for r in rows if r["compliant"] == "False"]
    lo, hi = max(float(r["speed"]) for r in ok), min(float(r["speed"]) for r in bad)
    assert all(float(r["F_peak"]) <= F_DYNAMIC_IMPACT for r in ok)
    assert all(float(r["F_peak"]) > F_DYNAMIC_IMPACT for r in bad)
    expected = F_DYNAMIC_IMPACT / math.sqrt(DEFAULTS["k_stiff"] * equivalent_mass())
    assert lo < hi and lo == pytest.approx(expected, rel=0.25) and hi / lo < 1.1
    assert (tmp_path / "peak_force.png").stat().st_size > 0
    assert "0.0" in (tmp_path / "envelope.md").read_text()


def test_a_written_profile_passes_feekf_campaign_at_every_point_it_claims(plant_fmu, native_fmu,
                                                                         engine_library, tmp_path):
    """The envelope plans a profile on three of its points, checks it on the campaign's whole
    closed-loop set and writes it; `feekf campaign --plant` then gives "passes" at every point,
    the 20 and 5 mm ones included, for the obstacle the file claims."""
    import csv
    import subprocess
    import sys

    from system import en12453

    # a stiff body: the profile creeps at about 0.02 m/s, slow enough for the leaf to land on its
    # end stop unflagged (a soft body's fastest compliant creep, 0.2 m/s, meets the end stop so
    # hard that every learning closing is flagged, and no profile is written)
    config = EnvelopeConfig(stops=("force",), obstacles=("stiff",), points=(CRUISE, 0.5, 0.02),
                            speeds=(0.02, 0.03, 0.065), refine=0, seeds=1, workers=1)
    run_envelope(config, tmp_path / "envelope", plant_fmu, native_fmu, progress=False)
    profile = tmp_path / "envelope" / "profile_force.toml"
    text = profile.read_text()
    assert "within the limits for stiff obstacles" in text and "Checked before it was written" in text
    plant = tomllib.loads(text)["plant"]
    assert check_profile_geometry(plant) == []
    out = tmp_path / "campaign"
    result = subprocess.run([sys.executable, "-m", "system.cli", "campaign", "--plant", str(profile),
                             "--engine", "native", "--learn", "15", "--validate", "1", "--impacts", "1",
                             "--zone-impacts", "0", "--no-figures", "--workers", "1",
                             "--output", str(out)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = [r for r in csv.DictReader(open(out / "runs.csv"))
            if r["phase"] == "en12453" and r["impact"] == "stiff" and r["stop_on"] == "force"]
    points = {}
    for r in rows:
        points.setdefault(float(r["x_obstacle"]), []).append(
            {k: float(r[k]) for k in ("F_peak", "t_release", "F_end")})
    stroke = 3.0
    assert sorted(round(stroke - x, 4) for x in points) == [0.005, 0.02, 0.05, 0.3, 0.5, 1.5]
    for x, contacts in points.items():
        point = en12453.assess_point(stroke - x, contacts)
        assert len(contacts) == 3 and point.mean.passes and point.worst.passes, (x, point)
    report = (out / "summary.md").read_text()
    verdicts = [line.split("|")[-3].strip() for line in report.splitlines()
                if line.startswith("| stiff |") and "| Force |" in line and "00 N |" in line]
    assert verdicts == ["passes"] * 6


def test_the_old_force_profile_is_refused_for_a_ramp_longer_than_the_gate():
    """The profile the envelope wrote before the plant had creep_distance: slow in the whole crush
    zone only through a tiny a_decel, so its ramp-down was 5.35 m long on a 3 m gate."""
    old = {"v_max": 0.07239107359608682, "a_decel": 0.0004898979485566357,
           "v_creep": 0.022133638394006432}
    problems = check_profile_geometry(old)
    assert len(problems) == 1 and "not the 0.072 m/s it states" in problems[0], problems
    assert check_profile_geometry({**old, "a_decel": 0.05, "creep_distance": 0.52}) == []


def _rows(speeds: dict) -> list[dict]:
    """Envelope rows where each (point, obstacle) complies up to the speed given."""
    return [{"point": p, "obstacle": o, "stop": "force", "speed": v, "compliant": True}
            for (p, o), v in speeds.items()] + \
           [{"point": p, "obstacle": o, "stop": "force", "speed": 2 * v, "compliant": False}
            for (p, o), v in speeds.items()]


def test_an_obstacle_that_fails_the_closed_loop_check_is_dropped_and_the_rest_replanned():
    config = EnvelopeConfig(stops=("force",), points=(CRUISE, 0.5, 0.02))
    rows = _rows({(CRUISE, "stiff"): 0.07, (0.5, "stiff"): 0.02, (0.02, "stiff"): 0.02,
                  (CRUISE, "soft"): 0.2, (0.5, "soft"): 0.15, (0.02, "soft"): 0.1})
    calls = []

    def verify(profiles):
        calls.append(profiles)
        return [{o: [("extra 5 mm", "F_d 450 > 400 N")] if o == "stiff" else [] for o in obstacles}
                for _, _, obstacles in profiles]

    (profile,) = plan_profiles(config, rows, verify)
    assert [c[0][2] for c in calls] == [["stiff", "soft"], ["soft"]]
    assert profile.covered == ["soft"] and profile.verified
    assert profile.plant["v_max"] == 0.2 and profile.plant["v_creep"] == 0.1
    assert profile.plant["creep_distance"] == pytest.approx(0.5 + CREEP_MARGIN)
    assert "extra 5 mm: F_d 450 > 400 N" in profile.rejected["stiff"]
    text = profile_toml(profile, config)
    assert "NOT for the others" in text and "stiff: fails at extra 5 mm" in text


def test_no_profile_is_written_when_every_obstacle_fails_the_check():
    config = EnvelopeConfig(stops=("force",), obstacles=("soft",), points=(CRUISE, 0.5))
    rows = _rows({(CRUISE, "soft"): 0.2, (0.5, "soft"): 0.15})
    (profile,) = plan_profiles(config, rows, lambda ps: [{"soft": [("extra 5 mm", "t_d 1.13 > 0.75 s")]}])
    assert profile.plant is None and profile.covered == []
    assert tomllib.loads(profile_toml(profile, config))["plant"] == {}


@pytest.mark.parametrize("point, F_peaks, releases, compliant", [
    (CRUISE, (1300.0, 1390.0), (0.3, 0.4), True),
    (0.5, (1300.0, 1390.0), (0.3, 0.4), False),          # the crush zone's 400 N
    (0.3, (300.0, 390.0), (0.3, math.nan), False),       # one seed never released
    (0.3, (300.0, 390.0), (math.nan, 0.3), False),       # whichever seed it is
    (0.02, (300.0, 399.0), (0.3, 0.75), True),
])
def test_a_speed_complies_only_if_every_seed_does(point, F_peaks, releases, compliant):
    rows = [{"v_contact": 0.1, "F_peak": F, "t_release": t, "F_end": 0.0}
            for F, t in zip(F_peaks, releases)]
    worst = worst_over_seeds(point, rows)
    assert worst["compliant"] is compliant
    assert worst["F_peak"] == max(F_peaks)
    assert (worst["t_release"] != worst["t_release"]) == any(t != t for t in releases)


def test_no_profile_is_suggested_where_no_speed_complies():
    rows = [{"point": CRUISE, "obstacle": "stiff", "stop": "feekf", "speed": 0.1, "compliant": False}]
    config = EnvelopeConfig(stops=("feekf",), obstacles=("stiff",), points=(CRUISE,))
    assert suggested_profile(config, rows, "feekf") == (None, [])


@pytest.mark.parametrize("verb", ["campaign", "envelope"])
def test_a_bad_plant_file_gives_one_line_naming_the_key(tmp_path, verb):
    import subprocess
    import sys

    bad = tmp_path / "gate.toml"
    bad.write_text("[plant]\nv_maxx = 0.1\n")
    result = subprocess.run([sys.executable, "-m", "system.cli", verb, "--plant", str(bad),
                             "--output", str(tmp_path / "out")], capture_output=True, text=True)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "v_maxx" in lines[0], result.stderr
    assert not (tmp_path / "out").exists()


def test_a_profiles_check_runs_the_very_closed_loop_runs_of_feekf_campaign_plant(tmp_path):
    """The check of a profile runs, for its stop method and obstacles, the same scenarios (seed
    included) that `feekf campaign --plant PROFILE` runs, after the same learning closings: what
    the file claims is what the user's campaign shows."""
    from system.campaign import plan
    from system.envelope import verification_config

    plant = {"v_max": 0.065, "v_creep": 0.02, "creep_distance": 0.52}
    check = verification_config(EnvelopeConfig(), plant, "force", ["soft"])
    campaign = CampaignConfig(plant=plant)
    ours, theirs = plan(check, tmp_path / "s.json"), plan(campaign, tmp_path / "s.json")
    assert [s for s, _ in ours["learn"]] == [s for s, _ in theirs["learn"]]
    user = [s for s, _ in theirs["en12453"] if s.stop_on == "force" and s.impact == "soft"]
    assert [s for s, _ in ours["en12453"]] == user and len(user) == 6 * 3
