"""The step rule of the C FMUs (fmu_src/common/fmu.h) in hosts that add up their time.

A host that adds 1 ms steps in floating point (t += 0.001) reaches 17.999999999999016 s after
18 000 steps, and a host that then steps to its stop time of 18 s adds a last step of 9.84e-13 s.
Both C FMUs round the host's time to their grid (GatePlant: Ts/10, the detector: Ts) within a
tolerance, add no sample for the sub-tolerance step, and refuse a step that ends off the grid.
The detection time is start + k * Ts in both detector builds, so they agree to the bit there.
The FMI 3.0 builds (dist/fmi3/) follow the same rule, computed by fmi3_cosim.c.
"""

import json
import math

import pytest

from feekf_fmu import params
from system.fmu_host import FmuError, FmuHost
from system.scenario import Scenario

H = 1e-3         # s, the communication step, = Ts of both FMUs
T_STOP = 18.0    # s, the host's stop time: 18 000 steps
SENSORS = (("i_meas", "i_m"), ("omega_meas", "omega_m"), ("a_meas", "a_l"))
STIFF = Scenario(impact="stiff", x_obstacle=1.5, seed=21)


def closing(plant: FmuHost, detector: FmuHost, scenario: Scenario, detector_values: dict,
            accumulate: bool) -> dict:
    """Plant and detector coupled through fmpy at 1 ms up to T_STOP; the detector's outputs.

    accumulate: the host's time is t += H and it ends with the step left to T_STOP (9.84e-13 s);
    else t = k * H and no last step.
    """
    plant.start(scenario.plant_start_values())
    detector.start({**scenario.detector, **detector_values})
    read = plant.real_reader([p for p, _ in SENSORS])
    write = detector.real_writer([d for _, d in SENSORS])
    step_plant, step_detector = plant.stepper(), detector.stepper()
    t = 0.0
    n = round(T_STOP / H)
    for k in range(n):
        if not accumulate:
            t = k * H
        write(list(read()))
        step_detector(t, H)
        step_plant(t, H)
        t += H
    if accumulate:
        last = T_STOP - t
        assert t == 17.999999999999016 and 0 < last < 1e-12  # the host the time-drift bug was found with
        write(list(read()))
        step_detector(t, last)
        step_plant(t, last)
    out = {name: detector.get(name) for name in
           ("t_detect_feekf", "t_detect_motor", "t_detect_inertial", "c_hat", "n_closings")}
    out["x_leaf"] = plant.get("x_leaf")
    detector.terminate()
    plant.terminate()
    return out


@pytest.fixture(scope="module")
def hosts(plant_fmu, native_fmu, detector_fmu, plant_fmu3, native_fmu3):
    hs = {"plant": FmuHost(plant_fmu, "plant"), "native": FmuHost(native_fmu, "native"),
          "pythonfmu": FmuHost(detector_fmu, "pythonfmu"),
          "plant-fmi3": FmuHost(plant_fmu3, "plant3"), "native-fmi3": FmuHost(native_fmu3, "native3")}
    yield hs
    for h in hs.values():
        h.close()


def _signature_length(path) -> int:
    """Indices of the signature: for a leaf at rest, within the time-indexed start, its samples."""
    signals = json.loads(path.read_text())["signals"]
    lengths = {len(s["W"]) for s in signals.values()}
    assert len(lengths) == 1
    return lengths.pop()


def _dwell_samples(path) -> int:
    """Samples the learned closing spent standing still at the closed position: the dwell part
    of the signature's index is one index per sample (docs/detector.md), so one sample more or
    less shows there."""
    _signature_length(path)
    W = json.loads(path.read_text())["signals"]["feekf"]["W"]
    dwell = W[params.START_SAMPLES:params.START_SAMPLES + params.DWELL_SAMPLES]
    visited = sum(1 for w in dwell if w > 0)
    assert 0 < visited < params.DWELL_SAMPLES  # a dwell, not capped: every sample counts
    return visited


@pytest.mark.parametrize("plant, build", [("plant", "native"), ("plant", "pythonfmu"),
                                          ("plant-fmi3", "native-fmi3")])
def test_float_accumulated_1ms_steps_are_accepted_and_learn_as_many_samples_as_integer_time(
        hosts, tmp_path, plant, build):
    results, lengths = {}, {}
    for accumulate in (False, True):
        path = tmp_path / f"sig_{accumulate}.json"
        results[accumulate] = closing(hosts[plant], hosts[build],
                                      Scenario(impact="none", seed=5),
                                      {"mode": params.MODE_LEARN, "signature_file": str(path)},
                                      accumulate)
        lengths[accumulate] = _dwell_samples(path)
    assert lengths[True] == lengths[False]  # no sample for 9.84e-13 s
    # the plant's trajectory does not see the host's rounding either
    assert results[True]["x_leaf"] == results[False]["x_leaf"]
    assert results[True]["c_hat"] == results[False]["c_hat"]


def test_both_detector_builds_give_the_same_detection_time_in_a_host_that_adds_up_time(
        hosts, native_signature):
    values = {"mode": params.MODE_DETECT, "signature_file": str(native_signature)}
    pairs = {"native": "plant", "pythonfmu": "plant", "native-fmi3": "plant-fmi3"}
    t = {(build, accumulate): closing(hosts[plant], hosts[build], STIFF, values, accumulate)
         for build, plant in pairs.items() for accumulate in (False, True)}
    for method in ("feekf", "motor", "inertial"):
        name = f"t_detect_{method}"
        times = {key: r[name] for key, r in t.items()}
        print(method, times)
        assert len(set(times.values())) == 1, times  # bit-identical, builds and hosts alike
    t_feekf = t[("native", True)]["t_detect_feekf"]
    assert math.isfinite(t_feekf) and t_feekf > 0
    assert t_feekf == round(t_feekf / H) * H  # k * Ts, not the host's accumulated time


@pytest.mark.parametrize("build", ["native", "pythonfmu"])
def test_a_step_of_two_samples_advances_two_samples(hosts, tmp_path, build):
    det = hosts[build]
    path = tmp_path / "sig.json"
    det.start({"mode": params.MODE_LEARN, "signature_file": str(path)})
    step = det.stepper()
    for k in range(10):
        step(k * 2 * H, 2 * H)
    step(20 * H, H)  # the communication point 20 ms is the detector's time
    det.terminate()
    assert _signature_length(path) == 21


@pytest.mark.parametrize("fmu, h", [("plant", 1.5e-4), ("native", 1.5e-3), ("native", 5e-4),
                                    ("pythonfmu", 1.5e-3), ("plant-fmi3", 1.5e-4),
                                    ("native-fmi3", 1.5e-3)])
def test_a_step_ending_off_the_grid_is_refused_with_a_logged_message(hosts, tmp_path, fmu, h):
    host = hosts[fmu]
    host.start({} if fmu.startswith("plant") else {"signature_file": str(tmp_path / "sig.json")})
    step = host.stepper()
    step(0.0, H)
    with pytest.raises(FmuError, match="is not a multiple of the .* off that grid"):
        step(H, h)
    if host.fmi_version == 3:  # the message names the call the host made
        assert host.last_error().startswith("fmi3DoStep: step size")


def test_the_pythonfmu_build_uses_the_tolerance_of_the_c_plumbing():
    """One rule: feekf_fmu.params transcribes fmu_src/common/fmu.h's constants."""
    import re
    from pathlib import Path

    header = (Path(__file__).resolve().parents[1] / "fmu_src/common/fmu.h").read_text()
    rtol = re.search(r"#define FMU_TIME_RTOL ([0-9.e+-]+)", header).group(1)
    fraction = re.search(r"fmin\(FMU_TIME_RTOL \* fmax\(1\.0, fabs\(t\)\), ([0-9.e+-]+) \* \(grid\)\)",
                         header).group(1)
    assert float(rtol) == params.TIME_RTOL and float(fraction) == params.GRID_TOLERANCE_MAX
    limit = re.search(r"#define FEEKF_MAX_SAMPLES_PER_STEP (\d+)LL", (
        Path(__file__).resolve().parents[1] / "fmu_src/FeekfDetectorNative/model.h").read_text())
    assert int(limit.group(1)) == params.MAX_SAMPLES_PER_STEP
