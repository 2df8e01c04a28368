"""The small ends of the toolkit, each through what a user runs: `feekf calibrate` on the CSV of
`feekf simulate`, help texts from the configurations, the detector's default signature file in
a temporary folder (both builds, through fmpy), and the usual file permissions."""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from feekf_fmu import params
from system import cli
from system.calibrate import CalibrationError, read_recording
from system.campaign import CampaignConfig
from system.envelope import EnvelopeConfig
from system.reliability import ReliabilityConfig

ROOT = Path(__file__).resolve().parent.parent


def usual_mode() -> int:
    """0666 less this process's umask: the mode of any file a program writes."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def feekf(dist: Path, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "system.cli", "--dist", str(dist), *args],
                          capture_output=True, text=True, cwd=cwd, env=env)


# ------------------------------------------------------------ calibrate takes simulate's CSV

def test_calibrate_fits_the_csv_that_simulate_writes(dist, tmp_path):
    run = feekf(dist, "simulate", "--impact", "none", "--duration", "2.5",
                "--output", str(tmp_path / "sim"))
    assert run.returncode == 0, run.stderr
    csv = tmp_path / "sim" / "closing.csv"
    header = csv.read_text().splitlines()[0]
    assert '"i_meas"' in header and '"i_m"' not in header  # the plant's output names
    recording = read_recording(csv)
    assert set(recording.signals) == {"time", "i_m", "omega_m", "a_l", "x"}
    fit = feekf(dist, "calibrate", str(csv), "--fit", "m_leaf", "--output", str(tmp_path / "cal"))
    assert fit.returncode == 0, fit.stderr
    fitted = (tmp_path / "cal" / "fitted.toml").read_text()
    m_leaf = float(next(line for line in fitted.splitlines()
                        if line.startswith("m_leaf")).split("=")[1].split("#")[0])
    assert m_leaf == pytest.approx(620.0, rel=0.1)  # the default leaf, within its closing draw


def test_calibrate_refuses_a_simulated_closing_with_a_contact(tmp_path):
    rows = ['"time","i_meas","omega_meas","a_meas","F_contact"']
    rows += [f"{k * 1e-3!r},0.1,0.2,0.0,{50.0 if k == 150 else 0.0}" for k in range(200)]
    path = tmp_path / "impact.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(CalibrationError, match=r"line 152: F_contact > 0; .* impact-free"):
        read_recording(path)


def test_a_recorded_column_wins_over_the_plant_output_of_the_same_signal(tmp_path):
    rows = ["time [s],i_m [A],i_meas,omega_m [rad/s],a_l [m/s2]"]
    rows += [f"{k * 1e-3!r},1.0,9.0,0.2,0.0" for k in range(200)]
    path = tmp_path / "both.csv"
    path.write_text("\n".join(rows) + "\n")
    assert set(read_recording(path).signals["i_m"]) == {1.0}


# -------------------------------------------------------- help texts from the configurations

def _help(verb: str, capsys) -> str:
    with pytest.raises(SystemExit):
        cli.parser().parse_args([verb, "--help"])
    return " ".join(capsys.readouterr().out.split())


def test_envelope_help_gives_the_configuration_defaults(capsys):
    text = _help("envelope", capsys)
    assert f"bisection steps after the speed grid (default {EnvelopeConfig().refine})" in text
    assert f"closed-loop runs per speed (default {EnvelopeConfig().seeds})" in text


def test_campaign_and_reliability_defaults_are_their_configurations(capsys):
    args = cli.parser().parse_args(["campaign"])
    config = CampaignConfig()
    for name in ("learn", "validate", "impacts", "zone_impacts", "seed"):
        assert getattr(args, name) == getattr(config, name), name
    args = cli.parser().parse_args(["reliability"])
    config = ReliabilityConfig()
    for name in ("free", "impacts", "seed"):
        assert getattr(args, name) == getattr(config, name), name
    assert f"installations (default {config.chains})" in _help("reliability", capsys)


# ------------------------------------------------ learn mode's default file: a temporary one

@pytest.fixture
def elsewhere(tmp_path, monkeypatch) -> tuple[Path, Path]:
    """(working directory, TMPDIR), both new and empty; the pythonfmu slave runs in this
    interpreter, whose tempfile module caches its folder."""
    work, tmp = tmp_path / "work", tmp_path / "tmp"
    work.mkdir()
    tmp.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)
    return work, tmp


@pytest.mark.parametrize("build", ["native", "python"])
def test_fmpy_simulate_with_the_defaults_learns_into_a_temporary_file(build, elsewhere,
                                                                      native_fmu, detector_fmu):
    from fmpy import simulate_fmu

    work, tmp = elsewhere
    fmu = native_fmu if build == "native" else detector_fmu
    messages = []

    def logger(component, instance, status, category, message):
        messages.append(message.decode())

    result = simulate_fmu(str(fmu), stop_time=1.0, debug_logging=True, logger=logger)
    assert result["time"][-1] == pytest.approx(1.0)
    assert list(work.iterdir()) == []  # nothing in the working directory
    [written] = list(tmp.glob("feekf-*/feekf_signature.json"))
    saved = json.loads(written.read_text())
    assert saved["n_closings"] == 1 and saved["format"] == "feekf-signature"
    assert written.stat().st_mode & 0o777 == usual_mode()
    assert any(f"the signature goes to '{written}'" in m for m in messages), messages
    # every run of this user writes the same file, each a new signature: one learned with other
    # parameters (as by another run) is replaced, not refused
    result = simulate_fmu(str(fmu), stop_time=0.5, start_values={"K_t": 0.9})
    assert list(tmp.glob("feekf-*/feekf_signature.json")) == [written]
    saved = json.loads(written.read_text())
    assert saved["n_closings"] == 1 and saved["parameters"]["K_t"] == 0.9
    simulate_fmu(str(fmu), stop_time=0.5)
    assert json.loads(written.read_text())["parameters"]["K_t"] != 0.9


def test_the_temporary_folder_is_refused_if_others_may_enter_it(elsewhere):
    from feekf_fmu.signature import temporary_signature_path

    folder = Path(temporary_signature_path()).parent
    assert folder.stat().st_mode & 0o777 == 0o700
    folder.chmod(0o777)
    with pytest.raises(PermissionError, match="not a private folder"):
        temporary_signature_path()


@pytest.mark.parametrize("build", ["native", "python"])
def test_detect_mode_without_a_signature_file_fails_in_one_line(build, elsewhere, native_fmu,
                                                               detector_fmu):
    from fmpy import simulate_fmu

    fmu = native_fmu if build == "native" else detector_fmu
    messages = []

    def logger(component, instance, status, category, message):
        messages.append(message.decode())

    with pytest.raises(Exception):
        simulate_fmu(str(fmu), stop_time=0.1, start_values={"mode": params.MODE_DETECT},
                     logger=logger)
    assert any("signature_file is empty: mode=1 reads a learned signature" in m
               for m in messages), messages
    assert not list(elsewhere[1].glob("feekf-*"))  # (fmpy leaves its unzipped FMU there)


# ------------------------------------------------------------------ the usual permissions

def test_the_fmus_and_signature_files_have_the_usual_permissions(plant_fmu, detector_fmu,
                                                                 native_fmu, tmp_path):
    from feekf_fmu.signature import SignatureSet
    from system.atomic import atomic_path

    for fmu in (plant_fmu, detector_fmu, native_fmu):
        assert fmu.stat().st_mode & 0o777 == usual_mode(), fmu.name
    path = tmp_path / "sig.json"
    SignatureSet({}).save(str(path))
    assert path.stat().st_mode & 0o777 == usual_mode()
    with atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("a")
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == usual_mode()
    saved = os.umask(0o027)  # a stricter umask is the user's choice, and kept
    try:
        SignatureSet({}).save(str(path))
        assert path.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(saved)


# ------------------------------------------------------------------------------ the examples

def test_the_bandwidth_sweep_file_is_the_crossover_sweep_beside_it():
    """docs/sweep.md: `feekf sweep examples/bandwidth_sweep.toml` is "the same, declared in
    TOML" as `feekf sweep --crossover 5 10 20 40 60`: the same points, seeds and counts."""
    import dataclasses

    from system.sweep import SweepConfig, load_sweep

    declared = load_sweep(ROOT / "examples" / "bandwidth_sweep.toml")
    command = dataclasses.replace(SweepConfig(), crossover=(5.0, 10.0, 20.0, 40.0, 60.0))
    assert declared == command


def test_every_feekf_command_of_the_readme_parses_and_names_existing_files():
    """README: every `feekf ...` line of its bash blocks is a valid command line, and every
    examples/ file it names exists (the commands themselves are run by hand: docs/ says how
    long each takes)."""
    import re
    import shlex

    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", readme, re.S)
    lines = [line.split("#")[0].split("&&")[-1].strip() for block in blocks
             for line in block.splitlines()]
    commands = [shlex.split(line) for line in lines if line.startswith("feekf ")]
    assert len(commands) > 15
    for words in commands:
        cli.parser().parse_args(words[1:])  # SystemExit(2) on a bad option
        for word in words:
            if word.startswith("examples/"):
                assert (ROOT / word).exists(), word
    first = blocks[0].splitlines()
    assert first[0].startswith("python -m pip install -e . && feekf campaign ")
    assert first[1].startswith('python -m pip install -e ".[test]" && python -m pytest ')
