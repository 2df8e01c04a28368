"""Shared fixtures: the FMUs are built once per test session from the current sources."""

from pathlib import Path

import pytest

from system.build import build_plant


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("dist")


@pytest.fixture(scope="session")
def plant_fmu(fmu_dir) -> Path:
    """dist/GatePlant.fmu built from fmu_src/ into a temporary folder."""
    return build_plant(fmu_dir)


@pytest.fixture(scope="session")
def detector_fmu(fmu_dir) -> Path:
    """dist/FeekfDetector.fmu built from feekf_fmu/ into a temporary folder."""
    from system.build import build_detector

    return build_detector(fmu_dir)


@pytest.fixture(scope="session")
def native_fmu(fmu_dir) -> Path:
    """dist/FeekfDetectorNative.fmu built from fmu_src/FeekfDetectorNative into a temporary folder."""
    from system.build import build_detector_native

    return build_detector_native(fmu_dir)


@pytest.fixture(scope="session")
def plant_fmu3(fmu_dir) -> Path:
    """dist/fmi3/GatePlant.fmu (FMI 3.0) built from the same sources into a temporary folder."""
    from system.build import build_plant_fmi3

    return build_plant_fmi3(fmu_dir)


@pytest.fixture(scope="session")
def native_fmu3(fmu_dir) -> Path:
    """dist/fmi3/FeekfDetectorNative.fmu (FMI 3.0) built into a temporary folder."""
    from system.build import build_detector_native_fmi3

    return build_detector_native_fmi3(fmu_dir)


@pytest.fixture(scope="session")
def native_signature(plant_fmu, native_fmu, tmp_path_factory) -> Path:
    """A signature learned by the native detector on n_min impact-free GatePlant closings."""
    from feekf_fmu import params
    from system.scenario import Scenario
    from system.simulation import GateSystem

    path = tmp_path_factory.mktemp("native_signature") / "signature.json"
    with GateSystem(plant_fmu, native_fmu) as system:
        for seed in range(300, 300 + params.N_MIN):
            system.run(Scenario(impact="none", seed=seed),
                       {"mode": params.MODE_LEARN, "signature_file": str(path)})
            assert system.detector.get("n_closings") == seed - 299
    return path
