"""feekf replay through the real FMUs: logs of a short campaign's closings, written as feekf
simulate writes them, give back the campaign's signature and detections bit for bit."""

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from system import cli
from system.campaign import CampaignConfig, plan, run_in_process
from system.logs import Log
from system.replay import ReplayError, detect, learn, read_labels, read_logs
from system.simulation import GateSystem, first_contact_time, write_csv

ROOT = Path(__file__).resolve().parent.parent
#: A campaign of the learning closings, one validation closing and one impact of each kind in the
#: cruise: the phases whose closings are open-loop, so a log of the plant is all their detector saw.
CONFIG = CampaignConfig(learn=15, validate=1, impacts=1, zones=False, en12453_mid_travel=(),
                        en12453_before_closed=(), figures=False, engine="native", seed=2026)
PHASES = ("learn", "validate", "stiff", "soft")


@pytest.fixture(scope="module")
def campaign(plant_fmu, native_fmu, engine_library, plant_alone, tmp_path_factory):
    """The campaign's rows and signature, and a log of each of its closings: the plant alone
    run on the closing's scenario (native engine) and written by feekf simulate's write_csv."""
    work = tmp_path_factory.mktemp("campaign")
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        rows = run_in_process(CONFIG, system, work)
    logs_dir = work / "logs"
    logs_dir.mkdir()
    runs = plan(CONFIG, work / "signature.json")
    logs = {}
    for phase in PHASES:
        for n, (scenario, _) in enumerate(runs[phase]):
            path = logs_dir / f"{phase}{n:02d}.csv"
            result = plant_alone.run(scenario)
            write_csv(path, result)
            logs.setdefault(phase, []).append((path, first_contact_time(result)))
    by_phase = {phase: [r for r in rows if r["phase"] == phase] for phase in PHASES}
    return {"rows": by_phase, "signature": work / "signature.json", "logs": logs, "dir": logs_dir}


@pytest.fixture(scope="module")
def learned(campaign, native_fmu, tmp_path_factory):
    signature = tmp_path_factory.mktemp("replay") / "sig.json"
    logs = read_logs([path for path, _ in campaign["logs"]["learn"]])
    return learn(native_fmu, logs, signature)


def _labels(campaign) -> dict:
    """Each detect-phase log's first contact (F_contact > 0 in the log), None if impact-free."""
    return {path.name: (None if math.isnan(t) else t)
            for phase in PHASES[1:] for path, t in campaign["logs"][phase]}


def test_replay_learn_writes_the_campaigns_signature_byte_for_byte(campaign, learned):
    assert learned.n_closings == CONFIG.learn
    assert all(r.merged for r in learned.replays)
    assert learned.signature.read_bytes() == campaign["signature"].read_bytes()


def test_replay_detect_gives_the_campaigns_flags_and_latencies(campaign, learned, native_fmu):
    paths = [path for phase in PHASES[1:] for path, _ in campaign["logs"][phase]]
    report = detect(native_fmu, read_logs(paths), learned.signature, labels=_labels(campaign))
    expected = [row for phase in PHASES[1:] for row in campaign["rows"][phase]]
    assert len(report.replays) == len(expected) == 3
    for replay, row in zip(report.replays, expected):
        for method in replay.flags:
            t_campaign = row[f"t_detect_{method}"]
            assert (replay.flags[method] == t_campaign or
                    math.isnan(t_campaign) and math.isnan(replay.flags[method])), (replay.name, method)
            latency = report.latency(replay, method) * 1e3
            assert (latency == row[f"activation_ms_{method}"] or math.isnan(latency) and
                    math.isnan(row[f"activation_ms_{method}"])), (replay.name, method)
    hits = [r for r in report.replays if report.labels[r.name] is not None]
    assert len(hits) == 2 and all(report.outcome(r, "feekf") == "detected" for r in hits)
    summary = report.summary()
    feekf = next(line for line in summary.splitlines() if line.startswith("| FEEKF"))
    assert "| 0/2 |" in feekf and feekf.endswith(" 0/1 |")  # no miss, no false alarm


def test_both_detector_builds_flag_a_replayed_impact_at_the_same_sample(campaign, learned,
                                                                        detector_fmu, native_fmu):
    log = read_logs([campaign["logs"]["stiff"][0][0]])
    native = detect(native_fmu, log, learned.signature).replays[0]
    python = detect(detector_fmu, log, learned.signature).replays[0]
    assert native.flags == python.flags and not math.isnan(native.flags["feekf"])
    assert np.array_equal(native.rows["c_hat"], python.rows["c_hat"])


def test_labels_count_a_miss_and_a_false_alarm(campaign, learned, native_fmu):
    """The impact-free log labelled with a contact is a miss for every method; the stiff impact
    labelled impact-free is a false alarm for every method that flags it."""
    free, _ = campaign["logs"]["validate"][0]
    stiff, _ = campaign["logs"]["stiff"][0]
    report = detect(native_fmu, read_logs([free, stiff]), learned.signature,
                    labels={free.name: 5.0, stiff.name: None})
    quiet, hit = report.replays
    for method in quiet.flags:
        assert report.outcome(quiet, method) == "missed"
        assert report.outcome(hit, method) == "false alarm"
    for line in report.summary().splitlines()[2:]:
        assert line.endswith("| 1/1 | 0 | 1/1 |"), line  # one miss, one false alarm
    rows = report.rows()
    assert {r["outcome"] for r in rows if r["log"] == free.name} == {"missed"}


def test_learning_refuses_a_closing_a_method_flags(campaign, learned, native_fmu, tmp_path):
    logs = [r.log for r in learned.replays] + read_logs([campaign["logs"]["stiff"][0][0]])
    report = learn(native_fmu, logs, tmp_path / "sig.json")
    assert [r.merged for r in report.replays] == [True] * CONFIG.learn + [False]
    assert report.n_closings == CONFIG.learn
    assert "| stiff00.csv | no | flagged by " in report.table()


def test_a_log_off_the_detectors_grid_is_refused_or_resampled(campaign, learned, native_fmu,
                                                               tmp_path):
    path, contact = campaign["logs"]["stiff"][0]
    log = read_logs([path])[0]
    slow = Log(tmp_path / "slow.csv", {n: s[::10] for n, s in log.signals.items()})
    header = "time,i_m,omega_m,a_l\n"
    rows = np.stack([slow.signals[n] for n in ("time", "i_m", "omega_m", "a_l")], axis=1)
    slow.path.write_text(header + "".join(",".join(map(repr, r)) + "\n" for r in rows.tolist()))
    with pytest.raises(ReplayError, match=r"sampled every 10 ms .* Ts = 1 ms; resample it "
                                          r"\(--resample hold"):
        read_logs([slow.path])
    held, = read_logs([slow.path], resampling="hold")
    assert held.period == pytest.approx(1e-3) and "resampled (hold) from its 10 ms" in held.notes[0]
    assert np.array_equal(held.signals["i_m"][10:20], np.full(10, slow.signals["i_m"][1]))
    report = detect(native_fmu, [held], learned.signature, labels={"slow.csv": contact})
    assert len(report.replays[0].rows) == len(held.time)  # one detector sample per grid instant
    assert "resampled (hold) from its 10 ms steps to the detector's Ts of 1 ms" in report.report()


def test_labels_file_and_its_mistakes(tmp_path):
    path = tmp_path / "labels.csv"
    path.write_bytes("\ufefflog,t_contact\nhit.csv,7.752\nfree.csv,none\n".encode())
    assert read_labels(path) == {"hit.csv": 7.752, "free.csv": None}
    path.write_text("log,t_contact\nhit.csv,soon\n")
    with pytest.raises(ReplayError, match="line 2: t_contact 'soon' is not a time"):
        read_labels(path)


def _fenced(text: str, language: str) -> list[str]:
    """The contents of the fenced blocks of `language` in a Markdown text."""
    import re

    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.S | re.M)


def test_docs_replay_example_runs_as_written(dist, tmp_path, capsys, monkeypatch):
    """docs/replay.md's workflow: every command of its sh blocks, in a fresh folder holding
    examples/, through the CLI in this process (globs expanded as a shell does); its labels.csv
    block is the file, and the contact time it gives is the one feekf simulate printed."""
    import glob
    import shlex

    text = (ROOT / "docs" / "replay.md").read_text()
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    labels, = _fenced(text, "csv")
    (tmp_path / "labels.csv").write_text(labels)
    commands = [shlex.split(line) for block in _fenced(text, "sh") for line in block.splitlines()
                if line.strip() and not line.lstrip().startswith("#")]
    assert [c[:2] for c in commands][-3:] == [["feekf", "calibrate"], ["feekf", "replay"],
                                               ["feekf", "replay"]]
    printed = ""
    for command in commands:
        assert command[0] == "feekf", command
        args = [hit for arg in command[1:]
                for hit in (sorted(glob.glob(arg)) if "*" in arg else [arg])]
        assert cli.main(["--dist", str(dist), *args]) == 0, (command, capsys.readouterr().err)
        out = capsys.readouterr().out
        printed += out
        if "--name" in args and args[args.index("--name") + 1] == "hit":
            contact = float(out.split("from t = ")[1].split(" s")[0])
            assert f"hit.csv,{contact:.3f}" in labels  # the doc's label is the simulated contact
    assert "15 of 15 closing(s) learned" in printed
    report = (tmp_path / "results" / "replay" / "report.md").read_text()
    feekf = next(line for line in report.splitlines() if line.startswith("| FEEKF |"))
    assert feekf.endswith("| 0/1 | 0 | 0/1 |"), feekf  # detected, no false alarm
    assert (tmp_path / "results" / "replay" / "hit.png").exists()
    fitted = (tmp_path / "results" / "calibrate" / "fitted.toml").read_text()
    assert "POOR FIT" not in fitted and "m_leaf = 8" in fitted  # the 800 kg leaf, found again


def test_replay_refuses_a_log_that_fails_a_check_unless_told(campaign, dist, tmp_path, capsys):
    """A backwards accelerometer: one line naming it, before any build; --accept-poor-data
    replays it, the failure printed."""
    path, _ = campaign["logs"]["validate"][0]
    text = path.read_text().splitlines()
    names = text[0].replace('"', "").split(",")
    j = names.index("a_meas")
    rows = [line.split(",") for line in text[1:]]
    for row in rows:
        row[j] = repr(-float(row[j]))
    bad = tmp_path / "backwards.csv"
    bad.write_text("\n".join([text[0], *(",".join(r) for r in rows)]) + "\n")
    args = ["replay", "learn", str(bad), "--signature", str(tmp_path / "sig.json")]
    assert cli.main(["--dist", str(tmp_path / "nowhere"), *args]) == 1
    err = capsys.readouterr().err.strip()
    assert "is the accelerometer mounted backwards?" in err and "\n" not in err, err
    assert not (tmp_path / "nowhere").exists()
    assert cli.main(["--dist", str(dist), *args, "--accept-poor-data"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("accepted by --accept-poor-data: ") and "backwards" in out
