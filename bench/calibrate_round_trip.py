"""The round trip of ``feekf calibrate``: closings recorded from the plant FMU with hidden
parameter values (system.calibrate.HIDDEN), fitted back from the defaults.

Writes ``docs/generated/calibrate_round_trip.md`` (included by docs/calibration.md) and prints it::

    python bench/calibrate_round_trip.py        # about 15 s
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from system.build.models import build_plant, gate_plant_model  # noqa: E402
from system.calibrate import HIDDEN, KNOWN, calibrate, record_closings  # noqa: E402
from system.docs import write_generated  # noqa: E402
from system.plant import DEFAULTS, variable  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory() as workdir:
        plant_fmu = build_plant(Path(workdir))
        recordings = record_closings(plant_fmu, Path(workdir) / "recordings", {**KNOWN, **HIDDEN})
        started = time.perf_counter()
        result = calibrate(recordings, list(HIDDEN), base=KNOWN, plant_fmu=plant_fmu)
        wall = time.perf_counter() - started
    start = {**DEFAULTS, **gate_plant_model().start_overrides}
    lines = [f"{len(recordings)} recordings of 2.5 s (seeds 3 and 4, default noise), fitted in "
             f"{wall:.0f} s.", "",
             "| parameter | unit | fit starts from | hidden | fitted ± 1 sigma | error |",
             "|---|---|---|---|---|---|"]
    for name, hidden in HIDDEN.items():
        fitted = result.values[name]
        lines.append(f"| `{name}` | {variable(name).unit} | {start[name]:.4g} | {hidden:.4g} | "
                     f"{fitted:.4g} ± {result.sigma[name]:.2g} | {fitted / hidden - 1:+.2%} |")
    text = "\n".join(lines) + "\n"
    write_generated("calibrate_round_trip", text)
    print(text)


if __name__ == "__main__":
    main()
