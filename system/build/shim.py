"""Put the C shim (``fmu_src/PythonShim/pyshim.c``) in a pythonfmu-built FMU (Linux).

pythonfmu's binary needs the host process to provide libpython. :func:`install_shim` rewrites
the FMU so that ``binaries/linux64/<id>.so`` is the shim, which finds and loads libpython itself
and forwards every fmi2 call to pythonfmu's library, moved to ``resources/pyshim/``. It writes
``resources/pyshim.txt``:

* ``python_version``: the minor version the FMU was built with (pythonfmu's library and the
  bundled Python sources are for it);
* ``libpython``: the shared libpython this build's Python uses (``sysconfig``), the shim's second
  choice after ``$FEEKF_LIBPYTHON``; edit it for a target machine whose Python is elsewhere;
* ``slave_library``: pythonfmu's library, relative to ``resources/``;
* ``guid``: the model description's, checked by fmi2Instantiate (pythonfmu checks none);
* one ``variable`` line per model variable (value reference, type, causality, variability,
  name), read from the FMU's own modelDescription.xml: the shim's argument checks, and the name
  its messages give the variable (``parameter mode``, as the native build's, not ``parameter
  37``).

It also sets ``needsExecutionTool="false"`` in the model description (pythonfmu writes
``"true"``): with the shim, the FMU holds the model and what executes it and needs only a CPython
runtime library of the recorded version, not a tool (docs/toolchains.md says why).

The search order and what a target machine needs are in docs/toolchains.md.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from system.build.codegen import find_compiler  # one definition of the compiler search

REPO = Path(__file__).resolve().parents[2]
SHIM_SOURCE = REPO / "fmu_src" / "PythonShim" / "pyshim.c"
FMI_INCLUDE = REPO / "fmu_src" / "include"
CONFIG_NAME = "pyshim.txt"
SLAVE_FOLDER = "pyshim"
NAME_CHARS = 127  # the longest variable name the shim reads (pyshim.c: NAME_BYTES - 1)


class ShimError(RuntimeError):
    """The shim could not be built or installed."""


def build_libpython() -> str:
    """The shared libpython of the running Python, as recorded in the FMU ('' if none)."""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and ".so" in name and (Path(libdir) / name).exists():
            return str(Path(libdir) / name)
    return ""  # a static build: the shim tries the loader's default only


def compile_shim(output: Path) -> Path:
    """Compiles the shim into ``output`` (a shared library)."""
    command = [find_compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared",
               "-fvisibility=hidden", "-I", str(FMI_INCLUDE), "-o", str(output),
               str(SHIM_SOURCE), "-ldl", "-lpthread", "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise ShimError(f"compiling {SHIM_SOURCE.name} failed: {result.stderr.strip()}")
    return output


def shim_config(model_description: bytes, slave_library: str) -> str:
    """The text of resources/pyshim.txt for an FMU with this model description."""
    root = ET.fromstring(model_description)
    lines = ["# written by system/build/shim.py: read by the FMU's binary (fmu_src/PythonShim)",
             f"python_version={sys.version_info.major}.{sys.version_info.minor}",
             f"libpython={build_libpython()}",
             f"slave_library={slave_library}",
             f"guid={root.get('guid')}"]
    for sv in root.iter("ScalarVariable"):
        typ = next(child.tag for child in sv if child.tag in
                   ("Real", "Integer", "Boolean", "String", "Enumeration"))
        typ = "Integer" if typ == "Enumeration" else typ
        name = sv.get("name")
        if not re.fullmatch(rf"\S{{1,{NAME_CHARS}}}", name or ""):
            raise ShimError(f"modelDescription.xml: variable name {name!r} is empty, has a space "
                            f"or is longer than the shim's {NAME_CHARS} characters")
        lines.append(f"variable={sv.get('valueReference')} {typ} "
                     f"{sv.get('causality', 'local')} {sv.get('variability', 'continuous')} {name}")
    return "\n".join(lines) + "\n"


def without_execution_tool(model_description: bytes) -> bytes:
    """The model description with CoSimulation's needsExecutionTool set to "false".

    Edited as text, not re-serialised, so that the rest of pythonfmu's file stays byte for byte.
    """
    text = model_description.decode("utf-8")
    edited, n = re.subn(r'(<CoSimulation\b[^>]*\bneedsExecutionTool=)"true"', r'\1"false"', text)
    if n != 1 and 'needsExecutionTool="false"' not in text:
        raise ShimError("modelDescription.xml: no CoSimulation needsExecutionTool attribute")
    return edited.encode("utf-8")


def read_fmu(fmu: Path) -> dict:
    """The files of the FMU archive `fmu`: name -> bytes (folders left out)."""
    with zipfile.ZipFile(fmu) as zf:
        return {info.filename: zf.read(info) for info in zf.infolist() if not info.is_dir()}


def write_fmu(fmu: Path, entries: dict) -> None:
    """Rewrites the FMU archive `fmu` with `entries` (name -> bytes), sorted by name, with fixed
    timestamps and modes as the C FMUs' archives (two builds of the same sources are the same
    bytes); the zip is written beside in a temporary folder first, so a failed write leaves `fmu`
    as it was."""
    with tempfile.TemporaryDirectory(prefix="fmu_zip_") as tmp:
        out = Path(tmp) / fmu.name
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(entries):
                info = zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, entries[name])
        shutil.copyfile(out, fmu)


def install_shim(fmu: Path) -> Path:
    """Rewrites the pythonfmu-built ``fmu`` in place with the shim as its Linux binary.

    On other platforms the FMU is left as pythonfmu built it (the shim is POSIX-only).
    """
    if not sys.platform.startswith("linux"):
        return fmu
    entries = read_fmu(fmu)
    md = entries["modelDescription.xml"]
    identifier = ET.fromstring(md).find("CoSimulation").get("modelIdentifier")
    binary = f"binaries/linux64/{identifier}.so"
    if binary not in entries:
        raise ShimError(f"{fmu} has no {binary}")
    slave_library = f"{SLAVE_FOLDER}/linux64/{identifier}.so"
    with tempfile.TemporaryDirectory(prefix="pyshim_") as tmp:
        shim = compile_shim(Path(tmp) / f"{identifier}.so")
        entries[f"resources/{slave_library}"] = entries[binary]
        entries[binary] = shim.read_bytes()
        entries[f"resources/{CONFIG_NAME}"] = shim_config(md, slave_library).encode()
        entries["modelDescription.xml"] = without_execution_tool(md)
        # the shim's source travels with the FMU, as the C FMUs' sources do
        entries[f"resources/{SLAVE_FOLDER}/pyshim.c"] = SHIM_SOURCE.read_bytes()
    write_fmu(fmu, entries)
    return fmu
