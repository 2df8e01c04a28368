"""Signature I/O off the hot path, in both detector builds: the process's signature cache
(fmu_src/FeekfDetectorNative/signature_file.h, feekf_fmu/slave.py _SignatureCache) and the
write-behind of ``signature_write_every``, through the real FMUs."""

import json
import os
import shutil

import pytest

from feekf_fmu import params
from system.detector_host import DetectorHost
from system.scenario import Scenario

UPDATE, DETECT = params.MODE_DETECT_AND_UPDATE, params.MODE_DETECT


@pytest.fixture(scope="module")
def traces(plant_alone):
    """Sensor traces of four impact-free closings of the plant."""
    out = []
    for seed in range(700, 704):
        r = plant_alone.run(Scenario(impact="none", seed=seed))
        out.append((r["i_meas"].tolist(), r["omega_meas"].tolist(), r["a_meas"].tolist()))
    return out


def n_in_file(path):
    return json.loads(path.read_text())["n_closings"]


@pytest.mark.parametrize("build", ["native", "python"])
def test_write_behind_gives_the_outputs_and_file_of_writing_every_closing(
        build, request, native_signature, traces, tmp_path):
    fmu = request.getfixturevalue("native_fmu" if build == "native" else "detector_fmu")
    n0 = n_in_file(native_signature)
    every, behind = tmp_path / "every.json", tmp_path / "behind.json"
    for path in (every, behind):
        shutil.copy(native_signature, path)
    record = ["c_hat", "threshold_feekf", "threshold_motor"]
    with DetectorHost(fmu, build) as host:
        reference = [host.run_closing(*t, record=record, mode=UPDATE, signature_file=str(every))
                     for t in traces]
        reference.append(host.run_closing(*traces[0], record=record, mode=DETECT,
                                          signature_file=str(every)))
        runs, on_disk = [], []
        for n, t in enumerate(traces):
            # every 3 closings, and the chain's last closing ends it with 1
            write_every = 1 if n == len(traces) - 1 else 3
            runs.append(host.run_closing(*t, record=record, mode=UPDATE,
                                         signature_file=str(behind),
                                         signature_write_every=write_every))
            on_disk.append(n_in_file(behind))  # always a complete file
            if n == 1:  # a detect closing in the chain reads the closings held in memory
                middle = host.run_closing(*traces[0], mode=DETECT, signature_file=str(behind))
                assert middle["n_closings"] == n0 + 2 and n_in_file(behind) == n0
        runs.append(host.run_closing(*traces[0], record=record, mode=DETECT,
                                     signature_file=str(behind)))
    assert on_disk == [n0, n0, n0 + 3, n0 + 4]
    # n_closings as each closing started (run_closing reads the outputs before fmi2Terminate)
    assert [r["n_closings"] for r in runs] == [r["n_closings"] for r in reference] \
        == [n0, n0 + 1, n0 + 2, n0 + 3, n0 + 4]
    for a, b in zip(runs, reference):
        assert all(a[name] == b[name] for name in record)
    assert behind.read_bytes() == every.read_bytes()


@pytest.mark.parametrize("build", ["native", "python"])
def test_a_file_changed_on_disk_wins_over_the_cache(build, request, native_signature, traces,
                                                    tmp_path):
    fmu = request.getfixturevalue("native_fmu" if build == "native" else "detector_fmu")
    n0 = n_in_file(native_signature)
    path = tmp_path / "signature.json"
    shutil.copy(native_signature, path)
    with DetectorHost(fmu, build) as host:
        assert host.run_closing(*traces[0], mode=DETECT, signature_file=str(path))[
            "n_closings"] == n0
        host.run_closing(*traces[1], mode=UPDATE, signature_file=str(path),
                         signature_write_every=5)  # pending in memory
        assert host.run_closing(*traces[0], mode=DETECT, signature_file=str(path))[
            "n_closings"] == n0 + 1
        # another writer replaces the file: its content is read, the pending closing dropped
        shutil.copy(native_signature, tmp_path / "other.json")
        os.replace(tmp_path / "other.json", path)
        assert host.run_closing(*traces[0], mode=DETECT, signature_file=str(path))[
            "n_closings"] == n0
        host.run_closing(*traces[2], mode=UPDATE, signature_file=str(path))
    assert n_in_file(path) == n0 + 1


def test_pending_closings_are_written_when_the_detector_is_unloaded(native_fmu, native_signature,
                                                                   traces, tmp_path):
    n0 = n_in_file(native_signature)
    path = tmp_path / "signature.json"
    shutil.copy(native_signature, path)
    with DetectorHost(native_fmu, "unload") as host:
        host.run_closing(*traces[0], mode=UPDATE, signature_file=str(path),
                         signature_write_every=10)
        assert n_in_file(path) == n0
    assert n_in_file(path) == n0 + 1  # fmi2FreeInstance unloaded the library


@pytest.mark.parametrize("build", ["native", "python"])
def test_signature_write_every_below_one_fails_initialisation(build, request, tmp_path):
    from system.fmu_host import FmuError

    fmu = request.getfixturevalue("native_fmu" if build == "native" else "detector_fmu")
    with DetectorHost(fmu, build) as host, pytest.raises(FmuError,
                                                         match="signature_write_every=0"):
        host.start(mode=params.MODE_LEARN, signature_file=str(tmp_path / "s.json"),
                   signature_write_every=0)
