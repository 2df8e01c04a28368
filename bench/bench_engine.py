"""Benchmark of the two engines (system/batch.py): per-step cost, default campaign, reliability.

    python bench/bench_engine.py [--skip-alternatives] [--skip-reliability] [--reliability-fmpy]

In one run, on FMUs built here:

* per 1 ms step, whole closings (GateSystem.run: start values, initialisation, the loop,
  termination) divided by their communication points, best of 3 over the same 3 detect-mode
  closings on an armed signature: fmpy + pythonfmu detector, fmpy + native detector, native
  engine (+ native detector), and the native engine's C loop alone;
* the existing masters on the same two C FMUs (dist/GateSystem.ssp): libcosim (libcosimpy), Ecos
  (ecospy) and fmpy's simulate_ssp, per step from a 17 s run minus a 1 s run (best of 5, the
  two in turn);
* the default campaign's wall and CPU time with each engine (run_campaign, figures included),
  and the CPU time of its parts on the native engine, one after the other (learning, the
  detect-mode closings and their C loops alone, the figures): the least that the cores share;
* ``feekf reliability`` on its defaults with the native engine (and with fmpy if asked: about
  9 minutes);
* detector-parameter sweeps by replay (system.simulation.TraceCache), learning once
  (system.sweep.LearnedSignatures): 1 and 10 k_feekf points
  on the native engine, on one worker and on every core (``--replay-only`` runs this part alone).

Every figure of wall time comes with the CPU time (user + sys, workers included) and the load
average at its start: the machine is shared, and under load the CPU time is the steadier one.

Prints the figures and writes docs/generated/engine.md and engine_replay.md (included in
docs/benchmarks.md).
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
from system.build import build_detector, build_detector_native, build_plant  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.scenario import Scenario  # noqa: E402
from system.simulation import GateSystem  # noqa: E402

REPEATS = 3
ALTERNATIVE_REPEATS = 5
CLOSINGS = [Scenario(impact="none", seed=900), Scenario(impact="none", seed=901),
            Scenario(impact="stiff", seed=902, x_obstacle=1.5, after_contact=1.0)]


def per_step(plant: Path, detector: Path, engine: str, signature: Path) -> tuple[float, float]:
    """Seconds per communication point of whole closings, and of the C loop alone (native)."""
    values = {"mode": params.MODE_DETECT, "signature_file": str(signature)}
    best, best_loop = float("inf"), float("inf")
    with GateSystem(plant, detector, engine=engine) as system:
        system.run(CLOSINGS[0], values)  # the signature parsed once, as in a campaign
        loop = [0.0]
        if system._batch:
            run = system._batch.run

            def timed(*args):
                t0 = time.perf_counter()
                rows = run(*args)
                loop[0] += time.perf_counter() - t0
                return rows

            system._batch.run = timed
        for _ in range(REPEATS):
            loop[0], steps = 0.0, 0
            t0 = time.perf_counter()
            for scenario in CLOSINGS:
                steps += len(system.run(scenario, values))
            best = min(best, (time.perf_counter() - t0) / steps)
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


def campaign_wall(plant: Path, detector: Path, engine: str, figures: bool = True) -> Timed:
    """The default campaign (figures included unless `figures` is false) with `engine`, timed."""
    from system.campaign import CampaignConfig, run_campaign

    with tempfile.TemporaryDirectory(prefix=f"bench-engine-{engine}-") as out, Timed() as timed:
        run_campaign(CampaignConfig(engine=engine, figures=figures), Path(out), plant, detector,
                     progress=False)
    return timed


def campaign_budget(plant: Path, detector: Path) -> tuple[int, dict[str, float]]:
    """The default campaign's closings and the CPU time [s] of its parts, run one after the other
    in this process (native engine): the learning, the detect-mode closings (whole runs with their
    metrics, and their C loops alone), the figures and example CSVs (matplotlib's import
    included). Their sum over the cores is the least wall time of the campaign."""
    from system.campaign import DETECT_PHASES, CampaignConfig, closing_metrics, learn_signature, plan

    budget = {}
    with tempfile.TemporaryDirectory(prefix="bench-budget-") as tmp, \
            GateSystem(plant, detector, engine="native") as system:
        signature = Path(tmp) / "signature.json"
        runs = plan(CampaignConfig(engine="native"), signature)
        t0 = time.process_time()
        learn_signature(system, runs, signature)
        budget["learning"] = time.process_time() - t0
        run, spent = system._batch.run, [0.0]

        def timed(*args, **kwargs):
            t0 = time.process_time()
            rows = run(*args, **kwargs)
            spent[0] += time.process_time() - t0
            return rows

        system._batch.run = timed
        closings = [task for phase in DETECT_PHASES for task in runs[phase]]
        t0 = time.process_time()
        for scenario, values in closings:
            closing_metrics(scenario, system.run(scenario, values))
        budget["detect-mode closings, whole runs with their metrics"] = time.process_time() - t0
        budget["detect-mode closings: their C loops alone"] = spent[0]
        system._batch.run = run
        t0 = time.process_time()
        from system.campaign import write_examples

        write_examples(system, runs, Path(tmp))
        budget["figures and example CSVs (matplotlib's import included)"] = time.process_time() - t0
    return len(runs["learn"]) + len(closings), budget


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
        def wrapper(*args, **kwargs):
            t0 = time.process_time()
            try:
                return function(*args, **kwargs)
            finally:
                parts[part] += time.process_time() - t0
        return wrapper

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
    lines += ["", "Target of issue 17, a 10-point sweep in at most 2 times a 1-point sweep's wall "
              "time: " + "; ".join(f"{name} {ratio:.2f} ({'met' if ratio <= 2 else 'not met'})"
                                   for name, ratio in targets.items()) + "."]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-alternatives", action="store_true")
    parser.add_argument("--skip-reliability", action="store_true")
    parser.add_argument("--reliability-fmpy", action="store_true",
                        help="also time feekf reliability with the fmpy engine (about 9 min)")
    parser.add_argument("--replay-only", action="store_true",
                        help="only the detector sweeps by replay (docs/generated/engine_replay.md)")
    args = parser.parse_args()
    header = measured_on()
    if args.replay_only:
        with tempfile.TemporaryDirectory(prefix="bench-engine-") as tmp:
            dist = Path(tmp) / "dist"
            plant, native = build_plant(dist), build_detector_native(dist)
            build_batch_engine(dist)
            text = replay_sweeps(plant, native, header)
        write_generated("engine_replay", text)
        print(text)
        return 0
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
        campaigns = {}
        for name, detector, engine in (("fmpy + pythonfmu detector (the README's default)", python,
                                        "fmpy"),
                                       ("fmpy + native detector", native, "fmpy"),
                                       ("native engine", native, "native"),
                                       ("native engine, `--no-figures`", native, "native")):
            campaigns[name] = campaign_wall(plant, detector, engine, "figures" not in name)
            print(f"default campaign, {name}: {campaigns[name].wall:.1f} s wall, "
                  f"{campaigns[name].cpu:.1f} s CPU", flush=True)
        closings, budget = campaign_budget(plant, native)
        floor = sum(v for k, v in budget.items() if "alone" not in k)
        for name, t in budget.items():
            print(f"default campaign, CPU of {name}: {t:.2f} s", flush=True)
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
             "| per 1 ms step (plant + detector), whole closings | µs | speed-up over fmpy + pythonfmu |",
             "|---|---:|---:|"]
    lines += [f"| {name} | {t * us:.2f} | {reference / t:.1f} |" for name, t in steps.items()]
    lines += [f"| {name}, GateSystem.ssp (two C FMUs, no early end) | {t * us:.2f} | "
              f"{reference / t:.1f} |" for name, t in others.items()]
    base = campaigns["fmpy + pythonfmu detector (the README's default)"]
    lines += ["", f"| default campaign ({closings} closings, figures included; {os.cpu_count()} "
              "workers) | wall [s] | CPU [s] | load at start | wall speed-up over the default |",
              "|---|---:|---:|---:|---:|"]
    lines += [f"| {name} | {t.wall:.1f} | {t.cpu:.1f} | {t.load:.2f} | {base.wall / t.wall:.1f} |"
              for name, t in campaigns.items()]
    cores = os.cpu_count() or 1
    lines += ["", f"| the default campaign's CPU, native engine, its parts one after the other in "
              f"one process | CPU [s] |", "|---|---:|"]
    lines += [f"| {name} | {t:.2f} |" for name, t in budget.items()]
    bare = floor - budget["figures and example CSVs (matplotlib's import included)"]
    lines += [f"| sum (C loops counted once) | {floor:.2f} |",
              f"| sum / {cores} cores: the least wall time | {floor / cores:.2f} |",
              f"| the same without the figures (`--no-figures`) | {bare / cores:.2f} |"]
    if reliability:
        lines += ["", "| `feekf reliability` on defaults (10 chains, 1 550 closings) | wall [s] | "
                  "CPU [s] | load at start |", "|---|---:|---:|---:|"]
        lines += [f"| {name} | {t.wall:.1f} | {t.cpu:.1f} | {t.load:.2f} |"
                  for name, t in reliability.items()]
    fast, campaign = steps["native engine (+ native detector)"], campaigns["native engine"]
    verdicts = [f"a native-engine step in at most 3 µs: {fast * us:.2f} µs "
                f"({'met' if fast * us <= 3 else 'not met'})",
                f"the default campaign on the native engine in at most 5 s: {campaign.wall:.1f} s "
                f"({'met' if campaign.wall <= 5 else 'not met'}; its parts need at least "
                f"{floor / cores:.1f} s on {cores} cores)"]
    if reliability:
        verdicts.append(f"`feekf reliability` in at most 60 s: "
                        f"{reliability['native engine'].wall:.1f} s "
                        f"({'met' if reliability['native engine'].wall <= 60 else 'not met'})")
    lines += ["", "Targets of issue 17 in this run: " + "; ".join(verdicts) + "."]
    text = "\n".join(lines) + "\n"
    write_generated("engine", text)
    write_generated("engine_replay", replay)
    print(text + "\n" + replay)
    fast = steps["native engine (+ native detector)"]
    print(f"target <= 3 us per step with the native engine: {'met' if fast * us <= 3 else 'NOT met'}")
    print(f"target <= 5 s default campaign, native engine: "
          f"{'met' if campaigns['native engine'].wall <= 5 else 'NOT met'} (its parts: "
          f"{floor:.1f} s CPU, at least {floor / (os.cpu_count() or 1):.1f} s on every core)")
    if reliability:
        print(f"target <= 60 s feekf reliability, native engine: "
              f"{'met' if reliability['native engine'].wall <= 60 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
