"""Benchmark: wall time of the default EN 12453 envelope (``feekf envelope``).

    python bench/bench_envelope.py [--workers N]
    python bench/bench_envelope.py --quick     # one seed per speed, one refinement: CI's variant

Runs system.envelope.run_envelope on its defaults into a temporary folder, prints its table and
writes the wall time to docs/generated/bench_envelope.md and the table to
docs/generated/envelope_defaults.md (docs/envelope.md and docs/benchmarks.md include them).
``--quick`` runs a reduced envelope (:data:`QUICK`) and writes only its table, to
docs/generated/ci/envelope_quick.md: the variant ``bench/regenerate.py --check --quick`` checks.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from system.build.registry import DIST, build_all  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.envelope import CRUISE, EnvelopeConfig, run_envelope  # noqa: E402


#: The reduced envelope of --quick: the cruise and 50 mm before closed, a grid of 3 speeds refined
#: once, 1 seed per speed (a quarter of the default's closings: a signature is learned per speed),
#: its profiles not run through the campaign's closed-loop set.
QUICK = {"points": (CRUISE, 0.05), "speeds": (0.02, 0.065, 0.22), "refine": 1, "seeds": 1,
         "verify": False}  # the block holds the table only; tests/test_envelope.py checks profiles


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--quick", action="store_true",
                        help=f"a reduced envelope ({QUICK}) into docs/generated/ci/envelope_quick.md")
    args = parser.parse_args(argv)
    build_all(DIST, only=["plant", "detector-native"])
    header = measured_on()
    config = EnvelopeConfig(workers=args.workers, **(QUICK if args.quick else {}))
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        table = run_envelope(config, Path(out), DIST / "GatePlant.fmu", DIST / "FeekfDetectorNative.fmu",
                             progress=False)
        wall = time.perf_counter() - t0
        tried = sum(1 for _ in open(Path(out) / "envelope.csv")) - 1
        profiles = {stop: (Path(out) / f"profile_{stop}.toml").read_text() for stop in config.stops}
    print(table)
    if args.quick:
        write_generated("ci/envelope_quick", f"`python bench/bench_envelope.py --quick`: the default "
                        f"envelope at {len(config.points)} points, on a grid of {len(config.speeds)} "
                        f"speeds refined {config.refine} time, {config.seeds} seed per speed (the "
                        f"CI's reduced variant of envelope_defaults).\n\n" + table)
        return
    write_generated("envelope_defaults", table)
    write_generated("envelope_profiles", "".join(
        f"`profile_{stop}.toml`:\n\n```toml\n{text}```\n\n" for stop, text in profiles.items()))
    text = "\n".join([
        f"`python bench/bench_envelope.py` (the default `feekf envelope`: {len(config.points)} points, "
        f"{len(config.obstacles)} obstacles, {len(config.stops)} stop methods, a grid of "
        f"{len(config.speeds)} speeds refined {config.refine} times, {config.seeds} seeds per speed; "
        f"native detector; {args.workers or os.cpu_count()} worker processes). {header}", "",
        "| figure | value |", "|---|---:|",
        f"| speeds tried (stop method x obstacle x point x speed) | {tried} |",
        f"| wall time | {wall:.0f} s |"]) + "\n"
    write_generated("bench_envelope", text)
    print(text)


if __name__ == "__main__":
    main()
