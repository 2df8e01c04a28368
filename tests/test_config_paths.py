"""Configuration paths that only one build or one study used to take.

* The detector without the accelerometer (``use_accelerometer = false``): the native build against
  the Python build sample for sample, on closings whose leaf is held still at the start for
  longer than the time-indexed start (so the index of a leaf held still before it has travelled
  one bin is on both builds' path too), and blind to the accelerometer's signal.
* The signature index of a leaf held still before it has travelled one bin: the last sample of
  the start, however long it stands (feekf_fmu/detector.py, the Python source of truth).
* The plant's drag zone while the leaf reverses: against the motion, so opening, in the + closing
  frame it is negative, and the drive pulls harder to open through it.
"""
from __future__ import annotations


import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector
from feekf_fmu.synthetic import simulate_closings
from feekf_fmu.variables import OUTPUT, VARIABLES
from system.detector_host import DetectorHost
from test_native_detector import assert_close  # one tolerance for the twin builds

RECORD = [row[0] for row in VARIABLES if row[2] == OUTPUT and row[1] == "Real"
          and not row[0].startswith("t_detect_")]
FINAL = [row[0] for row in VARIABLES if row[2] == OUTPUT and row[0] not in RECORD]
HELD = 1.5  # s the leaf stands before it starts, longer than the time-indexed start
N_LEARN = 3


def _held_then(closing, seconds=HELD, a_noise=None):
    """`closing` (i, omega, a) after `seconds` of a leaf held still: the drive's current at rest,
    no speed, and the accelerometer's noise (or `a_noise`)."""
    n = int(round(seconds / params.TS))
    rng = np.random.default_rng(7)
    i, w, a = (np.asarray(x, float) for x in closing)
    still_a = rng.normal(0.0, 0.02, n) if a_noise is None else np.full(n, a_noise)
    return (np.concatenate([np.full(n, i[0]), i]).tolist(),
            np.concatenate([np.zeros(n), w]).tolist(),
            np.concatenate([still_a, a]).tolist())


@pytest.fixture(scope="module")
def without_accelerometer(detector_fmu, native_fmu, tmp_path_factory):
    """Both builds, use_accelerometer false and n_min 3: learn three held-still-first synthetic
    closings, then detect on a clean one and a stiff impact; every Real output recorded."""
    folder = tmp_path_factory.mktemp("no-accelerometer")
    learn = simulate_closings(N_LEARN, seed=41)
    detect = {"clean": simulate_closings(1, seed=42).closing(0),
              "stiff": simulate_closings(1, seed=43, obstacle="stiff", x_obstacle=1.5).closing(0)}
    common = {"use_accelerometer": False, "n_min": N_LEARN}
    out = {}
    for build, fmu in (("python", detector_fmu), ("native", native_fmu)):
        path = folder / f"{build}.json"
        with DetectorHost(fmu, build) as host:
            for j in range(N_LEARN):
                host.run_closing(*_held_then(learn.closing(j)), mode=params.MODE_LEARN,
                                 signature_file=str(path), **common)
            for name, closing in detect.items():
                out[build, name] = host.run_closing(*_held_then(closing), record=RECORD,
                                                    mode=params.MODE_DETECT,
                                                    signature_file=str(path), **common)
            # the accelerometer's signal replaced by a constant: nothing may change
            out[build, "blind"] = host.run_closing(*_held_then(detect["stiff"], a_noise=3.0),
                                                   record=RECORD, mode=params.MODE_DETECT,
                                                   signature_file=str(path), **common)
            a_const = [3.0] * len(out[build, "blind"]["c_hat"])
            i, w, _ = _held_then(detect["stiff"])
            out[build, "blind"] = (out[build, "blind"],
                                   host.run_closing(i, w, a_const, record=RECORD,
                                                    mode=params.MODE_DETECT,
                                                    signature_file=str(path), **common))
    return out


@pytest.mark.parametrize("closing", ["clean", "stiff"])
def test_without_accelerometer_both_builds_are_equal_sample_for_sample(without_accelerometer,
                                                                       closing):
    py, nat = without_accelerometer["python", closing], without_accelerometer["native", closing]
    for name in RECORD:
        assert_close(nat[name], py[name], name)
    assert {k: nat[k] for k in FINAL} == {k: py[k] for k in FINAL}
    if closing == "stiff":
        assert nat["impact_feekf"] and nat["impact_force"]
        assert not nat["armed_inertial"]  # the pure-inertial method needs the accelerometer
    else:
        assert not nat["impact_feekf"]


@pytest.mark.parametrize("build", ["python", "native"])
def test_without_accelerometer_its_signal_changes_nothing_but_the_inertial_method(
        without_accelerometer, build):
    noisy, constant = without_accelerometer[build, "blind"]
    for name in RECORD:
        if "inertial" not in name:
            assert_close(constant[name], noisy[name], name)


# ----------------------------------------------------------- the index of a leaf held still

@pytest.mark.parametrize("held", [0.3, 0.8, 2.5], ids=["within-start", "start", "beyond-start"])
def test_a_leaf_held_still_before_one_bin_stays_at_the_last_start_index(held):
    det = Detector()
    start, resolution = det.start_samples, det.resolution
    n_held = int(round(held / params.TS))
    i, w, a = _held_then(simulate_closings(1, seed=44).closing(0), seconds=held)
    travel, indices, travels = 0.0, [], []
    for k in range(n_held + 3000):
        det.step(i[k], w[k], a[k], k * params.TS)
        travel += det.tau * w[k] * params.TS
        indices.append(det.index)
        travels.append(travel)
        if k < start:
            assert det.index == k, k
        elif travel < resolution:
            assert det.index == start - 1, f"sample {k}: index {det.index}, travel {travel:.4f} m"
    first_bin = next(k for k in range(len(indices)) if indices[k] >= det._travel_base)
    # past the start, the first travel index is the bin the travel has reached
    assert first_bin >= start and travels[first_bin] >= resolution
    assert indices[first_bin] == det._travel_base + int(travels[first_bin] / resolution)
    if held > 0.8:  # held beyond the start: standing, then moving, all at the start's last index
        assert set(indices[start:first_bin]) == {start - 1}


# --------------------------------------------------------------- the drag zone, reversing

def test_the_drag_zone_opposes_the_reversing_leaf(plant_fmu):
    from system import plant
    from system.fmu_host import FmuHost

    quiet = {"noise_enabled": False, "mass_variation": 0.0, "friction_variation": 0.0,
             "obstacle": 2, "x_obstacle": 1.0}  # a soft obstacle; the stop at contact reverses
    drag = {"drag_force": 150.0, "drag_start": 0.2, "drag_end": 1.2}
    p = plant.DEFAULTS
    names = ["x_leaf", "v_true", "F_drag", "i_cmd", "F_contact"]
    runs = {}
    with FmuHost(plant_fmu) as host:
        for label, world in (("without", {}), ("with", drag)):
            host.start({**quiet, **world})
            read, step = host.real_reader(names), host.stepper()
            rows, stopped = [], False
            for k in range(9000):
                y = list(read())
                rows.append(y)
                if not stopped and y[4] > 0:
                    host.set(stop=True)
                    stopped = True
                step(k * 1e-3, 1e-3)
            host.terminate()
            runs[label] = np.array(rows)
    r = runs["with"]
    x, v, F_drag = r[:, 0], r[:, 1], r[:, 2]
    in_zone = (x >= drag["drag_start"]) & (x < drag["drag_end"])
    reversing = in_zone & (v < -20 * p["v_coulomb"])
    closing = in_zone & (v > 20 * p["v_coulomb"])
    assert reversing.sum() > 500, "the leaf did not reverse through the drag zone"
    assert np.allclose(F_drag[reversing], -drag["drag_force"], rtol=1e-6)
    assert np.allclose(F_drag[closing], drag["drag_force"], rtol=1e-6)
    # the drive pulls harder to open through it: the current shifts by the drag's, opening
    per_newton = plant.transmission_ratio() / (p["efficiency"] * p["K_t"])
    base = runs["without"]
    rev_base = (base[:, 1] < -20 * p["v_coulomb"])
    shift = r[reversing, 3].mean() - base[rev_base, 3].mean()
    assert shift == pytest.approx(-drag["drag_force"] * per_newton, rel=0.1)
    # and the reversal still ends after reverse_distance
    assert x[reversing].max() - x[reversing].min() == pytest.approx(p["reverse_distance"], abs=0.02)
