"""What every FMU of the project must be, checked on each of them: the FMI 2.0 plant, both FMI 2.0
detector builds, and the FMI 3.0 builds of the plant and the native detector.

Two validators agree it is valid (fmpy validate, fmutool -check); every variable has a description
and every floating-point variable a declared unit; the C FMUs carry their sources; no FMU needs an
execution tool (the pythonfmu build's Linux binary, the shim, loads a CPython runtime library
itself: docs/toolchains.md).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

#: fixture name -> (FMI version, built from C sources)
FMUS = {"plant_fmu": ("2.0", True), "detector_fmu": ("2.0", False), "native_fmu": ("2.0", True),
        "plant_fmu3": ("3.0", True), "native_fmu3": ("3.0", True)}


@pytest.fixture(params=list(FMUS))
def fmu(request):
    """(path, FMI version, built from C sources) of one of the project's FMUs."""
    return (request.getfixturevalue(request.param), *FMUS[request.param])


def test_fmpy_validate_reports_no_problems(fmu):
    path, _, _ = fmu
    assert validate_fmu(str(path)) == []


def test_fmutool_check_passes(fmu):
    path, version, _ = fmu
    exe = shutil.which("fmutool")
    assert exe, "fmutool (fmu-manipulation-toolbox) is a test dependency"
    result = subprocess.run([exe, "-input", str(path), "-check"], capture_output=True, text=True,
                            timeout=120)
    text = result.stdout + result.stderr
    assert result.returncode == 0, text
    assert f"compliant with FMI-{version}" in text and "No semantic error" in text, text


def test_every_variable_has_a_description_and_every_float_a_declared_unit(fmu):
    path, version, _ = fmu
    md = read_model_description(str(path))
    assert md.fmiVersion == version
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        if v.causality == "independent":  # FMI 3.0's time
            continue
        assert v.description, v.name
        if v.type in ("Real", "Float64"):
            assert v.unit in units, v.name


def test_fmus_carry_their_sources(fmu):
    path, _, from_c = fmu
    names = zipfile.ZipFile(path).namelist()
    if not from_c:  # the pythonfmu build: its Python sources in resources/, run by a Python
        assert "resources/feekf_fmu/detector.py" in names
        # the shim (Linux) loads the CPython runtime of the version recorded in pyshim.txt
        config = zipfile.ZipFile(path).read("resources/pyshim.txt").decode()
        assert f"python_version={sys.version_info.major}.{sys.version_info.minor}\n" in config
        assert read_model_description(str(path)).coSimulation.needsExecutionTool is False
        return
    for source in ("model.c", "model.h", "variables.c", "fmu.h"):
        assert f"sources/{source}" in names, source
    assert read_model_description(str(path)).coSimulation.needsExecutionTool is False
