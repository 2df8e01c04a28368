"""Long runs, short version: 200 instantiate/reset/free cycles of each FMU in one process.

Each FMU runs in its own subprocess (``bench/long_runs.py --json``), so a crash is a failed test,
and the resident set size must not grow by more than MAX_GROWTH_KB from the end of the 50-cycle
warm-up to the end. The 2,000-cycle figures are in docs/reliability.md
(``python bench/long_runs.py``).
"""
from __future__ import annotations

import json
import subprocess
import sys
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


#: Known defect, issue 18 (docs/reliability.md): a process that cycled the pythonfmu build
#: sometimes aborts at exit with glibc's "corrupted double-linked list", after every cycle has run
#: and been reported. Tolerated only in that exact form (an xfail that names it); a crash during the
#: cycles, a missing report or memory growth still fails.
KNOWN_CRASH_AT_EXIT = {("detector", "reset"), ("detector", "instance")}


class CrashAtExit(AssertionError):
    """The cycles ran and were reported, then the process aborted on heap corruption at exit."""


def run(fmu: Path, kind: str) -> dict:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--json", "--cycles", str(CYCLES),
                           "--kind", kind, str(fmu)], capture_output=True, text=True,
                          timeout=300)
    lines = proc.stdout.splitlines()
    if (proc.returncode == -6 and "corrupted double-linked list" in proc.stderr and lines
            and json.loads(lines[-1]).get("cycles") == CYCLES):
        raise CrashAtExit(f"{fmu.name}, {kind} cycles: {proc.stderr.strip()[-200:]}")
    assert proc.returncode == 0, f"{fmu.name}, {kind} cycles: exit code {proc.returncode}\n" \
                                 f"{proc.stderr[-2000:]}"
    return json.loads(lines[-1])


@pytest.mark.parametrize("kind", ["reset", "instance"])
@pytest.mark.parametrize("which", ["plant", "detector", "native"])
def test_many_cycles_neither_crash_nor_grow_memory(request, which, kind):
    fmu = request.getfixturevalue(f"{which}_fmu")
    if (which, kind) in KNOWN_LEAKS:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_LEAKS[(which, kind)]))
    if (which, kind) in KNOWN_CRASH_AT_EXIT:
        request.applymarker(pytest.mark.xfail(raises=CrashAtExit, strict=False,
                                              reason="intermittent heap corruption at exit (issue 18)"))
    result = run(fmu, kind)
    assert result["cycles"] == CYCLES
    assert result["growth_kb"] < MAX_GROWTH_KB, result
