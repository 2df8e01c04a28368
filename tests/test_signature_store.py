"""The signature store (feekf_fmu/signature.py and the detector FMU's use of it).

Guarantees tested here:

* a writer killed (SIGKILL) while saving leaves the previous signature intact and loadable
  (temporary file in the same folder, fsync, ``os.replace``);
* a corrupt or truncated file, or one learned with other parameters, is refused with an error
  naming the file and the problem, and the FMU does not overwrite it;
* a closing with an impact (or a sensor fault) never updates the signature;
* concurrent writers never interleave: every read of the file sees the complete JSON of exactly
  one writer. There is no lock, so two instances that read the same file and merge a closing
  each lose one closing (last writer wins): tested and documented in docs/reliability.md.
"""
from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector
from feekf_fmu.signature import (FORMAT_VERSION, RunningStats, SignatureError,
                                 SignatureSet)
from system.detector_host import DetectorHost
from system.fmu_host import FmuError
from short_closings import SYNTHETIC_K, host_fixture, learn, short_closings, short_hit
from feekf_fmu.methods import NAMES


REPO = Path(__file__).resolve().parent.parent
SAMPLES = 17000   # samples of a GatePlant closing: a signature file of about 4 MB
KILLS = 12


def expected_parameters() -> dict:
    return Detector().learned_with


def big_signature(n_closings: int, samples: int = SAMPLES) -> SignatureSet:
    sig = SignatureSet(expected_parameters())
    trace = [600.0 + 0.001 * k for k in range(samples)]
    for _ in range(max(n_closings, 1)):
        sig.add_closing(dict.fromkeys(NAMES, trace))
    sig.n_closings = n_closings
    return sig


# ------------------------------------------------------------------ kill while writing

WRITER = textwrap.dedent("""
    import sys
    sys.path[:0] = [{repo!r}, {repo!r} + "/tests"]  # the tests import their helpers from tests/
    from tests.test_signature_store import big_signature
    path = sys.argv[1]
    sig = big_signature(1)
    n = 0
    while True:
        n += 1
        sig.n_closings = n
        print("saving", n, flush=True)
        sig.save(path)
        print("saved", n, flush=True)
""")


def test_writer_killed_while_saving_leaves_a_loadable_signature(tmp_path):
    path = tmp_path / "signature.json"
    big_signature(0).save(str(path))
    code = WRITER.format(repo=str(REPO))
    rng = random.Random(7)
    mid_write = replaced = 0
    for kill in range(KILLS):
        before = SignatureSet.load(str(path), expected_parameters(), 1.0).n_closings
        child = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=REPO,
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().startswith("saving")  # it is writing now
        time.sleep(rng.uniform(0.0, 0.4))
        child.send_signal(signal.SIGKILL)
        out, _ = child.communicate()
        words = out.split()
        started = [int(n) for word, n in zip(words[::2], words[1::2]) if word == "saving"]
        sig = SignatureSet.load(str(path), expected_parameters(), 1.0)  # never raises
        # The file is the previous one or one complete save, never a mixture.
        assert sig.n_closings in {before, 1, *started}
        replaced += sig.n_closings != before
        assert len(sig.stats["feekf"]) == SAMPLES
        mid_write += bool(list(tmp_path.glob(".sig_*.tmp")))
        for stale in tmp_path.glob(".sig_*.tmp"):
            stale.unlink()
    print(f"\n{KILLS} kills, {mid_write} of them mid-write (a stale .sig_*.tmp was left), "
          f"{replaced} after at least one complete save; the file always loaded")
    assert mid_write > 0, "no kill landed inside a save: the test did not test anything"


# ------------------------------------------------------------------ corrupt and foreign files

def _valid_text(tmp_path) -> str:
    path = tmp_path / "valid.json"
    big_signature(15, samples=50).save(str(path))
    return path.read_text()


def _mutate(text: str, change) -> str:
    d = json.loads(text)
    change(d)
    return json.dumps(d)


CORRUPTIONS = {
    "empty": (lambda t: "", "not readable JSON"),
    "one byte": (lambda t: t[:1], "not readable JSON"),
    "truncated half": (lambda t: t[: len(t) // 2], "not readable JSON"),
    "truncated last byte": (lambda t: t[:-1], "not readable JSON"),
    "binary garbage": (lambda t: "\x00\xff" * 100, "not readable JSON"),
    "a JSON list": (lambda t: "[1, 2, 3]", "is not a feekf-signature file"),
    "other format": (lambda t: _mutate(t, lambda d: d.update(format="x")),
                     "is not a feekf-signature file"),
    "format_version 1": (lambda t: _mutate(t, lambda d: d.update(format_version=1)),
                         "has format_version 1"),  # a file of the three-method release
    "format_version 2": (lambda t: _mutate(t, lambda d: d.update(format_version=2)),
                         f"has format_version 2, expected {FORMAT_VERSION}"),  # time-indexed
    "no parameters": (lambda t: _mutate(t, lambda d: d.pop("parameters")),
                      "has no parameters record"),
    "signals missing": (lambda t: _mutate(t, lambda d: d.pop("signals")), "is corrupt"),
    "arrays of different lengths": (
        lambda t: _mutate(t, lambda d: d["signals"]["feekf"]["mean"].pop()), "is corrupt"),
    "NaN in the mean": (
        lambda t: _mutate(t, lambda d: d["signals"]["motor"]["mean"].__setitem__(3, float("nan"))),
        "is corrupt"),
    "negative weight": (  # 0 is an index no closing visited; below 0 is nothing
        lambda t: _mutate(t, lambda d: d["signals"]["motor"]["W"].__setitem__(0, -1.0)),
        "is corrupt"),
    "signals of different lengths": (
        lambda t: _mutate(t, lambda d: [d["signals"]["inertial"][k].pop()
                                        for k in RunningStats.COLUMNS]), "is corrupt"),
    "negative n_closings": (lambda t: _mutate(t, lambda d: d.update(n_closings=-1)),
                            "is corrupt"),
}

OTHER_PARAMETERS = {"K_t": 0.2, "tau": 2e-3, "J": 800.0, "Ts": 2e-3,
                    "Q": [1.0, 0.001, 1e-09], "R": [0.4, 4e-07], "use_accelerometer": False}


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_corrupt_or_truncated_file_is_refused_naming_file_and_problem(tmp_path, name):
    corrupt, words = CORRUPTIONS[name]
    path = tmp_path / "signature.json"
    path.write_text(corrupt(_valid_text(tmp_path)))
    with pytest.raises(SignatureError) as error:
        SignatureSet.load(str(path), expected_parameters(), 1.0)
    assert str(path) in str(error.value) and words in str(error.value)


@pytest.mark.parametrize("key", list(OTHER_PARAMETERS))
def test_file_learned_with_other_parameters_is_refused_naming_the_parameter(tmp_path, key):
    path = tmp_path / "signature.json"
    path.write_text(_mutate(_valid_text(tmp_path),
                            lambda d: d["parameters"].update({key: OTHER_PARAMETERS[key]})))
    with pytest.raises(SignatureError) as error:
        SignatureSet.load(str(path), expected_parameters(), 1.0)
    message = str(error.value)
    assert "learned with other parameters" in message and f"{key}=" in message


host = host_fixture("detector_fmu", "store")


@pytest.fixture(scope="module")
def learned(host, tmp_path_factory):
    """A signature of 15 synthetic closings learned by the FMU."""
    path, _, _ = learn(host, tmp_path_factory.mktemp("store"), **SYNTHETIC_K)
    assert json.loads(path.read_text())["n_closings"] == params.N_MIN
    return path


@pytest.mark.parametrize("mode", [params.MODE_LEARN, params.MODE_DETECT,
                                  params.MODE_DETECT_AND_UPDATE])
@pytest.mark.parametrize("name", ["truncated half", "format_version 1"])
def test_fmu_refuses_a_corrupt_file_in_every_mode_and_leaves_it_untouched(
        detector_fmu, learned, tmp_path, mode, name):
    path = tmp_path / "signature.json"
    path.write_text(CORRUPTIONS[name][0](learned.read_text()))
    before = path.read_bytes()
    h = DetectorHost(detector_fmu, "corrupt")  # a fresh instance: fmi2Fatal ends an instance
    try:
        with pytest.raises(FmuError):
            h.start(mode=mode, signature_file=str(path))
        text = " ".join(m for _, _, m in h.messages)
        assert str(path) in text and CORRUPTIONS[name][1] in text
    finally:
        h.close()
    assert path.read_bytes() == before


# ------------------------------------------------------------------ impacts never update

@pytest.mark.parametrize("mode", [params.MODE_LEARN, params.MODE_DETECT,
                                  params.MODE_DETECT_AND_UPDATE])
@pytest.mark.parametrize("obstacle", ["stiff", "soft"])
def test_impacted_closing_never_updates_the_signature(host, learned, tmp_path, mode, obstacle):
    path = tmp_path / "signature.json"
    shutil.copy(learned, path)
    before, mtime = path.read_bytes(), path.stat().st_mtime_ns
    hit = short_hit(44, obstacle)
    out = host.run_closing(*hit.closing(0), mode=mode, signature_file=str(path), **SYNTHETIC_K)
    assert out["impact_feekf"] or out["impact_motor"] or out["impact_inertial"]
    assert path.read_bytes() == before and path.stat().st_mtime_ns == mtime
    assert not list(tmp_path.glob(".sig_*"))


def test_a_clean_closing_does_update_it(host, learned, tmp_path):
    """The control of the test above: the same path is written when there is no impact."""
    path = tmp_path / "signature.json"
    shutil.copy(learned, path)
    clean = short_closings(1, 43)
    host.run_closing(*clean.closing(0), mode=params.MODE_DETECT_AND_UPDATE,
                     signature_file=str(path), **SYNTHETIC_K)
    assert json.loads(path.read_text())["n_closings"] == params.N_MIN + 1


# ------------------------------------------------------------------ two writers, one file

def test_two_instances_on_one_file_last_writer_wins_and_one_closing_is_lost(
        detector_fmu, host, learned, tmp_path):
    """Both instances read 15 closings at initialisation, each merges its own closing, each
    writes at fmi2Terminate: the file holds 16 closings, exactly B's, and A's closing is lost.
    The file is always one writer's complete JSON (never an interleaving)."""
    shared, solo = tmp_path / "shared.json", tmp_path / "solo.json"
    shutil.copy(learned, shared)
    shutil.copy(learned, solo)
    a_closing, b_closing = (short_closings(2, 47)
                            .closing(j) for j in (0, 1))
    b = DetectorHost(detector_fmu, "writer_b")
    try:
        values = dict(mode=params.MODE_DETECT_AND_UPDATE, **SYNTHETIC_K)
        host.start(signature_file=str(shared), **values)
        b.start(signature_file=str(shared), **values)
        for h, (i, w, a) in ((host, a_closing), (b, b_closing)):
            write, step = h.real_writer(["i_m", "omega_m", "a_l"]), h.stepper()
            for k in range(len(i)):
                write((i[k], w[k], a[k]))
                step(k * params.TS, params.TS)
        host.terminate()
        assert json.loads(shared.read_text())["n_closings"] == params.N_MIN + 1  # A's write
        b.terminate()
        b.run_closing(*b_closing, signature_file=str(solo), **values)  # B alone
    finally:
        b.close()
    final = json.loads(shared.read_text())
    assert final["n_closings"] == params.N_MIN + 1          # not 17: A's closing is lost
    assert final["signals"] == json.loads(solo.read_text())["signals"]  # exactly B's


CONCURRENT_WRITER = textwrap.dedent("""
    import sys
    sys.path[:0] = [{repo!r}, {repo!r} + "/tests"]  # the tests import their helpers from tests/
    from tests.test_signature_store import big_signature
    path, n, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    sig = big_signature(n, samples=2000)
    for _ in range(rounds):
        sig.save(path)
""")


def test_concurrent_writers_never_interleave(tmp_path):
    """Two processes save different signatures to one path in a loop while this one reads it:
    every read is the complete file of one of them."""
    path = tmp_path / "signature.json"
    big_signature(1, samples=2000).save(str(path))
    code = CONCURRENT_WRITER.format(repo=str(REPO))
    writers = [subprocess.Popen([sys.executable, "-c", code, str(path), str(n), "40"], cwd=REPO)
               for n in (2, 3)]
    seen = []
    while any(w.poll() is None for w in writers):
        seen.append(SignatureSet.load(str(path), expected_parameters(), 1.0).n_closings)
    for w in writers:
        assert w.wait() == 0
    seen.append(SignatureSet.load(str(path), expected_parameters(), 1.0).n_closings)
    assert set(seen) <= {1, 2, 3} and len(seen) > 5
    assert not list(tmp_path.glob(".sig_*.tmp"))
