"""What detect and update learns of the weather, and of an obstacle that grows: the drift of each
method's learned curves from the commissioned ones (docs/learning.md, "Why these bounds").

    python bench/learning_drift.py [--closings 80]

Commissions a signature on ``N_MIN`` calm closings of the default plant (learn mode, native
detector and engine), then, for each condition of ``CONDITIONS`` (``system.reliability``), runs
``--closings`` impact-free closings of it in detect-and-update mode, twice:

* with the total bound lifted (``drift_total_max`` 1e9), for the largest drift of each method's
  learned mean or threshold from the commissioned one at the end, in commissioned bands, and how
  many of the closings the method learned (at its most learned index);
* with the defaults, for the first closing that starts with ``service`` raised.

Then a drag over the plant's drag zone that grows closing by closing (``DRAG_STEPS``), the stop
wired to ``force``, until the force method flags it: the drag then, the closing that first
started with ``service``, and the largest rise of the force threshold in the zone. Writes
docs/generated/learning_drift.md (included in docs/learning.md) and prints it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu import params  # noqa: E402
from feekf_fmu.detector import Detector, signature_curves  # noqa: E402
from feekf_fmu.methods import LABELS, NAMES  # noqa: E402
from feekf_fmu.signature import SignatureSet  # noqa: E402
from system.build.registry import DIST, build_all  # noqa: E402
from system.docs import write_generated  # noqa: E402
from system.reliability import condition  # noqa: E402
from system.scenario import Scenario  # noqa: E402
from system.simulation import GateSystem  # noqa: E402

CONDITIONS = ("baseline", "friction_x0.8", "friction_x1.4", "stress_push_200N",
              "stress_headwind_200N")
DRAG_STEPS = (5.0, 2.0)       # growth of the drag per closing [N]
DRAG_ZONE = (1.0, 1.5)        # the plant's drag zone [m]
UNBOUNDED = {"drift_total_max": 1e9}
TRAVEL_BASE = params.START_SAMPLES + params.DWELL_SAMPLES


def commission(system, path: Path) -> None:
    for n in range(params.N_MIN):
        system.run(Scenario(impact="none", seed=300 + n),
                   {"mode": params.MODE_LEARN, "signature_file": str(path)})


def curves(path: Path, drift_total_max: float):
    sig = SignatureSet.load(str(path), Detector().learned_with, params.FORGETTING)
    return sig, signature_curves(sig, Detector().k_factors, params.STD_WINDOW, params.N_MIN,
                                 drift_total_max)


def where(i: int) -> str:
    """An index of the signature as a reader says it."""
    if i < params.START_SAMPLES:
        return f"start, sample {i}"
    if i < TRAVEL_BASE:
        return f"dwell, sample {i - params.START_SAMPLES}"
    return f"travel {(i - TRAVEL_BASE) * params.SIGNATURE_RESOLUTION:.3f} m"


def drift(path: Path) -> dict:
    """Per method: (largest drift in commissioned bands, its index, closings learned), the
    drift of the mean or of the threshold from the commissioned record's."""
    sig, c = curves(path, 1e9)
    com_thr = signature_curves(sig.commissioned, Detector().k_factors, params.STD_WINDOW,
                               params.N_MIN)["thresholds"]
    out = {}
    for m in NAMES:
        learned, commissioned = sig.stats[m], sig.commissioned.stats[m]
        mean_l, mean_c = learned.mean_curve(), commissioned.mean_curve()
        worst = (0.0, -1)
        for i, band in enumerate(c["bands"][m]):
            if band == band and band > 0.0:
                d = max(abs(mean_l[i] - mean_c[i]), c["thresholds"][m][i] - com_thr[m][i]) / band
                if d > worst[0]:
                    worst = (d, i)
        n = max((a - b for a, b in zip(learned.W, commissioned.W)), default=0.0)
        out[m] = (*worst, int(round(n)))
    return out


def weather(system, name: str, closings: int, folder: Path) -> tuple[dict, int]:
    """The drift after `closings` of condition `name` without the total bound, and the first
    closing (1-based) that starts with service raised on defaults (0: none)."""
    first = 0
    for run, values in (("unbounded", UNBOUNDED), ("defaults", {})):
        path = folder / f"{name}-{run}.json"
        commission(system, path)
        for n in range(closings):
            system.run(Scenario(impact="none", seed=5000 + n, plant=condition(name).plant),
                       {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(path),
                        **values})
            if run == "defaults" and not first and system.detector.get("service"):
                first = n + 1
        if run == "unbounded":
            result = drift(path)
    return result, first


def drag(system, step: float, folder: Path) -> dict:
    """A drag growing by `step` N per closing until the force method flags it (at most 150
    closings): the drag then [N], the first closing with service, the largest rise of the force
    threshold in the zone [commissioned bands]."""
    path = folder / f"drag-{step:g}.json"
    commission(system, path)
    _, start = curves(path, params.DRIFT_TOTAL_MAX)
    zone = range(TRAVEL_BASE + int(DRAG_ZONE[0] / params.SIGNATURE_RESOLUTION),
                 TRAVEL_BASE + int(DRAG_ZONE[1] / params.SIGNATURE_RESOLUTION))
    thr_c, band = start["thresholds"]["force"], start["bands"]["force"]
    first, rise, flagged = 0, 0.0, float("nan")
    for n in range(150):
        plant = {"drag_force": step * (n + 1), "drag_start": DRAG_ZONE[0], "drag_end": DRAG_ZONE[1]}
        r = system.run(Scenario(impact="none", seed=1000 + n, stop_on="force", plant=plant),
                       {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(path)})
        if not first and system.detector.get("service"):
            first = n + 1
        if np.any(r["impact_force"] > 0.5):
            flagged = plant["drag_force"]
            break
        _, now = curves(path, params.DRIFT_TOTAL_MAX)
        rise = max(rise, max((now["thresholds"]["force"][i] - thr_c[i]) / band[i] for i in zone))
    return {"flagged": flagged, "first": first, "rise": rise, "closings": n + 1}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--closings", type=int, default=80)
    args = parser.parse_args()
    build_all()
    lines = ["| condition | method | largest drift [bands] | where | closings learned | "
             "first closing with service |", "|---|---|---|---|---|---|"]
    drag_lines = ["| drag growth per closing | closings | drag when force flags | first closing "
                  "with service | largest rise of the force threshold in the zone [bands] |",
                  "|---|---|---|---|---|"]
    with GateSystem(DIST / "GatePlant.fmu", DIST / "FeekfDetectorNative.fmu", engine="native",
                    engine_library=DIST / "libfmi_batch.so") as system, \
            tempfile.TemporaryDirectory(prefix="learning-drift-") as tmp:
        folder = Path(tmp)
        for name in CONDITIONS:
            print(f"{name} ...", flush=True)
            result, first = weather(system, name, args.closings, folder)
            for m in NAMES:
                d, i, n = result[m]
                lines.append(f"| {name} | {LABELS[m]} | {d:.2f} | {where(i) if i >= 0 else '-'} | "
                             f"{n} | {first or 'none'} |")
        for step in DRAG_STEPS:
            print(f"drag +{step:g} N per closing ...", flush=True)
            d = drag(system, step, folder)
            drag_lines.append(f"| {step:g} N | {d['closings']} | {d['flagged']:.0f} N | "
                              f"{d['first'] or 'none'} | {d['rise']:.2f} |")
    text = (f"Detect and update after a signature commissioned on {params.N_MIN} calm closings of "
            f"the default plant (native engine). Weather: {args.closings} closings of each "
            f"condition; the drift is the largest move of a method's learned mean or threshold "
            f"from the commissioned one, in commissioned bands (threshold - mean), with the total "
            f"bound lifted; 'closings learned' at the method's most learned index; the service "
            f"column is a second chain on defaults (drift_total_max {params.DRIFT_TOTAL_MAX:g}; "
            f"service is raised by any method). `python bench/learning_drift.py --closings "
            f"{args.closings}`; deterministic (seeded plant noise).\n\n" + "\n".join(lines)
            + "\n\nA drag over the drag zone (1.0-1.5 m) growing each closing, the stop wired to "
            "force, on defaults:\n\n" + "\n".join(drag_lines) + "\n")
    write_generated("learning_drift", text)
    print(text)


if __name__ == "__main__":
    main()
