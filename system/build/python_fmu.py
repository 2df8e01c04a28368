"""Build ``FeekfDetector.fmu`` (FMI 2.0 co-simulation) from the sources of :mod:`feekf_fmu`.

The FMU bundles, under ``resources/``: the slave script ``FeekfDetector.py`` (one import of
:mod:`feekf_fmu.slave`, see ``SLAVE_SCRIPT``), the ``feekf_fmu`` package without its offline-only modules, the
pythonfmu runtime (added by pythonfmu), and ``requirements.txt``.  The detector's hot
path needs no third-party package. The target needs a CPython of the build's minor version with
its shared libpython, which the Linux binary (the shim of :mod:`system.build.shim`) loads itself;
pythonfmu writes needsExecutionTool="true", the shim's install sets it false (docs/toolchains.md).

Usage::

    from system.build.python_fmu import build_detector_fmu
    fmu = build_detector_fmu(Path("dist"))      # -> dist/FeekfDetector.fmu

or ``python -m system.build.python_fmu [DIST_DIR]`` (``python build_fmu.py detector``: the same).
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import feekf_fmu
from system.atomic import atomic_path  # mode 0666 & ~umask, not mkstemp's 0600
from system.build.codegen import generate_model_description
from system.build.models import PYTHON_DETECTOR_IDENTIFIER as MODEL_NAME
from system.build.models import detector_python_model
from system.build.shim import install_shim, read_fmu, write_fmu

#: the package pythonfmu packs: the detector's Python sources
PACKAGE_DIR = Path(feekf_fmu.__file__).resolve().parent
#: modules of feekf_fmu/ left out of the FMU (offline tools that need numpy)
EXCLUDED = {"synthetic.py"}
REQUIREMENTS = "# FeekfDetector runs on the Python standard library plus pythonfmu's\n" \
               "# runtime (bundled in resources/pythonfmu).\npythonfmu>=0.7,<0.8\n"

#: resources/FeekfDetector.py, the script pythonfmu runs. pythonfmu 0.7's binary imports it once,
#: then at every fmi2Instantiate compiles and executes it again (globals: the module's dict, locals:
#: a new dict), takes the deepest Fmi2Slave subclass bound in the locals, and releases the module's
#: dict once (a borrowed reference: one Py_DECREF too many per instantiate). With the whole slave
#: here, a copy of slave.py as before, each cycle defined a new class and kept about 55 kB.
#: Reduced to one import, the class is defined once per process, and one Py_IncRef of the globals
#: per execution balances that Py_DECREF (without it the dict is freed after the first instances:
#: "module has no attribute 'FeekfDetector'", or a crash).
SLAVE_SCRIPT = '''"""FeekfDetector: the FMU's slave is feekf_fmu.slave.FeekfDetector (resources/feekf_fmu).

pythonfmu executes this file at every fmi2Instantiate; system/build/python_fmu.py (SLAVE_SCRIPT) says
why it is one import and one reference.
"""
import ctypes as _ctypes

from feekf_fmu.slave import FeekfDetector  # noqa: F401

_ctypes.pythonapi.Py_IncRef(_ctypes.py_object(globals()))
'''


def build_detector_fmu(dist_dir: Path) -> Path:
    """Build ``dist_dir/FeekfDetector.fmu`` and return its path.

    Idempotent and atomic: the FMU is built in a temporary folder and moved into place
    with ``os.replace``, so a reader never sees a half-written file.

    Parameters
    ----------
    dist_dir : pathlib.Path
        Destination folder (created if missing).

    Returns
    -------
    pathlib.Path
        Path of the FMU.
    """
    from pythonfmu.builder import FmuBuilder  # the build's only use of pythonfmu's builder

    dist_dir = Path(dist_dir).resolve()
    dist_dir.mkdir(parents=True, exist_ok=True)
    target = dist_dir / f"{MODEL_NAME}.fmu"
    with tempfile.TemporaryDirectory(prefix="feekf_build_") as tmp:
        tmp = Path(tmp)
        stage = tmp / "stage"
        pkg = stage / "feekf_fmu"
        pkg.mkdir(parents=True)
        for f in sorted(PACKAGE_DIR.glob("*.py")):
            if f.name not in EXCLUDED:
                shutil.copy2(f, pkg / f.name)
        script = stage / f"{MODEL_NAME}.py"
        script.write_text(SLAVE_SCRIPT)
        req = stage / "requirements.txt"
        req.write_text(REQUIREMENTS)
        out = tmp / "out"
        out.mkdir()
        # pythonfmu imports the script by module name: make the staged package win
        saved_path = list(sys.path)
        saved_mods = {m: sys.modules.pop(m) for m in list(sys.modules)
                      if m == MODEL_NAME}
        try:
            sys.path.insert(0, str(stage))
            built = FmuBuilder.build_FMU(
                script, dest=out, project_files=[pkg, req],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                canHandleVariableCommunicationStepSize=True,
                canBeInstantiatedOnlyOncePerProcess=False)
        finally:
            sys.path[:] = saved_path
            sys.modules.pop(MODEL_NAME, None)
            sys.modules.update(saved_mods)
        write_model_description(Path(built))
        # the binary becomes the shim that loads libpython itself (system/build/shim.py)
        install_shim(Path(built))
        with atomic_path(target, ".fmu") as tmp_target:
            shutil.copyfile(built, tmp_target)
    return target


def write_model_description(fmu: Path) -> None:
    """Replaces pythonfmu's modelDescription.xml in `fmu` by the one the project's generator
    writes for the C models (:func:`system.build.models.detector_python_model`, the native build's
    table): units and UnitDefinitions, outputs without dependencies, NaN spelled as xs:double.

    pythonfmu 0.7 writes none of these, and its runtime reads no part of the file: the slave
    registers the table's variables in the table's order, so their value references are the
    generated ones (tests/test_native_detector.py compares both builds' descriptions).
    """
    entries = read_fmu(fmu)
    entries["modelDescription.xml"] = generate_model_description(detector_python_model(), [])
    write_fmu(fmu, entries)


if __name__ == "__main__":
    print(build_detector_fmu(Path(sys.argv[1] if len(sys.argv) > 1 else "dist")))
