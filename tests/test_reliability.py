"""The scale campaign's machinery: its plan, its statistics and one short installation."""

import math
from pathlib import Path

import pytest

from system.reliability import ReliabilityConfig, chain_plan, run_reliability, upper_bound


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


def test_a_short_installation_learns_updates_and_detects(plant_fmu, detector_fmu, tmp_path):
    config = ReliabilityConfig(chains=1, free=2, stiff=1, soft=1, workers=1)
    report = run_reliability(config, tmp_path, plant_fmu, detector_fmu, progress=False)
    assert "False alarms on 2 impact-free closings" in report
    rows = (tmp_path / "runs.csv").read_text().splitlines()
    assert len(rows) == 1 + 15 + 2 + 1 + 1
    header = rows[0].split(",")
    impacts = [dict(zip(header, r.split(","))) for r in rows[-2:]]
    for row in impacts:
        if float(row["v_contact"]) >= 0.05:
            assert math.isfinite(float(row["activation_ms_feekf"]))
    assert Path(tmp_path / "summary.md").read_text() == report
