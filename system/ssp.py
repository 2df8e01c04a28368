"""The gate system as an SSP 1.0 archive (``dist/GateSystem.ssp``), and two runners for it.

The archive holds ``SystemStructure.ssd`` and, under ``resources/``, ``GatePlant.fmu`` and
``FeekfDetectorNative.fmu`` (the native build by default: it needs no Python in the host). The
SSD declares the same connections as :mod:`system.simulation`::

    plant.i_meas          -> detector.i_m
    plant.omega_meas      -> detector.omega_m
    plant.a_meas          -> detector.a_l
    detector.impact_feekf -> plant.stop        (with ``stop_on="feekf"``, the default)

The stop connection closes a loop, but not an algebraic one: the detector's outputs have no
direct feedthrough (``dependencies=""``), so every master can order it. A Jacobi master such as
libcosim or fmpy's ``simulate_ssp`` hands the flag to the plant one communication step later than
:class:`system.simulation.GateSystem`; the detection time itself is unaffected.

ParameterBindings (inline ``ssv:ParameterSet`` per component, all named :data:`PARAMETER_SET`)
carry the scenario: the plant's
start values (obstacle, position, seed and any overrides) and the detector's (mode, signature file,
any overrides). A DefaultExperiment gives the stop time and, in its Annotations, the OSP
annotation of the 1 ms base step (where libcosim reads it); the System's own Annotations hold
OMSimulator's (``org.openmodelica``: its fixed-step master at the same step), without which
OMSimulator refuses the system.

Runners::

    run_libcosim(ssp, stop_time)   # libcosimpy (C++ libcosim on the FMI Library)
    run_fmpy(ssp, stop_time)       # fmpy.ssp.simulation.simulate_ssp, bindings passed explicitly
    run_ecos(ssp, stop_time)       # ecospy (the Ecos engine), parameter set PARAMETER_SET

All return the detector's detection times; ``dist/GateSystem.ssp`` as built by ``build_fmu.py``
binds the default :class:`system.scenario.Scenario` (a stiff impact at 1.5 m) and the detector in
learn mode, so it runs standalone; for detection, rebind ``mode`` and ``signature_file`` (or call
:func:`build_ssp` with ``detector_values``).
"""

from __future__ import annotations

import contextlib
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from feekf_fmu.params import Mode
from system.atomic import atomic_path
from system.build.codegen import DIST
from system.build.models import build_detector_native, build_plant
from system.plant import DEFAULTS
from feekf_fmu.methods import NAMES
from system.scenario import Scenario

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
#: OMSimulator's annotation namespace, as its own exports declare it. OMSimulator reads the SSD
#: with pugixml, by qualified name: the prefix must be ``oms`` (and ``ssd``, ``ssc``, ``ssv``).
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
FMU_MIME = "application/x-fmu-sharedlibrary"
SYSTEM_NAME = "GateSystem"
PLANT, DETECTOR = "plant", "detector"
STEP_SIZE = DEFAULTS["Ts"]  # s, the plant's sample time Ts and the detector's
#: The name of every component's ParameterSet. Ecos applies the sets of one name per run (the
#: name given to its init), libcosim and fmpy apply them all: with one name, the same bindings
#: reach every component in the three hosts.
PARAMETER_SET = "scenario"

#: (plant output, detector input), as system.simulation.PLANT_TO_DETECTOR
SENSOR_CONNECTIONS = (("i_meas", "i_m"), ("omega_meas", "omega_m"), ("a_meas", "a_l"))
PLANT_OUTPUTS = ("i_meas", "omega_meas", "a_meas", "x_leaf", "F_contact")
DETECTOR_OUTPUTS = ("c_hat", "F_hat", *(f"impact_{m}" for m in NAMES),
                    *(f"t_detect_{m}" for m in NAMES), "sensor_fault")

for _prefix, _ns in (("ssd", SSD_NS), ("ssc", SSC_NS), ("ssv", SSV_NS), ("osp", OSP_NS),
                     ("oms", OMS_NS)):
    ET.register_namespace(_prefix, _ns)


def _q(ns, tag):
    return f"{{{ns}}}{tag}"


def _variables(fmu: Path) -> dict:
    from fmpy import read_model_description

    return {v.name: v for v in read_model_description(str(fmu)).modelVariables}


def _value_element(parent, ns, type_, value):
    text = ("true" if value else "false") if type_ == "Boolean" else (
        str(int(value)) if type_ == "Integer" else (repr(float(value)) if type_ == "Real"
                                                    else str(value)))
    ET.SubElement(parent, _q(ns, type_), {"value": text})


def _component(elements, name, source, variables, connectors, values):
    comp = ET.SubElement(elements, _q(SSD_NS, "Component"),
                         {"name": name, "type": FMU_MIME, "source": source})
    conns = ET.SubElement(comp, _q(SSD_NS, "Connectors"))
    for cname in connectors:
        v = variables[cname]
        c = ET.SubElement(conns, _q(SSD_NS, "Connector"), {"name": cname, "kind": v.causality})
        ET.SubElement(c, _q(SSC_NS, v.type))
    if values:
        bindings = ET.SubElement(comp, _q(SSD_NS, "ParameterBindings"))
        binding = ET.SubElement(bindings, _q(SSD_NS, "ParameterBinding"))
        pv = ET.SubElement(binding, _q(SSD_NS, "ParameterValues"))
        pset = ET.SubElement(pv, _q(SSV_NS, "ParameterSet"),
                             {"version": "1.0", "name": PARAMETER_SET})
        params = ET.SubElement(pset, _q(SSV_NS, "Parameters"))
        for pname, value in values.items():
            if pname not in variables:
                raise KeyError(f"{source} has no variable {pname!r}")
            p = ET.SubElement(params, _q(SSV_NS, "Parameter"), {"name": pname})
            _value_element(p, SSV_NS, variables[pname].type, value)
    return comp


#: OMSimulator 3's name for the master of the co-simulation FMUs given no solver
#: (OMSimulatorPython/system.py, processElements): a solver of that name sets its step.
OMS3_DEFAULT_MASTER = "oms_ma_default"


def _openmodelica_annotation(system) -> None:
    """OMSimulator's annotation of `system` (an ssd:System): its master and step, for both of
    OMSimulator's SSP importers (read in their sources, not run here: docs/toolchains.md).

    * OMSimulator 2 (OMSimulatorLib, C++) takes a system's kind from the ``oms:FixedStepMaster``
      child of ``oms:SimulationInformation`` in the System's own ``ssc:Annotation
      type="org.openmodelica"`` (Model.cpp, getSystemType; SystemWC.cpp,
      importFromSSD_SimulationInformation): without it the system has no kind and the import
      stops with "[NewSystem] internal error". ``description="oms-ma"`` is its fixed-step master
      (a weakly coupled system of FMI 2.0 CS components), ``stepSize`` its step, as its own
      export writes them (SystemWC::exportToSSD_SimulationInformation). It reads the SSD with
      pugixml, by qualified name: the prefixes must be ``ssd``, ``ssc`` and ``oms``.
    * OMSimulator 3 (OMSimulatorPython, the PyPI package) reads the same element's attributes
      as a solver (``name``, ``method``, ``fixedStepSize``) and puts the CS components that name
      none under :data:`OMS3_DEFAULT_MASTER`: this solver, so its step is 1 ms too.

    The SSD schema puts a System's Annotations last, after its Connections.
    """
    annotations = ET.SubElement(system, _q(SSD_NS, "Annotations"))
    annotation = ET.SubElement(annotations, _q(SSC_NS, "Annotation"), {"type": "org.openmodelica"})
    oms = ET.SubElement(annotation, _q(OMS_NS, "Annotations"))
    information = ET.SubElement(oms, _q(OMS_NS, "SimulationInformation"),
                                {"name": OMS3_DEFAULT_MASTER, "method": "oms_ma",
                                 "fixedStepSize": repr(STEP_SIZE)})
    ET.SubElement(information, _q(OMS_NS, "FixedStepMaster"),
                  {"description": "oms-ma", "stepSize": repr(STEP_SIZE)})


def generate_ssd(plant_fmu: Path, detector_fmu: Path, scenario: Scenario, detector_values: dict,
                 stop_time: float, stop_on: str | None = "feekf") -> bytes:
    """SystemStructure.ssd of the gate system (SSP 1.0)."""
    root = ET.Element(_q(SSD_NS, "SystemStructureDescription"),
                      {"version": "1.0", "name": SYSTEM_NAME,
                       "generationTool": "feekf-gate system/ssp.py"})
    system = ET.SubElement(root, _q(SSD_NS, "System"),
                           {"name": SYSTEM_NAME,
                            "description": "Sliding gate (GatePlant) and FEEKF impact detector"})
    elements = ET.SubElement(system, _q(SSD_NS, "Elements"))
    pvars, dvars = _variables(plant_fmu), _variables(detector_fmu)
    plant_conn = [*PLANT_OUTPUTS] + (["stop"] if stop_on else [])
    _component(elements, PLANT, f"resources/{plant_fmu.name}", pvars, plant_conn,
               scenario.plant_start_values())
    det_conn = [d for _, d in SENSOR_CONNECTIONS] + list(DETECTOR_OUTPUTS)
    _component(elements, DETECTOR, f"resources/{detector_fmu.name}", dvars, det_conn,
               {**scenario.detector, **detector_values})
    connections = ET.SubElement(system, _q(SSD_NS, "Connections"))
    for out, inp in SENSOR_CONNECTIONS:
        ET.SubElement(connections, _q(SSD_NS, "Connection"),
                      {"startElement": PLANT, "startConnector": out,
                       "endElement": DETECTOR, "endConnector": inp})
    if stop_on:
        ET.SubElement(connections, _q(SSD_NS, "Connection"),
                      {"startElement": DETECTOR, "startConnector": f"impact_{stop_on}",
                       "endElement": PLANT, "endConnector": "stop"})
    _openmodelica_annotation(system)
    experiment = ET.SubElement(root, _q(SSD_NS, "DefaultExperiment"),
                               {"startTime": "0.0", "stopTime": repr(float(stop_time))})
    # The OSP step annotation belongs to the experiment: libcosim's SSP parser reads
    # osp:FixedStepAlgorithm only under ssd:DefaultExperiment/ssd:Annotations (at the SSD's root
    # it is ignored, and from_ssp_file without a step size then crashes).
    annotations = ET.SubElement(experiment, _q(SSD_NS, "Annotations"))
    annotation = ET.SubElement(annotations, _q(SSC_NS, "Annotation"),
                               {"type": "com.opensimulationplatform"})
    algorithm = ET.SubElement(annotation, _q(OSP_NS, "Algorithm"))
    ET.SubElement(algorithm, _q(OSP_NS, "FixedStepAlgorithm"), {"baseStepSize": repr(STEP_SIZE)})
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def build_ssp(dist: Path, scenario: Scenario | None = None, detector_values: dict | None = None,
              target: Path | None = None, plant_fmu: Path | None = None,
              detector_fmu: Path | None = None, stop_time: float | None = None,
              stop_on: str | None = "feekf") -> Path:
    """Writes the SSP archive (default ``dist/GateSystem.ssp``) atomically.

    Parameters
    ----------
    dist : Path
        Folder of the FMUs; missing ones are built there first.
    scenario : Scenario, optional
        Plant and detector start values to bind (default: ``Scenario()``).
    detector_values : dict, optional
        Extra detector bindings, e.g. ``{"mode": 1, "signature_file": "/abs/sig.json"}``.

    The detector's bindings, each parameter from the first source that sets it: `detector_values`,
    then the scenario's ``[detector]`` table, then learn mode (so that an archive bound to
    neither runs without a signature file); as :meth:`system.simulation.GateSystem.run` merges
    them. A parameter none of them sets is not bound (the FMU's start value).
    stop_on : one of :data:`NAMES` (feekf_fmu.methods), or None
        Which flag is connected to the plant's stop input; None leaves the loop open.
    """
    dist = Path(dist)
    plant_fmu = Path(plant_fmu) if plant_fmu else dist / "GatePlant.fmu"
    detector_fmu = Path(detector_fmu) if detector_fmu else dist / "FeekfDetectorNative.fmu"
    if not plant_fmu.exists():
        build_plant(dist)
    if not detector_fmu.exists():
        build_detector_native(dist)
    scenario = scenario or Scenario()
    values = dict(detector_values or {})
    if "mode" not in values and "mode" not in scenario.detector:
        values["mode"] = Mode.LEARN  # the default beneath the scenario's table, not over it
    ssd = generate_ssd(plant_fmu, detector_fmu, scenario, values,
                       stop_time if stop_time is not None else scenario.duration, stop_on)
    target = Path(target) if target else dist / f"{SYSTEM_NAME}.ssp"
    with atomic_path(target, ".ssp") as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(zipfile.ZipInfo("SystemStructure.ssd", (1980, 1, 1, 0, 0, 0)), ssd)
        for fmu in (plant_fmu, detector_fmu):
            info = zipfile.ZipInfo(f"resources/{fmu.name}", (1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED
            zf.writestr(info, fmu.read_bytes())
    return target


# -------------------------------------------------------------------------------- runners


def build_system_ssp(dist: Path = DIST) -> Path:
    """Builds ``dist/GateSystem.ssp`` (plant + native detector), building missing FMUs first."""
    return build_ssp(dist)  # the "ssp" of system.build.registry.BUILDERS


def load_ecospy():
    """Imports ecospy (the Ecos engine), first loading the ``libtbb.so.12`` its library needs.

    ``libecosc.so`` links against oneTBB without shipping it nor declaring it; the ``tbb`` wheel
    (PyPI) installs ``libtbb.so.12`` into ``<prefix>/lib``, which is not on the loader's path.
    Loading it with RTLD_GLOBAL first lets ``libecosc.so`` resolve it (the same as
    ``LD_PRELOAD=<prefix>/lib/libtbb.so.12`` or ``LD_LIBRARY_PATH=<prefix>/lib`` before Python
    starts). Raises ImportError with the reason when either package is missing.
    """
    import ctypes
    import importlib.metadata
    import sys

    if sys.platform.startswith("linux"):
        try:
            files = importlib.metadata.files("tbb") or []
        except importlib.metadata.PackageNotFoundError:
            files = []
        libs = [f.locate() for f in files if f.name == "libtbb.so.12"]
        if not libs:
            raise ImportError("ecospy needs libtbb.so.12: pip install tbb")
        ctypes.CDLL(str(Path(libs[0]).resolve()), mode=ctypes.RTLD_GLOBAL)
    import ecospy

    return ecospy


def _ecos_get(sim, name: str, type_: str):
    getter = {"Real": sim.get_real, "Integer": sim.get_integer, "Boolean": sim.get_bool,
              "String": sim.get_string}[type_]
    return getter(name)


def run_ecos(ssp: Path, stop_time: float, step_size: float = STEP_SIZE) -> dict:
    """Runs the archive in Ecos (ecospy) to `stop_time`; detection times by method [s].

    Ecos reads the connections and applies the ParameterBindings of the set named
    :data:`PARAMETER_SET`; every bound value is read back after initialisation, and a binding
    that did not arrive raises RuntimeError (Ecos applies a set of an unknown name silently).
    """
    ecospy = load_ecospy()
    ecospy.EcosLib.set_log_level("err")
    bindings = bound_parameters(ssp).parameters
    sim = ecospy.EcosSimulation(ssp_path=str(ssp), step_size=step_size)
    try:
        if not sim.init(parameter_set=PARAMETER_SET):
            raise RuntimeError(f"Ecos failed to initialise {ssp}: {ecospy.EcosLib.get_last_error()}")
        for p in bindings:
            name = p.name.replace(".", "::", 1)
            value = _ecos_get(sim, name, p.type)
            if value != p.value:
                raise RuntimeError(f"Ecos did not apply the binding {p.name} = {p.value!r} of "
                                   f"{ssp} (it reads {value!r})")
        sim.step_until(stop_time)
        values = [sim.get_real(f"{DETECTOR}::t_detect_{m}") for m in NAMES]
        sim.terminate()
    finally:
        sim.free()
    return _detections(dict(zip(NAMES, values)))


def _detections(t_detect: dict) -> dict:
    """Detection times by method [s], NaN where none."""
    return {m: (t if t >= 0 else float("nan")) for m, t in t_detect.items()}


def run_libcosim(ssp: Path, stop_time: float, step_size: float | None = STEP_SIZE) -> dict:
    """Runs the archive in libcosim (libcosimpy) to `stop_time`; detection times by method [s].

    libcosim reads the SSD's connections and ParameterBindings itself. With ``step_size=None``
    it also takes the step from the SSD (the OSP FixedStepAlgorithm annotation of the
    DefaultExperiment), as a user's ``CosimExecution.from_ssp_file(folder)`` does.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    with tempfile.TemporaryDirectory(prefix="gate-ssp-") as tmp:
        folder = Path(tmp)
        with zipfile.ZipFile(ssp) as zf:
            zf.extractall(folder)
        execution = CosimExecution.from_ssp_file(
            str(folder), step_size=None if step_size is None else int(round(step_size * 1e9)))
        observer = CosimObserver.create_last_value()
        execution.add_observer(observer)
        index = execution.slave_index_from_instance_name(DETECTOR)
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        if not execution.simulate_until(int(round(stop_time * 1e9))):
            raise RuntimeError(f"libcosim failed to simulate {ssp}")
        names = [f"t_detect_{m}" for m in NAMES]
        values = observer.last_real_values(index, [refs[n] for n in names])
        del execution
    return _detections(dict(zip(NAMES, values)))


@contextlib.contextmanager
def _fmpy_sets_strings():
    """fmpy 0.3's simulate_ssp sets Real, Integer and Boolean parameters only; this adds String
    (the detector's signature_file) for the duration of a run."""
    import fmpy.ssp.simulation as sim

    original = sim.set_value

    def set_value(component, name, value):
        variable = component.variables[name]
        if variable.type == "String":
            component.fmu.setString([variable.valueReference], [str(value)])
        else:
            original(component, name, value)

    sim.set_value = set_value
    try:
        yield
    finally:
        sim.set_value = original


def _typed(type_: str, text: str):
    """An SSV value as Python: fmpy reads them as strings (and would set "false" as true)."""
    if type_ == "Real":
        return float(text)
    if type_ == "Integer":
        return int(text)
    if type_ == "Boolean":
        return str(text).strip().lower() in ("true", "1")
    return str(text)


def bound_parameters(ssp: Path):
    """The SSD's ParameterBindings as one fmpy ParameterSet (names ``component.variable``)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    ssd = read_ssd(str(ssp))
    out = ParameterSet(name="bindings")
    for element in ssd.system.elements:
        for binding in element.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    out.parameters.append(Parameter(name=f"{element.name}.{p.name}", type=p.type,
                                                    value=_typed(p.type, p.value)))
    return out


def run_fmpy(ssp: Path, stop_time: float, step_size: float = STEP_SIZE) -> dict:
    """Runs the archive with fmpy's ``simulate_ssp``; detection times by method [s].

    fmpy ignores the SSD's ParameterBindings, so they are read and passed as ``parameter_set``.
    """
    from fmpy.ssp.simulation import simulate_ssp

    with _fmpy_sets_strings():
        result = simulate_ssp(str(ssp), stop_time=stop_time, step_size=step_size,
                              parameter_set=bound_parameters(ssp))
    return _detections({m: float(result[f"{DETECTOR}.t_detect_{m}"][-1]) for m in NAMES})


__all__ = ["build_ssp", "generate_ssd", "run_libcosim", "run_fmpy", "run_ecos", "load_ecospy",
           "bound_parameters", "PARAMETER_SET"]
