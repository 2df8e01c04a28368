"""How the signature's index, its offsets and the threshold factors were chosen (the signature indexed by travel, with offsets).

    python bench/tune_signature.py

Runs the default campaign (system.campaign, seed 2026, native engine and detector) once per
variant of the detector's parameters, and tabulates per method the false alarms on the 100
validation closings and the mean activation times in the cruise, the crush zone and the start
zone. The methods do not interact in these runs (detect mode, stop not wired), so one run
measures each method at its own k. Writes docs/generated/tune_signature.md (included in
docs/detector.md) and prints it.
"""

from __future__ import annotations

import csv
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu import params  # noqa: E402
from feekf_fmu.methods import LABELS, NAMES  # noqa: E402
from system.build.registry import DIST, build_all  # noqa: E402
from system.campaign import CampaignConfig, run_campaign  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from common import OFFSET_VARIANTS  # noqa: E402

PREVIOUS_K = {"k_feekf": 6.0, "k_motor": 3.0}  # the defaults of the time-indexed release

VARIANTS = {
    "defaults": {},
    **OFFSET_VARIANTS,
    "offset over 50 mm of travel": {"offset_distance": 0.05},
    "offset floor at the cruise speed (offset_speed_floor 0.2)": {"offset_speed_floor": 0.2},
    "1 mm bins": {"signature_resolution": 1.0e-3},
    "0.25 mm bins": {"signature_resolution": 0.25e-3},
    "v_still 0.002 m/s": {"v_still": 0.002},
    "previous k (6, 3)": PREVIOUS_K,
    "k 3.5 / 2.25 / 5 / 3.5": {"k_feekf": 3.5, "k_motor": 2.25, "k_inertial": 5.0, "k_force": 3.5},
    "k 3 / 2 / 4.5 / 3": {"k_feekf": 3.0, "k_motor": 2.0, "k_inertial": 4.5, "k_force": 3.0},
}
CELLS = (("stiff", "cruise stiff"), ("soft", "cruise soft"),
         ("crush_soft", "crush soft"), ("start_soft", "start soft"))


def _mean(rows, key):
    values = [float(r[key]) for r in rows if float(r[key]) == float(r[key])]
    return sum(values) / len(values) if values else math.nan


def measure(detector: dict) -> dict:
    """Per method: (k, false alarms in validation, mean activation [ms] and misses per cell)."""
    with tempfile.TemporaryDirectory(prefix="tune-signature-") as folder:
        config = CampaignConfig(engine="native", detector=detector)
        run_campaign(config, Path(folder), DIST / "GatePlant.fmu",
                     DIST / "FeekfDetectorNative.fmu", progress=False)
        with open(Path(folder) / "runs.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    out = {}
    for m in NAMES:
        validation = [r for r in rows if r["phase"] == "validate"]
        alarms = sum(1 for r in validation if r[f"t_detect_{m}"] != "nan")
        cells = {}
        for phase, _ in CELLS:
            runs = [r for r in rows if r["phase"] == phase]
            misses = sum(1 for r in runs if r[f"activation_ms_{m}"] == "nan")
            cells[phase] = (_mean(runs, f"activation_ms_{m}"), misses, len(runs))
        k = detector.get(f"k_{m}", getattr(params, f"K_{m.upper()}"))
        out[m] = (k, alarms, len(validation), cells)
    return out


def table(results: dict) -> str:
    head = "| variant | method | k | false alarms | " + " | ".join(
        f"{label} [ms] (misses)" for _, label in CELLS) + " |"
    lines = [head, "|" + "---|" * (4 + len(CELLS))]
    for variant, per_method in results.items():
        for m, (k, alarms, n, cells) in per_method.items():
            row = [variant, LABELS[m], f"{k:g}", f"{alarms}/{n}"]
            for phase, _ in CELLS:
                mean, misses, total = cells[phase]
                row.append(("-" if mean != mean else f"{mean:.0f}") + f" ({misses}/{total})")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    build_all()
    results = {}
    for name, detector in VARIANTS.items():
        print(f"{name} ...", flush=True)
        results[name] = measure(detector)
    text = ("The default campaign (seed 2026, `feekf campaign --engine native`) per variant of the "
            "detector's parameters; the rest at their defaults. A miss is a contact no flag "
            "followed within 1 s; in the crush zone the speed-masked methods are blind by "
            "design. `python bench/tune_signature.py`, " + measured_on() + ".\n\n"
            + table(results))
    write_generated("tune_signature", text)
    print(text)


if __name__ == "__main__":
    main()
