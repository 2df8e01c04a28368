"""The EN 12453 envelope (system/envelope.py): the search, the runs through the real FMUs, and the
suggested closing profile checked by the campaign."""
from __future__ import annotations

import math
import tomllib

import pytest

from system.en12453 import F_DYNAMIC_CRUSH, F_DYNAMIC_IMPACT, F_END, T_RELEASE
from system.campaign import (CampaignConfig,
                             run_in_process)
from system.envelope import CRUISE, EnvelopeConfig, bracket, run_envelope, suggested_profile
from system.plant import equivalent_mass, DEFAULTS
from system.simulation import GateSystem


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
                            speeds=(0.04, 0.16), refine=4, seeds=1, workers=1)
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


def test_suggested_profile_run_by_the_campaign_meets_the_limits_it_claims(plant_fmu, native_fmu,
                                                                          engine_library, tmp_path):
    config = EnvelopeConfig(stops=("feekf",), obstacles=("soft",), points=(CRUISE, 0.3),
                            speeds=(0.1, 0.2), refine=0, seeds=1, workers=1)
    run_envelope(config, tmp_path / "envelope", plant_fmu, native_fmu, progress=False)
    text = (tmp_path / "envelope" / "profile_feekf.toml").read_text()
    plant = tomllib.loads(text)["plant"]
    assert plant["v_max"] > 0 and "within the limits for soft obstacles" in text
    campaign = CampaignConfig(learn=15, validate=1, impacts=1, plant=plant,
                              en12453_mid_travel=(1.5,), en12453_before_closed=(0.3,), zones=False)
    # the native build (equal to the pythonfmu one sample for sample, tests/test_native_detector.py)
    # on the native engine (the fmpy engine's rows bit for bit, tests/test_engine.py) keeps the
    # slow profile's learning closings cheap
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        rows = run_in_process(campaign, system, tmp_path)
    checked = [r for r in rows if r["phase"] == "en12453" and r["impact"] == "soft" and r["stop_on"] == "feekf"]
    assert len(checked) == 2 * 3  # two points, each measured three times
    for r in checked:
        mid = r["x_obstacle"] == 1.5
        assert r["F_peak"] <= (F_DYNAMIC_IMPACT if mid else F_DYNAMIC_CRUSH), r
        assert r["t_release"] <= T_RELEASE and r["F_end"] <= F_END, r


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
