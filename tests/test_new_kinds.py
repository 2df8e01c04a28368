"""A new detection method or obstacle kind is a row of its table: in a scratch copy of the
repository, a row added to the table (and a method's signal in each build) gives FMUs that
compile and expose it, with no other edit.

Each case copies the sources to a temporary folder, patches the copy, and builds there in a
subprocess with PYTHONPATH at the copy (``python build_fmu.py ...``), so this checkout is never
touched. The detector case builds the two detector FMUs only (about 10 s), the plant case the plant.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description

from feekf_fmu.variables import VARIABLES
from system.fmu_host import FmuError, FmuHost

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("feekf_fmu", "fmu_src", "system", "tools", "docs", "build_fmu.py")


def scratch_copy(tmp_path: Path) -> Path:
    copy = tmp_path / "repo"
    copy.mkdir()
    for name in SOURCES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, copy / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(source, copy / name)
    return copy


def patch(path: Path, old: str, new: str) -> None:
    """Replaces the one occurrence of `old` in `path` by `new`."""
    text = path.read_text()
    assert text.count(old) == 1, f"{path.name}: the anchor {old!r} moved; update this test"
    path.write_text(text.replace(old, new))


def build(copy: Path, *names: str) -> Path:
    env = {**os.environ, "PYTHONPATH": str(copy)}
    result = subprocess.run([sys.executable, "build_fmu.py", *names], cwd=copy, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return copy / "dist"


def variables(fmu: Path) -> list[tuple]:
    return [(v.name, v.valueReference, v.type, v.causality, v.description)
            for v in read_model_description(str(fmu)).modelVariables]


def test_a_fifth_method_is_a_row_of_the_table_and_its_signal_in_each_build(tmp_path):
    copy = scratch_copy(tmp_path)
    # the table: a dummy method whose signal is the leaf speed
    patch(copy / "feekf_fmu/methods.py", 'against F_max there"),\n)\n',
          'against F_max there"),\n    Method("dummy", "Dummy", "the leaf speed v", "m/s", 3.0),\n)\n')
    # its signal and when it watches a sample, in each build
    patch(copy / "feekf_fmu/detector.py", "dec, F - dF)", "dec, F - dF, v)")
    patch(copy / "feekf_fmu/detector.py", "settled and not blank)",
          "settled and not blank, settled and moving)")
    model_c = copy / "fmu_src/FeekfDetectorNative/model.c"
    patch(model_c, "net[SIG_FORCE] = F - dF;\n", "net[SIG_FORCE] = F - dF;\n    net[SIG_DUMMY] = v;\n")
    patch(model_c, "watched[SIG_FORCE] = settled && !blank;\n",
          "watched[SIG_FORCE] = settled && !blank;\n    watched[SIG_DUMMY] = settled && moving;\n")
    dist = build(copy, "detector", "detector-native")

    python, native = variables(dist / "FeekfDetector.fmu"), variables(dist / "FeekfDetectorNative.fmu")
    assert python == native
    names = [row[0] for row in native]
    # every per-method variable of this checkout's table, and the dummy's of each
    per_method = [row[0][:-len("_feekf")] for row in VARIABLES if row[0].endswith("_feekf")]
    assert {"k", "threshold", "armed", "impact", "t_detect", "service"} <= set(per_method)
    for variable in per_method:
        assert f"{variable}_dummy" in names, variable
    assert len(names) == len(VARIABLES) + len(per_method)

    # both builds run a learning closing at rest and agree on the dummy's outputs; in a process
    # of the copy (the Python build runs on the interpreter's feekf_fmu, this checkout's here)
    script = (
        "import json, sys\n"
        "from system.fmu_host import FmuHost\n"
        "out = []\n"
        "for fmu, sig in zip(sys.argv[1::2], sys.argv[2::2]):\n"
        "    with FmuHost(fmu) as host:\n"
        "        host.start({'signature_file': sig})\n"
        "        host.step(1e-3)\n"
        "        out.append([host.get(n) for n in ('threshold_dummy', 'armed_dummy',\n"
        "                                         'impact_dummy', 't_detect_dummy')])\n"
        "print(json.dumps(out))\n")
    result = subprocess.run(
        [sys.executable, "-c", script, str(dist / "FeekfDetector.fmu"), str(tmp_path / "a.json"),
         str(dist / "FeekfDetectorNative.fmu"), str(tmp_path / "b.json")],
        cwd=copy, env={**os.environ, "PYTHONPATH": str(copy)}, capture_output=True, text=True,
        timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    python_run, native_run = json.loads(result.stdout.splitlines()[-1])
    assert python_run == native_run


def test_an_obstacle_kind_without_a_force_law_is_refused_at_initialisation(tmp_path):
    copy = scratch_copy(tmp_path)
    patch(copy / "system/plant.py", 'OBSTACLES = {"none": 0, "stiff": 1, "soft": 2}',
          'OBSTACLES = {"none": 0, "stiff": 1, "soft": 2, "dummy": 3}')
    dist = build(copy, "plant")
    with FmuHost(dist / "GatePlant.fmu") as host:
        with pytest.raises(FmuError, match="invalid parameter obstacle = 3: is a kind of "
                                           "system/plant.py OBSTACLES without a force law"):
            host.start({"obstacle": 3})
        host.start({"obstacle": 2})  # the known kinds still run
        host.step(1e-3)
