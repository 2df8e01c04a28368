"""Long runs, short version: 200 instantiate/reset/free cycles of each FMU in one process.

Each FMU runs in its own subprocess (``bench/long_runs.py --json``), so a crash, at exit too, is a
failed test, and the resident set size must not grow by more than MAX_GROWTH_KB from the end of
the 50-cycle warm-up to the end. The 2,000-cycle figures are in docs/reliability.md
(``python bench/long_runs.py``).

The Python build once aborted at exit now and then (glibc: "corrupted double-linked list"): a
write into freed memory by pythonfmu's library at every exit, which corrupts the heap only when
glibc later unlinks that chunk. The exit code cannot show it reliably; valgrind shows the write at
every exit, so the last test runs the build under memcheck, in fmpy and in the C host.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "bench" / "long_runs.py"
CYCLES = 200
MAX_GROWTH_KB = 1024   # over 150 cycles after the warm-up: < 7 kB per cycle

#: Measured leaks that are not ours to fix here, as strict xfails (a fix shows up as XPASS).
#: Empty: the pythonfmu build's instantiate/free cycle kept about 40 kB until its binary became
#: the shim of fmu_src/PythonShim (docs/reliability.md, "Long runs").
KNOWN_LEAKS: dict = {}


def run(fmu: Path, kind: str) -> dict:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--json", "--cycles", str(CYCLES),
                           "--kind", kind, str(fmu)], capture_output=True, text=True,
                          timeout=300)
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0, f"{fmu.name}, {kind} cycles: exit code {proc.returncode}\n" \
                                 f"{proc.stderr[-2000:]}"
    return json.loads(lines[-1])


@pytest.mark.parametrize("kind", ["reset", "instance"])
@pytest.mark.parametrize("which", ["plant", "detector", "native"])
def test_many_cycles_neither_crash_nor_grow_memory(request, which, kind):
    fmu = request.getfixturevalue(f"{which}_fmu")
    if (which, kind) in KNOWN_LEAKS:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_LEAKS[(which, kind)]))
    result = run(fmu, kind)
    assert result["cycles"] == CYCLES
    assert result["growth_kb"] < MAX_GROWTH_KB, result


VALGRIND = shutil.which("valgrind")
#: memcheck's kinds for misuse of the heap; its "uninitialised value" reports are left out (CPython
#: gives hundreds at start-up without a suppression file, none from the FMU).
HEAP_MISUSE = {"InvalidRead", "InvalidWrite", "InvalidFree", "MismatchedFree"}


def heap_misuse(xml_file: Path, library: str) -> list:
    """Heap misuse memcheck reported (``--xml=yes``) with a frame in a library file `library`."""
    root = ET.parse(xml_file).getroot()
    assert root.find("status/state") is not None, f"{xml_file}: not a finished valgrind report"
    found = []
    for error in root.iter("error"):
        frames = [(Path(f.findtext("obj") or "").name, f.findtext("fn") or "?")
                  for f in error.iter("frame")]
        if error.findtext("kind") in HEAP_MISUSE and any(obj == library for obj, _ in frames):
            found.append(f"{error.findtext('what')} in " + " < ".join(fn for _, fn in frames[:3]))
    return found


@pytest.mark.skipif(VALGRIND is None, reason="needs valgrind (apt-get install valgrind)")
@pytest.mark.parametrize("host", ["fmpy", "c"])
def test_python_build_neither_reads_nor_writes_freed_memory(detector_fmu, host, tmp_path):
    """Before the fix, each of these runs reported "Invalid read of size 4" in pythonfmu's
    finalizePythonInterpreter at exit, on the freed control block of its PyState shared_ptr."""
    report = tmp_path / "memcheck.xml"
    # Python's own allocator confuses memcheck (reads it cannot tell from misuse): off here.
    # Without tracking which bytes are defined (the reports left out) memcheck runs about twice as
    # fast and still sees every access to freed or unallocated memory.
    memcheck = [VALGRIND, "--tool=memcheck", "--undef-value-errors=no", "--xml=yes",
                f"--xml-file={report}"]
    if host == "fmpy":
        command = [*memcheck, sys.executable, str(SCRIPT), "--json", "--cycles", "5", "--kind",
                   "reset", "--kind", "instance", str(detector_fmu)]
        env = {**os.environ, "PYTHONMALLOC": "malloc"}
    else:
        from fmpy import extract, read_model_description

        from tests.test_c_host import compile_host

        names = [v.name for v in read_model_description(str(detector_fmu)).modelVariables
                 if v.causality == "input"]
        inputs = tmp_path / "inputs.csv"
        inputs.write_text(",".join(["time", *names]) + "\n" + "".join(
            f"{k * 1e-3}" + ",0" * len(names) + "\n" for k in range(5)))
        command = ["env", "-i", "PYTHONMALLOC=malloc", *memcheck, str(compile_host(tmp_path)),
                   extract(str(detector_fmu), unzipdir=str(tmp_path / "fmu")), str(inputs),
                   "--quiet"]
        env = None
    proc = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert heap_misuse(report, f"{detector_fmu.stem}.so") == []
