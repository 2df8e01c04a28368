"""Benchmark: wall time of the default campaign (the README's main job).

    python bench/bench_campaign.py [--workers N]

Runs system.campaign.run_campaign on its defaults (15 learning, 100 validation, 30 + 30 impacts,
24 closed-loop EN 12453 runs) into a temporary folder and prints the wall time, the number of
closings and the simulated seconds per wall second.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from system.build import DIST, build_all  # noqa: E402
from system.campaign import CampaignConfig, run_campaign  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    build_all(DIST)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        report = run_campaign(CampaignConfig(workers=args.workers), Path(out), DIST / "GatePlant.fmu",
                              DIST / "FeekfDetector.fmu", progress=False)
        wall = time.perf_counter() - t0
    print(report.splitlines()[2])
    print(f"default campaign, end to end (figures included): {wall:.1f} s wall time")


if __name__ == "__main__":
    main()
