"""How the detector's defaults were chosen: false alarms and latency over a grid of settings.

    python bench/experiments/tune_detector.py [--validate 100] [--impacts 10]

Records GatePlant traces once (the campaign's own seeds: system.campaign.plan), then replays them
through the detector core (feekf_fmu.detector.Detector, which the FMU runs sample for sample) for
each setting: learn the signature on the 15 learning closings, count the validation closings with
an alarm and time the impacts. Prints one Markdown table; docs/detector.md quotes it.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root

from feekf_fmu import params  # noqa: E402
from feekf_fmu.detector import Detector  # noqa: E402
from feekf_fmu.methods import LABELS  # noqa: E402
from system.build.registry import DIST, build_plant  # noqa: E402
from system.campaign import CampaignConfig, plan  # noqa: E402
from system.paper import TABLE_ORDER  # noqa: E402
from system.plant import IMPACT_KINDS  # noqa: E402
from system.simulation import GateSystem, first_contact_time  # noqa: E402

METHODS = TABLE_ORDER  # every method of feekf_fmu.methods, the paper's first


def record(runs, system):
    traces = []
    for scenario, _ in runs:
        r = system.run(scenario)
        traces.append((np.asarray(r["i_meas"]).tolist(), np.asarray(r["omega_meas"]).tolist(),
                       np.asarray(r["a_meas"]).tolist(), np.asarray(r["time"]).tolist(),
                       first_contact_time(r)))
    return traces


def replay(trace, **settings):
    det = Detector(**settings)
    i, w, a, t, _ = trace
    for k in range(len(i)):
        det.step(i[k], w[k], a[k], t[k])
    return det


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--validate", type=int, default=100)
    parser.add_argument("--impacts", type=int, default=10)
    parser.add_argument("--k", type=float, nargs="+", default=[3.5, 4.0, 4.5, 5.0, 5.5, 6.0])
    parser.add_argument("--v-min", type=float, nargs="+", default=[0.05, 0.08])
    parser.add_argument("--R-acc", type=float, nargs="+", default=[params.R_OMEGA_DOT])
    parser.add_argument("--debounce", type=int, nargs="+", default=[params.DEBOUNCE])
    args = parser.parse_args()

    runs = plan(CampaignConfig(validate=args.validate, impacts=args.impacts), Path("unused.json"))
    plant_fmu = DIST / "GatePlant.fmu"
    if not plant_fmu.exists():
        build_plant()
    with GateSystem(plant_fmu) as system:
        traces = {phase: record(runs[phase], system) for phase in ("learn", "validate", *IMPACT_KINDS)}

    names = "/".join(LABELS[m] for m in METHODS)
    print("| R_acc | v_min | N | k | " + " | ".join(f"{LABELS[m]} alarms" for m in METHODS) + " | "
          + " | ".join(f"{kind} {names} [ms]" for kind in IMPACT_KINDS) + " |")
    print("|" + "---|" * (4 + len(METHODS) + len(IMPACT_KINDS)))
    for R_acc in args.R_acc:
        R = (R_acc, params.R_OMEGA)
        learner = Detector(R=R)
        for trace in traces["learn"]:
            det = replay(trace, R=R, signature=learner.signature)
            det.merge_into_signature()
        for v_min, N, k in itertools.product(args.v_min, args.debounce, args.k):
            settings = dict(R=R, v_min=v_min, debounce=N, signature=learner.signature,
                            **{f"k_{m}": k for m in METHODS})
            alarms = dict.fromkeys(METHODS, 0)
            for trace in traces["validate"]:
                det = replay(trace, **settings)
                for m in METHODS:
                    alarms[m] += getattr(det, f"impact_{m}")
            latency = {}
            for kind in IMPACT_KINDS:
                values = {m: [] for m in METHODS}
                for trace in traces[kind]:
                    det = replay(trace, **settings)
                    for m in METHODS:
                        t = getattr(det, f"t_detect_{m}")
                        values[m].append((t - trace[4]) * 1e3 if t >= trace[4] else np.nan)
                latency[kind] = "/".join(f"{np.nanmean(values[m]):.0f}" if np.isfinite(values[m]).any()
                                         else "-" for m in METHODS)
            print(f"| {R_acc:g} | {v_min:g} | {N} | {k:g} | "
                  + " | ".join(str(alarms[m]) for m in METHODS) + " | "
                  + " | ".join(latency[kind] for kind in IMPACT_KINDS) + " |", flush=True)


if __name__ == "__main__":
    main()
