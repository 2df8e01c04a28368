"""The detector's contract, checked on both builds (pythonfmu and native C) through fmpy.

Each test hands the FMU a signature file whose curves are chosen by the test, then feeds it sensor
samples whose verdict is known from the documented rules alone (docs/detector.md):

* the threshold output at sample k is ``mean(i) + k_factor * pooled_std(i)`` at that sample's
  signature index i: the sample count for the first ``start_samples`` samples (and while the leaf
  has not travelled one bin), then ``start_samples + dwell_samples + floor(travel /
  signature_resolution)``, never going back, for a leaf that does not stand still;
* a flag is raised only where the measured leaf speed ``tau * omega_m`` is at least ``v_min``;
* in detect-and-update mode a closing flagged by *any* method leaves the signature file as it was;
* a signature is saved atomically: the previous file is never written in place.

Built this way, a slip made identically in both builds (which the build-equality tests of
tests/test_native_detector.py cannot see) still fails here.
"""
from __future__ import annotations

import json
import math
import os

import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector, threshold_curves
from feekf_fmu.methods import METHODS, NAMES
from feekf_fmu.signature import SignatureSet
from system.detector_host import DetectorHost
from system.fmu_host import FmuError


N_SAMPLES = 3600          # indices of the signature and samples of the closings fed [-]
CRUISE_V = 0.2            # leaf speed of the closings fed [m/s]
SPREAD = (-2.0, -1.0, 0.0, 1.0, 2.0)  # per-closing offsets in units of the chosen std
LOW, HIGH = "low", "high"  # a signature the fed closing is far over, or far under


@pytest.fixture(params=["python", "native"])
def build(request):
    """The detector FMU of one build."""
    return request.getfixturevalue({"python": "detector_fmu", "native": "native_fmu"}[request.param])


@pytest.fixture
def host(build):
    with DetectorHost(build, "contract") as h:
        yield h


def write_signature(path, means: dict, stds: dict, n_closings: int = params.N_MIN) -> SignatureSet:
    """A signature file whose per-sample mean and std of each signal are the given lists."""
    sig = SignatureSet(Detector().learned_with)
    offsets = [SPREAD[j % len(SPREAD)] for j in range(n_closings)]
    centre = sum(offsets) / n_closings
    scale = math.sqrt(sum((o - centre) ** 2 for o in offsets) / (n_closings - 1))
    for o in offsets:
        z = (o - centre) / scale
        sig.add_closing({name: [m + z * s for m, s in zip(means[name], stds[name])] for name in NAMES})
    sig.save(str(path))
    return sig


def level_signature(path, levels: dict) -> SignatureSet:
    """A flat signature per signal: LOW lies far under a cruising closing, HIGH far over it."""
    value = {LOW: {"feekf": -1e6, "motor": -1e3, "inertial": -1e3, "force": -1e6},
             HIGH: {"feekf": 1e9, "motor": 1e6, "inertial": 1e6, "force": 1e9}}
    means = {name: [value[levels[name]][name]] * N_SAMPLES for name in NAMES}
    stds = {name: [1e-3] * N_SAMPLES for name in NAMES}
    return write_signature(path, means, stds)


def cruise(v: float, n: int = N_SAMPLES):
    """Sensor traces of a gate moving at constant speed v [m/s] against 600 N*s/m of friction."""
    force = 600.0 * v                                     # [N]
    i_m = force * params.TAU / params.K_T                 # [A]
    return [i_m] * n, [v / params.TAU] * n, [0.0] * n


def flags(out: dict) -> dict:
    return {name: out[f"impact_{name}"] for name in NAMES}


# ------------------------------------------------------------------ threshold at sample k

TRAVEL_BASE = params.START_SAMPLES + params.DWELL_SAMPLES  # index of the first travel bin


def signature_indices(travel: list, resolution: float = params.SIGNATURE_RESOLUTION) -> list:
    """The documented index of every sample of a leaf that never stands still, from the travel
    the detector reports."""
    out, moved, last = [], False, -1
    for k, x in enumerate(travel):
        moved = moved or x >= resolution
        i = (TRAVEL_BASE + int(x / resolution) if moved and k >= params.START_SAMPLES
             else min(k, params.START_SAMPLES - 1))
        last = max(last, i)
        out.append(last)
    return out


def test_the_force_band_widens_by_the_closings_spread_and_no_further_than_its_limit(host, tmp_path):
    """A closing whose force residual is far wider than its signature's std (here every sample
    about 2 std off): force_band_factor climbs from 1 to force_band_max and threshold_force is
    mean + factor * (curve - mean) at every sample; the other methods' thresholds are untouched."""
    path = tmp_path / "signature.json"
    # the force filter reads the cruise's 120 N: a mean 40 N (2 std) over or under it
    means = {"feekf": [600.0] * N_SAMPLES, "motor": [0.3] * N_SAMPLES,
             "inertial": [0.0] * N_SAMPLES,
             "force": [120.0 + 40.0 * (1 if (k // 7) % 2 else -1) for k in range(N_SAMPLES)]}
    stds = {"feekf": [20.0] * N_SAMPLES, "motor": [0.05] * N_SAMPLES,
            "inertial": [0.01] * N_SAMPLES, "force": [20.0] * N_SAMPLES}
    sig = write_signature(path, means, stds)
    expected = threshold_curves(sig, {"feekf": 5.0, "motor": 2.5, "inertial": 5.5, "force": 4.0},
                                1, params.N_MIN)
    record = ["threshold_force", "threshold_motor", "force_band_factor", "travel"]
    out = host.run_closing(*cruise(CRUISE_V, 4000), mode=params.MODE_DETECT, std_window=1,
                           signature_file=str(path), record=record, offset_window=0,
                           force_band_max=1.3)
    factor = out["force_band_factor"]
    assert factor[0] == 1.0 and max(factor) == 1.3 and min(factor) >= 1.0
    index = signature_indices(out["travel"])
    for k, i in enumerate(index):
        mean, curve = means["force"][i], expected["force"][i]
        assert out["threshold_force"][k] == pytest.approx(mean + factor[k] * (curve - mean),
                                                          rel=1e-12), k
        assert out["threshold_motor"][k] == pytest.approx(expected["motor"][i], rel=1e-12), k


@pytest.mark.parametrize("v", [CRUISE_V, 0.13])
def test_threshold_output_at_sample_k_is_the_signature_curve_at_its_index(host, tmp_path, v):
    """Curves that differ from index to index: an off-by-one index shows at every index, and at
    another speed the same travel reads the same index."""
    path = tmp_path / "signature.json"
    means = {"feekf": [600.0 + 150.0 * math.sin(0.7 * k) + 0.05 * k for k in range(N_SAMPLES)],
             "motor": [0.3 + 0.1 * math.cos(1.3 * k) for k in range(N_SAMPLES)],
             "inertial": [0.02 * math.sin(2.1 * k) - 1e-5 * k for k in range(N_SAMPLES)],
             "force": [120.0 + 40.0 * math.sin(0.3 * k) + 0.01 * k for k in range(N_SAMPLES)]}
    stds = {"feekf": [20.0 + 15.0 * math.sin(0.4 * k) ** 2 for k in range(N_SAMPLES)],
            "motor": [0.01 + 0.02 * (k % 7) for k in range(N_SAMPLES)],
            "inertial": [0.005 + 0.004 * math.cos(0.9 * k) ** 2 for k in range(N_SAMPLES)],
            "force": [5.0 + 3.0 * (k % 11) for k in range(N_SAMPLES)]}
    sig = write_signature(path, means, stds)
    k_factors = {"feekf": 2.5, "motor": 1.5, "inertial": 3.5, "force": 2.0}
    window = 3
    expected = threshold_curves(sig, k_factors, window, params.N_MIN)
    record = [f"threshold_{name}" for name in NAMES] + ["travel"]
    out = host.run_closing(*cruise(v, 4000), mode=params.MODE_DETECT,
                           signature_file=str(path), std_window=window, record=record,
                           force_band_max=1.0,  # the band's widening: the next test
                           **{f"k_{name}": k for name, k in k_factors.items()})
    travel = out["travel"]
    assert travel[-1] == pytest.approx(4000 * v * params.TS, rel=1e-9)
    index = signature_indices(travel)
    assert index[0] == 0 and TRAVEL_BASE + 400 < index[-1] < N_SAMPLES
    for name in NAMES:
        got = out[f"threshold_{name}"]
        want = [expected[name][i] for i in index]
        assert all(math.isfinite(w) for w in want)
        bad = [k for k, (g, w) in enumerate(zip(got, want))
               if not math.isclose(g, w, rel_tol=1e-9, abs_tol=1e-12)]
        assert not bad, (f"threshold_{name} differs from the signature curve at samples "
                         f"{bad[:5]}: got {[got[k] for k in bad[:3]]}, want {[want[k] for k in bad[:3]]}")


# ------------------------------------------------------------------ the low-speed mask

@pytest.mark.parametrize("v_min", [params.V_MIN, 0.1])
@pytest.mark.parametrize("ratio, moving", [(0.9, False), (1.1, True)])
def test_every_speed_masked_method_is_masked_below_v_min_and_only_there(host, tmp_path, v_min,
                                                                        ratio, moving):
    """Every signal is far over its signature; only the measured leaf speed [m/s] decides, for
    every method but the force method, which has no mask (feekf_fmu.methods)."""
    path = tmp_path / "signature.json"
    level_signature(path, {name: LOW for name in NAMES})
    out = host.run_closing(*cruise(ratio * v_min), mode=params.MODE_DETECT,
                           signature_file=str(path), v_min=v_min)
    assert flags(out) == {m.name: moving or not m.speed_masked for m in METHODS}


def test_the_force_method_flags_at_standstill(host, tmp_path):
    """A leaf that does not move while the drive pushes: only the force method can flag."""
    path = tmp_path / "signature.json"
    level_signature(path, {name: LOW for name in NAMES})
    n = 200
    out = host.run_closing([5.0] * n, [0.0] * n, [0.0] * n, mode=params.MODE_DETECT,
                           signature_file=str(path))
    assert flags(out) == {m.name: not m.speed_masked for m in METHODS}


@pytest.mark.parametrize("armed", [False, True], ids=["no-signature", "past-its-end"])
def test_force_watches_F_max_wherever_its_signature_has_no_threshold(host, tmp_path, armed):
    """Before arming (learn mode, no file) and past the samples a signature reaches, the force
    method compares F_hat with F_max [N]: a drive force over it flags, one under it does not."""
    path = tmp_path / "signature.json"
    values = {"mode": params.MODE_LEARN}
    if armed:  # a signature too high to flag on, 100 samples long
        level_signature(path, {name: HIGH for name in NAMES})
        sig = SignatureSet.load(str(path), Detector().learned_with, 1.0)
        for st in (*sig.stats.values(), *sig.commissioned.stats.values()):
            for column in st.COLUMNS:
                del getattr(st, column)[100:]
        sig.save(str(path))
        values = {"mode": params.MODE_DETECT}
    n = 600
    u_of = params.TAU / params.K_T  # A per N of drive force
    for force, flagged in ((1.2 * params.F_MAX, True), (0.8 * params.F_MAX, False)):
        out = host.run_closing([force * u_of] * n, [0.0] * n, [0.0] * n, signature_file=str(path),
                               **values)
        assert out["impact_force"] == flagged, force
        if flagged:
            assert out["t_detect_force"] >= (100 if armed else 0) * params.TS
        assert not out["armed_force"]  # at the last sample, past the signature's 100


@pytest.mark.parametrize("debounce", [params.DEBOUNCE, 2])
def test_a_flag_rises_on_the_debounce_th_consecutive_sample_over_the_threshold(host, tmp_path, debounce):
    """Over from the first sample on: every flag is raised at sample debounce - 1, at its time."""
    path = tmp_path / "signature.json"
    level_signature(path, {name: LOW for name in NAMES})
    out = host.run_closing(*cruise(CRUISE_V), mode=params.MODE_DETECT, signature_file=str(path),
                           debounce=debounce)
    for name in NAMES:
        assert out[f"t_detect_{name}"] == pytest.approx((debounce - 1) * params.TS, abs=1e-12), name


# ------------------------------------------------------------------ the glitch gate

def gated(omega: list, limit: float) -> list:
    """The speeds the EKF is documented to use (docs/detector.md): a sample farther than `limit`
    from the value used last and from each of the two previous raw samples is replaced by the
    value used last."""
    used, out = omega[0], []
    for k, w in enumerate(omega):
        previous = omega[max(k - 1, 0)], omega[max(k - 2, 0)]
        if abs(w - used) > limit and all(abs(w - p) > limit for p in previous):
            w = used
        out.append(w)
        used = w
    return out


def speed_trace(events: dict, base: float = CRUISE_V / params.TAU, n: int = 1000) -> list:
    """A cruise speed [rad/s] with `events` = {sample: value} applied from that sample on, or at
    that sample only when the value is a 1-tuple."""
    trace, level = [], base
    for k in range(n):
        value = events.get(k)
        if isinstance(value, tuple):
            trace.append(value[0])
            continue
        if value is not None:
            level = value
        trace.append(level)
    return trace


LIMIT = params.OMEGA_SLEW_MAX * params.TS  # [rad/s per sample]
#: case -> (speed events, the samples the gate holds)
GLITCHES = {
    "a spike far beyond the limit is held": ({500: (200.0 + 5 * LIMIT,)}, [500]),
    "a spike just beyond the limit is held": ({500: (200.0 + 1.05 * LIMIT,)}, [500]),
    "a spike under the limit passes": ({500: (200.0 + 0.75 * LIMIT,)}, []),
    "a real step passes one sample late": ({500: 200.0 + 1.5 * LIMIT}, [500]),
    "the return after a small spike is not held": (
        {500: 200.0 + 0.5 * LIMIT, 501: (200.0 + 1.45 * LIMIT,), 502: 200.0 + 0.25 * LIMIT}, []),
}


@pytest.mark.parametrize("case", GLITCHES)
def test_glitch_gate_holds_one_sample_jumps_beyond_the_slew_limit_and_nothing_else(host, tmp_path, case):
    """c_hat of the FMU equals the reference EKF (feekf_fmu.ekf) fed the documented gated speeds."""
    from feekf_fmu.ekf import FeekfEKF

    events, held = GLITCHES[case]
    omega = speed_trace(events)
    i_m, _, a_l = cruise(CRUISE_V, len(omega))
    expected_omega = gated(omega, LIMIT)
    assert [k for k, (w, e) in enumerate(zip(omega, expected_omega)) if w != e] == held
    ekf = FeekfEKF()
    expected = [ekf.step(i, w, a) for i, w, a in zip(i_m, expected_omega, a_l)]
    out = host.run_closing(i_m, omega, a_l, mode=params.MODE_LEARN,
                           signature_file=str(tmp_path / "signature.json"), record=["c_hat"])
    assert out["c_hat"] == pytest.approx(expected, rel=1e-9, abs=1e-9)
    if held:  # the control: the raw speeds give another estimate
        raw = FeekfEKF()
        assert [raw.step(i, w, a) for i, w, a in zip(i_m, omega, a_l)] != pytest.approx(expected, rel=1e-6)


# ------------------------------------------------------------------ detect and update

@pytest.mark.parametrize("method", NAMES)
def test_a_closing_flagged_by_any_one_method_leaves_the_signature_unchanged(host, tmp_path, method):
    path = tmp_path / "signature.json"
    level_signature(path, {name: LOW if name == method else HIGH for name in NAMES})
    before, mtime = path.read_bytes(), path.stat().st_mtime_ns
    out = host.run_closing(*cruise(CRUISE_V), mode=params.MODE_DETECT_AND_UPDATE,
                           signature_file=str(path))
    assert flags(out) == {name: name == method for name in NAMES}
    assert path.read_bytes() == before and path.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in tmp_path.iterdir()) == ["signature.json"]


def test_an_unflagged_closing_is_merged_and_saved_atomically(host, tmp_path):
    """The control of the test above, and the atomic save: the file is replaced by a new one
    (rename), so a hard link to the old file still holds the old signature, byte for byte."""
    path = tmp_path / "signature.json"
    level_signature(path, {name: HIGH for name in NAMES})
    before = path.read_bytes()
    old = tmp_path / "old.json"
    os.link(path, old)
    # the closing lies far under the level signature: learned only without the residual rule
    # (docs/learning.md), its move clipped by the step bound
    out = host.run_closing(*cruise(CRUISE_V), mode=params.MODE_DETECT_AND_UPDATE,
                           signature_file=str(path), merge_residual_max=1e9)
    assert not any(flags(out).values())
    saved = json.loads(path.read_text())
    assert saved["n_closings"] == params.N_MIN + 1
    assert old.read_bytes() == before, "the signature file was written in place, not replaced"
    assert path.stat().st_ino != old.stat().st_ino
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.json", "signature.json"]


def test_relearn_replaces_the_signature_with_this_closing_alone(host, tmp_path):
    """Mode 3, the maintenance relearn, in both builds: the file's 15 closings are not read, the
    closing is the first of a new signature, written at once; then learn mode adds to it; a
    relearn closing with a flag leaves the file as it was."""
    path = tmp_path / "signature.json"
    level_signature(path, {name: HIGH for name in NAMES})
    out = host.run_closing(*cruise(CRUISE_V), mode=params.MODE_RELEARN, signature_file=str(path))
    assert not any(flags(out).values())
    relearned = json.loads(path.read_text())
    assert relearned["n_closings"] == 1
    assert abs(relearned["signals"]["force"]["mean"][0]) < 1e6  # not the file's 1e9 level
    host.run_closing(*cruise(CRUISE_V), mode=params.MODE_LEARN, signature_file=str(path))
    assert json.loads(path.read_text())["n_closings"] == 2
    before = path.read_bytes()
    n = N_SAMPLES
    pushing = [2.0 * params.F_MAX * params.TAU / params.K_T] * n  # over F_max: a pinned leaf
    out = host.run_closing(pushing, [0.0] * n, [0.0] * n, mode=params.MODE_RELEARN,
                           signature_file=str(path))
    assert out["impact_force"]
    assert path.read_bytes() == before


@pytest.mark.parametrize("parameters, problem", [
    ({"signature_resolution": 0.0}, "signature_resolution"),
    ({"start_duration": float("inf")}, "start_duration"),
    ({"dwell_duration": 0.0}, "dwell_duration"),
    ({"v_still": -1.0}, "v_still"),
    ({"offset_distance": 0.0}, "offset_distance"),
    ({"offset_distance": float("inf")}, "offset_distance"),
    ({"offset_speed_floor": -0.1}, "offset_speed_floor"),
    ({"spread_time_constant": 0.0}, "spread_time_constant"),
    ({"force_band_max": 0.5}, "force_band_max"),
    ({"offset_window": -1}, "offset_window"),
    ({"cut_blanking": -0.1}, "cut_blanking"),
    ({"cut_blanking": float("inf")}, "cut_blanking")])
def test_an_invalid_index_offset_or_blanking_parameter_fails_initialisation_naming_it(
        host, tmp_path, parameters, problem):
    """Both builds refuse it with fmi2Error and a message naming the parameter (the native build
    refuses a non-finite Real already at fmi2SetReal)."""
    with pytest.raises(FmuError, match=problem):
        host.start(mode=params.MODE_LEARN, signature_file=str(tmp_path / "s.json"), **parameters)
