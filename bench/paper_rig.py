"""Measures the paper-rig preset (examples/paper_rig.toml) against the paper's Tables 1 and 2.

Two measurements, each written to a block of docs/calibration.md:

* ``paper_rig``: the whole campaign of ``feekf campaign examples/paper_rig.toml`` (15 learning,
  100 validation closings, 30 stiff and 30 soft impacts, the Python detector FMU): its activation
  table, its deviation from the paper and its false alarms;
* ``paper_rig_alternatives``: the preset with one change at a time, in a short campaign (15
  learning, 10 validation closings, 6 impacts of each kind, the native detector FMU): the evidence
  for the choices docs/calibration.md explains, and for the figure the preset does not reach.

::

    python bench/paper_rig.py                  # both, about 8 minutes on 2 cores
    python bench/paper_rig.py --alternatives   # the second only, about 3 minutes
    python bench/paper_rig.py --engine native --no-alternatives   # the first on the native engine

``--engine native`` runs both on the native engine and detector (the same runs, faster: how
``bench/regenerate.py --check`` reruns them).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from system.campaign import CampaignConfig, run_campaign, run_in_process  # noqa: E402
from system.paper import PAPER  # noqa: E402
from system.docs import write_generated  # noqa: E402
from system.scenario import load_scenario  # noqa: E402

PRESET = REPO / "examples" / "paper_rig.toml"
METHODS = ("feekf", "inertial", "motor", "force")  # the paper's three, then the fourth
LABELS = {"feekf": "FEEKF", "inertial": "inertial", "motor": "motor-side", "force": "force"}

#: (label, plant changes, detector changes) of the preset, one change at a time.
ALTERNATIVES = [
    ("the preset", {}, {}),
    ("no torque report delay", {"torque_report_delay": 0.0}, {}),
    ("torque report delay 0.10 s", {"torque_report_delay": 0.10}, {}),
    ("speed reported as late as the torque (0.15 s)", {"speed_report_delay": 0.15}, {}),
    ("load-cell damping 500 N.s/m (default)", {"d_stiff": 500.0}, {}),
    ("load-cell damping 7000 N.s/m", {"d_stiff": 7000.0}, {}),
    ("no sensor period (1 ms)", {"sensor_period": 0.0}, {}),
    ("detector debounce 5 (default)", {}, {"debounce": 5}),
    ("detector v_min 0.05 m/s (default)", {}, {"v_min": 0.05}),
    ("detector k_motor 3 (default)", {}, {"k_motor": 3.0}),
    ("bumper travel 30 mm (default)", {"bumper_travel": 0.03}, {}),
    ("speed loop at 30 rad/s (the FMU's gains)", {"Kp": None, "Ki": None}, {}),
    ("force filter Q_F 600 N2 (default)", {}, {"Q_F": 600.0}),
    ("force filter Q_F 60 N2 (x Ts / sensor_period)", {}, {"Q_F": 60.0}),
    ("force filter Q_F 20 N2", {}, {"Q_F": 20.0}),
]


def _short(label_changes, engine: str = "fmpy") -> str:
    label, plant_changes, detector_changes = label_changes
    preset = load_scenario(PRESET)
    plant = {k: v for k, v in {**preset.plant, **plant_changes}.items() if v is not None}
    config = CampaignConfig(learn=15, validate=10, impacts=6, en12453_mid_travel=(),
                            en12453_before_closed=(), plant=plant,
                            detector={**preset.detector, **detector_changes})
    from system.simulation import GateSystem

    with tempfile.TemporaryDirectory() as workdir, \
            GateSystem(REPO / "dist" / "GatePlant.fmu",
                       REPO / "dist" / "FeekfDetectorNative.fmu", engine=engine) as system:
        rows = run_in_process(config, system, Path(workdir))
    cells = []
    for kind in ("stiff", "soft"):
        impacts = [r for r in rows if r["phase"] == kind]
        for method in METHODS:
            times = np.array([r[f"activation_ms_{method}"] for r in impacts], dtype=float)
            misses = int(np.isnan(times).sum())
            mean = f"{np.nanmean(times):.0f}" if misses < len(times) else "-"
            cells.append(mean + (f" ({misses} missed)" if misses else ""))
    validation = [r for r in rows if r["phase"] == "validate"]
    alarms = sum(1 for r in validation
                 if any(r[f"t_detect_{m}"] == r[f"t_detect_{m}"] for m in METHODS))
    return f"| {label} | " + " | ".join(cells) + f" | {alarms}/{len(validation)} |"


def alternatives(engine: str = "fmpy") -> str:
    columns = [f"{kind} {LABELS[m]}" for kind in ("stiff", "soft") for m in METHODS]
    header = ("| change to the preset | " + " | ".join(columns)
              + " | validation closings with an alarm |")
    paper = "| the paper | " + " | ".join(str(PAPER[k][m][0]) if m in PAPER[k] else "-"
                                          for k in ("stiff", "soft") for m in METHODS) + " | 0/100 |"
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(_short, ALTERNATIVES, [engine] * len(ALTERNATIVES)))
    return "\n".join([header, "|---" * (len(columns) + 2) + "|", paper, *rows]) + "\n"


def whole_campaign(output: Path, engine: str = "fmpy") -> str:
    preset = load_scenario(PRESET)
    config = CampaignConfig(plant=preset.plant, detector=preset.detector, workers=2, engine=engine,
                            figures=engine == "fmpy")
    detector = "FeekfDetectorNative.fmu" if engine == "native" else "FeekfDetector.fmu"
    report = run_campaign(config, output, REPO / "dist" / "GatePlant.fmu",
                          REPO / "dist" / detector, progress=False)
    # the three tables of the report that docs/calibration.md quotes, with their headings
    sections = report.split("\n## ")
    keep = [s for s in sections if s.startswith(("Activation time", "Against the paper",
                                                 "False alarms"))]
    return "".join(f"#### {s.rstrip()}\n\n" for s in keep)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--alternatives", action="store_true", help="only the short campaigns")
    which.add_argument("--no-alternatives", action="store_true", help="only the whole campaign")
    parser.add_argument("--engine", choices=["fmpy", "native"], default="fmpy",
                        help="master loop (and detector build) of the campaigns")
    parser.add_argument("--output", type=Path, default=REPO / "results" / "paper_rig")
    args = parser.parse_args(argv)
    from system.build.registry import build_all

    build_all(REPO / "dist", only=["plant", "detector", "detector-native", "engine"])
    if not args.alternatives:
        text = whole_campaign(args.output, args.engine)
        write_generated("paper_rig", text)
        print(text)
    if args.no_alternatives:
        return
    text = alternatives(args.engine)
    write_generated("paper_rig_alternatives", text)
    print(text)


if __name__ == "__main__":
    main()
