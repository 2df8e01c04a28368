"""The FMU code generator: a C model's variable table -> ``variables.c``, ``modelDescription.xml``
(FMI 2.0 or 3.0), compiled with the shared FMI plumbing of ``fmu_src/common`` and zipped with its
``sources/``.

A C model is a folder of ``fmu_src/`` (``model.h``, ``model.c``) plus a :class:`CModel`: its
variable table and start values. The same sources, table and plumbing core (``fmu_core.c``) give
the FMI 2.0 build (front end ``fmi2_cosim.c``) and the FMI 3.0 one (``fmi3_cosim.c``), as
Reference-FMUs selects its FMI plumbing at build time. The models themselves are specified in
:mod:`system.build.models`. The pythonfmu detector's model description is written here too
(:func:`generate_model_description` with no sources; :mod:`system.build.python_fmu`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

from system.build.units import UNITS  # the SI base-unit exponents of every FMU's units
from system.atomic import atomic_path

REPO = Path(__file__).resolve().parents[2]
FMU_SRC = REPO / "fmu_src"
DIST = REPO / "dist"

FMI3_SUBDIR = "fmi3"


class BuildError(RuntimeError):
    """A build failed; the message is one line meant for the user."""


@dataclass
class CModel:
    """A C model of fmu_src/ and the variable table it is generated from."""

    identifier: str
    description: str
    variables: tuple  # of system.plant.Variable-like records
    stop_time: float
    step_size: float
    start_overrides: dict = field(default_factory=dict)
    #: Outputs declared initial="exact" with their start values (and no InitialUnknowns), as the
    #: pythonfmu detector declares them; otherwise outputs are "calculated" InitialUnknowns.
    outputs_initial_exact: bool = False
    #: Generated source files added to sources/ (name -> text), e.g. a header of constants.
    generated_sources: dict = field(default_factory=dict)
    #: needsExecutionTool of the FMI 2.0 description: true for a binary that needs a Python
    #: process (the pythonfmu build where it keeps pythonfmu's binary; the shim sets it false)
    needs_execution_tool: bool = False
    #: generationTool: who made the FMU (hosts tell the pythonfmu build by "PythonFMU ...")
    generation_tool: str = "feekf-gate build_fmu.py"

    @property
    def folder(self) -> Path:
        return FMU_SRC / self.identifier

    def start(self, v):
        return self.start_overrides.get(v.name, v.start)

    def instantiation_token(self) -> str:
        # the identifier too: two FMUs of one table (the detector's builds) are distinct models
        digest = hashlib.sha1(repr([self.identifier] + [
            (v.name, v.type, v.causality, v.unit, self.start(v))
            for v in self.variables]).encode()).hexdigest()
        return "{" + str(uuid.UUID(digest[:32])) + "}"


# ------------------------------------------------------------------------- generated sources

_C_TYPE = {"Real": "FMU_REAL", "Integer": "FMU_INTEGER", "Boolean": "FMU_BOOLEAN",
           "String": "FMU_STRING"}
_C_CAUSALITY = {"parameter": "FMU_PARAMETER", "input": "FMU_INPUT", "output": "FMU_OUTPUT"}


def c_string(text: str) -> str:
    """A C string literal of `text`."""
    out = "".join("\\" + ch if ch in '"\\' else ch if 32 <= ord(ch) < 127 else f"\\{ord(ch):03o}"
                  for ch in text)
    return f'"{out}"'


#: How the special start values are spelled: in C (variables.c), in the model description (XML).
_C_SPELLING = {"nan": "NAN", "inf": "INFINITY", "-inf": "(-INFINITY)", "true": "1", "false": "0"}
_XML_SPELLING = {"nan": "NaN", "inf": "INF", "-inf": "-INF", "true": "true", "false": "false"}


def _start_literal(v, value, spelling: dict) -> str:
    """The start `value` of variable `v` as text: a Real by repr (it reads back exactly), NaN,
    the infinities and the Booleans as `spelling` (_C_SPELLING or _XML_SPELLING) writes them."""
    if v.type == "Real":
        value = float(value)
        if value != value:
            return spelling["nan"]
        if value in (float("inf"), float("-inf")):
            return spelling["inf" if value > 0 else "-inf"]
        return repr(value)
    if v.type == "Boolean":
        return spelling["true" if value else "false"]
    return str(value) if v.type == "String" else str(int(value))


def c_member(v) -> str:
    """The ModelData member that holds variable `v`: its name, or an element of a per-method
    array of the native detector (feekf_fmu.variables.C_MEMBERS: ``k_feekf`` is
    ``k_factor[SIG_FEEKF]``)."""
    from feekf_fmu.variables import C_MEMBERS

    return C_MEMBERS.get(v.name, v.name)


def generate_variables_c(model: CModel) -> str:
    """The C table of value references and the start values, from the variable table."""
    rows, starts = [], []
    for vr, v in enumerate(model.variables):
        member = c_member(v)
        rows.append(f'    {{{vr}, "{v.name}", {_C_TYPE[v.type]}, {_C_CAUSALITY[v.causality]}, '
                    f"offsetof(ModelData, {member}), sizeof(((ModelData *)0)->{member})}},")
        start = model.start(v)
        if start is not None:
            if v.type == "String":
                starts.append(f'    snprintf(m->{member}, sizeof m->{member}, "%s", '
                              f'{c_string(str(start))});')
            else:
                starts.append(f"    m->{member} = {_start_literal(v, start, _C_SPELLING)};")
    # The compiler checks each field's type against the table (a negative array size fails).
    c_field = {"Real": "sizeof(double)", "Integer": "sizeof(int)", "Boolean": "sizeof(int)"}
    checks = [f"typedef char check_{v.name}[sizeof(((ModelData *)0)->{c_member(v)}) == "
              f"{c_field[v.type]} ? 1 : -1];" for v in model.variables if v.type in c_field]
    return "\n".join([
        f"/* Generated by build_fmu.py from the variable table of {model.identifier}. Do not edit. */",
        "#include <math.h>",
        "#include <stddef.h>",
        "#include <stdio.h>",
        '#include "fmu.h"',
        "",
        f'const char fmu_instantiation_token[] = "{model.instantiation_token()}";',
        "",
        "const FmuVariable fmu_variables[] = {",
        *rows,
        "};",
        "const size_t fmu_variable_count = sizeof fmu_variables / sizeof fmu_variables[0];",
        "",
        *checks,
        "",
        "void fmu_set_start_values(ModelData *m) {",
        *starts,
        "}",
        "",
    ])


def _description_body(root, model: CModel) -> None:
    """What both versions' model descriptions hold alike: the units, the log categories and the
    default experiment."""
    _unit_definitions(root, model)
    categories = ET.SubElement(root, "LogCategories")
    for name, text in _LOG_CATEGORIES:
        ET.SubElement(categories, "Category", {"name": name, "description": text})
    ET.SubElement(root, "DefaultExperiment", {
        "startTime": "0.0", "stopTime": repr(model.stop_time), "stepSize": repr(model.step_size)})


def _variable_attributes(model: CModel, vr: int, v) -> dict:
    """The attributes of variable `v` (value reference `vr`) that both versions write."""
    attrs = {"name": v.name, "valueReference": str(vr), "description": v.description,
             "causality": v.causality, "variability": v.variability}
    if v.causality == "parameter" or (v.causality == "output" and model.outputs_initial_exact):
        attrs["initial"] = "exact"
    return attrs


def _declared_start(model: CModel, v):
    """The start value the model description declares for `v`, or None: outputs have none
    unless they are initial="exact"."""
    if v.causality == "output" and not model.outputs_initial_exact:
        return None
    return model.start(v)


#: FMI 3.0 type element of each type of the variable tables.
_FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def _unit_definitions(parent, model: CModel) -> None:
    units = ET.SubElement(parent, "UnitDefinitions")
    for name in sorted({v.unit for v in model.variables if v.type == "Real"}):
        if name not in UNITS:
            raise BuildError(f"{model.identifier}: unit {name!r} has no SI definition in system/build/units.py")
        unit = ET.SubElement(units, "Unit", {"name": name})
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})


_LOG_CATEGORIES = (("logStatusWarning", "Warnings"), ("logStatusDiscard", "Discarded calls"),
                   ("logStatusError", "Errors, e.g. invalid parameters or calls"),
                   ("logStatusFatal", "Fatal errors"))


def generate_model_description(model: CModel, source_files: list[str]) -> bytes:
    """modelDescription.xml (FMI 2.0, co-simulation) from the variable table."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": model.identifier,
        "guid": model.instantiation_token(),
        "description": model.description,
        "generationTool": model.generation_tool,
        "variableNamingConvention": "flat",
        "numberOfEventIndicators": "0",
    })
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": model.identifier,
        "needsExecutionTool": str(model.needs_execution_tool).lower(),
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false",
    })
    c_files = [name for name in source_files if name.endswith(".c")]
    if c_files:  # the schema wants a File in SourceFiles: none for a binary-only FMU
        files = ET.SubElement(cs, "SourceFiles")
        for name in c_files:
            ET.SubElement(files, "File", {"name": name})

    _description_body(root, model)

    variables = ET.SubElement(root, "ModelVariables")
    outputs = []
    for vr, v in enumerate(model.variables):
        sv = ET.SubElement(variables, "ScalarVariable", _variable_attributes(model, vr, v))
        type_attrs = {}
        if v.type == "Real":
            type_attrs["unit"] = v.unit
        start = _declared_start(model, v)
        if start is not None:
            type_attrs["start"] = _start_literal(v, start, _XML_SPELLING)
        ET.SubElement(sv, v.type, type_attrs)
        if v.causality == "output":
            outputs.append(vr + 1)  # ModelStructure indices are 1-based

    structure = ET.SubElement(root, "ModelStructure")
    out = ET.SubElement(structure, "Outputs")
    for index in outputs:
        # Sampled outputs: no direct feedthrough from any input within a step.
        ET.SubElement(out, "Unknown", {"index": str(index), "dependencies": ""})
    if not model.outputs_initial_exact:
        initial = ET.SubElement(structure, "InitialUnknowns")
        for index in outputs:
            ET.SubElement(initial, "Unknown", {"index": str(index)})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")



def generate_model_description_fmi3(model: CModel) -> bytes:
    """modelDescription.xml (FMI 3.0, co-simulation) from the same variable table as FMI 2.0.

    The table's value references are kept; FMI 3 requires one independent variable, ``time``,
    which takes the next reference (``len(model.variables)``, served by fmu_core.c). The
    source files are listed in ``sources/buildDescription.xml`` (FMI 3 moved them there).
    """
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "3.0",
        "modelName": model.identifier,
        "instantiationToken": model.instantiation_token(),
        "description": model.description,
        "generationTool": model.generation_tool,
        "variableNamingConvention": "flat",
    })
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": model.identifier,
        "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true",
        "providesDirectionalDerivatives": "false",
        "providesAdjointDerivatives": "false",
        "providesPerElementDependencies": "false",
        "canHandleVariableCommunicationStepSize": "true",
        "maxOutputDerivativeOrder": "0",
        "providesIntermediateUpdate": "false",
        # doStep always completes the step or fails: no early return, no event mode.
        "mightReturnEarlyFromDoStep": "false",
        "canReturnEarlyAfterIntermediateUpdate": "false",
        "hasEventMode": "false",
        "providesEvaluateDiscreteStates": "false",
    })
    _description_body(root, model)

    variables = ET.SubElement(root, "ModelVariables")
    time_vr = len(model.variables)
    ET.SubElement(variables, "Float64", {
        "name": "time", "valueReference": str(time_vr), "causality": "independent",
        "variability": "continuous", "unit": "s", "description": "Simulation time"})
    outputs = []
    for vr, v in enumerate(model.variables):
        attrs = _variable_attributes(model, vr, v)
        if v.type == "Real":
            attrs["unit"] = v.unit
        start = _declared_start(model, v)
        if start is not None and v.type != "String":
            attrs["start"] = _start_literal(v, start, _XML_SPELLING)
        element = ET.SubElement(variables, _FMI3_TYPE[v.type], attrs)
        if start is not None and v.type == "String":
            ET.SubElement(element, "Start", {"value": str(start)})
        if v.causality == "output":
            outputs.append(vr)

    structure = ET.SubElement(root, "ModelStructure")
    for vr in outputs:
        # Sampled outputs: no direct feedthrough from any input within a step.
        ET.SubElement(structure, "Output", {"valueReference": str(vr), "dependencies": ""})
    if not model.outputs_initial_exact:
        for vr in outputs:
            ET.SubElement(structure, "InitialUnknown", {"valueReference": str(vr)})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def generate_build_description(model: CModel, c_files: list[str]) -> bytes:
    """sources/buildDescription.xml (FMI 3.0): the C files that rebuild the FMU."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": model.identifier})
    files = ET.SubElement(config, "SourceFileSet", {"language": "C99"})
    for name in c_files:
        ET.SubElement(files, "SourceFile", {"name": name})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


# ----------------------------------------------------------------------------- compilation

def find_compiler() -> str:
    """The system C compiler ($CC, else cc or gcc); BuildError if there is none."""
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate):
            return shutil.which(candidate)
    raise BuildError("no C compiler found: install gcc (e.g. apt install gcc) or set CC")


def platform_folder() -> str:
    if sys.platform.startswith("linux"):
        return "linux64"
    if sys.platform == "darwin":
        return "darwin64"
    if sys.platform == "win32":
        return "win64"
    raise BuildError(f"unsupported platform {sys.platform}")


def platform_tuple() -> str:
    """The FMI 3.0 binaries folder of this platform (FMI 3 names it <arch>-<os>)."""
    import platform

    machine = platform.machine().lower()
    arch = {"amd64": "x86_64", "x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}.get(machine)
    system = {"linux64": "linux", "darwin64": "darwin", "win64": "windows"}[platform_folder()]
    if arch is None:
        raise BuildError(f"unsupported machine {machine}")
    return f"{arch}-{system}"


def _shared_library_suffix() -> str:
    return {"linux64": ".so", "darwin64": ".dylib", "win64": ".dll"}[platform_folder()]


def _write_zip_atomically(folder: Path, target: Path) -> None:
    """Zips `folder` into `target` atomically, with fixed timestamps (reproducible archives)."""
    with atomic_path(target, ".fmu") as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                info = zipfile.ZipInfo(path.relative_to(folder).as_posix(), (1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, path.read_bytes())


def _plumbing_file(name: str, fmi_version: int) -> bool:
    """Whether a file of fmu_src/include or fmu_src/common belongs to the FMI `fmi_version` build.

    Both take the core (fmu_core.c, fmu_core.h, fmu.h). FMI 2 takes the fmi2 headers and the
    front end fmi2_cosim.c, as before FMI 3 existed. FMI 3 takes the fmi3 headers and
    fmi3_cosim.c, plus the fmi2 type headers for the status type of the model callbacks and the
    core (fmu.h), not fmi2Functions.h, so that it exports no fmi2 function.
    """
    if fmi_version == 2:
        return not name.startswith("fmi3")
    return name != "fmi2_cosim.c" and name != "fmi2Functions.h"


def build_c_fmu(model: CModel, dist: Path = DIST, fmi_version: int = 2) -> Path:
    """Generates, compiles and zips the C model into ``dist/<identifier>.fmu`` (FMI 2.0), or
    into ``dist/fmi3/<identifier>.fmu`` with ``fmi_version=3`` (FMI 3.0).

    Returns
    -------
    Path
        The FMU written (atomically).

    Raises
    ------
    BuildError
        If no compiler is found or the compilation fails.
    """
    cc = find_compiler()
    with tempfile.TemporaryDirectory(prefix=f"build-{model.identifier}-") as tmp:
        root = Path(tmp)
        sources = root / "sources"
        sources.mkdir()
        if fmi_version not in (2, 3):
            raise BuildError(f"FMI version {fmi_version!r}: choose 2 or 3")
        for folder in (FMU_SRC / "include", FMU_SRC / "common"):
            for path in sorted(folder.glob("*.[ch]")):
                if _plumbing_file(path.name, fmi_version):
                    shutil.copy2(path, sources / path.name)
        for path in sorted(model.folder.glob("*.[ch]")):
            shutil.copy2(path, sources / path.name)
        (sources / "variables.c").write_text(generate_variables_c(model))
        for name, text in model.generated_sources.items():
            (sources / name).write_text(text)
        c_files = sorted(p.name for p in sources.glob("*.c"))
        binaries = root / "binaries" / (platform_folder() if fmi_version == 2 else platform_tuple())
        binaries.mkdir(parents=True)
        library = binaries / (model.identifier + _shared_library_suffix())
        command = [cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared",
                   "-fvisibility=hidden", "-I", str(sources), "-o", str(library),
                   *[str(sources / name) for name in c_files], "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            first = (result.stderr.strip().splitlines() or ["(no output)"])[0]
            raise BuildError(f"compiling {model.identifier} failed: {first}")
        if fmi_version == 2:
            description = generate_model_description(model, c_files)
        else:
            description = generate_model_description_fmi3(model)
            (sources / "buildDescription.xml").write_bytes(generate_build_description(model, c_files))
        (root / "modelDescription.xml").write_bytes(description)
        docs = root / "documentation"
        docs.mkdir()
        readme = REPO / "docs" / f"{model.identifier.lower()}.md"
        if readme.exists():
            shutil.copy2(readme, docs / "index.md")
        target = (dist if fmi_version == 2 else dist / FMI3_SUBDIR) / f"{model.identifier}.fmu"
        target.parent.mkdir(parents=True, exist_ok=True)
        _write_zip_atomically(root, target)
    return target


