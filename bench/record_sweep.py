"""Runs the five-point bandwidth sweep of docs/sweep.md and writes its tables to docs/generated/.

    python bench/record_sweep.py [--workers N]      # about 1-2 minutes on 2 cores

The sweep is ``feekf sweep --crossover 5 10 20 40 60`` on its defaults (15 learning, 20 validation,
10 + 10 impacts per point, phase margin 60 deg, closed-loop runs at 1.5 m). It writes
``sweep_bandwidth.md`` (activation times and false alarms per point, as ``summary.md``) and
``sweep_peak_force.md`` (F_d of the closed-loop runs, per stop method), which docs/sweep.md includes.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu.methods import LABELS  # noqa: E402
from system.build.registry import DIST, build_all  # noqa: E402
from system.docs import write_generated  # noqa: E402
from feekf_fmu.methods import NAMES  # noqa: E402
from system.sweep import SweepConfig, run_sweep, summarise_sweep  # noqa: E402

CROSSOVERS = (5.0, 10.0, 20.0, 40.0, 60.0)  # rad/s
STOPS = NAMES  # every method of feekf_fmu/methods.py


def peak_force_table(csv_path: Path) -> str:
    """F_d of the closed-loop EN 12453 runs, one row per crossover and impact kind."""
    rows = [r for r in csv.DictReader(open(csv_path)) if r["phase"] == "en12453"]
    lines = ["| crossover [rad/s] | impact | "
             + " | ".join(f"stop on {LABELS[s]} [N]" for s in STOPS) + " |",
             "|---|---|" + "---|" * len(STOPS)]
    for crossover in dict.fromkeys(r["crossover"] for r in rows):
        for kind in ("stiff", "soft"):
            peak = {r["stop_on"]: float(r["F_peak"]) for r in rows
                    if r["crossover"] == crossover and r["impact"] == kind}
            lines.append(f"| {float(crossover):g} | {kind} | "
                         + " | ".join(f"{peak[s]:.0f}" for s in STOPS) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    build_all(DIST)
    with tempfile.TemporaryDirectory() as out:
        target = run_sweep(SweepConfig(crossover=CROSSOVERS, workers=args.workers, engine="fmpy"), Path(out),
                           DIST / "GatePlant.fmu", DIST / "FeekfDetector.fmu", progress=False)
        tables = {"sweep_bandwidth": summarise_sweep(target), "sweep_peak_force": peak_force_table(target)}
    for name, text in tables.items():
        write_generated(name, text)
        print(text)


if __name__ == "__main__":
    main()
