"""Shared fixtures: the FMUs are built once per test session from the current sources."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("dist")


def _built(builder: str, doc: str):
    """A session fixture: the artefact system.build.registry.BUILDERS[builder] builds into fmu_dir."""

    def fixture(fmu_dir) -> Path:
        from system.build.registry import BUILDERS

        return BUILDERS[builder](fmu_dir)

    fixture.__doc__ = doc
    return pytest.fixture(scope="session")(fixture)


plant_fmu = _built("plant", "dist/GatePlant.fmu built from fmu_src/ into a temporary folder.")
detector_fmu = _built("detector",
                      "dist/FeekfDetector.fmu built from feekf_fmu/ into a temporary folder.")
native_fmu = _built("detector-native", "dist/FeekfDetectorNative.fmu built from "
                    "fmu_src/FeekfDetectorNative into a temporary folder.")
plant_fmu3 = _built("plant-fmi3", "dist/fmi3/GatePlant.fmu (FMI 3.0) built from the same sources "
                    "into a temporary folder.")
native_fmu3 = _built("detector-native-fmi3",
                     "dist/fmi3/FeekfDetectorNative.fmu (FMI 3.0) built into a temporary folder.")
engine_library = _built("engine", "libfmi_batch.so, the native engine's loop (system.batch), beside "
                        "the test FMUs, where the engine looks for it.")


@pytest.fixture(scope="session")
def plant_alone(plant_fmu, engine_library):
    """The plant alone in a GateSystem on the native engine, to record sensor traces: the fmpy
    engine's rows bit for bit (tests/test_engine.py), without Python at every step."""
    from system.simulation import GateSystem

    with GateSystem(plant_fmu, engine="native") as system:
        yield system


@pytest.fixture(scope="session")
def plant_closings(plant_alone) -> dict:
    """Sensor traces (i_meas, omega_meas, a_meas, time of contact or NaN) of GatePlant closings:
    "learn", 15 impact-free ones (seeds 500-514); "detect", seeds 600 and 601 impact-free, 602 a
    stiff and 603 a soft impact, 604 impact-free in gusts (where the offset's speed floor works)."""
    import math

    import numpy as np

    from feekf_fmu import params
    from system.reliability import condition
    from system.scenario import Scenario

    learn = [Scenario(impact="none", seed=s) for s in range(500, 500 + params.N_MIN)]
    detect = [Scenario(impact="none", seed=600), Scenario(impact="none", seed=601),
              Scenario(impact="stiff", seed=602, x_obstacle=1.5, after_contact=0.3),
              Scenario(impact="soft", seed=603, x_obstacle=1.2, after_contact=0.3),
              Scenario(impact="none", seed=604, plant=condition("gusts_100N").plant)]
    traces = []
    for scenario in learn + detect:
        r = plant_alone.run(scenario)
        contact = r["F_contact"] > 0
        traces.append((r["i_meas"].tolist(), r["omega_meas"].tolist(), r["a_meas"].tolist(),
                       float(r["time"][np.argmax(contact)]) if contact.any() else math.nan))
    return {"learn": traces[:len(learn)], "detect": traces[len(learn):]}


@pytest.fixture(scope="session")
def learned_by_both(native_fmu, detector_fmu, plant_closings, tmp_path_factory) -> dict:
    """Both detector builds learn the 15 learning closings of plant_closings, each into its own
    file ("files": build -> path), with no FEEKF flag on any; "c_hat_first": c_hat of the
    first."""
    from feekf_fmu import params
    from system.detector_host import DetectorHost

    folder = tmp_path_factory.mktemp("learned_by_both")
    files = {"python": folder / "python.json", "native": folder / "native.json"}
    c_hat = {}
    for build, fmu in (("python", detector_fmu), ("native", native_fmu)):
        with DetectorHost(fmu, build) as host:
            for n, (i_m, omega_m, a_l, _) in enumerate(plant_closings["learn"]):
                out = host.run_closing(i_m, omega_m, a_l, record=["c_hat"] if n == 0 else (),
                                       mode=params.MODE_LEARN, signature_file=str(files[build]))
                assert host.get("n_closings") == n + 1, build
                assert not out["impact_feekf"], (build, n)  # c_max watches before arming
                if n == 0:
                    c_hat[build] = out["c_hat"]
    return {"files": files, "c_hat_first": c_hat}


@pytest.fixture(scope="session")
def native_signature(plant_fmu, native_fmu, engine_library, tmp_path_factory) -> Path:
    """A signature learned by the native detector on n_min impact-free GatePlant closings, on the
    native engine (the fmpy engine's closings bit for bit: tests/test_engine.py)."""
    from feekf_fmu import params
    from system.scenario import Scenario
    from system.simulation import GateSystem

    path = tmp_path_factory.mktemp("native_signature") / "signature.json"
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        for seed in range(300, 300 + params.N_MIN):
            system.run(Scenario(impact="none", seed=seed),
                       {"mode": params.MODE_LEARN, "signature_file": str(path)})
            assert system.detector.get("n_closings") == seed - 299
    return path


@pytest.fixture
def dist(tmp_path, plant_fmu, detector_fmu, native_fmu, engine_library) -> Path:
    """A dist/ of the session's FMUs, so that the CLI builds nothing."""
    import shutil

    folder = tmp_path / "dist"
    folder.mkdir()
    for path in (plant_fmu, detector_fmu, native_fmu, engine_library):
        shutil.copy(path, folder / path.name)
    return folder
