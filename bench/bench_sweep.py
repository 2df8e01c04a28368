"""Benchmark: cost per sweep point and the speedup of 2 local workers over 1.

    python bench/bench_sweep.py [--points 4]

Runs the same sweep (crossovers log-spaced from 5 to 60 rad/s, 15 learning + 10 validation
closings and 5 + 5 impacts per point) with 1 and then 2 worker processes, each from an empty
results folder, checks that both give the same CSV bytes, and prints the wall times and the ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from system.build.registry import DIST, build_all  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.sweep import SweepConfig, run_sweep  # noqa: E402


def timed(sweep: SweepConfig) -> tuple[float, bytes]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        target = run_sweep(sweep, Path(out), DIST / "GatePlant.fmu", DIST / "FeekfDetector.fmu",
                           progress=False)
        return time.perf_counter() - t0, target.read_bytes()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=4)
    args = parser.parse_args()
    build_all(DIST)
    crossovers = tuple(float(x) for x in np.round(np.geomspace(5, 60, args.points), 2))
    base = dict(validate=10, impacts=5, en12453=(), crossover=crossovers,
                engine="fmpy")  # the pythonfmu detector
    header = measured_on()
    one, data_one = timed(SweepConfig(**base, workers=1))
    two, data_two = timed(SweepConfig(**base, workers=2))
    assert data_one == data_two, "1 and 2 workers gave different results"
    print(f"sweep of {args.points} points (crossover {crossovers} rad/s), identical CSVs")
    print(f"1 worker:  {one:.1f} s  ({one / args.points:.1f} s per point)")
    print(f"2 workers: {two:.1f} s  ({two / args.points:.1f} s per point)")
    print(f"speedup 2 workers / 1 worker: {one / two:.2f}")
    text = "\n".join([
        f"`python bench/bench_sweep.py` ({args.points} points, crossovers "
        f"{', '.join(f'{x:g}' for x in crossovers)} rad/s; per point 15 learning + 10 validation "
        f"closings and 5 + 5 impacts; each run from an empty results folder; the two runs gave "
        f"identical CSVs). {header}", "",
        "| workers | wall time | per point |", "|---|---:|---:|",
        f"| 1 | {one:.1f} s | {one / args.points:.1f} s |",
        f"| 2 | {two:.1f} s | {two / args.points:.1f} s |",
        f"| speedup 2 / 1 | {one / two:.2f} | |"]) + "\n"
    write_generated("bench_sweep", text)


if __name__ == "__main__":
    main()
