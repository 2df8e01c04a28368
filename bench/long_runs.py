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

The figures are in docs/reliability.md; tests/test_long_runs.py runs a short version.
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

    @property
    def growth_kb(self) -> int:
        """RSS growth from the end of the warm-up to the end [kB]."""
        return self.rss_end_kb - self.rss_warm_kb

    def line(self) -> str:
        return (f"{self.fmu:28s} {self.kind:8s} {self.cycles:6d} cycles  RSS start "
                f"{self.rss_start_kb / 1024:7.1f} MB  after warm-up {self.rss_warm_kb / 1024:7.1f} MB"
                f"  end {self.rss_end_kb / 1024:7.1f} MB  (+{self.growth_kb} kB after warm-up)"
                f"  {self.seconds:6.1f} s")


def long_run(path, kind: str = "reset", cycles: int = 2000, steps: int = 10,
             warmup: int = 50) -> LongRun:
    """Runs `cycles` cycles of `kind` ("reset" or "instance") on the FMU at `path`.

    Each cycle is one short simulation: ``steps`` communication steps of the default step size
    (1 ms); the detector runs in learn mode on zero inputs, writing its signature file in a
    temporary folder at every fmi2Terminate.
    """
    if kind not in ("reset", "instance"):
        raise ValueError(f"kind must be 'reset' or 'instance', got {kind!r}")
    md = read_model_description(str(path))
    h = md.defaultExperiment.stepSize if md.defaultExperiment and \
        md.defaultExperiment.stepSize else 1e-3
    h = float(h)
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
                   rss_warm if rss_warm is not None else rss_start, rss_end, seconds, count[0])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmus", nargs="*", help="FMU files (default: the FMUs of dist/)")
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=10, help="doSteps per cycle")
    parser.add_argument("--kind", choices=["reset", "instance"], action="append",
                        help="cycle kind (default: both)")
    parser.add_argument("--json", action="store_true", help="one JSON object per run")
    args = parser.parse_args(argv)
    fmus = args.fmus or [str(REPO / f) for f in DEFAULT_FMUS if (REPO / f).exists()]
    if not args.json:
        print(f"{args.cycles} cycles of each kind, {args.steps} steps each, one process "
              f"(pid {os.getpid()}, Python {sys.version.split()[0]})")
    for fmu in fmus:
        for kind in args.kind or ("reset", "instance"):
            run = long_run(fmu, kind, args.cycles, args.steps)
            if args.json:
                print(json.dumps({**dataclasses.asdict(run), "growth_kb": run.growth_kb}),
                      flush=True)
            else:
                print(run.line(), flush=True)
    if not args.json:
        print(f"process RSS at exit: {rss_kb() / 1024:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
