"""The one registry of the project's builders: name -> a function that builds one artefact into
a dist folder. ``python build_fmu.py`` and ``feekf build`` run :func:`build_all`; the studies and
the command line take their FMUs from :func:`ensure_fmus`.

Every builder is imported here explicitly (the SSP's too), so what :func:`build_all` builds does
not depend on which modules were imported before.

Names: plant, detector, detector-native, ssp (FMI 2.0 and SSP in ``dist/``), engine (the native
engine's loop, ``dist/libfmi_batch.so``, :mod:`system.batch`), plant-fmi3,
detector-native-fmi3 (FMI 3.0 in ``dist/fmi3/``).
"""

from __future__ import annotations

from pathlib import Path

from system.batch import LIBRARY, build_batch_engine
from system.build.codegen import DIST, BuildError
from system.build.models import (build_detector_native, build_detector_native_fmi3, build_plant,
                                 build_plant_fmi3)
from system.ssp import build_system_ssp

__all__ = ["BUILDERS", "DIST", "BuildError", "build_all", "build_detector", "build_detector_native",
           "build_detector_native_fmi3", "build_plant", "build_plant_fmi3", "ensure_fmus"]


def build_detector(dist: Path = DIST) -> Path:
    """Builds ``dist/FeekfDetector.fmu`` from the Python sources in feekf_fmu/ (pythonfmu)."""
    from system.build.python_fmu import build_detector_fmu  # pythonfmu only when it is built

    return build_detector_fmu(dist)


#: name -> builder of one artefact into a dist folder, in the order build_all runs them
BUILDERS = {"plant": build_plant, "detector": build_detector,
            "detector-native": build_detector_native,
            "plant-fmi3": build_plant_fmi3, "detector-native-fmi3": build_detector_native_fmi3,
            "engine": build_batch_engine, "ssp": build_system_ssp}


def build_all(dist: Path = DIST, only: list[str] | None = None) -> list[Path]:
    """Builds every artefact (or those named in `only`) and returns their paths."""
    names = only or list(BUILDERS)
    unknown = sorted(set(names) - set(BUILDERS))
    if unknown:
        raise BuildError(f"unknown FMU {unknown[0]!r}; choose from {', '.join(BUILDERS)}")
    return [BUILDERS[name](dist) for name in names]


def ensure_fmus(dist: Path = DIST, rebuild: bool = False) -> dict[str, Path]:
    """The FMUs in `dist` (and the native engine's library), built first if missing (or if
    `rebuild`): name -> path, the names of :data:`BUILDERS`."""
    dist = Path(dist)
    paths = {"plant": dist / "GatePlant.fmu", "detector": dist / "FeekfDetector.fmu",
             "detector-native": dist / "FeekfDetectorNative.fmu", "engine": dist / LIBRARY}
    missing = [name for name, path in paths.items() if rebuild or not path.exists()]
    if missing:
        build_all(dist, only=missing)
    return paths
