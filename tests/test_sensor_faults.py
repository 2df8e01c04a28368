"""Sensor faults injected in GatePlant (fault_kind) on impact-free closings: what the detector does.

The detector (FeekfDetector.fmu, defaults) learns a signature on 15 clean closings, then runs in
detect mode on impact-free closings with one injected fault each. Required of every fault: the
closing still completes, and no false impact, whether the detector flags the sensor fault (it
does when an input is non-finite or implausible) or rides through it (graceful degradation).

The tables of docs/reliability.md are written to docs/generated/sensor_faults.md and
sensor_fault_scan.md (the amplitude scans of spikes and glitches), and printed, by (about 30 s)::

    python tests/test_sensor_faults.py [dist/GatePlant.fmu dist/FeekfDetector.fmu]
"""
from __future__ import annotations

import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

if __name__ == "__main__":  # run as a script from the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu import params
from system.plant import FAULTS
from system.scenario import Scenario
from system.simulation import FLAGS, GateSystem

LEARN_SEEDS = range(100, 115)     # 15 learning closings, as the campaign (n_min = 15)
FAULT_SEEDS = (501, 502)          # impact-free closings per fault
DETECT = 1

#: Each injected fault: plant parameters (docs/plant.md) and what it models.
CASES = {
    "none": ({}, "no fault (reference)"),
    "accel_dropout": ({"fault_kind": FAULTS["accel_dropout"], "fault_time": 5.0,
                       "fault_duration": 1.0}, "a_meas = 0 for 1 s from t = 5 s (cruise)"),
    "accel_stuck": ({"fault_kind": FAULTS["accel_stuck"], "fault_time": 5.0,
                     "fault_duration": 1.0}, "a_meas frozen for 1 s from t = 5 s"),
    "accel_saturation": ({"fault_kind": FAULTS["accel_saturation"], "fault_time": 0.0,
                          "fault_duration": 30.0, "accel_range": 0.2},
                         "a_meas clipped to +-0.2 m/s2 the whole closing (ramp-up is 0.4 m/s2)"),
    "current_spikes": ({"fault_kind": FAULTS["current_spikes"], "fault_time": 3.0,
                        "fault_duration": 4.0, "fault_period": 0.5, "current_spike": 20.0},
                       "+20 A on i_meas, one sample every 0.5 s from t = 3 s to 7 s (8 spikes)"),
    "current_spike_absurd": ({"fault_kind": FAULTS["current_spikes"], "fault_time": 5.0,
                              "fault_duration": 0.001, "current_spike": 5000.0},
                             "one +5 kA sample on i_meas at t = 5 s (beyond the 1 kA limit)"),
    "resolver_glitch": ({"fault_kind": FAULTS["resolver_glitch"], "fault_time": 5.0,
                         "resolver_glitch": 0.5},
                        "resolver angle jumps by 0.5 rad at t = 5 s: one 500 rad/s speed spike"),
    **{f"resolver_glitch_{g:g}": ({"fault_kind": FAULTS["resolver_glitch"], "fault_time": 5.0,
                                   "resolver_glitch": g},
                                  f"resolver angle jumps by {g:g} rad at t = 5 s: one "
                                  f"{g * 1e3:.0f} rad/s speed spike")
       for g in (0.05, 0.1, 0.2)},
    "lost_sample": ({"fault_kind": FAULTS["lost_sample"], "fault_time": 5.0,
                     "fault_duration": 2.0, "fault_period": 0.1},
                    "every sensor output holds its previous value, one sample every 0.1 s "
                    "from t = 5 s to 7 s (20 lost samples)"),
}


@dataclass
class Outcome:
    fault: str
    seed: int
    sensor_fault: bool
    impacts: dict           # method -> flag raised
    margin: float           # feekf_margin: how far the FEEKF stayed from a flag [N.s/m]
    closed: bool
    warnings: int


def feekf_margin(r) -> float:
    """How far the FEEKF stayed from a flag [N.s/m]: over every run of `debounce` armed samples
    (leaf faster than v_min), the smallest excess of the threshold over the signal it is compared
    with, c_hat net of the closing's offset F_offset/v; NaN if never armed. Positive: no flag."""
    v = params.TAU * r["omega_meas"]
    armed = (r["armed_feekf"] > 0.5) & (v >= params.V_MIN)
    net = r["c_hat"] - np.where(v > 0, r["F_offset"] / np.where(v > 0, v, 1.0), 0.0)
    gap = np.where(armed, r["threshold_feekf"] - net, np.inf)
    n = params.DEBOUNCE
    if not armed.any() or gap.size < n:
        return math.nan
    windows = np.lib.stride_tricks.sliding_window_view(gap, n)
    return float(np.min(np.max(windows, axis=1)))


def learn(system: GateSystem, signature: Path) -> None:
    for seed in LEARN_SEEDS:
        system.run(Scenario(impact="none", seed=seed),
                   {"mode": 0, "signature_file": str(signature)})


def run_fault(system: GateSystem, signature: Path, fault: str, seed: int) -> Outcome:
    plant_values, _ = CASES[fault]
    det = system.detector
    start = len(det.messages)
    r = system.run(Scenario(impact="none", seed=seed, plant=dict(plant_values)),
                   {"mode": DETECT, "signature_file": str(signature)})
    flagged = bool(det.get("sensor_fault"))
    margin = feekf_margin(r)
    warnings = sum(1 for status, _, _ in det.messages[start:] if status == "Warning")
    return Outcome(fault, seed, flagged,
                   {m: bool(r[flag][-1] > 0.5) for m, flag in FLAGS.items()}, margin,
                   bool(system.plant.get("closed")), warnings)


def fault_outcomes(plant_fmu, detector_fmu, folder: Path, learner=None) -> list[Outcome]:
    """Every case on every seed, detected by `detector_fmu`; the signature is learned by it too,
    or by `learner` (a GateSystem factory) when given."""
    signature = folder / "signature.json"
    if learner is not None:
        with learner() as system:
            learn(system, signature)
    with GateSystem(plant_fmu, detector_fmu) as system:
        if learner is None:
            learn(system, signature)
        return [run_fault(system, signature, fault, seed)
                for fault in CASES for seed in FAULT_SEEDS]


def markdown_table(outcomes: list[Outcome]) -> str:
    rows = [f"| fault | injected | seed | sensor_fault | false impact {' / '.join(FLAGS)} "
            "| margin from a flag [N.s/m] | closed |",
            "|---|---|---|---|---|---|---|"]
    for o in outcomes:
        flags = " / ".join("yes" if o.impacts[m] else "no" for m in FLAGS)
        rows.append(f"| {o.fault} | {CASES[o.fault][1]} | {o.seed} | "
                    f"{'yes' if o.sensor_fault else 'no'} | {flags} | {o.margin:.0f} | "
                    f"{'yes' if o.closed else 'no'} |")
    return "\n".join(rows) + "\n"


# ----------------------------------------------------------------------------- tests

@pytest.fixture(scope="module")
def outcomes(plant_fmu, detector_fmu, native_fmu, engine_library, tmp_path_factory):
    """The faults are detected by the pythonfmu build; the clean learning closings, which no
    fault touches, run on the native build and engine (the same signature to 1e-9, and each build
    reads the other's file: tests/test_native_detector.py)."""
    def learner():
        return GateSystem(plant_fmu, native_fmu, engine="native")

    return {(o.fault, o.seed): o
            for o in fault_outcomes(plant_fmu, detector_fmu, tmp_path_factory.mktemp("faults"),
                                    learner)}


#: Faults that do raise a false impact with the current detector (feekf_fmu/, not changed here),
#: by (method, fault): recorded in docs/reliability.md with their numbers. strict: an XPASS fails
#: the run, so the docs are updated when the detector learns to ride through them.
KNOWN_FALSE_IMPACTS: dict[tuple[str, str], str] = {
    # FEEKF: none left: the current spike is held off the EKF by the detector's glitch gate, and
    # the resolver glitch by the drive's speed plausibility check (plant speed_slew_limit).
    # Force: none left since the signature is indexed by travel: the 0.5 rad angle jump
    # is kept, so the drive switches off at the closed position 3 ms away from where the learned
    # closings did, which a time-indexed threshold did not follow.
}


@pytest.mark.parametrize("method", ["feekf", "force"])
@pytest.mark.parametrize("fault", list(CASES))
def test_injected_sensor_fault_raises_no_false_impact(outcomes, fault, method, request):
    """Neither the FEEKF nor the force method, which shares its fault handling and watches down
    to standstill, takes a sensor fault for an impact."""
    if (method, fault) in KNOWN_FALSE_IMPACTS:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_FALSE_IMPACTS[method, fault]))
    for seed in FAULT_SEEDS:
        o = outcomes[(fault, seed)]
        assert o.closed, f"{fault}, seed {seed}: the gate did not close"
        assert not o.impacts[method], f"{fault}, seed {seed}: false {method} impact, {o}"


def test_implausible_current_is_flagged_as_a_sensor_fault_with_a_warning(outcomes):
    for seed in FAULT_SEEDS:
        o = outcomes[("current_spike_absurd", seed)]
        assert o.sensor_fault and o.warnings >= 1 and o.margin > 0, o


def test_plausible_faults_are_not_flagged_as_sensor_faults(outcomes):
    """Within the plausibility limits a fault is ridden through, not flagged (the closing would
    otherwise be lost for learning)."""
    for fault in ("accel_dropout", "accel_stuck", "lost_sample", "current_spikes"):
        for seed in FAULT_SEEDS:
            assert not outcomes[(fault, seed)].sensor_fault, (fault, seed)


def test_reference_closing_without_fault_is_clean(outcomes):
    for seed in FAULT_SEEDS:
        o = outcomes[("none", seed)]
        assert not o.sensor_fault and not any(o.impacts.values()) and o.margin > 0, o


#: Amplitude scans (``--scan``): the largest fault that still raises no false FEEKF impact.
SCANS = {
    "current_spikes": ("current_spike", [2.0, 3.0, 3.5, 4.0, 4.5, 5.0, 10.0, 15.0, 20.0, 50.0]),
    "resolver_glitch": ("resolver_glitch", [0.01, 0.02, 0.025, 0.03, 0.05, 0.1, 0.2, 0.5]),
}


def test_no_current_spike_of_any_scanned_amplitude_raises_a_false_impact(plant_fmu, native_fmu,
                                                                         tmp_path):
    """The glitch gate's blind spot: a spike just under the gate's step passes into the EKF. The
    gate's step is set so that what passes stays inside the FEEKF's band (at the former 5 A, the
    scan's 5 A spikes raised a false FEEKF impact); larger spikes are held. Every scanned
    amplitude, on both fault seeds, on the native build (the builds agree sample for sample)."""
    name, amplitudes = SCANS["current_spikes"]
    signature = tmp_path / "signature.json"
    false = []
    with GateSystem(plant_fmu, native_fmu) as system:
        learn(system, signature)
        for amplitude in amplitudes:
            CASES["scan"] = ({**CASES["current_spikes"][0], name: amplitude}, "")
            for seed in FAULT_SEEDS:
                o = run_fault(system, signature, "scan", seed)
                if any(o.impacts.values()) or not o.margin > 0:
                    false.append((amplitude, seed, o.impacts, round(o.margin)))
    CASES.pop("scan", None)
    assert not false, f"(amplitude [A], seed, flags, margin [N.s/m]): {false}"


def scan(plant_fmu, detector_fmu, folder: Path, seed: int = FAULT_SEEDS[0]) -> str:
    signature = folder / "signature.json"
    rows = [f"| fault | amplitude | sensor_fault | false impact {' / '.join(FLAGS)} | "
            "margin from a flag [N.s/m] |", "|---|---|---|---|---|"]
    with GateSystem(plant_fmu, detector_fmu) as system:
        learn(system, signature)
        for fault, (name, amplitudes) in SCANS.items():
            base = dict(CASES[fault][0])
            for amplitude in amplitudes:
                CASES["scan"] = ({**base, name: amplitude}, "")
                o = run_fault(system, signature, "scan", seed)
                flags = " / ".join("yes" if o.impacts[m] else "no" for m in FLAGS)
                rows.append(f"| {fault} | {name} = {amplitude:g} | "
                            f"{'yes' if o.sensor_fault else 'no'} | {flags} | {o.margin:.0f} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    from system.docs import write_generated

    args = sys.argv[1:]
    plant = args[0] if args else "dist/GatePlant.fmu"
    detector = args[1] if len(args) > 1 else "dist/FeekfDetector.fmu"
    with tempfile.TemporaryDirectory() as tmp:
        folders = [Path(tmp) / name for name in ("faults", "scan")]  # one signature each
        for folder in folders:
            folder.mkdir()
        for name, text in (("sensor_faults", markdown_table(fault_outcomes(plant, detector, folders[0]))),
                           ("sensor_fault_scan", scan(plant, detector, folders[1]))):
            write_generated(name, text)
            print(text)
