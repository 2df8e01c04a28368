"""`feekf campaign` runs the native engine by default, and `--engine fmpy` stays its reference:
a short campaign through every phase and zone gives the same runs.csv byte for byte on both.

tests/test_engine.py compares a short campaign of the same kind with the figures (one EN 12453
point); this one runs every EN 12453 kind of point (mid-travel and the closing edge, each
obstacle, each method wired to the stop) and checks that every phase is in the file it compares.
The fmpy engine steps the native detector here: the pythonfmu build is tested equal to it sample
for sample (tests/test_native_detector.py) and would make the campaign ten times slower.
"""

import csv

from system import cli
from system.campaign import ZONES, CampaignConfig, run_campaign
from system.scenario import IMPACTS

#: Every phase of a campaign's runs.csv: learning, validation, the cruise's impacts, the zones'
#: and the EN 12453 closed-loop runs.
PHASES = {"learn", "validate", "stiff", "soft", "en12453",
          *(f"{zone}_{kind}" for zone in ZONES for kind in IMPACTS if kind != "none")}


def short(engine: str) -> CampaignConfig:
    """One closing of each kind, two learning closings (n_min = 2 arms the detector on them),
    EN 12453 at mid-travel and 5 mm before closed."""
    return CampaignConfig(learn=2, validate=1, impacts=1, zone_impacts=1, workers=2,
                          engine=engine, figures=False, detector={"n_min": 2},
                          en12453_mid_travel=(1.5,), en12453_before_closed=(0.005,))


def test_the_cli_campaign_defaults_to_the_native_engine_and_detector(tmp_path):
    args = cli.parser().parse_args(["campaign"])
    assert args.engine == "native" and args.detector is None
    fmus = {"detector": tmp_path / "python.fmu", "detector-native": tmp_path / "native.fmu"}
    assert cli._detector(args, fmus) == fmus["detector-native"]
    reference = cli.parser().parse_args(["campaign", "--engine", "fmpy"])
    assert cli._detector(reference, fmus) == fmus["detector"]
    for verb in ("sweep", "reliability"):  # as the other verbs of the executor
        assert cli.parser().parse_args([verb]).engine == "native"


def test_short_campaign_through_every_phase_gives_the_same_runs_csv_on_both_engines(
        plant_fmu, native_fmu, engine_library, tmp_path):
    for engine in ("fmpy", "native"):
        run_campaign(short(engine), tmp_path / engine, plant_fmu, native_fmu, progress=False)
    runs = {engine: (tmp_path / engine / "runs.csv").read_bytes() for engine in ("fmpy", "native")}
    assert runs["fmpy"] == runs["native"]
    with open(tmp_path / "native" / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {row["phase"] for row in rows} == PHASES
    en = [row for row in rows if row["phase"] == "en12453"]
    assert {row["impact"] for row in en} == {"stiff", "soft"}
    assert len({row["x_obstacle"] for row in en}) == 2
    assert {row["stop_on"] for row in en} >= {"feekf", "force"}
    assert (tmp_path / "native" / "signature.json").read_bytes() == \
        (tmp_path / "fmpy" / "signature.json").read_bytes()


def test_without_zones_the_campaign_runs_the_papers_phases_only(plant_fmu, native_fmu,
                                                                engine_library, tmp_path):
    config = CampaignConfig(learn=2, validate=1, impacts=1, zone_impacts=1, workers=2,
                            engine="native", figures=False, detector={"n_min": 2}, zones=False,
                            en12453_mid_travel=(1.5,), en12453_before_closed=())
    run_campaign(config, tmp_path, plant_fmu, native_fmu, progress=False)
    with open(tmp_path / "runs.csv", newline="") as f:
        phases = {row["phase"] for row in csv.DictReader(f)}
    assert phases == {"learn", "validate", "stiff", "soft", "en12453"}
