"""Which detector settings survive a changing world: false alarms after each step change, per
variant of the signature's index and offset estimate (signatures that survive a changing world).

    python bench/world_changes.py [--closings 20]

Learns one signature per variant on 15 closings of the default plant (native detector and
engine), then runs ``--closings`` impact-free closings of each condition of
``system.reliability.CONDITIONS`` in detect mode on it, and counts per method the closings with an
alarm. Detect mode, not detect-and-update: this measures the signature as learned, which is
what the first closings after a change meet. Writes docs/generated/world_changes.md (included in
docs/detector.md) and prints it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu.params import N_MIN, Mode  # noqa: E402
from feekf_fmu.methods import LABELS, NAMES  # noqa: E402
from system.build.registry import DIST, build_all  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from common import OFFSET_VARIANTS  # noqa: E402
from system.reliability import CONDITIONS  # noqa: E402
from system.scenario import Scenario  # noqa: E402
from system.simulation import GateSystem  # noqa: E402

VARIANTS = {
    "defaults": {},
    "ramp-up indexed by travel (start_duration 0.05 s)": {"start_duration": 0.05},
    **OFFSET_VARIANTS,
    "offset over 50 mm of travel (offset_distance 0.05)": {"offset_distance": 0.05},
    "offset over 10 mm of travel (offset_distance 0.01)": {"offset_distance": 0.01},
    "no blanking after the drive's cut (cut_blanking 0)": {"cut_blanking": 0.0},
}
DURATION = 40.0  # s: a closing of the slowest condition fits


def alarms(system, detector: dict, closings: int, folder: Path) -> dict:
    """Per condition and method: closings with an alarm, of `closings`."""
    signature = str(folder / "signature.json")
    for n in range(N_MIN):
        system.run(Scenario(impact="none", seed=1000 + n, duration=DURATION),
                   {**detector, "mode": Mode.LEARN, "signature_file": signature})
    out = {}
    for c in CONDITIONS:
        counts = dict.fromkeys(NAMES, 0)
        # a weather condition draws each closing's plant (the same draws for every variant)
        plants = (c.weather.plants(np.random.default_rng(5000), closings) if c.weather
                  else [c.plant] * closings)
        for n in range(closings):
            r = system.run(Scenario(impact="none", seed=5000 + n, duration=DURATION, plant=plants[n]),
                           {**detector, "mode": Mode.DETECT, "signature_file": signature})
            for m in NAMES:
                counts[m] += bool(np.any(r[f"impact_{m}"] > 0.5))
        out[c.name] = counts
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--closings", type=int, default=20)
    args = parser.parse_args()
    build_all()
    header = "| variant | method | " + " | ".join(c.name for c in CONDITIONS) + " |"
    lines = [header, "|" + "---|" * (2 + len(CONDITIONS))]
    with GateSystem(DIST / "GatePlant.fmu", DIST / "FeekfDetectorNative.fmu", engine="native",
                    engine_library=DIST / "libfmi_batch.so") as system:
        for name, detector in VARIANTS.items():
            print(f"{name} ...", flush=True)
            with tempfile.TemporaryDirectory(prefix="world-") as folder:
                counts = alarms(system, detector, args.closings, Path(folder))
            for m in NAMES:
                lines.append(f"| {name} | {LABELS[m]} | "
                             + " | ".join(str(counts[c.name][m]) for c in CONDITIONS) + " |")
    text = (f"Closings with an alarm, of {args.closings} impact-free closings per condition, on a "
            f"signature learned on {N_MIN} closings of the default plant (detect mode; the rest of "
            f"the detector at its defaults). `python bench/world_changes.py --closings "
            f"{args.closings}`, " + measured_on() + "\n\n" + "\n".join(lines) + "\n")
    write_generated("world_changes", text)
    print(text)


if __name__ == "__main__":
    main()
