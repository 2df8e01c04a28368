"""How the force method's defaults were chosen: Q_F and k_force against false alarms and latency.

    python bench/tune_force.py [--Q-F 40 400 600 1000 4000] [--k 3.5 4 4.5]

Records GatePlant traces once with the campaign's own seeds (system.campaign.plan, seed 2026: the
15 learning and 100 validation closings, the cruise impacts and the crush, ramp and start zones),
replays each through the detector core (feekf_fmu.detector.Detector, which the FMU runs sample for
sample) once per Q_F to get F_hat, learns the force signature on the learning closings, then
applies mean + k*std with the debounce and F_max for each k. Writes docs/generated/tune_force.md
(included in docs/detector.md) and prints it. The signature here is indexed by the sample count,
as the release that chose Q_F did; bench/tune_signature.py measures the detector as it is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu import params  # noqa: E402
from feekf_fmu.detector import Detector  # noqa: E402
from feekf_fmu.signature import RunningStats  # noqa: E402
from system.build.registry import DIST, build_plant  # noqa: E402
from system.campaign import IMPACT_PHASES, CampaignConfig, plan  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.simulation import GateSystem  # noqa: E402


def record(runs, system):
    """(i_m, omega_m, a_l, time, index of the first contact or None) of each run's closing."""
    traces = []
    for scenario, _ in runs:
        r = system.run(scenario)
        hits = np.flatnonzero(r["F_contact"] > 0)
        traces.append((r["i_meas"].tolist(), r["omega_meas"].tolist(), r["a_meas"].tolist(),
                       r["time"].tolist(), int(hits[0]) if hits.size else None))
    return traces


def force_estimate(trace, Q_F: float) -> np.ndarray:
    """F_hat at every sample (the force filter alone: no signature, so no offset)."""
    det = Detector(Q_F=Q_F)
    i, w, a, t, _ = trace
    F = []
    for k in range(len(i)):
        det.step(i[k], w[k], a[k], t[k])
        F.append(det.F_hat)
    return np.asarray(F)


def first_flag(F: np.ndarray, threshold: np.ndarray, debounce: int = params.DEBOUNCE) -> int | None:
    """The sample at which the force flag rises (F_max where the threshold is NaN or past it)."""
    thr = np.full(F.size, params.F_MAX)
    n = min(F.size, threshold.size)
    thr[:n] = np.where(np.isnan(threshold[:n]), params.F_MAX, threshold[:n])
    run = 0
    for k, over in enumerate(F > thr):
        run = run + 1 if over else 0
        if run >= debounce:
            return k
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--Q-F", dest="Q_F", type=float, nargs="+", default=[40, 400, 600, 1000, 4000])
    parser.add_argument("--k", type=float, nargs="+", default=[3.5, 4.0, 4.5])
    args = parser.parse_args()
    header = measured_on()
    runs = plan(CampaignConfig(), Path("unused.json"))
    phases = ("learn", "validate", *IMPACT_PHASES)
    with GateSystem(build_plant(DIST)) as system:
        traces = {phase: record(runs[phase], system) for phase in phases}
    rows = ["| Q_F [N^2] | k | false alarms | " + " | ".join(f"{p} [ms]" for p in IMPACT_PHASES)
            + " | misses | alarms before contact |",
            "|---|---|---|" + "---|" * len(IMPACT_PHASES) + "---|---|"]
    for Q_F in args.Q_F:
        F = {phase: [force_estimate(tr, Q_F) for tr in traces[phase]] for phase in phases}
        stats = RunningStats()
        for f in F["learn"]:
            stats.add_closing(f.tolist())
        for k in args.k:
            threshold = np.asarray(stats.threshold_curve(k, params.STD_WINDOW))
            alarms = sum(first_flag(f, threshold) is not None for f in F["validate"])
            cells, misses, early = [], 0, 0
            for phase in IMPACT_PHASES:
                latency = []
                for tr, f in zip(traces[phase], F[phase]):
                    flag, contact = first_flag(f, threshold), tr[4]
                    if flag is None:
                        misses += 1
                    elif contact is None or flag < contact:
                        early += 1
                    else:
                        latency.append((flag - contact) * params.TS * 1e3)
                cells.append(f"{np.mean(latency):.0f} ± {np.std(latency, ddof=1):.0f}" if len(latency) > 1 else "-")
            bold = "**" if (Q_F, k) == (params.Q_F, params.K_FORCE) else ""
            rows.append(f"| {bold}{Q_F:g}{bold} | {bold}{k:g}{bold} | {alarms}/{len(F['validate'])} | "
                        + " | ".join(cells) + f" | {misses} | {early} |")
            print(rows[-1], flush=True)
    text = (f"`python bench/tune_force.py` (campaign seeds; mean ± std of the activation time per "
            f"phase, debounce {params.DEBOUNCE}, F_max {params.F_MAX:g} N). {header}\n\n"
            + "\n".join(rows) + "\n")
    write_generated("tune_force", text)
    print(text)


if __name__ == "__main__":
    main()
