"""Regenerates every generated block of docs/, or checks that the committed ones are current.

    python bench/regenerate.py                     # rerun every script, refresh docs/generated/ and docs/
    python bench/regenerate.py --check             # rerun the deterministic blocks into a temporary
                                                   # folder; exit 1 naming each block that differs
    python bench/regenerate.py --check --quick     # the CI subset (.ci/run): about 260 s of CPU
    python bench/regenerate.py --quick             # regenerate that subset, with the same commands
    python bench/regenerate.py --native            # regenerate all, the check commands where given
    python bench/regenerate.py --only paper_rig campaign_en12453 [--check]
    python bench/regenerate.py --list              # the table: block, kind, command, check command
    python bench/regenerate.py --prose-report      # numbers with a unit the prose types by hand

:data:`BLOCKS` is the one table of which command writes which file of docs/generated/. A block
is *deterministic* (activation times, counts, verdicts, tables, sizes: the same code gives the same
bytes) or *timing* (wall times, µs per step, RSS: dated by :func:`system.docs.measured_on`, with
the load). ``--check`` reruns only the deterministic ones, with the block's ``check`` command when
it has one (the same figures on the native engine, faster), and compares them with the committed
files, leaving out their provenance line (:func:`system.docs.provenance`), the
"Measured on ..." sentence and the block's ``masks`` (a wall time inside a deterministic block).

Every command runs from the repository's root in a subprocess, with ``FEEKF_GENERATED_DIR``
pointing at a temporary folder (:func:`system.docs.write_generated` writes there); a
regeneration then copies the files of the blocks asked for into docs/generated/ and refreshes the
pages (:func:`system.docs.update_docs`), so a script that fails leaves docs/ as it was. The FMUs are
built first (``python build_fmu.py``), as every script expects them in dist/.

Blocks under ``ci/`` are reduced variants for the CI subset that no page includes (their full
versions take too long for CI): ``ci/envelope_quick`` (the envelope on one seed, one refinement,
for ``envelope_defaults``) and ``ci/reliability_conditions_quick`` (10 impact-free closings and
2 + 2 impacts per condition and method, for ``reliability_conditions``).

The CI subset's cost, measured command by command on the shared 2-core host (load 7-9, so the
wall times were 4-7 times the CPU): the build, then the default campaign on the native engine
29 s of CPU, the paper rig's whole campaign on the native engine 23 s, ``ci/envelope_quick``
83-88 s, ``ci/reliability_conditions_quick`` 113 s; every part but the build runs on 2 workers,
so about 2.5 minutes of wall time on 2 idle cores.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from system.docs import (DOCS, GENERATED, OUTPUT_ENV, REVISION_ENV, blocks, revision,  # noqa: E402
                         split_provenance, update_docs)

DETERMINISTIC, TIMING = "deterministic", "timing"


@dataclass(frozen=True)
class Block:
    """How one file of docs/generated/ is made.

    command
        The command that writes it (with the other blocks of the same command), as typed from the
        repository's root; its provenance line records it.
    kind
        ``"deterministic"`` or ``"timing"``; ``--check`` reruns only the first.
    check
        A command that writes the same deterministic figures faster (the native engine and
        detector), used by ``--check`` instead of `command`.
    masks
        Regular expressions of measured figures inside a deterministic block, left out of the
        comparison (besides the "Measured on ..." sentence every block may carry).
    quick
        In the CI subset (``--quick``).
    """

    command: str
    kind: str
    check: str | None = None
    masks: tuple[str, ...] = ()
    quick: bool = False


CAMPAIGN = "python bench/bench_campaign.py"
CAMPAIGN_NATIVE = "python bench/bench_campaign.py --engine native --no-figures"
ENGINE = "python bench/bench_engine.py"
ENVELOPE = "python bench/bench_envelope.py"
PAPER_RIG = "python bench/paper_rig.py"
LONG_RUNS = "python bench/long_runs.py"
SWEEP = "python bench/record_sweep.py"
FAULTS = "python tests/test_sensor_faults.py"
RELIABILITY = "python bench/reliability_conditions.py --fresh"
WALL = r"\d+ s wall time"

#: Block name (docs/generated/NAME.md) -> how it is made.
BLOCKS: dict[str, Block] = {
    # benchmarks: timings
    "bench_plant": Block("python bench/bench_plant.py", TIMING),
    "bench_detector": Block("python bench/bench_detector.py", TIMING),
    "bench_native": Block("python bench/bench_native.py", TIMING),
    "bench_campaign": Block(CAMPAIGN, TIMING),
    "bench_sweep": Block("python bench/bench_sweep.py", TIMING),
    "bench_envelope": Block(ENVELOPE, TIMING),
    "engine": Block(ENGINE, TIMING),
    "engine_campaign": Block(ENGINE, TIMING),
    "engine_replay": Block(ENGINE, TIMING),
    "engine_against": Block("python bench/bench_engine.py --against b511093", TIMING),
    "long_runs": Block(LONG_RUNS, TIMING),
    "long_runs_trace": Block(
        "python bench/long_runs.py --trace --kind reset --cycles 2000 dist/FeekfDetector.fmu", TIMING),
    # the default campaign's tables: written by the campaign benchmark, checked on the native engine
    "campaign_activation": Block(CAMPAIGN, DETERMINISTIC, check=CAMPAIGN_NATIVE, quick=True),
    "campaign_zones": Block(CAMPAIGN, DETERMINISTIC, check=CAMPAIGN_NATIVE, quick=True),
    "campaign_false_alarms": Block(CAMPAIGN, DETERMINISTIC, check=CAMPAIGN_NATIVE, quick=True),
    "campaign_en12453": Block(CAMPAIGN, DETERMINISTIC, check=CAMPAIGN_NATIVE, quick=True),
    # the paper rig (docs/calibration.md)
    "paper_rig": Block(PAPER_RIG, DETERMINISTIC,
                       check="python bench/paper_rig.py --engine native --no-alternatives", quick=True),
    "paper_rig_alternatives": Block(PAPER_RIG, DETERMINISTIC,
                                    check="python bench/paper_rig.py --engine native --alternatives"),
    "calibrate_round_trip": Block("python bench/calibrate_round_trip.py", DETERMINISTIC,
                                  masks=(r"fitted in \d+ s",)),
    # the envelope (docs/envelope.md)
    "envelope_defaults": Block(ENVELOPE, DETERMINISTIC),
    "envelope_profiles": Block(ENVELOPE, DETERMINISTIC),
    "ci/envelope_quick": Block("python bench/bench_envelope.py --quick", DETERMINISTIC, quick=True),
    # the sweep (docs/sweep.md)
    "sweep_bandwidth": Block(SWEEP, DETERMINISTIC),
    "sweep_peak_force": Block(SWEEP, DETERMINISTIC),
    # the detector's choices (docs/detector.md)
    "tune_force": Block("python bench/tune_force.py", DETERMINISTIC),
    "tune_signature": Block("python bench/tune_signature.py", DETERMINISTIC),
    "world_changes": Block("python bench/world_changes.py --closings 20", DETERMINISTIC),
    "learning_drift": Block("python bench/learning_drift.py --closings 80", DETERMINISTIC),
    # reliability (docs/reliability.md)
    "reliability_conditions": Block(RELIABILITY, DETERMINISTIC, masks=(WALL,)),
    "ci/reliability_conditions_quick": Block(
        "python bench/reliability_conditions.py --fresh --free 10 --impacts 2 "
        "--block ci/reliability_conditions_quick", DETERMINISTIC, masks=(WALL,), quick=True),
    "reliability_weather": Block(
        "python bench/reliability_conditions.py --fresh --conditions weather_mixed --chains 4 "
        "--free 300 --impacts 10 --block reliability_weather", DETERMINISTIC, masks=(WALL,)),
    "detection_floor": Block("python bench/detection_floor.py", DETERMINISTIC),
    "sensor_faults": Block(FAULTS, DETERMINISTIC),
    "sensor_fault_scan": Block(FAULTS, DETERMINISTIC),
    "speed_slew": Block("python bench/measure_speed_slew.py", DETERMINISTIC),
    # dated scores of the tests themselves (docs/testing.md): slow, and they move with the tools
    "mutation_score": Block("python bench/mutation.py", TIMING),
    "c_faults": Block("python bench/c_faults.py", TIMING),
}

#: The blocks made from the sources, not by a script: refreshed by every run (update_docs) and
#: checked by tests/test_docs.py.
FROM_SOURCES = {"variables": "system.plant's variable table",
                "detector_variables": "feekf_fmu.variables' table"}

#: Seconds a command of the CI subset may take before it counts as failed (a hung script).
QUICK_TIMEOUT = 1200.0

MEASURED_ON = re.compile(r"Measured on \S+ on .*?not across runs\.", re.S)


class Failure(Exception):
    """A command failed: its message is one readable line."""


def normalised(name: str, text: str) -> str:
    """The text of a generated block as --check compares it: no provenance line, no measured
    parts."""
    text = split_provenance(text)[1]
    text = MEASURED_ON.sub("Measured on <date, host, load>.", text)
    for mask in BLOCKS[name].masks if name in BLOCKS else ():
        text = re.sub(mask, "<measured>", text)
    return text


def short_diff(name: str, committed: str, fresh: str, lines: int = 20) -> str:
    """The first `lines` lines of a unified diff, committed -> fresh."""
    diff = list(difflib.unified_diff(committed.splitlines(), fresh.splitlines(),
                                     f"docs/generated/{name}.md (committed)", f"{name}.md (rerun)",
                                     n=0, lineterm=""))
    more = f"\n    ... {len(diff) - lines} more diff lines" if len(diff) > lines else ""
    return "\n".join("    " + line for line in diff[:lines]) + more


def selected(only: list[str] | None, quick: bool, check: bool) -> list[str]:
    """The blocks a run handles, in table order."""
    names = list(BLOCKS)
    if only:
        unknown = [n for n in only if n not in BLOCKS]
        if unknown:
            raise Failure(f"unknown block {unknown[0]!r} (python bench/regenerate.py --list)")
        names = [n for n in names if n in only]
    if quick:
        names = [n for n in names if BLOCKS[n].quick]
    if check:
        names = [n for n in names if BLOCKS[n].kind == DETERMINISTIC]
    return names


def commands(names: list[str], fast: bool) -> dict[str, list[str]]:
    """Command -> the blocks of `names` it writes, each command once; with `fast`, a block's
    `check` command where it has one."""
    out: dict[str, list[str]] = {}
    for name in names:
        block = BLOCKS[name]
        out.setdefault((block.check or block.command) if fast else block.command, []).append(name)
    return out


def cpu_of_children() -> float:
    """User + system CPU time [s] of the finished children of this process (their own children
    included once waited for): on a shared machine the steadier figure than the wall time."""
    t = os.times()
    return t.children_user + t.children_system


def run(command: str, folder: Path, timeout: float | None = None, log=None) -> tuple[float, float]:
    """Runs `command` from the repository's root with its generated files sent to `folder`;
    returns its wall and CPU time [s]. Raises Failure with one line naming it if it fails."""
    argv = shlex.split(command)
    if argv[0] == "python":
        argv[0] = sys.executable
    env = {REVISION_ENV: revision(), **os.environ, OUTPUT_ENV: str(folder),
           "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])}
    t0, cpu0 = time.perf_counter(), cpu_of_children()
    try:
        # its own process group, so that a timeout also ends the script's worker processes
        proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=log or subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    except OSError as error:
        raise Failure(f"`{command}` could not start: {error}") from None
    try:
        _, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise Failure(f"`{command}` timed out after {timeout:.0f} s") from None
    if proc.returncode:
        last = next((line.strip() for line in reversed(stderr.splitlines()) if line.strip()),
                    "no message")
        raise Failure(f"`{command}` failed (exit {proc.returncode}): {last}")
    return time.perf_counter() - t0, cpu_of_children() - cpu0


def build(log=None) -> None:
    """The FMUs and the native engine into dist/, from the current sources."""
    run("python build_fmu.py", Path(tempfile.gettempdir()), log=log)


def regenerate(names: list[str], check: bool, timeout: float | None = None, log=None,
               out=print, keep: Path | None = None, fast: bool | None = None) -> int:
    """Runs the commands of the blocks `names`; regenerates them into docs/generated/ (and the
    pages), or with `check` compares them with the committed files. Returns the exit status: 0,
    or 1 if a block differs or a command failed. `fast` (default: `check`) runs the blocks'
    `check` commands. With `keep`, the reruns' files stay there (one folder per command,
    numbered in order)."""
    status = 0
    with tempfile.TemporaryDirectory(prefix="regenerate-") as tmp:
        if keep is not None:
            tmp = keep
        for i, (command, written) in enumerate(commands(names, check if fast is None else fast).items()):
            folder = Path(tmp) / str(i)
            out(f"== {command}  ({', '.join(written)})", flush=True)
            load = os.getloadavg()[0]
            try:
                wall, cpu = run(command, folder, timeout, log)
            except Failure as failure:
                out(f"regenerate.py: error: {failure}", flush=True)
                status = 1
                continue
            out(f"   {wall:.0f} s wall, {cpu:.0f} s CPU, load {load:.1f} at the start", flush=True)
            for name in written:
                fresh = folder / f"{name}.md"
                if not fresh.exists():
                    out(f"regenerate.py: error: `{command}` wrote no {name}.md", flush=True)
                    status = 1
                    continue
                committed = GENERATED / f"{name}.md"
                if check:
                    old = normalised(name, committed.read_text()) if committed.exists() else ""
                    new = normalised(name, fresh.read_text())
                    if old == new:
                        out(f"   {name}: same as committed", flush=True)
                    else:
                        status = 1
                        what = "differs from the committed page" if committed.exists() else \
                            "is not committed"
                        out(f"STALE {name}: docs/generated/{name}.md {what} "
                            f"(rerun: python bench/regenerate.py --only {name})", flush=True)
                        out(short_diff(name, old, new), flush=True)
                else:
                    committed.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(fresh, committed)
                    out(f"   wrote docs/generated/{name}.md", flush=True)
    if not check:
        for page in update_docs():
            out(f"   refreshed {page.relative_to(REPO)}", flush=True)
    return status


def listing() -> str:
    rows = [f"{'block':34s} {'kind':13s} {'quick':5s} command  [check command]"]
    for name, b in BLOCKS.items():
        extra = f"  [--check: {b.check}]" if b.check else ""
        rows.append(f"{name:34s} {b.kind:13s} {'yes' if b.quick else '':5s} {b.command}{extra}")
    rows += [f"{name:34s} {'from sources':13s} {'':5s} {what} (python -m system.docs)"
             for name, what in FROM_SOURCES.items()]
    return "\n".join(rows)


# ------------------------------------------------------------------------------ the prose's numbers

#: Units a figure of the prose carries (longest first, so "mm" is not read as "m").
UNITS = ("N.s/m", "N.m/A", "N.m", "N/m", "rad/s2", "rad/s", "m/s2", "m/s", "kg.m2", "kg", "mm",
         "ms", "µs", "us", "ns", "MB", "kB", "GB", "Hz", "min", "deg", "°", "%", "mA", "km", "m",
         "s", "N", "A", "V", "W", "h", "B")
_NUMBER = r"\d{1,3}(?:[ \u202f\u00a0]\d{3})+(?!\d)|\d+(?:\.\d+)?"
_UNIT = "|".join(re.escape(u) for u in UNITS)
#: A figure: a number (or a range, or a mean ± std) followed by a unit.
FIGURE = re.compile(
    rf"(?<![\w.])(?<![eE][-+])(?P<a>{_NUMBER})(?:(?:\s?(?P<sep>±|-|–|/)\s?|\s(?P<to>to)\s)(?P<b>{_NUMBER}))?"
    rf"\s?(?P<unit>{_UNIT})"
    r"(?![\w/])")
_TOKEN = re.compile(rf"(?<![\w.])(?:{_NUMBER})(?![\d])")

#: The paper's figures (Tables 1 and 2: mean ± std [ms]).
PAPER_FIGURES = {("34", "3"), ("22", "3"), ("186", "20"), ("66", "15"), ("386", "6"), ("193", "8")}
#: EN 12453's limits and EN 12445's measuring points and instrument rate, as the docs quote them.
STANDARD = {(400.0, "N"), (1400.0, "N"), (150.0, "N"), (0.75, "s"), (25.0, "N"), (5.0, "s"),
            (500.0, "mm"), (300.0, "mm"), (50.0, "mm"), (0.5, "m"), (0.3, "m"), (0.05, "m"),
            (200.0, "Hz")}
_SCALE = {"ms": ("s", 1e-3), "µs": ("s", 1e-6), "us": ("s", 1e-6), "ns": ("s", 1e-9),
          "mm": ("m", 1e-3), "km": ("m", 1e3), "mA": ("A", 1e-3), "min": ("s", 60.0)}


def _value(token: str) -> float:
    return float(re.sub(r"[ \u202f\u00a0]", "", token))


def _si(value: float, unit: str) -> tuple[float, str]:
    base, scale = _SCALE.get(unit, (unit, 1.0))
    return value * scale, base


def defaults() -> set[tuple[float, str]]:
    """(value in SI, unit) of every parameter default of the plant and the detector."""
    from feekf_fmu.variables import VARIABLES as DETECTOR
    from system.plant import PARAMETERS

    out = set()
    rows = [(v.unit, v.start) for v in PARAMETERS] + [(row[3], row[5]) for row in DETECTOR]
    for unit, start in rows:
        if isinstance(start, (int, float)) and not isinstance(start, bool) and unit:
            out.add((round(float(start), 12), unit))
    return out


#: Standard gravity [m/s2], the plant's (GRAVITY in fmu_src/GatePlant/model.c).
G = 9.80665


def rig_constants() -> set[tuple[float, str]]:
    """(value, unit) of the forces and currents that follow from the plant's defaults alone, as
    the docs round them: the Coulomb level mu_roll m g and the breakaway breakaway_ratio times it
    [N, whole], and the drive current one newton of world force shifts at cruise, for the +-200 N
    stress case [A, 2 decimals]."""
    from system.plant import PARAMETERS

    p = {v.name: v.start for v in PARAMETERS}
    coulomb = p["mu_roll"] * p["m_leaf"] * G
    tau = p["r_pinion"] / p["gear_ratio"]
    shift = 200.0 * tau / (p["efficiency"] * p["K_t"])
    return {(float(round(coulomb)), "N"), (float(round(p["breakaway_ratio"] * coulomb)), "N"),
            (round(shift, 2), "A"), (-round(shift, 2), "A")}


def condition_inputs() -> set[tuple[float, str]]:
    """(value, unit) of the plant settings of `feekf reliability --conditions`'s step changes
    (system.reliability.CONDITIONS: the stress pushes, the gusts, the drag zone, the winds, the
    changed speed and mass), with the plant table's units: inputs of a study, not its results."""
    from system.plant import PARAMETERS
    from system.reliability import CONDITIONS

    units = {v.name: v.unit for v in PARAMETERS}
    out = set()
    for c in CONDITIONS:
        for name, value in c.plant.items():
            if units.get(name) and units[name] != "1":
                out.add((round(float(value), 12), units[name]))
                out.add((round(abs(float(value)), 12), units[name]))
    return out


def _is_constant(value: float, unit: str, allowed: set) -> bool:
    """Whether `value` [unit] is one of the `allowed` (value, unit), in any prefix of the unit."""
    si, base = _si(value, unit)
    for v, u in allowed:
        v_si, v_base = _si(v, u)
        if v_base == base and abs(si - v_si) <= 1e-9 * max(1.0, abs(v_si)):
            return True
    return False


def prose_figures(text: str):
    """(line number, figure) of every number with a unit outside the generated blocks, fenced
    code and HTML comments of a Markdown text."""
    keep = []
    inside = fence = False
    for number, line in enumerate(text.splitlines(), 1):
        if line.startswith("<!-- generated:"):
            inside = True
        if line.lstrip().startswith("```"):
            fence = not fence
            continue
        if not inside and not fence:
            keep.append((number, re.sub(r"<!--.*?-->", "", line)))
        if inside and "<!-- end generated -->" in line:
            inside = False
    for number, line in keep:
        for m in FIGURE.finditer(line):
            yield number, m


def offenders(path: Path, allowed: set | None = None) -> list[tuple[int, str]]:
    """(line, figure) of the numbers with a unit in the prose of `path` that no generated block of
    the same page holds and that are no allow-listed constant (the paper's figures, EN 12453's
    limits, a parameter default, a force or current that follows from the plant's defaults
    alone, an input of the reliability conditions)."""
    allowed = (STANDARD | defaults() | rig_constants() | condition_inputs()) if allowed is None \
        else allowed
    text = path.read_text()
    tokens = set()
    pairs = set()
    for _, content in blocks(text):
        found = [_value(t) for t in _TOKEN.findall(split_provenance(content)[1])]
        tokens.update(found)
        pairs.update((_value(a), _value(b)) for a, b in
                     re.findall(rf"({_NUMBER})\s?±\s?({_NUMBER})", content))
    out = []
    for line, m in prose_figures(text):
        a, b, sep, unit = m["a"], m["b"], m["sep"], m["unit"]
        if sep == "±" and b is not None:
            ok = (a, b) in PAPER_FIGURES or (_value(a), _value(b)) in pairs
        else:
            numbers = [a] + ([b] if b is not None else [])
            ok = all(_value(n) in tokens or _is_constant(_value(n), unit, allowed) for n in numbers)
        if not ok:
            out.append((line, m.group(0)))
    return out


def prose_pages() -> list[Path]:
    return [REPO / "README.md", *sorted(DOCS.glob("*.md"))]


def prose_report(out=print) -> int:
    """Prints the offending figures per page; returns their total."""
    total = 0
    for page in prose_pages():
        found = offenders(page)
        total += len(found)
        out(f"{page.relative_to(REPO)}: {len(found)} figure(s) typed by hand")
        for line, figure in found:
            out(f"    {line}: {figure}")
    out(f"total: {total}")
    return total


# ------------------------------------------------------------------------------ command line

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="rerun the deterministic blocks into a temporary folder and exit 1 "
                             "if one differs from the committed page (timings are left out)")
    parser.add_argument("--quick", "--ci", action="store_true", dest="quick",
                        help="only the CI subset (marked 'yes' by --list)")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="only these blocks")
    parser.add_argument("--native", action="store_true",
                        help="regenerate with each block's check command where it has one (the "
                             "native engine and detector: the same figures, in a fraction of the "
                             "time); the provenance line records the command that ran")
    parser.add_argument("--list", action="store_true", help="print the table and exit")
    parser.add_argument("--prose-report", action="store_true",
                        help="print the numbers with a unit typed in the prose, per page")
    parser.add_argument("--no-build", action="store_true", help="use the FMUs already in dist/")
    parser.add_argument("--timeout", type=float,
                        help=f"seconds per command (default: none; {QUICK_TIMEOUT:.0f} with --quick)")
    parser.add_argument("--log", type=Path, help="append the commands' standard output here")
    parser.add_argument("--keep", type=Path, metavar="DIR",
                        help="leave the reruns' files in DIR (one folder per command) to compare")
    args = parser.parse_args(argv)
    if args.timeout is None and args.quick:
        args.timeout = QUICK_TIMEOUT  # CI: a hung script fails the job with its name
    if args.list:
        print(listing())
        return 0
    if args.prose_report:
        prose_report()
        return 0
    t0, cpu0, load = time.perf_counter(), cpu_of_children(), os.getloadavg()[0]
    os.environ.setdefault(REVISION_ENV, revision())  # the tree the run starts on, for every block
    try:
        names = selected(args.only, args.quick, args.check)
        if not names:
            raise Failure("no block selected")
        log = open(args.log, "a") if args.log else None
        try:
            if not args.no_build:
                build(log)
            status = regenerate(names, args.check, args.timeout, log, keep=args.keep,
                                fast=args.check or args.quick or args.native)
        finally:
            if log:
                log.close()
    except Failure as failure:
        print(f"regenerate.py: error: {failure}", file=sys.stderr)
        return 1
    cost = (f"{time.perf_counter() - t0:.0f} s wall, {cpu_of_children() - cpu0:.0f} s CPU, "
            f"load {load:.1f} at the start")
    if args.check:
        verdict = "every one as committed" if status == 0 else "some differ or failed (above)"
        print(f"checked {len(names)} deterministic block(s) in {cost}: {verdict}")
    else:
        print(f"regenerated {len(names)} block(s) in {cost}"
              + ("" if status == 0 else ": some command failed (above)"))
    return status


if __name__ == "__main__":
    sys.exit(main())
