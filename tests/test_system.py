"""Plant and detector co-simulated by fmpy: the campaign, scenarios, the stop reaction, the CLI."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from system.campaign import IMPACT_PHASES, CampaignConfig, run_campaign
from feekf_fmu.methods import METHODS
from system.scenario import Scenario, ScenarioError, load_scenario
from system.simulation import GateSystem, first_contact_time, first_detection_time


@pytest.fixture(scope="module")
def campaign(plant_fmu, detector_fmu, tmp_path_factory):
    """A short campaign: 15 learning closings, a few validation closings and impacts (4 + 4 in the
    cruise and in the crush zone, 1 + 1 in the ramp and start zones)."""
    out = tmp_path_factory.mktemp("campaign")
    config = CampaignConfig(learn=15, validate=4, impacts=4, zone_impacts=1, workers=2,
                            en12453_before_closed=(), engine="fmpy")  # the pythonfmu detector
    report = run_campaign(config, out, plant_fmu, detector_fmu, progress=False)
    with open(out / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    return out, report, rows


def impacts(rows, kind):
    return [r for r in rows if r["phase"] == kind]


def test_campaign_detects_every_cruise_impact_with_every_method(campaign):
    _, _, rows = campaign
    for kind in ("stiff", "soft"):
        for r in impacts(rows, kind):
            for method in (m.name for m in METHODS):
                assert float(r[f"activation_ms_{method}"]) >= 0, (kind, method, r)


def test_the_force_method_detects_every_contact_of_every_zone_of_the_travel(campaign):
    _, report, rows = campaign
    zone_rows = [r for phase in IMPACT_PHASES for r in impacts(rows, phase)]
    assert {r["phase"] for r in zone_rows} == set(IMPACT_PHASES)
    for r in zone_rows:
        assert float(r["activation_ms_force"]) >= 0, r
    # the crush zone is where the speed mask blinds the others: the table says so
    crush = impacts(rows, "crush_stiff") + impacts(rows, "crush_soft")
    assert any(r["activation_ms_feekf"] == "nan" for r in crush)
    assert "| crush | stiff | Force |" in report


def test_no_alarm_before_contact(campaign):
    _, _, rows = campaign
    for r in impacts(rows, "stiff") + impacts(rows, "soft"):
        for method in (m.name for m in METHODS):
            assert r[f"alarm_before_contact_{method}"] == "False"


def test_soft_impact_detected_by_feekf_before_motor_side_before_inertial(campaign):
    _, _, rows = campaign
    for r in impacts(rows, "soft"):
        feekf, motor, inertial = (float(r[f"activation_ms_{m}"]) for m in ("feekf", "motor", "inertial"))
        assert feekf < motor < inertial, r


def test_stiff_impact_detected_by_feekf_and_inertial_before_motor_side(campaign):
    _, _, rows = campaign
    for r in impacts(rows, "stiff"):
        feekf, motor, inertial = (float(r[f"activation_ms_{m}"]) for m in ("feekf", "motor", "inertial"))
        assert max(feekf, inertial) < motor, r


def test_no_false_alarm_of_feekf_on_validation_closings(campaign):
    _, _, rows = campaign
    validation = [r for r in rows if r["phase"] == "validate"]
    assert len(validation) == 4
    assert all(r["t_detect_feekf"] == "nan" for r in validation)


def test_campaign_writes_report_and_figures(campaign):
    out, report, _ = campaign
    assert "| soft | FEEKF |" in report and "66 ± 15" in report  # side by side with the paper
    for name in ("summary.md", "runs.csv", "signature.json", "fig7_signature.png", "fig8_stiff.png",
                 "fig9_soft.png"):
        assert (out / name).stat().st_size > 0, name


def test_campaign_is_reproducible_from_its_seed(plant_fmu, detector_fmu, campaign, tmp_path):
    out, _, rows = campaign
    signature = out / "signature.json"
    scenario = Scenario(impact="soft", x_obstacle=1.2, seed=5, after_contact=0.5)
    values = {"mode": 1, "signature_file": str(signature)}
    with GateSystem(plant_fmu, detector_fmu) as system:
        first = system.run(scenario, values)
        second = system.run(scenario, values)
    assert np.array_equal(first, second)


def test_stop_reaction_lowers_the_peak_force(plant_fmu, detector_fmu, campaign):
    out, _, _ = campaign
    values = {"mode": 1, "signature_file": str(out / "signature.json")}
    open_loop = Scenario(impact="soft", x_obstacle=1.5, seed=3, after_contact=1.0)
    with GateSystem(plant_fmu, detector_fmu) as system:
        free = system.run(open_loop, values)
        stopped = system.run(open_loop.replace(stop_on="feekf"), values)
    assert first_detection_time(stopped, "feekf") > first_contact_time(stopped)
    assert stopped["F_contact"].max() < 0.5 * free["F_contact"].max()


# ------------------------------------------------------------------------------ scenarios

def test_scenario_defaults_mirror_the_paper_benchmark():
    s = Scenario()
    assert s.impact == "stiff" and s.stop_on == "none"
    assert s.plant_start_values()["obstacle"] == 1


@pytest.mark.parametrize("text, message", [
    ("[scenario]\nimpact = 'hard'\n", "impact must be one of none, stiff, soft, got 'hard'"),
    ("[scenario]\nx_obstacle = 7.0\n", "x_obstacle must lie within the stroke"),
    ("[scenario]\nspeed = 1\n", "[scenario] speed is not a scenario key"),
    ("[scenario]\nseed = -3\n", "seed must be an integer"),
    ("[plant]\nm_lef = 600\n", "[plant] m_lef is not a GatePlant parameter"),
    ("[plant]\nm_leaf = 'heavy'\n", "[plant] m_leaf must be a number"),
    ("[plant]\nseed = 4\n", "[plant] seed is set by the [scenario] table"),
    ("[gate]\nm = 1\n", "unknown table [gate]"),
    ("[scenario\n", "not valid TOML"),
])
def test_bad_scenario_file_fails_with_one_line_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as error:
        load_scenario(path)
    assert message in str(error.value)
    assert str(path) in str(error.value)
    assert "\n" not in str(error.value)


def test_scenario_file_is_read(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[scenario]\nimpact = 'soft'\nx_obstacle = 0.9\nseed = 12\n[plant]\nm_leaf = 700.0\n")
    s = load_scenario(path)
    assert (s.impact, s.x_obstacle, s.seed, s.plant) == ("soft", 0.9, 12, {"m_leaf": 700.0})


# ------------------------------------------------------------------------------------ CLI

def feekf(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "system.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_cli_every_verb_has_help():
    for verb in ("build", "simulate", "campaign", "sweep", "envelope", "calibrate", "reliability"):
        result = feekf(verb, "--help")
        assert result.returncode == 0 and "usage: feekf" in result.stdout


def test_cli_build_and_simulate_write_fmus_csv_and_png(tmp_path):
    dist = tmp_path / "dist"
    assert feekf("--dist", str(dist), "build").returncode == 0
    assert {p.name for p in dist.iterdir()} == {"GatePlant.fmu", "FeekfDetector.fmu",
                                               "FeekfDetectorNative.fmu", "GateSystem.ssp",
                                               "fmi3", "libfmi_batch.so"}
    assert {p.name for p in (dist / "fmi3").iterdir()} == {"GatePlant.fmu",
                                                          "FeekfDetectorNative.fmu"}
    out = tmp_path / "sim"
    result = feekf("--dist", str(dist), "simulate", "--impact", "soft", "--duration", "3",
                   "--x-obstacle", "0.3", "--output", str(out))
    assert result.returncode == 0, result.stderr
    header = (out / "closing.csv").read_text().splitlines()[0]
    assert header.startswith('"time","i_meas"') or header.startswith("time,i_meas")
    assert (out / "closing.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_bad_input_gives_one_line_and_nonzero_exit(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nimpact = 'hard'\n")
    result = feekf("simulate", str(bad))
    assert result.returncode == 1
    assert result.stderr.strip().count("\n") == 0 and "impact must be one of" in result.stderr
    result = feekf("campaign", "--learn", "0")
    assert result.returncode == 2 and "must be >= 1" in result.stderr
    result = feekf("build", "nonsense")
    assert result.returncode == 1 and "unknown FMU 'nonsense'" in result.stderr


def test_master_loop_equals_the_same_run_through_fmpy_api(plant_fmu, detector_fmu, campaign):
    """GateSystem's fast FMI accessors give exactly what fmpy's getReal/setReal/doStep give."""
    from system.fmu_host import FmuHost
    from system.simulation import (ARMED, DETECTOR_RECORDED, FLAGS, PLANT_RECORDED,
                                   PLANT_TO_DETECTOR)

    out, _, _ = campaign
    scenario = Scenario(impact="stiff", x_obstacle=0.4, seed=11, duration=3.0, stop_on="feekf")
    values = {"mode": 1, "signature_file": str(out / "signature.json")}
    with GateSystem(plant_fmu, detector_fmu) as system:
        fast = system.run(scenario, values)
    reference = []
    with FmuHost(plant_fmu) as plant, FmuHost(detector_fmu) as det:
        plant.start(scenario.plant_start_values())
        det.start(values)
        stopped = False
        for k in range(len(fast)):
            t = k * 1e-3
            y = [plant.get(n) for n in PLANT_RECORDED]
            for p_name, d_name in PLANT_TO_DETECTOR.items():
                det.set(**{d_name: plant.get(p_name)})
            det.slave.doStep(t, 1e-3)
            flags = [float(det.get(f)) for f in FLAGS.values()]
            armed = [float(det.get(a)) for a in ARMED.values()]
            reference.append([t, *y, *(det.get(n) for n in DETECTOR_RECORDED), *flags, *armed])
            if flags[0] and not stopped:
                plant.set(stop=True)
                stopped = True
            plant.slave.doStep(t, 1e-3)
    reference = np.array(reference)
    assert first_detection_time(fast, "feekf") > first_contact_time(fast)  # the stop was wired
    for j, name in enumerate(fast.dtype.names):
        np.testing.assert_array_equal(fast[name], reference[:, j], err_msg=name)


def test_write_csv_writes_fmpy_s_bytes(plant_fmu, tmp_path):
    """system.simulation.write_csv writes float64 results itself: the bytes of fmpy's
    write_csv on a real closing and on the values whose text differs most between formatters."""
    from fmpy.util import write_csv as fmpy_write_csv

    from system.simulation import write_csv

    with GateSystem(plant_fmu) as system:
        result = system.run(Scenario(impact="soft", x_obstacle=0.05, seed=3, duration=0.5))
    odd = result[:12].copy()
    odd["F_contact"][:12] = [np.nan, np.inf, -np.inf, -0.0, 1e16, 1e-5, 1.234e-4, 5e-324,
                             123456789012345680.0, 0.1 + 0.2, 1e22, 9999999999999998.0]
    for name, rows in (("closing", result), ("odd", odd), ("empty", result[:0])):
        fmpy_write_csv(str(tmp_path / f"{name}_fmpy.csv"), rows)
        write_csv(tmp_path / f"{name}.csv", rows)
        assert (tmp_path / f"{name}.csv").read_bytes() == \
            (tmp_path / f"{name}_fmpy.csv").read_bytes(), name
