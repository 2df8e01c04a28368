"""Measures the largest sample-to-sample jump of the drive's speed feedback (and of the current), to set
GatePlant's ``speed_slew_limit`` from physics.

For each speed-loop design (crossover 5, 30 and 60 rad/s, phase margin 60 deg) it learns a
signature on impact-free closings, then runs impact-free closings and stiff and soft impacts at
cruise, with the stop not wired and wired to the FEEKF, and records the largest
``|omega_meas(k) - omega_meas(k-1)|`` [rad/s per sample] of each kind of run. The speed slew
check is switched off (``speed_slew_limit = 0``) so that what is measured is the motor itself.

Writes ``docs/generated/speed_slew.md`` (included by docs/plant.md and checked by the tests) and
prints it::

    python bench/measure_speed_slew.py            # about 1 minute on 2 cores
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from feekf_fmu import params as detector_params  # noqa: E402
from system.build.registry import build_detector_native, build_plant  # noqa: E402
from system.controller import design_speed_controller  # noqa: E402
from system.docs import write_generated  # noqa: E402
from system.plant import DEFAULTS  # noqa: E402
from system.scenario import Scenario  # noqa: E402
from system.simulation import GateSystem  # noqa: E402

CROSSOVERS = (5.0, 30.0, 60.0)   # rad/s
LEARN, RUNS = 15, 6              # learning closings; runs of each kind per design
X_OBSTACLES = (0.8, 1.5, 2.2)    # m, obstacle positions of the impacts (cruise)
MARGIN = 2.0                     # chosen limit over the largest jump measured


def largest_jump(result) -> float:
    return float(np.max(np.abs(np.diff(result["omega_meas"]))))


def largest_current_jump(result) -> float:
    """The largest jump of i_meas the detector's glitch gate could act on [A per sample]: from
    both the previous and the second previous sample (the gate's test), before the first flag of
    any method (after it the flag is latched, whatever the gate does)."""
    i = result["i_meas"]
    flags = np.zeros(len(i), dtype=bool)
    for name in result.dtype.names:
        if name.startswith("impact_"):
            flags |= result[name] > 0.5
    end = int(np.argmax(flags)) if flags.any() else len(i)
    if end < 3:
        return 0.0
    i = i[:end]
    return float(np.max(np.minimum(np.abs(i[2:] - i[1:-1]), np.abs(i[2:] - i[:-2]))))


def measure(plant_fmu: Path, detector_fmu: Path, workdir: Path) -> list[dict]:
    rows = []
    with GateSystem(plant_fmu, detector_fmu) as system:
        for crossover in CROSSOVERS:
            design = design_speed_controller(crossover=crossover)  # the design phase margin
            plant = {"Kp": design.Kp, "Ki": design.Ki, "speed_slew_limit": 0.0}
            signature = workdir / f"signature_{crossover:g}.json"
            learn = {"mode": detector_params.Mode.LEARN, "signature_file": str(signature)}
            detect = {"mode": detector_params.Mode.DETECT, "signature_file": str(signature)}
            for seed in range(100, 100 + LEARN):
                system.run(Scenario(impact="none", seed=seed, plant=plant), learn)
            kinds = [("impact-free", "none", "none", None)]
            kinds += [(f"{impact}, stop {stop}", impact, stop, x)
                      for impact in ("stiff", "soft") for stop in ("none", "feekf")
                      for x in X_OBSTACLES]
            jumps: dict[str, float] = {}
            current: dict[str, float] = {}
            for label, impact, stop, x in kinds:
                for seed in range(200, 200 + RUNS):
                    scenario = Scenario(impact=impact, x_obstacle=x if x else 1.5, seed=seed,
                                        stop_on=stop, after_contact=1.0 if x else 0.0, plant=plant)
                    key = label.split(",")[0] if x else label
                    key = f"{key}, stop {stop}" if x else key
                    result = system.run(scenario, detect)
                    jumps[key] = max(jumps.get(key, 0.0), largest_jump(result))
                    current[key] = max(current.get(key, 0.0), largest_current_jump(result))
            rows += [{"crossover": crossover, "runs": kind, "jump": jump, "current": current[kind]}
                     for kind, jump in jumps.items()]
    return rows


def table(rows: list[dict]) -> str:
    Ts = DEFAULTS["Ts"]
    worst = max(r["jump"] for r in rows)
    limit = MARGIN * worst / Ts
    lines = ["| crossover [rad/s] | runs | largest jump of omega_meas [rad/s per sample] | as a rate [rad/s2] | largest jump of i_meas the gate could act on, before any flag [A per sample] |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['crossover']:g} | {r['runs']} | {r['jump']:.1f} | {r['jump'] / Ts:.3g} | "
              f"{r['current']:.2f} |" for r in rows]
    worst_i = max(r["current"] for r in rows)
    i_step = detector_params.I_SLEW_MAX * Ts
    plant_limit = DEFAULTS["speed_slew_limit"]
    detector_limit = detector_params.OMEGA_SLEW_MAX
    lines += ["", f"Largest jump over every run: {worst:.1f} rad/s per {Ts * 1e3:g} ms sample "
              f"({worst / Ts:.3g} rad/s2); {MARGIN:g} times that is {limit:.3g} rad/s2. The limits "
              f"in force, GatePlant's speed_slew_limit = {plant_limit:g} rad/s2 and the detector's "
              f"OMEGA_SLEW_MAX = {detector_limit:g} rad/s2, are {plant_limit * Ts / worst:.2f} and "
              f"{detector_limit * Ts / worst:.2f} times the largest jump. The current: its largest "
              f"jump {worst_i:.2f} A per sample, and the detector's I_SLEW_MAX times Ts = "
              f"{i_step:g} A, {i_step / worst_i:.2f} times that. "
              f"Measured by `python bench/measure_speed_slew.py` ({LEARN} learning closings and "
              f"{RUNS} runs of each kind per design, stiff and soft impacts at x = "
              f"{', '.join(f'{x:g}' for x in X_OBSTACLES)} m, speed slew check off)."]
    return "\n".join(lines) + "\n"


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows = measure(build_plant(tmp), build_detector_native(tmp), tmp)
    text = table(rows)
    write_generated("speed_slew", text)
    print(text)


if __name__ == "__main__":
    main()
