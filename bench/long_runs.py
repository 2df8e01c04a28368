"""Long runs: thousands of instantiate/reset/free cycles of each FMU in one process, with RSS.

Two kinds of cycle, each on the FMU's shared library loaded once (fmpy's FMU2Slave):

* ``reset``: one instance; per cycle setupExperiment, enter/exit initialisation, ``steps``
  doSteps, terminate, fmi2Reset (the pattern of system.fmu_host and of fmpy's efficient_loops);
* ``instance``: per cycle fmi2Instantiate, the same run, fmi2FreeInstance.

The resident set size (VmRSS of /proc/self/status) is read at the start (library loaded, nothing
run), after a warm-up of ``warmup`` cycles (allocator pools, caches and the detector's imports
settle) and at the end. Usage::

    python bench/long_runs.py                        # 2000 cycles of each kind, dist/ FMUs
    python bench/long_runs.py --cycles 500 dist/GatePlant.fmu

The default run (every FMU of dist/, both kinds) writes its table to docs/generated/long_runs.md,
included in docs/reliability.md; tests/test_long_runs.py runs a short version.
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
DEFAULT_FMUS = ["dist/GatePlant.fmu", "dist/FeekfDetector.fmu", "dist/FeekfDetectorNative.fmu"]


def rss_kb() -> int:
    """Resident set size of this process [kB] (VmRSS in /proc/self/status)."""
    gc.collect()
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


@dataclass
class LongRun:
    fmu: str
    kind: str
    cycles: int
    rss_start_kb: int
    rss_warm_kb: int
    rss_end_kb: int
    seconds: float
    messages: int
    warmup: int = 50

    @property
    def growth_kb(self) -> int:
        """RSS growth from the end of the warm-up to the end [kB]."""
        return self.rss_end_kb - self.rss_warm_kb

    @property
    def growth_per_cycle_kb(self) -> float:
        """RSS growth per cycle after the warm-up [kB]."""
        return self.growth_kb / max(self.cycles - self.warmup, 1)

    def line(self) -> str:
        return (f"{self.fmu:28s} {self.kind:8s} {self.cycles:6d} cycles  RSS start "
                f"{self.rss_start_kb / 1024:7.1f} MB  after warm-up {self.rss_warm_kb / 1024:7.1f} MB"
                f"  end {self.rss_end_kb / 1024:7.1f} MB  (+{self.growth_kb} kB after warm-up)"
                f"  {self.seconds:6.1f} s")


def long_run(path, kind: str = "reset", cycles: int = 2000, steps: int = 10,
             warmup: int = 50, on_warm=None) -> LongRun:
    """Runs `cycles` cycles of `kind` ("reset" or "instance") on the FMU at `path`.

    Each cycle is one short simulation: ``steps`` communication steps of the default step size
    (1 ms); the detector runs in learn mode on zero inputs, writing its signature file in a
    temporary folder at every fmi2Terminate. ``on_warm``, if given, is called once at the end of
    the warm-up.
    """
    if kind not in ("reset", "instance"):
        raise ValueError(f"kind must be 'reset' or 'instance', got {kind!r}")
    md = read_model_description(str(path))
    h = float(md.defaultExperiment.stepSize)  # every FMU of build_fmu.py declares its Ts
    unzipdir = extract(str(path))
    workdir = tempfile.mkdtemp(prefix="long-run-")
    old_cwd = os.getcwd()
    os.chdir(workdir)  # relative files an FMU writes (the detector's signature) go here
    count = [0]

    def logger(env, instance, status, category, message):
        count[0] += 1  # counted, not kept: the host itself must not grow

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="long")
    try:
        def instantiate():
            slave.instantiate(callbacks=callbacks, loggingOn=False)

        def simulate():
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
            for k in range(steps):
                slave.doStep(k * h, h)
            slave.terminate()

        rss_start = rss_kb()
        t0 = time.perf_counter()
        if kind == "reset":
            instantiate()
        rss_warm = None
        for cycle in range(cycles):
            if cycle == warmup:
                rss_warm = rss_kb()
                if on_warm:
                    on_warm()
            if kind == "instance":
                instantiate()
            simulate()
            if kind == "instance":
                slave.fmi2FreeInstance(slave.component)
            else:
                slave.reset()
        if kind == "reset":
            slave.fmi2FreeInstance(slave.component)
        seconds = time.perf_counter() - t0
        rss_end = rss_kb()
    finally:
        os.chdir(old_cwd)
        shutil.rmtree(workdir, ignore_errors=True)
    # The library stays loaded (unloading an embedded-Python FMU is not safe); the extracted
    # folder is removed.
    shutil.rmtree(unzipdir, ignore_errors=True)
    return LongRun(pathlib.Path(path).name, kind, cycles, rss_start,
                   rss_warm if rss_warm is not None else rss_start, rss_end, seconds, count[0],
                   min(warmup, cycles))


def table(runs: list, steps: int) -> str:
    """The Markdown table of docs/generated/long_runs.md for `runs` of one process."""
    from system.docs import measured_on

    cycles = runs[0].cycles
    lines = [f"`python bench/long_runs.py`: {cycles} cycles of each kind, {steps} steps each, every "
             f"FMU one after the other in one process (so each row starts where the previous one "
             f"ended). {measured_on()}", "",
             "| FMU | kind | RSS start | after warm-up | end | growth after warm-up | per cycle | time |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for run in runs:
        lines.append(f"| {run.fmu} | {run.kind} | {run.rss_start_kb / 1024:.1f} MB | "
                     f"{run.rss_warm_kb / 1024:.1f} MB | {run.rss_end_kb / 1024:.1f} MB | "
                     f"{run.growth_kb:+d} kB | {run.growth_per_cycle_kb:+.2f} kB | "
                     f"{run.seconds:.1f} s |")
    return "\n".join(lines) + "\n"


def traced_growth(fmu: str, kind: str, cycles: int, steps: int, top: int = 6) -> str:
    """Where the Python heap grows in a run, after the warm-up: a Markdown table.

    tracemalloc sees the Python objects allocated in this process, the FMU's included (an
    embedded-Python FMU in fmpy shares the interpreter); C allocations outside CPython's
    allocators are not seen.
    """
    import tracemalloc

    snapshots = []
    tracemalloc.start(1)
    try:
        run = long_run(fmu, kind, cycles, steps,
                       on_warm=lambda: snapshots.append(tracemalloc.take_snapshot()))
        gc.collect()
        stats = tracemalloc.take_snapshot().compare_to(snapshots[0], "lineno")
    finally:
        tracemalloc.stop()
    n = run.cycles - run.warmup
    total = sum(st.size_diff for st in stats)
    lines = [f"`python bench/long_runs.py --trace --kind {kind} --cycles {cycles} "
             f"{pathlib.Path(fmu).name}`: growth of the Python heap (tracemalloc) over the "
             f"{n} cycles after the warm-up: {total / 1024:+.1f} kB, {total / n:+.0f} B per cycle; "
             f"RSS {run.growth_kb:+d} kB under tracing.", "",
             "| allocated at | growth per cycle [B] | objects per cycle |", "|---|---:|---:|"]
    for st in stats[:top]:
        frame = st.traceback[0]
        # the FMU's sources sit in a temporary folder: named from resources/ on
        where = frame.filename.split("/resources/")[-1] if "/resources/" in frame.filename \
            else pathlib.Path(frame.filename).name
        lines.append(f"| {where}:{frame.lineno} | {st.size_diff / n:+.1f} | "
                     f"{st.count_diff / n:+.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmus", nargs="*", help="FMU files (default: the FMUs of dist/)")
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=10, help="doSteps per cycle")
    parser.add_argument("--kind", choices=["reset", "instance"], action="append",
                        help="cycle kind (default: both)")
    parser.add_argument("--json", action="store_true", help="one JSON object per run")
    parser.add_argument("--trace", action="store_true",
                        help="instead: where the Python heap grows (tracemalloc), one FMU and "
                             "kind, written to docs/generated/long_runs_trace.md")
    args = parser.parse_args(argv)
    if args.trace:
        if len(args.fmus) != 1 or len(args.kind or ()) != 1:
            parser.error("--trace takes one FMU and one --kind")
        from system.docs import write_generated

        text = traced_growth(args.fmus[0], args.kind[0], args.cycles, args.steps)
        print(text)
        print(f"wrote {write_generated('long_runs_trace', text)}")
        return 0
    fmus = args.fmus or [str(REPO / f) for f in DEFAULT_FMUS if (REPO / f).exists()]
    if not args.json:
        print(f"{args.cycles} cycles of each kind, {args.steps} steps each, one process "
              f"(pid {os.getpid()}, Python {sys.version.split()[0]})")
    runs = []
    for fmu in fmus:
        for kind in args.kind or ("reset", "instance"):
            run = long_run(fmu, kind, args.cycles, args.steps)
            runs.append(run)
            if args.json:
                print(json.dumps({**dataclasses.asdict(run), "growth_kb": run.growth_kb}),
                      flush=True)
            else:
                print(run.line(), flush=True)
    if not args.json:
        print(f"process RSS at exit: {rss_kb() / 1024:.1f} MB")
        if not args.fmus and not args.kind and runs:  # the documented run only
            from system.docs import write_generated

            print(f"wrote {write_generated('long_runs', table(runs, args.steps))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
