"""feekf calibrate through the real plant FMU: a round trip, bad recordings, the paper-rig preset."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from system.calibrate import (HIDDEN, KNOWN, CalibrationError, calibrate, read_recording,
                              record_closings, write_outputs)
from system.scenario import load_scenario
from system.simulation import GateSystem

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def recordings(plant_fmu, tmp_path_factory):
    """Two 2.5 s recordings (ramp-up and cruise) of the hidden gate, with its default noise."""
    return record_closings(plant_fmu, tmp_path_factory.mktemp("recordings"), {**KNOWN, **HIDDEN})


@pytest.fixture(scope="module")
def fit(recordings, plant_fmu):
    return calibrate(recordings, list(HIDDEN), base=KNOWN, plant_fmu=plant_fmu)


def test_round_trip_recovers_every_hidden_parameter_within_5_percent(fit):
    for name, value in HIDDEN.items():
        assert fit.values[name] == pytest.approx(value, rel=0.05), name
        assert 0 < fit.sigma[name] < 0.05 * value, name


def test_fit_starts_away_from_the_hidden_values(fit):
    """The fit moved: the defaults it starts from are more than 5 % off every hidden value."""
    from system.build.models import gate_plant_model
    from system.plant import DEFAULTS

    start = {**DEFAULTS, **gate_plant_model().start_overrides}
    for name, value in HIDDEN.items():
        assert abs(start[name] / value - 1) > 0.05, name


def test_fitted_table_runs_unchanged_as_a_scenario(fit, plant_fmu, tmp_path):
    paths = write_outputs(fit, tmp_path)
    scenario = load_scenario(paths["toml"])
    assert scenario.plant == pytest.approx({**KNOWN, **fit.values})
    assert "+- " in paths["toml"].read_text()
    assert paths["plot"].read_bytes()[:4] == b"\x89PNG"
    report = paths["report"].read_text()
    for name in ("m_leaf", "mu_roll", "Kp", "sigma_current", "i_m", "omega_m", "a_l"):
        assert f"`{name}`" in report
    with GateSystem(plant_fmu) as system:
        result = system.run(scenario.replace(impact="none", duration=1.0))
    assert np.isfinite(result["i_meas"]).all()


def test_noise_free_fit_leaves_no_residual_on_the_position(fit):
    assert fit.residual_rms["x"] < 1e-4  # m: the fitted closing follows the recorded one


def _write(path: Path, header: str, rows: int = 200, time=None) -> Path:
    times = np.arange(rows) * 1e-3 if time is None else time
    lines = [header] + [f"{float(t)!r},1.0,100.0,0.0" for t in times]
    path.write_text("\n".join(lines) + "\n")
    return path


BAD = [
    ("time [s],i_m [A],omega_m [rad/s]", {}, "missing column(s) a_l"),
    ("time [s],i_m [mA],omega_m [rad/s],a_l [m/s2]", {}, "column i_m is in [mA]; it must be in [A]"),
    ("time,i_m,omega_m,a_l [m/s^2]", {}, "column a_l is in [m/s^2]"),
    ("time [ms],i_m,omega_m,a_l", {}, "column time is in [ms]"),
    ("time,i_m,omega_m,a_l", {"rows": 20}, "20 samples; a recording needs at least 100"),
    ("time,i_m,omega_m,a_l", {"time": np.r_[np.arange(100) * 1e-3, 0.05]}, "line 102: time does not increase"),
    ("time,i_m,omega_m,a_l", {"time": 1.7e9 + np.arange(200) * 1e-3}, "time starts at 1700000000.0 s"),
]


@pytest.mark.parametrize("header, options, message", BAD)
def test_bad_recording_is_refused_with_one_line(tmp_path, header, options, message):
    path = _write(tmp_path / "bad.csv", header, **options)
    with pytest.raises(CalibrationError) as error:
        read_recording(path)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_cli_bad_recordings_exit_non_zero_with_one_line(tmp_path):
    def feekf(*args):
        return subprocess.run([sys.executable, "-m", "system.cli", "--dist", str(tmp_path / "dist"),
                               "calibrate", *args], capture_output=True, text=True, cwd=ROOT)

    cases = [(["--fit", "m_leaf", str(tmp_path / "none.csv")], "no such recording")]
    text = tmp_path / "c.csv"
    text.write_text("time,i_m,omega_m,a_l\n" + "0.0,1.0,abc,0.0\n" * 150)
    cases.append((["--fit", "m_leaf", str(text)], "line 2: column omega_m is not a number"))
    for args, message in cases:
        result = feekf(*args)
        assert result.returncode == 1, result.stderr
        assert message in result.stderr and result.stderr.strip().count("\n") == 0, result.stderr
    assert not (tmp_path / "dist").exists()  # refused before any build


def test_unknown_or_unbounded_parameter_is_refused(recordings, plant_fmu):
    with pytest.raises(CalibrationError, match="m_gate is not a GatePlant parameter"):
        calibrate(recordings, ["m_gate"], plant_fmu=plant_fmu)
    with pytest.raises(CalibrationError, match="resolver_bits is not a Real GatePlant parameter"):
        calibrate(recordings, ["resolver_bits"], plant_fmu=plant_fmu)
    with pytest.raises(CalibrationError, match="stroke has no plausible range"):
        calibrate(recordings, ["stroke"], plant_fmu=plant_fmu)


def test_paper_rig_preset_gives_the_papers_orderings(plant_fmu, native_fmu, tmp_path):
    """examples/paper_rig.toml in a short campaign: stiff, inertial before FEEKF before
    motor-side; soft, FEEKF before motor-side before inertial; nothing missed, no false alarm."""
    from system.campaign import CampaignConfig, run_in_process

    preset = load_scenario(ROOT / "examples" / "paper_rig.toml")
    config = CampaignConfig(learn=15, validate=3, impacts=3, en12453_mid_travel=(),
                            en12453_before_closed=(), plant=preset.plant, detector=preset.detector)
    with GateSystem(plant_fmu, native_fmu) as system:  # the C twin: the same flags, faster
        rows = run_in_process(config, system, tmp_path)
    mean = {}
    for kind in ("stiff", "soft"):
        impacts = [r for r in rows if r["phase"] == kind]
        for method in ("feekf", "inertial", "motor"):
            times = [r[f"activation_ms_{method}"] for r in impacts]
            assert all(t == t for t in times), (kind, method, times)  # no miss, no early alarm
            mean[kind, method] = np.mean(times)
    assert mean["stiff", "inertial"] < mean["stiff", "feekf"] < mean["stiff", "motor"]
    assert mean["soft", "feekf"] < mean["soft", "motor"] < mean["soft", "inertial"]
    validation = [r for r in rows if r["phase"] == "validate"]
    assert not any(r[f"t_detect_{m}"] == r[f"t_detect_{m}"] for r in validation
                   for m in ("feekf", "inertial", "motor"))


def test_paper_rig_preset_runs_every_sweep_point():
    """feekf sweep --preset: the preset's tables under every point, its gains unless the sweep
    designs the controller."""
    import dataclasses

    from system.sweep import preset_axes
    from system.sweep import SweepConfig

    preset = load_scenario(ROOT / "examples" / "paper_rig.toml")
    sweep = SweepConfig(detector={"k_feekf": (5.0, 6.0)})
    points = dataclasses.replace(sweep, **preset_axes(sweep, preset))
    for point in points.points():
        config = points.campaign(point)
        assert config.plant_values == preset.plant
        assert config.detector == {**preset.detector, "k_feekf": point["detector.k_feekf"]}
    designed = SweepConfig(crossover=(20.0,))
    point, = dataclasses.replace(designed, **preset_axes(designed, preset)).points()
    config = dataclasses.replace(designed, **preset_axes(designed, preset)).campaign(point)
    assert config.plant_values["Kp"] != preset.plant["Kp"]
    assert {k: v for k, v in config.plant.items()} == {
        k: v for k, v in preset.plant.items() if k not in ("Kp", "Ki")}


def test_cli_campaign_takes_a_scenario_file(tmp_path):
    bad = tmp_path / "rig.toml"
    bad.write_text("[plant]\nsensor_period = 'fast'\n")
    result = subprocess.run([sys.executable, "-m", "system.cli", "campaign", str(bad)],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 1
    assert "[plant] sensor_period must be a number" in result.stderr
    assert result.stderr.strip().count("\n") == 0


# ---------------------------------------------------------------- data the fit cannot trust

def _mistake(recording: Path, folder: Path, name: str, change) -> Path:
    """`recording` (a fixture's closing, SI headers) with `change` applied to its signals, written
    under the same SI headers: a mistake in the data that no header check can see."""
    log = read_recording(recording)
    signals = change({n: s.copy() for n, s in log.signals.items()})
    names = [n for n in ("time", "i_m", "omega_m", "a_l") if n in signals]
    header = ",".join(f"{n} [{unit}]" for n, unit in
                      zip(names, ("s", "A", "rad/s", "m/s2")))
    rows = np.stack([signals[n] for n in names], axis=1).tolist()
    path = folder / f"{name}.csv"
    path.write_text(header + "\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows))
    return path


def _from_rest_cut(s):
    keep = s["time"] >= 1.0
    return {n: (v[keep] - v[keep][0] if n == "time" else v[keep]) for n, v in s.items()}


#: The mistakes of data that fitted without complaint before the checks: the change, and what
#: the one line of the refusal must say.
MISTAKES = [
    ("rpm", lambda s: {**s, "omega_m": s["omega_m"] * 60 / (2 * np.pi)}, "is omega_m in rpm?"),
    ("milliampere", lambda s: {**s, "i_m": s["i_m"] * 1e3}, "is i_m in mA?"),
    ("milliseconds", lambda s: {**s, "time": s["time"] * 1e3}, "time step 1 s (is time in ms?)"),
    ("backwards", lambda s: {**s, "a_l": -s["a_l"]}, "is the accelerometer mounted backwards?"),
    ("in_g", lambda s: {**s, "a_l": s["a_l"] / 9.80665}, "is a_l in g?"),
    ("not_from_rest", _from_rest_cut, "a closing must start from rest"),
]


@pytest.mark.parametrize("name, change, message", MISTAKES, ids=[m[0] for m in MISTAKES])
def test_each_mistake_in_the_data_exits_non_zero_naming_it(recordings, plant_fmu, tmp_path,
                                                           capsys, name, change, message):
    """Through the CLI, in this process: exit 1, one line naming the mistake, no fitted.toml,
    and no FMU built (the checks run before the build)."""
    from system import cli

    path = _mistake(recordings[0], tmp_path, name, change)
    out = tmp_path / "out"
    code = cli.main(["--dist", str(tmp_path / "dist"), "calibrate", str(path), "--fit", "m_leaf",
                     "--output", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and message in err and "\n" not in err, err
    assert str(path) in err
    assert not (out / "fitted.toml").exists() and not (tmp_path / "dist").exists()


def test_the_sound_recordings_pass_every_check(recordings):
    from system.calibrate import check_recordings

    assert check_recordings([read_recording(p) for p in recordings], KNOWN) == []


def test_a_poor_fit_accepted_is_marked_in_the_report(recordings, plant_fmu, tmp_path):
    """Speed in rpm, fitted anyway: the speed check and the ω residual (thousands of times the
    noise) both listed, and the files say POOR FIT."""
    path = _mistake(recordings[0], tmp_path, "rpm", MISTAKES[0][1])
    with pytest.raises(CalibrationError, match="is omega_m in rpm"):
        calibrate([path], ["m_leaf"], base=KNOWN, plant_fmu=plant_fmu)
    fit = calibrate([path], ["m_leaf"], base=KNOWN, plant_fmu=plant_fmu, accept_poor_fit=True)
    assert any("is omega_m in rpm" in line for line in fit.failed_checks)
    assert any(line.startswith("the residual rms of omega_m") for line in fit.failed_checks)
    paths = write_outputs(fit, tmp_path / "out")
    assert paths["report"].read_text().startswith("**POOR FIT, written by --accept-poor-fit.**")
    assert "# POOR FIT" in paths["toml"].read_text()


def test_a_value_pushed_onto_its_bound_is_refused(recordings, plant_fmu):
    """The hidden 700 kg leaf fitted within 300 to 500 kg: the fit ends on the upper bound."""
    with pytest.raises(CalibrationError, match=r"m_leaf = 500 sits on its upper bound"):
        calibrate(recordings, ["m_leaf"], bounds={"m_leaf": (300.0, 500.0)}, base=KNOWN,
                  plant_fmu=plant_fmu)


def test_a_byte_order_mark_is_read_as_such(recordings, tmp_path):
    text = recordings[0].read_text()
    bom = tmp_path / "excel.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + text.encode())
    with_bom, plain = read_recording(bom), read_recording(recordings[0])
    assert set(with_bom.signals) == set(plain.signals)
    for name in plain.signals:
        assert np.array_equal(with_bom.signals[name], plain.signals[name])


def test_columns_are_mapped_by_one_option(recordings, tmp_path):
    from system.logs import LogError, parse_columns

    text = recordings[0].read_text().replace("i_m [A]", "I_motor [A]", 1)
    path = tmp_path / "mapped.csv"
    path.write_text(text)
    with pytest.raises(CalibrationError, match="missing column.*i_m.*--columns"):
        read_recording(path)
    mapped = read_recording(path, parse_columns("i_m=I_motor"))
    assert np.array_equal(mapped.signals["i_m"], read_recording(recordings[0]).signals["i_m"])
    with pytest.raises(CalibrationError, match="--columns i_m=I_m: the header has no column I_m"):
        read_recording(path, {"i_m": "I_m"})
    with pytest.raises(LogError, match="current is not a log column"):
        parse_columns("current=I_motor")


def test_simulate_then_calibrate_runs_as_written(plant_fmu, detector_fmu, native_fmu,
                                                 engine_library, tmp_path, capsys, monkeypatch):
    """`feekf simulate` (a stiff impact, the default) then `feekf calibrate
    results/simulate/closing.csv --fit m_leaf`: the fit uses the closing up to its contact."""
    import shutil

    from system import cli

    dist = tmp_path / "dist"
    dist.mkdir()
    for fmu in (plant_fmu, detector_fmu, native_fmu, engine_library):
        shutil.copy(fmu, dist / fmu.name)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--dist", str(dist), "simulate", "--engine", "native", "--no-figure"]) == 0
    assert cli.main(["--dist", str(dist), "calibrate", "results/simulate/closing.csv",
                     "--fit", "m_leaf"]) == 0, capsys.readouterr().err
    report = (tmp_path / "results" / "calibrate" / "report.md").read_text()
    assert "closing.csv: the samples before its first contact (F_contact > 0)" in report
    fitted = load_scenario(tmp_path / "results" / "calibrate" / "fitted.toml")
    assert fitted.plant["m_leaf"] == pytest.approx(620.0, rel=0.05)
