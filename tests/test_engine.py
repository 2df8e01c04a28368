"""The native engine (system/batch.py, tools/fmi_batch.c) against the fmpy engine, through the
real FMUs: the same rows bit for bit on every kind of closing, and byte-identical runs.csv /
sweep.csv of a short campaign, a short sweep and a reliability chain."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from feekf_fmu.params import Mode
from system.batch import EngineError, check_fmus
from system.campaign import CampaignConfig, run_campaign
from system.reliability import ReliabilityConfig, run_reliability
from system.scenario import Scenario
from system.simulation import GateSystem
from system.sweep import SweepConfig, run_sweep


def both(plant_fmu, detector_fmu, runs, before=lambda: None):
    """The results of `runs` [(scenario, detector values)] with each engine, in one instance;
    `before()` runs before each engine's runs."""
    results = {}
    for engine in ("fmpy", "native"):
        before()
        with GateSystem(plant_fmu, detector_fmu, engine=engine) as system:
            results[engine] = [system.run(s, v) for s, v in runs]
    return results


def test_every_kind_of_closing_gives_the_same_rows_bit_for_bit(plant_fmu, native_fmu,
                                                              native_signature, engine_library,
                                                              tmp_path):
    detect = {"mode": Mode.DETECT, "signature_file": str(native_signature)}
    runs = [
        (Scenario(impact="none", seed=1), detect),                      # ends when closed
        (Scenario(impact="none", seed=2),
         {"mode": Mode.DETECT_AND_UPDATE, "signature_file": str(tmp_path / "updated.json")}),
        (Scenario(impact="stiff", x_obstacle=1.5, seed=3, after_contact=0.4), detect),
        *[(Scenario(impact="soft", x_obstacle=1.2, seed=4, stop_on=flag, duration=9.0,
                    after_contact=2.0), detect) for flag in ("feekf", "motor", "inertial")],
        (Scenario(impact="stiff", x_obstacle=0.8, seed=5, stop_on="contact", duration=6.0),
         detect),                                                       # stop at contact
        (Scenario(impact="none", seed=6, duration=2.0), detect),       # ends at the duration
    ]
    results = both(plant_fmu, native_fmu, runs,
                   lambda: shutil.copy(native_signature, tmp_path / "updated.json"))
    for (scenario, _), a, b in zip(runs, results["fmpy"], results["native"]):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), scenario
    stopped = results["native"][3]
    assert stopped["impact_feekf"].any() and stopped["time"][-1] < 9.0
    plant_alone = both(plant_fmu, None, [(Scenario(impact="soft", seed=7), None)])
    assert plant_alone["fmpy"][0].tobytes() == plant_alone["native"][0].tobytes()


def test_short_campaign_runs_csv_is_byte_identical(plant_fmu, native_fmu, engine_library,
                                                   tmp_path):
    out = {}
    for engine in ("fmpy", "native"):
        # every phase, two closings of each impact kind in each zone
        config = CampaignConfig(learn=5, validate=2, impacts=2, zone_impacts=2, workers=1,
                                engine=engine, detector={"n_min": 5}, en12453_mid_travel=(),
                                en12453_before_closed=(0.05,), en12453_repetitions=1)
        run_campaign(config, tmp_path / engine, plant_fmu, native_fmu, progress=False)
        out[engine] = tmp_path / engine
    for name in ("runs.csv", "signature.json", "example_stiff.csv", "example_soft.csv"):
        assert (out["fmpy"] / name).read_bytes() == (out["native"] / name).read_bytes(), name
    # without the figures: the same rows and signature, no PNG or example CSV
    config = CampaignConfig(learn=5, validate=2, impacts=2, zone_impacts=2, workers=2,
                            engine="native", figures=False, detector={"n_min": 5},
                            en12453_mid_travel=(), en12453_before_closed=(0.05,), en12453_repetitions=1)
    run_campaign(config, tmp_path / "bare", plant_fmu, native_fmu, progress=False)
    for name in ("runs.csv", "signature.json"):
        assert (out["fmpy"] / name).read_bytes() == (tmp_path / "bare" / name).read_bytes(), name
    assert not list((tmp_path / "bare").glob("*.png")) and not list((tmp_path / "bare").glob("ex*"))
    assert len(list(out["native"].glob("*.png"))) == 5


def test_short_sweep_csv_is_byte_identical(plant_fmu, native_fmu, engine_library, tmp_path):
    data = {}
    for engine in ("fmpy", "native"):
        sweep = SweepConfig(learn=5, validate=1, impacts=1, en12453=(), crossover=(10.0, 40.0),
                            detector={"n_min": (5,)}, workers=1, engine=engine)
        data[engine] = run_sweep(sweep, tmp_path / engine, plant_fmu, native_fmu,
                                 progress=False).read_bytes()
    assert data["fmpy"] == data["native"] and data["fmpy"].count(b"\n") == 1 + 2 * 8


def test_reliability_chain_is_byte_identical(plant_fmu, native_fmu, engine_library, tmp_path):
    data = {}
    for engine in ("fmpy", "native"):
        config = ReliabilityConfig(chains=1, learn=5, free=3, impacts=1, workers=1,
                                   engine=engine)
        run_reliability(config, tmp_path / engine, plant_fmu, native_fmu, progress=False)
        data[engine] = (tmp_path / engine / "runs.csv").read_bytes()
    assert data["fmpy"] == data["native"] and data["fmpy"].count(b"\n") == 1 + 5 + 3 + 2


def test_native_engine_refuses_the_pythonfmu_detector_in_one_line(plant_fmu, detector_fmu,
                                                                  engine_library):
    with pytest.raises(EngineError, match="needs the native detector build.*use engine fmpy"):
        check_fmus("native", plant_fmu, detector_fmu)
    with pytest.raises(EngineError, match="pythonfmu build"):
        GateSystem(plant_fmu, detector_fmu, engine="native")
    with pytest.raises(EngineError, match="unknown engine 'fast'"):
        CampaignConfig(engine="fast")


def test_cli_engine_option_and_its_errors(plant_fmu, native_fmu, detector_fmu, engine_library,
                                          tmp_path):
    dist = tmp_path / "dist"
    dist.mkdir()
    for path in (plant_fmu, native_fmu, detector_fmu, engine_library):
        shutil.copy(path, dist / path.name)

    def feekf(*args):
        return subprocess.run([sys.executable, "-m", "system.cli", "--dist", str(dist), *args],
                              capture_output=True, text=True)

    result = feekf("reliability", "--engine", "native", "--detector", "python", "--chains", "1",
                   "--output", str(tmp_path / "r"), "--quiet")
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "needs the native detector build" in result.stderr
    (dist / engine_library.name).unlink()
    with pytest.raises(EngineError, match="not built: run python build_fmu.py engine"):
        check_fmus("native", dist / plant_fmu.name, dist / native_fmu.name)
    result = feekf("sweep", "--engine", "fast")
    assert result.returncode == 2 and "invalid choice: 'fast'" in result.stderr


def test_replaying_recorded_plant_traces_equals_co_simulation(plant_fmu, native_fmu,
                                                             native_signature, engine_library):
    """Detector-parameter sweeps by replay: each open-loop closing's plant recorded once, the
    detector replayed per setting, bit for bit the co-simulation's rows."""
    scenarios = [Scenario(impact="none", seed=11), Scenario(impact="stiff", x_obstacle=1.5, seed=12,
                                                             after_contact=0.5),
                 Scenario(impact="soft", x_obstacle=0.9, seed=13, stop_on="contact", duration=6.0)]
    settings = [{"k_feekf": k, "mode": Mode.DETECT, "signature_file": str(native_signature)}
                for k in (4.0, 6.0)]
    with GateSystem(plant_fmu, engine="native") as plant:
        traces = [plant.run(s) for s in scenarios]
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        for values in settings:
            for scenario, trace in zip(scenarios, traces):
                replayed = system.replay(trace, scenario, values)
                assert replayed.tobytes() == system.run(scenario, values).tobytes(), scenario
        assert system.replay(traces[1], scenarios[1], settings[0])["impact_feekf"].any()
        with pytest.raises(ValueError, match="closed loop is co-simulated"):
            system.replay(traces[1], Scenario(impact="stiff", stop_on="feekf"), settings[0])


def test_a_detector_sweep_replays_each_open_loop_closing_once_per_worker(plant_fmu, native_fmu,
                                                                        engine_library, tmp_path):
    """Three k_feekf points on one worker: the plant of each open-loop closing is recorded once
    (the traces of the first point serve the others), and sweep.csv equals the fmpy engine's."""
    from system import executor

    data = {}
    for engine in ("fmpy", "native"):
        sweep = SweepConfig(learn=5, validate=1, impacts=1, en12453=(1.5,),
                            detector={"n_min": (5,), "k_feekf": (4.0, 6.0, 8.0)}, workers=1,
                            engine=engine)
        data[engine] = run_sweep(sweep, tmp_path / engine, plant_fmu, native_fmu,
                                 progress=False).read_bytes()
    assert data["fmpy"] == data["native"]
    # the same replay in this process: 8 open-loop closings recorded for 3 points
    from system.sweep import run_point
    from system.executor import ship_fmus

    executor._LOCAL.traces = None
    fmus = ship_fmus(plant_fmu, native_fmu, "native")
    sweep = SweepConfig(learn=5, validate=1, impacts=1, en12453=(),
                        detector={"n_min": (5,), "k_feekf": (4.0, 6.0, 8.0)}, engine="native")
    for point in sweep.points():
        run_point(sweep, point, fmus)
    assert executor.worker_traces().recorded == 5 + 1 + 1 + 1


def test_the_native_engine_refuses_a_detector_period_other_than_its_step(plant_fmu, native_fmu,
                                                                         engine_library):
    """A detector sampled every 10 ms (tests/test_detector_period.py) runs on the fmpy engine."""
    with GateSystem(plant_fmu, native_fmu, engine="native") as system, \
            pytest.raises(ValueError, match="needs the fmpy engine"):
        system.run(Scenario(impact="none", seed=3, detector={"Ts": 0.01}), {"mode": 0})


def test_a_sweep_of_detection_only_parameters_learns_once_with_the_same_sweep_csv(
        plant_fmu, native_fmu, engine_library, tmp_path):
    """Points that differ only in k (system.sweep.LearnedSignatures) reuse one learning phase:
    sweep.csv is byte for byte that of learning at every point; v_min, which the learning reads,
    learns again, and changes the rows."""
    from system import sweep as sweeps
    from system.executor import ship_fmus

    base = dict(learn=5, validate=2, impacts=2, en12453=(), workers=1, engine="native",
                detector={"n_min": (5,), "k_feekf": (2.0, 6.0), "v_min": (0.05, 0.08)})
    data = {learn_once: run_sweep(SweepConfig(**base, learn_once=learn_once),
                                  tmp_path / str(learn_once), plant_fmu, native_fmu,
                                  progress=False).read_bytes()
            for learn_once in (True, False)}
    assert data[True] == data[False]
    sweeps._LOCAL.signatures = None
    sweep = SweepConfig(**base)
    fmus = ship_fmus(plant_fmu, native_fmu, "native")
    rows = {(p["detector.k_feekf"], p["detector.v_min"]): sweeps.run_point(sweep, p, fmus)
            for p in sweep.points()}
    assert sweeps.worker_signatures().learned == 2
    metrics = [{k: v for k, v in row.items() if k not in ("point", "detector.v_min",
                                                          "detector.k_feekf")}
               for row in rows[(2.0, 0.05)]]
    other = [{k: v for k, v in row.items() if k not in ("point", "detector.v_min",
                                                        "detector.k_feekf")}
             for row in rows[(2.0, 0.08)]]
    assert metrics != other
    # a learning phase longer than n_min reads k once armed, a detect-mode one at once: neither
    # is reused
    closings = [Scenario(impact="none", seed=seed) for seed in range(6)]
    assert sweeps.LearnedSignatures.key(None, [(s, {"mode": Mode.LEARN, "n_min": 5})
                                               for s in closings]) is None
    assert sweeps.LearnedSignatures.key(None, [(s, {"mode": Mode.DETECT_AND_UPDATE})
                                               for s in closings[:2]]) is None


def test_threshold_curves_from_the_signature_cache_equal_computed_ones(plant_fmu, native_fmu,
                                                                        native_signature,
                                                                        engine_library, tmp_path):
    """The native detector keeps the threshold curves beside its cached signature
    (signature_file.h): a closing that takes them from the cache has the rows of the closing
    that computed them, and another threshold factor gets the curves computed for it (those of
    a copy of the file, which the cache does not hold)."""
    copy = tmp_path / "copy.json"
    shutil.copy(native_signature, copy)
    scenario = Scenario(impact="stiff", x_obstacle=1.5, seed=11, after_contact=0.3)

    def run(system, path, k):
        return system.run(scenario, {"mode": Mode.DETECT, "signature_file": str(path),
                                     "k_feekf": k})

    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        first = run(system, native_signature, 4.5)  # computed and kept
        again = run(system, native_signature, 4.5)  # from the cache
        other = run(system, native_signature, 6.0)  # another factor: computed
        fresh = run(system, copy, 6.0)              # another file: read and computed
    assert first.tobytes() == again.tobytes()
    assert other.tobytes() == fresh.tobytes()
    assert not np.array_equal(first["threshold_feekf"], other["threshold_feekf"])
