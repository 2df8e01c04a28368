"""Shared fixtures: the FMUs are built once per test session from the current sources."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("dist")


def _built(builder: str, doc: str):
    """A session fixture: the artefact system.build.BUILDERS[builder] builds into fmu_dir."""

    def fixture(fmu_dir) -> Path:
        from system.build import BUILDERS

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
