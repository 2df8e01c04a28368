"""A signature_file in a folder that does not exist yet, in both detector builds.

The one behaviour (docs/detector.md, "Signature file"): learn and relearn modes make the file's
missing folders (0777 less the umask, as any program's mkdir -p) when they write it; a folder
that cannot be made (a file or a dangling link where a folder should be) fails that write with
fmi2Error and the same message in both builds, naming the file, the folder and the reason.
"""
from __future__ import annotations

import errno
import json
import os

import pytest

from feekf_fmu import params
from short_closings import LEARN_SEED, short_closings
from system.detector_host import DetectorHost
from system.fmu_host import FmuError

BUILDS = {"python": "detector_fmu", "native": "native_fmu"}
NEW = os.path.join("some", "new", "dir")


@pytest.fixture(scope="module")
def closing():
    return short_closings(1, seed=LEARN_SEED).closing(0)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("mode", [params.MODE_LEARN, params.MODE_RELEARN])
def test_learning_into_a_new_folder_makes_it_in_both_builds(request, tmp_path, monkeypatch,
                                                            closing, mode):
    written = {}
    for build, fixture in BUILDS.items():
        (tmp_path / build).mkdir()
        monkeypatch.chdir(tmp_path / build)  # a relative signature_file, as a user writes it
        with DetectorHost(request.getfixturevalue(fixture), f"folder-{build}") as host:
            host.run_closing(*closing, mode=mode, signature_file=os.path.join(NEW, "sig.json"))
            assert host.get("n_closings") == 1, build
        folder = tmp_path / build / NEW
        for made in (folder, folder.parent, folder.parent.parent):
            assert made.stat().st_mode & 0o777 == 0o777 & ~_umask(), (build, made)
        assert [p.name for p in folder.iterdir()] == ["sig.json"], build  # no temporary left
        written[build] = json.loads((folder / "sig.json").read_text())
    assert written["python"]["signals"] == written["native"]["signals"]


def _in_the_way(tmp_path):
    """name -> (the signature file, the folder that cannot be made, the errno of mkdir)."""
    (tmp_path / "a_file").write_text("")
    os.symlink(tmp_path / "nowhere", tmp_path / "dangling")
    return {"a file where a parent folder should be": (tmp_path / "a_file" / "new" / "sig.json",
                                                       tmp_path / "a_file" / "new", errno.ENOTDIR),
            "a file where the folder should be": (tmp_path / "a_file" / "sig.json",
                                                  tmp_path / "a_file", errno.EEXIST),
            "a dangling link where the folder should be": (tmp_path / "dangling" / "sig.json",
                                                           tmp_path / "dangling", errno.EEXIST)}


@pytest.mark.parametrize("case", ["a file where a parent folder should be",
                                  "a file where the folder should be",
                                  "a dangling link where the folder should be"])
def test_a_folder_that_cannot_be_made_fails_the_write_alike_in_both_builds(
        request, tmp_path, closing, case):
    path, folder, code = _in_the_way(tmp_path)[case]
    expected = (f"cannot write signature file '{path}': cannot create folder '{folder}': "
                f"{os.strerror(code)}")
    for build, fixture in BUILDS.items():
        with DetectorHost(request.getfixturevalue(fixture), f"blocked-{build}") as host:
            host.run_closing(*closing, mode=params.MODE_LEARN, signature_file=str(path),
                             terminate=False)
            with pytest.raises(FmuError):
                host.terminate()
            status, _, message = host.messages[-1]
            assert (status, message) == ("Error", expected), build
