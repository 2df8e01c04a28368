"""Benchmark of the two engines (system/batch.py): per-step cost, default campaign, reliability.

    python bench/bench_engine.py [--skip-alternatives] [--skip-reliability] [--reliability-fmpy]
                                 [--skip-pythonfmu-campaign] [--campaign-only | --replay-only]
    python bench/bench_engine.py --against REV   # the native campaign before (REV) and after

In one run, on FMUs built here:

* per 1 ms step, whole closings (GateSystem.run: start values, initialisation, the loop,
  termination) divided by their communication points, in CPU time of the process (the closings
  run in its one thread), best of 3 over the same 3 detect-mode
  closings on an armed signature: fmpy + pythonfmu detector, fmpy + native detector, native
  engine (+ native detector), and the native engine's C loop alone;
* the existing masters on the same two C FMUs (dist/GateSystem.ssp): libcosim (libcosimpy), Ecos
  (ecospy) and fmpy's simulate_ssp, per step from a 17 s run minus a 1 s run (best of 5, the
  two in turn);
* the default campaign's wall and CPU time with each engine (run_campaign, figures included;
  the native engine's runs best of 3, also without the figures and end to end through the
  CLI), and the CPU time of its parts on the native engine, one after the other (the start-up,
  the learning's recordings and replay, the detect-mode closings' C loops, starts, metrics and
  the rest, the figures, the files): the least wall time two idle cores allow; and the
  campaign that the native engine's 5 s target was set on (TARGET_CAMPAIGN), on the native engine, with
  every campaign's closings, simulated time and simulated steps per wall second
  (``--campaign-only`` runs this part alone);
* with ``--against REV`` only: ``feekf campaign --engine native`` end to end on the tree of a
  git revision and on this one, in turn, their runs.csv compared;
* ``feekf reliability`` on its defaults with the native engine (and with fmpy if asked: about
  9 minutes);
* detector-parameter sweeps by replay (system.simulation.TraceCache), learning once
  (system.sweep.LearnedSignatures): 1 and 10 k_feekf points
  on the native engine, on one worker and on every core (``--replay-only`` runs this part alone).

Every figure of wall time comes with the CPU time (user + sys, workers included) and the load
average at its start: the machine is shared, and under load the CPU time is the steadier one.

Prints the figures and writes docs/generated/engine.md, engine_campaign.md and
engine_replay.md (included in docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feekf_fmu import params  # noqa: E402
from system.batch import build_batch_engine  # noqa: E402
from system.build.registry import build_detector, build_detector_native, build_plant  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.scenario import Scenario  # noqa: E402
from system.simulation import GateSystem  # noqa: E402

REPEATS = 3
ALTERNATIVE_REPEATS = 5
CAMPAIGN_REPEATS = 3
CLOSINGS = [Scenario(impact="none", seed=900), Scenario(impact="none", seed=901),
            Scenario(impact="stiff", seed=902, x_obstacle=1.5, after_contact=1.0)]


def per_step(plant: Path, detector: Path, engine: str, signature: Path) -> tuple[float, float]:
    """Seconds per communication point of whole closings, and of the C loop alone (native), in
    CPU time of this process: every engine runs a closing in this one thread, and on a shared
    machine the wall time of a niced benchmark counts the other jobs' time slices too."""
    values = {"mode": params.MODE_DETECT, "signature_file": str(signature)}
    best, best_loop = float("inf"), float("inf")
    with GateSystem(plant, detector, engine=engine) as system:
        system.run(CLOSINGS[0], values)  # the signature parsed once, as in a campaign
        loop = [0.0]
        if system._batch:
            run = system._batch.run

            def timed(*args):
                t0 = time.process_time()
                rows = run(*args)
                loop[0] += time.process_time() - t0
                return rows

            system._batch.run = timed
        for _ in range(REPEATS):
            loop[0], steps = 0.0, 0
            t0 = time.process_time()
            for scenario in CLOSINGS:
                steps += len(system.run(scenario, values))
            best = min(best, (time.process_time() - t0) / steps)
            best_loop = min(best_loop, loop[0] / steps)
    return best, best_loop


def alternatives(ssp: Path) -> dict[str, float]:
    """Seconds per step of libcosim, Ecos and fmpy's SSP master on the two C FMUs."""
    from system.ssp import run_ecos, run_fmpy, run_libcosim

    out = {}
    for name, run in (("libcosim (libcosimpy 0.0.6)", run_libcosim), ("Ecos (ecospy)", run_ecos),
                      ("fmpy simulate_ssp", run_fmpy)):
        # the two lengths in turn, so that a burst of load on a shared machine hits both, and
        # more repeats than elsewhere: the per-step figure is a difference of two wall times
        wall = {1.0: float("inf"), 17.0: float("inf")}
        for _ in range(ALTERNATIVE_REPEATS):
            for stop in wall:
                t0 = time.perf_counter()
                run(ssp, stop)
                wall[stop] = min(wall[stop], time.perf_counter() - t0)
        out[name] = (wall[17.0] - wall[1.0]) / 16000
    return out


class Timed:
    """Wall time, CPU time (user + sys of this process and of the children it waited for, e.g.
    a process pool's workers) and the 1-minute load average at the start of a block."""

    def __enter__(self):
        self.load = os.getloadavg()[0]
        self._times, self._t0 = os.times(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self._t0
        t = os.times()
        self.cpu = sum(getattr(t, f) - getattr(self._times, f)
                       for f in ("user", "system", "children_user", "children_system"))


#: The campaign that the native engine's 5 s target was set on, "about 35-40 s" on fmpy then: 199
#: closings, 2 953 s simulated (the campaign table of commit 87de2b5), before the zones of the
#: travel and the EN 12453 cases at the closing edge joined the default campaign. Today's code
#: runs it with these settings, and 8 closed-loop runs more (the fourth method's).
TARGET_CAMPAIGN = {"zones": False, "en12453_before_closed": (0.5, 0.3, 0.05), "en12453_repetitions": 1}


def campaign_wall(plant: Path, detector: Path, engine: str, figures: bool = True,
                  repeats: int = 1, settings: dict | None = None) -> Timed:
    """The default campaign (figures included unless `figures` is false; other CampaignConfig
    `settings` if given) with `engine`, timed; the run of least wall time of `repeats`, with
    its closings and simulated time [s]."""
    import csv

    from system.campaign import CampaignConfig, run_campaign

    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix=f"bench-engine-{engine}-") as out:
            with Timed() as timed:
                run_campaign(CampaignConfig(engine=engine, figures=figures, **(settings or {})),
                             Path(out), plant, detector, progress=False)
            with open(Path(out) / "runs.csv", newline="") as f:
                rows = list(csv.DictReader(f))
        timed.closings, timed.simulated = len(rows), sum(float(r["t_end"]) for r in rows)
        runs.append(timed)
    return min(runs, key=lambda t: t.wall)


def campaign_cli(dist: Path, repeats: int = 1) -> Timed:
    """``feekf campaign --engine native`` end to end in a fresh process (the interpreter's
    start, the imports, the FMUs of `dist`), timed; the run of least wall time of `repeats`."""
    import subprocess

    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bench-engine-cli-") as out, Timed() as timed:
            subprocess.run([sys.executable, "-m", "system.cli", "--dist", str(dist), "campaign",
                            "--engine", "native", "--quiet", "--output", out], check=True,
                           stdout=subprocess.DEVNULL, cwd=Path(__file__).resolve().parents[1])
        runs.append(timed)
    return min(runs, key=lambda t: t.wall)


def charged(function, account: dict, part: str):
    """`function`, adding the CPU time [s] of each of its calls to ``account[part]``."""
    def wrapper(*args, **kwargs):
        t0 = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            account[part] += time.process_time() - t0
    return wrapper


def startup_cpu() -> float:
    """CPU time [s] of the interpreter's start and the campaign verb's imports, as `feekf
    campaign` pays them (a fresh process importing system.cli and system.campaign)."""
    import subprocess

    before = os.times()
    subprocess.run([sys.executable, "-c", "import system.cli, system.campaign"], check=True,
                   cwd=Path(__file__).resolve().parents[1])
    after = os.times()
    return (after.children_user - before.children_user) + (after.children_system
                                                           - before.children_system)


#: the parts of the default campaign's CPU time (campaign_budget), in the order it spends them
LEARN_RECORD = "learning: the plants recorded (on the workers, in parallel)"
LEARN_REPLAY = "learning: the detector replayed in order, the signature written"
C_LOOPS = "detect-mode closings: their C loops"
STARTS = "detect-mode closings: start values, reset and initialisation"
METRICS = "detect-mode closings: metrics (closing_metrics)"
REST = "detect-mode closings: the rest (termination, records)"
FIGURES = "figures and example CSVs (matplotlib's import included)"
OUTPUT = "runs.csv and summary.md"
STARTUP = "interpreter start and imports of `feekf campaign`"


def campaign_budget(plant: Path, detector: Path) -> tuple[int, dict[str, float]]:
    """The default campaign's closings and the CPU time [s] of its parts, run one after the other
    in this process (native engine) as run_campaign runs them: the learning closings' plants
    recorded, then their detector replayed in order; the detect-mode closings (their C loops,
    start values with reset and initialisation, metrics, the rest); the figures and example
    CSVs; runs.csv and summary.md; and a fresh interpreter's start with the verb's imports.
    Their sum over the cores is the least wall time of the campaign."""
    from system.atomic import write_rows
    from system.batch import BatchEngine
    from system.campaign import (DETECT_PHASES, CampaignConfig, closing_metrics, learn_signature,
                                 plan, summarise, write_examples)
    from system.fmu_host import FmuHost
    from system.simulation import TraceCache

    budget = dict.fromkeys([STARTUP, LEARN_RECORD, LEARN_REPLAY, C_LOOPS, STARTS, METRICS,
                            REST, FIGURES, OUTPUT], 0.0)
    budget[STARTUP] = startup_cpu()
    spent = {"loop": 0.0, "start": 0.0}
    run, start = BatchEngine.run, FmuHost.start

    def timed(function, part):
        return charged(function, spent, part)

    config = CampaignConfig(engine="native")
    with tempfile.TemporaryDirectory(prefix="bench-budget-") as tmp, \
            GateSystem(plant, detector, engine="native") as system:
        signature = Path(tmp) / "signature.json"
        runs = plan(config, signature)
        traces = TraceCache()
        t0 = time.process_time()
        for scenario, _ in runs["learn"]:
            traces.add(scenario, system.record(scenario))
        budget[LEARN_RECORD] = time.process_time() - t0
        t0 = time.process_time()
        rows = learn_signature(system, runs, signature, traces=traces)
        budget[LEARN_REPLAY] = time.process_time() - t0
        BatchEngine.run, FmuHost.start = timed(run, "loop"), timed(start, "start")
        try:
            closings = [(phase, task) for phase in DETECT_PHASES for task in runs[phase]]
            t0, metrics = time.process_time(), 0.0
            for phase, (scenario, values) in closings:
                result = system.run(scenario, values)
                t1 = time.process_time()
                rows.append({"phase": phase, **closing_metrics(scenario, result)})
                metrics += time.process_time() - t1
            whole = time.process_time() - t0
        finally:
            BatchEngine.run, FmuHost.start = run, start
        budget[C_LOOPS], budget[STARTS], budget[METRICS] = spent["loop"], spent["start"], metrics
        budget[REST] = whole - spent["loop"] - spent["start"] - metrics
        t0 = time.process_time()
        write_examples(system, runs, Path(tmp))
        budget[FIGURES] = time.process_time() - t0
        t0 = time.process_time()
        write_rows(Path(tmp) / "runs.csv", rows)
        (Path(tmp) / "summary.md").write_text(summarise(rows, config, 1.0))
        budget[OUTPUT] = time.process_time() - t0
    return len(rows), budget


def reliability_wall(plant: Path, detector: Path, engine: str) -> Timed:
    from system.reliability import ReliabilityConfig, run_reliability

    with tempfile.TemporaryDirectory(prefix=f"bench-reliability-{engine}-") as out, Timed() as t:
        run_reliability(ReliabilityConfig(engine=engine), Path(out), plant, detector,
                        progress=False, log=lambda line: None)
    return t


def point_budget(plant: Path, detector: Path) -> tuple[int, dict[str, float]]:
    """The CPU time [s] of one replayed point of the 10-point k_feekf sweep, part by part, in
    this process: the second point, the first having recorded the plant traces."""
    from system import sweep as sweeps
    from system.batch import BatchEngine
    from system.campaign import run_in_process
    from system.fmu_host import FmuHost

    parts = {"the learning phase, reused from the first point (its rows, the signature file "
             "copied)": 0.0,
             "detector terminate": 0.0,
             "start values, reset and initialisation": 0.0,
             "the detector's C loop on the recordings": 0.0}
    names = list(parts)[1:]

    def timed(function, part):
        return charged(function, parts, part)

    config = sweeps.SweepConfig(detector={"k_feekf": (4.0, 4.5)}, en12453=(), engine="native")
    originals = FmuHost.terminate, FmuHost.start, BatchEngine.replay
    from system.simulation import TraceCache

    traces, learned = TraceCache(), sweeps.LearnedSignatures()
    learn = sweeps.LearnedSignatures.learn
    with GateSystem(plant, detector, engine="native") as system:
        try:
            for n, point in enumerate(config.points()):
                if n == 1:
                    sweeps.LearnedSignatures.learn = timed(learn, list(parts)[0])
                    FmuHost.start = timed(originals[1], names[1])
                    BatchEngine.replay = timed(originals[2], names[2])
                    detector_terminate = timed(system.detector.terminate, names[0])
                    system.detector.terminate = detector_terminate
                with tempfile.TemporaryDirectory(prefix="bench-point-") as tmp:
                    t0 = time.process_time()
                    rows = run_in_process(config.campaign(point), system, Path(tmp), traces,
                                          learned)
                    total = time.process_time() - t0
        finally:
            FmuHost.terminate, FmuHost.start, BatchEngine.replay = originals
            sweeps.LearnedSignatures.learn = learn
    parts["the rest (Python: plan, metrics, records)"] = total - sum(parts.values())
    parts["the point"] = total
    return len(rows), parts


def replay_sweeps(plant: Path, detector: Path, header: str) -> str:
    """1-point and 10-point k_feekf sweeps by replay (native engine) on one worker and on every
    core, and the 10-point sweep without replay on one worker: wall, CPU, load; the Markdown
    table."""
    from system import sweep as sweeps
    from system.simulation import TraceCache

    def timed(points: int, workers: int, replay: bool = True) -> Timed:
        config = sweeps.SweepConfig(
            detector={"k_feekf": tuple(4.0 + 0.5 * i for i in range(points))}, en12453=(),
            workers=workers, engine="native")
        original = TraceCache.simulate
        if not replay:  # every closing co-simulated, for the comparison
            TraceCache.simulate = lambda self, system, scenario, values=None: system.run(
                scenario, values)
        try:
            with tempfile.TemporaryDirectory(prefix="bench-replay-") as out, Timed() as t:
                sweeps.run_sweep(config, Path(out), plant, detector, progress=False,
                                 log=lambda line: None)
            return t
        finally:
            TraceCache.simulate = original

    cores = os.cpu_count() or 1
    runs = {}
    for workers in sorted({1, cores}):
        runs[f"1 point, by replay, {workers} worker(s)"] = one = timed(1, workers)
        runs[f"10 points, by replay, {workers} worker(s)"] = ten = timed(10, workers)
        print(f"detector sweep by replay on {workers} worker(s): 1 point {one.wall:.1f} s, 10 "
              f"points {ten.wall:.1f} s ({ten.wall / one.wall:.2f}x wall, "
              f"{ten.cpu / one.cpu:.2f}x CPU)", flush=True)
    runs["10 points, every closing co-simulated, 1 worker(s)"] = timed(10, 1, replay=False)
    closings, parts = point_budget(plant, detector)
    lines = [
        f"`python bench/bench_engine.py --replay-only` (k_feekf sweeps on the sweep defaults: 15 "
        f"learning, 20 validation, 10 + 10 impact closings per point, no closed-loop runs; native "
        f"engine; the same run; CPU = user + sys of the process and its workers; ratios to the "
        f"1-point sweep on as many workers). {header}", "",
        "| detector sweep | wall [s] | CPU [s] | load at start | wall / 1 point | CPU / 1 point |",
        "|---|---:|---:|---:|---:|---:|"]
    for name, t in runs.items():
        base = runs[f"1 point, by replay, {name.rsplit(', ', 1)[1]}"]
        lines.append(f"| {name} | {t.wall:.2f} | {t.cpu:.2f} | {t.load:.2f} | "
                     f"{t.wall / base.wall:.2f} | {t.cpu / base.cpu:.2f} |")
    lines += ["", f"| one replayed point ({closings} closings), in one process | CPU [ms] | "
              "per closing [ms] |", "|---|---:|---:|"]
    lines += [f"| {name} | {t * 1e3:.0f} | {t * 1e3 / closings:.2f} |" for name, t in parts.items()]
    targets = {f"{w} worker(s)": runs[f"10 points, by replay, {w} worker(s)"].wall
               / runs[f"1 point, by replay, {w} worker(s)"].wall for w in sorted({1, cores})}
    lines += ["", "Target of the native engine, a 10-point sweep in at most 2 times a 1-point sweep's wall "
              "time: " + "; ".join(f"{name} {ratio:.2f} ({'met' if ratio <= 2 else 'not met'})"
                                   for name, ratio in targets.items()) + "."]
    return "\n".join(lines) + "\n"


def against(revision: str, repeats: int = 3) -> str:
    """``feekf campaign --engine native`` end to end on the tree of `revision` (git archive into
    a temporary folder, its FMUs built there) and on this one, in turn `repeats` times, with
    their runs.csv compared byte for byte: the Markdown table of the medians."""
    import statistics
    import subprocess

    here = Path(__file__).resolve().parents[1]
    trees, timed, outputs = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-against-") as tmp:
        before = Path(tmp) / "tree"
        before.mkdir()
        archive = subprocess.run(["git", "-C", str(here), "archive", revision], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(before)], input=archive, check=True)
        trees = {f"`{revision}`": before, "this tree": here}
        for name, tree in trees.items():
            subprocess.run([sys.executable, "build_fmu.py"], cwd=tree, check=True,
                           capture_output=True, env={**os.environ, "PYTHONPATH": str(tree)})
            timed[name] = []
        for _ in range(repeats):
            for name, tree in trees.items():
                out = Path(tmp) / f"out-{len(timed[name])}-{tree.name}"
                with Timed() as t:
                    subprocess.run([sys.executable, "-m", "system.cli", "--dist",
                                    str(tree / "dist"), "campaign", "--engine", "native",
                                    "--quiet", "--output", str(out)], cwd=tree, check=True,
                                   stdout=subprocess.DEVNULL,
                                   env={**os.environ, "PYTHONPATH": str(tree)})
                timed[name].append(t)
                outputs.setdefault(name, (out / "runs.csv").read_bytes())
    same = len(set(outputs.values())) == 1
    lines = [f"`python bench/bench_engine.py --against {revision}` (`feekf campaign --engine "
             f"native` end to end, the two trees in turn, {repeats} runs each; medians; CPU = "
             f"user + sys of the process and its workers). {measured_on()}", "",
             "| tree | wall [s] | CPU [s] | load at the starts |", "|---|---:|---:|---:|"]
    for name, runs in timed.items():
        lines.append(f"| {name} | {statistics.median(t.wall for t in runs):.1f} | "
                     f"{statistics.median(t.cpu for t in runs):.1f} | "
                     f"{min(t.load for t in runs):.1f} to {max(t.load for t in runs):.1f} |")
    lines += ["", f"runs.csv of the two trees: {'byte for byte the same' if same else 'DIFFERENT'}."]
    return "\n".join(lines) + "\n"


def campaign_table(dist: Path, plant: Path, native: Path, python: Path, header: str,
                   with_default: bool = True) -> tuple[str, str]:
    """The default campaign on each engine (the native engine's runs best of CAMPAIGN_REPEATS,
    and end to end through the CLI) and the CPU time of its parts: the Markdown table, and the
    verdict on the 5 s target."""
    cases = [("fmpy + native detector", native, "fmpy", True, 1),
             ("native engine", native, "native", True, CAMPAIGN_REPEATS),
             ("native engine, `--no-figures`", native, "native", False, CAMPAIGN_REPEATS)]
    if with_default:
        cases.insert(0, ("fmpy + pythonfmu detector (the reference, --engine fmpy)", python, "fmpy",
                         True, 1))
    campaigns = {}
    for name, detector, engine, figures, repeats in cases:
        campaigns[name] = campaign_wall(plant, detector, engine, figures, repeats)
        print(f"default campaign, {name}: {campaigns[name].wall:.1f} s wall, "
              f"{campaigns[name].cpu:.1f} s CPU", flush=True)
    cli = "`feekf campaign --engine native`, end to end (a new process)"
    campaigns[cli] = campaign_cli(dist, CAMPAIGN_REPEATS)
    print(f"default campaign, {cli}: {campaigns[cli].wall:.1f} s", flush=True)
    closings, budget = campaign_budget(plant, native)
    for name, t in budget.items():
        print(f"default campaign, CPU of {name}: {t:.2f} s", flush=True)
    cores = os.cpu_count() or 1
    # what waits for what: the learning's replay waits for its recordings, the parallel phase
    # (with the figures beside it) for the signature, the files for the parallel phase
    parallel = sum(budget[k] for k in (C_LOOPS, STARTS, METRICS, REST, FIGURES))
    floor = (budget[STARTUP] + budget[LEARN_RECORD] / cores + budget[LEARN_REPLAY]
             + parallel / cores + budget[OUTPUT])
    bare = floor - budget[FIGURES] / cores
    base = campaigns[cases[0][0]]
    lines = [f"`python bench/bench_engine.py` (or `--campaign-only`; the native engine's rows "
             f"best of {CAMPAIGN_REPEATS} runs; CPU = user + sys of the process and its "
             f"workers; {cores} workers). {header}", "",
             f"| default campaign ({closings} closings, figures included) | wall [s] | CPU [s] | "
             f"load at start | wall speed-up over {cases[0][0].split(' (')[0]} |",
             "|---|---:|---:|---:|---:|"]
    lines += [f"| {name} | {t.wall:.1f} | {t.cpu:.1f} | {t.load:.2f} | {base.wall / t.wall:.1f} |"
              for name, t in campaigns.items()]
    lines += ["", "| the default campaign's CPU, native engine, its parts one after the other in "
              "one process | CPU [s] |", "|---|---:|"]
    lines += [f"| {name} | {t:.2f} |" for name, t in budget.items()]
    lines += [f"| sum | {sum(budget.values()):.2f} |",
              f"| the least wall time on {cores} cores of this speed (start-up, the recordings / {cores}, "
              f"the learning's replay, the parallel phase / {cores}, the files) | {floor:.2f} |",
              f"| the same without the figures (`--no-figures`) | {bare:.2f} |"]
    campaign = campaigns["native engine"]
    then = campaign_wall(plant, native, "native", True, CAMPAIGN_REPEATS, TARGET_CAMPAIGN)
    print(f"the campaign of the 5 s target's day, native engine: {then.wall:.1f} s wall, "
          f"{then.cpu:.1f} s CPU", flush=True)
    lines += ["", "| native engine, figures included | closings | simulated [s] | wall [s] | "
              "CPU [s] | load at start | simulated steps per wall second |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {name} | {t.closings} | {t.simulated:.0f} | {t.wall:.1f} | {t.cpu:.1f} | "
              f"{t.load:.2f} | {t.simulated / params.TS / t.wall / 1e6:.2f} M |"
              for name, t in (("the default campaign", campaign),
                              ("the campaign of the 5 s target's day (no zones; EN 12453 at 1.5 m and "
                               "0.5, 0.3, 0.05 m before closed)", then))]
    verdict = (f"the default campaign on the native engine in at most 5 s: {campaign.wall:.1f} s "
               f"at a load of {campaign.load:.1f} ({'met' if campaign.wall <= 5 else 'not met'}; "
               f"its parts need at least {floor:.1f} s on {cores} cores); the campaign the "
               f"target was set on, {then.closings} closings: {then.wall:.1f} s "
               f"({'met' if then.wall <= 5 else 'not met'})")
    lines += ["", f"Target of the native engine in this run: {verdict}."]
    return "\n".join(lines) + "\n", verdict


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-alternatives", action="store_true")
    parser.add_argument("--skip-reliability", action="store_true")
    parser.add_argument("--reliability-fmpy", action="store_true",
                        help="also time feekf reliability with the fmpy engine (about 9 min)")
    parser.add_argument("--replay-only", action="store_true",
                        help="only the detector sweeps by replay (docs/generated/engine_replay.md)")
    parser.add_argument("--campaign-only", action="store_true",
                        help="only the default campaign (docs/generated/engine_campaign.md)")
    parser.add_argument("--skip-pythonfmu-campaign", action="store_true",
                        help="leave out the campaign on fmpy + pythonfmu (about 3 minutes)")
    parser.add_argument("--against", metavar="REV",
                        help="only `feekf campaign --engine native` on the tree of git revision "
                             "REV and on this one, in turn (docs/generated/engine_against.md)")
    args = parser.parse_args()
    header = measured_on()
    def alone(block: str, make) -> int:
        """One part of the benchmark alone: `make(dist)`, on FMUs it builds into a temporary
        `dist`, gives the table of docs/generated/<block>.md."""
        with tempfile.TemporaryDirectory(prefix="bench-engine-") as tmp:
            text = make(Path(tmp) / "dist")
        write_generated(block, text)
        print(text)
        return 0

    def campaign_only(dist):
        plant, native = build_plant(dist), build_detector_native(dist)
        python = None if args.skip_pythonfmu_campaign else build_detector(dist)
        build_batch_engine(dist)
        return campaign_table(dist, plant, native, python, header,
                              not args.skip_pythonfmu_campaign)[0]

    def replay_only(dist):
        plant, native = build_plant(dist), build_detector_native(dist)
        build_batch_engine(dist)
        return replay_sweeps(plant, native, header)

    if args.against:
        return alone("engine_against", lambda dist: against(args.against))
    if args.campaign_only:
        return alone("engine_campaign", campaign_only)
    if args.replay_only:
        return alone("engine_replay", replay_only)
    us = 1e6
    with tempfile.TemporaryDirectory(prefix="bench-engine-") as tmp:
        dist = Path(tmp) / "dist"
        plant, native, python = build_plant(dist), build_detector_native(dist), build_detector(dist)
        build_batch_engine(dist)
        signature = Path(tmp) / "signature.json"
        with GateSystem(plant, native, engine="native") as system:
            for seed in range(700, 700 + params.N_MIN):
                system.run(Scenario(impact="none", seed=seed),
                           {"mode": params.MODE_LEARN, "signature_file": str(signature)})
        steps = {"fmpy + pythonfmu detector": per_step(plant, python, "fmpy", signature)[0],
                 "fmpy + native detector": per_step(plant, native, "fmpy", signature)[0]}
        whole, loop = per_step(plant, native, "native", signature)
        steps["native engine (+ native detector)"] = whole
        steps["native engine: the C loop alone"] = loop
        for name, t in steps.items():
            print(f"{name}: {t * us:.2f} us/step", flush=True)
        others = {}
        if not args.skip_alternatives:
            from system.ssp import build_ssp

            ssp = build_ssp(dist)  # the native detector, learn mode: a closing with no file read
            others = alternatives(ssp)
            for name, t in others.items():
                print(f"{name}: {t * us:.2f} us/step", flush=True)
        campaign_text, campaign = campaign_table(dist, plant, native, python, header,
                                                 not args.skip_pythonfmu_campaign)
        reliability = {}
        if not args.skip_reliability:
            engines = [("native engine", native, "native")]
            if args.reliability_fmpy:
                engines.insert(0, ("fmpy + pythonfmu detector (before this engine)", python, "fmpy"))
            for name, detector, engine in engines:
                reliability[name] = reliability_wall(plant, detector, engine)
                print(f"feekf reliability defaults, {name}: {reliability[name].wall:.1f} s",
                      flush=True)
        replay = replay_sweeps(plant, native, header)

    reference = steps["fmpy + pythonfmu detector"]
    lines = [f"`python bench/bench_engine.py` (every figure of this table from one run; workers: "
             f"{os.cpu_count()}). {header}", "",
             "| per 1 ms step (plant + detector), whole closings, CPU time | µs | speed-up over fmpy + pythonfmu |",
             "|---|---:|---:|"]
    lines += [f"| {name} | {t * us:.2f} | {reference / t:.1f} |" for name, t in steps.items()]
    lines += [f"| {name}, GateSystem.ssp (two C FMUs, no early end) | {t * us:.2f} | "
              f"{reference / t:.1f} |" for name, t in others.items()]
    if reliability:
        lines += ["", "| `feekf reliability` on defaults (10 chains, 1 550 closings) | wall [s] | "
                  "CPU [s] | load at start |", "|---|---:|---:|---:|"]
        lines += [f"| {name} | {t.wall:.1f} | {t.cpu:.1f} | {t.load:.2f} |"
                  for name, t in reliability.items()]
    fast = steps["native engine (+ native detector)"]
    verdicts = [f"a native-engine step in at most 3 µs: {fast * us:.2f} µs "
                f"({'met' if fast * us <= 3 else 'not met'})", campaign]
    if reliability:
        verdicts.append(f"`feekf reliability` in at most 60 s: "
                        f"{reliability['native engine'].wall:.1f} s "
                        f"({'met' if reliability['native engine'].wall <= 60 else 'not met'})")
    lines += ["", "Targets of the native engine in this run: " + "; ".join(verdicts) + "."]
    text = "\n".join(lines) + "\n"
    write_generated("engine", text)
    write_generated("engine_campaign", campaign_text)
    write_generated("engine_replay", replay)
    print(text + "\n" + campaign_text + "\n" + replay)
    print(f"target <= 3 us per step with the native engine: {'met' if fast * us <= 3 else 'NOT met'}")
    if reliability:
        print(f"target <= 60 s feekf reliability, native engine: "
              f"{'met' if reliability['native engine'].wall <= 60 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
