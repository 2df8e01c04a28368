"""The detection floor (system/floor.py) beside each method's latency: how far from physics.

For GatePlant's sensors on defaults, the median delay of the best test of a stiff and of a soft
contact (the known-signature likelihood-ratio test at a false-alarm rate of 1e-3 per closing),
at the cruise speed and at the contact speeds where the ideal stop just complies at EN 12445's
points; then a short campaign's activation times in the cruise (native engine, 15 learning
closings, 10 impacts of each kind) as ratios to the cruise's floor. Writes
``docs/generated/detection_floor.md`` (included by docs/envelope.md)::

    python bench/detection_floor.py              # about a minute on 2 cores
    python bench/detection_floor.py --no-docs    # print only
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from feekf_fmu.methods import LABELS, NAMES  # noqa: E402
from system.docs import write_generated  # noqa: E402
from system.floor import ALPHA, detection_floor, threshold  # noqa: E402
from system.plant import DEFAULTS, IMPACT_KINDS  # noqa: E402

#: Contact speeds [m/s] the floor is reported at: the cruise, and the ideal stop's largest
#: compliant contact speeds at EN 12445's points (the envelope_defaults block, docs/envelope.md).
SPEEDS = (DEFAULTS["v_max"], 0.081, 0.030, 0.027, 0.022)


def campaign_latencies(impacts: int = 10) -> dict:
    """Median activation time [s] of each method on `impacts` cruise impacts of each kind."""
    from system.build.registry import ensure_fmus
    from system.campaign import CampaignConfig, run_in_process
    from system.simulation import GateSystem

    fmus = ensure_fmus(REPO / "dist")
    config = CampaignConfig(learn=15, validate=0, impacts=impacts, en12453_mid_travel=(),
                            en12453_before_closed=(), engine="native")
    with tempfile.TemporaryDirectory() as workdir, \
            GateSystem(fmus["plant"], fmus["detector-native"], engine="native") as system:
        rows = run_in_process(config, system, Path(workdir))
    out = {}
    for kind in IMPACT_KINDS:
        impacts_ = [r for r in rows if r["phase"] == kind]
        for m in NAMES:
            times = np.array([r[f"activation_ms_{m}"] for r in impacts_], dtype=float)
            out[kind, m] = (float(np.nanmedian(times)) * 1e-3 if np.isfinite(times).any()
                            else float("nan"), int(np.isnan(times).sum()), len(times))
    return out


def report(impacts: int) -> str:
    h = threshold(ALPHA)
    lines = [f"Floor: the median delay of the known-signature likelihood-ratio test (system/floor.py), "
             f"threshold ln(N / alpha) = {h:.1f} for alpha = {ALPHA:g} false alarms per closing of "
             f"N samples, GatePlant's default sensors (current, resolver, accelerometer with its "
             f"rolling vibration), a contact force rising as stiffness x speed x time.", "",
             "| obstacle | " + " | ".join(f"{v:g} m/s" for v in SPEEDS) + " |",
             "|---|" + "---|" * len(SPEEDS)]
    floors = {}
    for kind in IMPACT_KINDS:
        cells = []
        for v in SPEEDS:
            f = detection_floor(kind, v)
            floors[kind, v] = f
            cells.append(f"{f * 1e3:.0f} ms" if np.isfinite(f) else "beyond 0.4 s")
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    lat = campaign_latencies(impacts)
    cruise = DEFAULTS["v_max"]
    lines += ["", f"Cruise impacts ({impacts} of each kind, native engine, the default detector): each "
              "method's median activation time and its ratio to the floor at the cruise speed.", "",
              "| obstacle | floor | " + " | ".join(LABELS[m] for m in NAMES) + " |",
              "|---|---|" + "---|" * len(NAMES)]
    for kind in IMPACT_KINDS:
        floor = floors[kind, cruise]
        cells = []
        for m in NAMES:
            t, missed, n = lat[kind, m]
            cell = f"{t * 1e3:.0f} ms ({t / floor:.1f}x)" if t == t else "-"
            cells.append(cell + (f", {missed}/{n} missed" if missed else ""))
        lines.append(f"| {kind} | {floor * 1e3:.0f} ms | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("--impacts", type=int, default=10, help="cruise impacts of each kind")
    a.add_argument("--no-docs", action="store_true", help="print only, leave docs/generated alone")
    args = a.parse_args(argv)
    text = report(args.impacts)
    print(text)
    if not args.no_docs:
        write_generated("detection_floor", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
