"""Benchmark: wall time of the default campaign (the README's main job).

    python bench/bench_campaign.py [--workers N] [--engine native] [--no-figures]

Runs system.campaign.run_campaign on its defaults (15 learning, 100 validation, 30 + 30 impacts in
the cruise, the crush, ramp and start zones, the closed-loop EN 12453 runs) into a temporary folder and prints the wall time, the number of
closings and the simulated seconds per wall second. Writes them to docs/generated/bench_campaign.md,
and the campaign's own tables (activation times, false alarms, EN 12453) to
docs/generated/campaign_*.md, which docs/campaign.md includes. ``--engine native`` runs the same
campaign on the native engine and detector (the same runs.csv, so the same tables: how
``bench/regenerate.py --check`` reruns them); the timing is then that engine's.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from system.build.registry import DIST, build_all  # noqa: E402
from system.campaign import CampaignConfig, run_campaign  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402


def summary_tables(report: str) -> dict[str, str]:
    """The Markdown tables of a campaign report, by section: activation, zones, false_alarms,
    en12453."""
    names = {"## Activation time": "activation", "## The rest of the travel": "zones",
             "## False alarms": "false_alarms", "## Closed loop": "en12453"}
    tables: dict[str, list[str]] = {}
    current = None
    for line in report.splitlines():
        if line.startswith("## "):
            current = next((v for k, v in names.items() if line.startswith(k)), None)
        elif current and line.startswith("|"):
            tables.setdefault(current, []).append(line)
    return {name: "\n".join(lines) + "\n" for name, lines in tables.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--engine", choices=["fmpy", "native"], default="fmpy",
                        help="fmpy + the pythonfmu detector (default), or the native engine and detector")
    parser.add_argument("--no-figures", action="store_true", help="leave out Figs. 7-9 (same tables)")
    args = parser.parse_args(argv)
    build_all(DIST)
    header = measured_on()
    detector = DIST / ("FeekfDetectorNative.fmu" if args.engine == "native" else "FeekfDetector.fmu")
    config = CampaignConfig(workers=args.workers, engine=args.engine, figures=not args.no_figures)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        report = run_campaign(config, Path(out), DIST / "GatePlant.fmu", detector, progress=False)
        wall = time.perf_counter() - t0
        closings = sum(1 for _ in open(Path(out) / "runs.csv")) - 1
    for name, table in summary_tables(report).items():
        write_generated(f"campaign_{name}", table)
    summary = report.splitlines()[2]
    print(summary)
    figures = "figures left out" if args.no_figures else "figures included"
    print(f"default campaign, end to end ({figures}): {wall:.1f} s wall time")
    simulated, run_wall = (float(x) for x in
                           re.search(r"([\d.]+) s simulated in ([\d.]+) s of wall", summary).groups())
    engine = "" if args.engine == "fmpy" else "; the native engine and detector"
    text = "\n".join([
        f"`python bench/bench_campaign.py` (default campaign: 15 learning + 100 validation closings, "
        f"30 stiff + 30 soft impacts in the cruise and in the crush zone, 10 + 10 in the ramp and "
        f"start zones, the closed-loop EN 12453 runs; {args.workers or os.cpu_count()} "
        f"worker processes{engine}). {header}", "",
        "| figure | value |", "|---|---:|",
        f"| closings | {closings} |",
        f"| simulated time | {simulated:.0f} s |",
        f"| wall time of run_campaign | {run_wall:.1f} s |",
        f"| simulated seconds per wall second | {simulated / run_wall:.0f} |",
        f"| end to end, {figures} | {wall:.1f} s |"]) + "\n"
    write_generated("bench_campaign", text)


if __name__ == "__main__":
    main()
