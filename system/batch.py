"""The native engine: the master loop of :class:`system.simulation.GateSystem` in C.

``tools/fmi_batch.c``, built into ``dist/`` as a shared library (:func:`build_batch_engine`;
``python build_fmu.py engine``), runs a whole closing's communication steps in compiled code on
the instances that :class:`system.fmu_host.FmuHost` created through fmpy. Loading, start values,
initialisation, reset and termination stay fmpy's, so the two engines differ only in who makes
the per-step calls; the loop's rules and arithmetic are the same, and the rows are bit for bit
equal (tests/test_engine.py).

Value references come from the model descriptions and reach the C code as arrays
(:class:`BatchEngine`): the loop knows the connections and the recorded columns only as data.

Engines (``--engine`` of ``feekf campaign``, ``sweep``, ``reliability``):

* ``fmpy``: the Python loop of ``GateSystem.run``; any FMI 2.0 or 3.0 build, the pythonfmu
  detector included. The reference.
* ``native``: this module; FMI 2.0 C builds only (GatePlant.fmu, FeekfDetectorNative.fmu): a
  pythonfmu FMU's every step would call back into the interpreter.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from system.build.codegen import DIST, REPO, BuildError, _shared_library_suffix, find_compiler

ENGINES = ("fmpy", "native")
#: The engine of every study's configuration (CampaignConfig, SweepConfig, ReliabilityConfig) and
#: so of ``feekf campaign|sweep|reliability`` (system/cli.py reads the configurations): native,
#: the same rows as fmpy's in a fraction of the time (tests/test_engine.py, docs/benchmarks.md),
#: as the README promises. It needs the native detector build (FeekfDetectorNative.fmu) and the
#: engine's library beside the plant FMU; :func:`check_fmus` says so before a run. An API caller
#: with the pythonfmu detector passes ``engine="fmpy"``.
DEFAULT_ENGINE = "native"
SOURCE = REPO / "tools" / "fmi_batch.c"
LIBRARY = "libfmi_batch" + _shared_library_suffix()

#: fmi_batch_closing's failure codes: the failed call, as the fmpy engine names it, and its FMU.
_FAILURES = {1: ("plant", "fmi2GetReal"), 2: ("plant", "fmi2GetBoolean"),
             3: ("plant", "setting stop = True"), 4: ("plant", "fmi2DoStep"),
             5: ("detector", "fmi2SetReal"), 6: ("detector", "fmi2DoStep"),
             7: ("detector", "fmi2GetReal"), 8: ("detector", "fmi2GetBoolean")}


class EngineError(RuntimeError):
    """The native engine cannot run these FMUs, or its library is missing."""


def check_engine(engine: str) -> str:
    """`engine` if it names an engine; else EngineError naming the choices."""
    if engine not in ENGINES:
        raise EngineError(f"unknown engine {engine!r}; choose from {', '.join(ENGINES)}")
    return engine


def build_batch_engine(dist: Path = DIST) -> Path:
    """Compiles tools/fmi_batch.c into ``dist/libfmi_batch.so`` (atomically); its path."""
    import subprocess

    from system.atomic import atomic_path

    target = Path(dist) / LIBRARY
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target, target.suffix) as tmp:
        command = [find_compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC",
                   "-shared", "-fvisibility=hidden", "-I", str(REPO / "fmu_src" / "include"),
                   "-o", str(tmp), str(SOURCE)]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            first = (result.stderr.strip().splitlines() or ["(no output)"])[0]
            raise BuildError(f"compiling {SOURCE.name} failed: {first}")
    return target


def library_beside(fmu: Path) -> Path:
    """The native engine's library in the folder of `fmu`, where build_fmu.py writes both;
    EngineError if it is not there."""
    library = Path(fmu).parent / LIBRARY
    if not library.exists():
        raise EngineError(f"the native engine's library {library} is not built: run "
                          "python build_fmu.py engine")
    return library


# ------------------------------------------------------------------ the C structures

_VRS = ctypes.POINTER(ctypes.c_uint)


class _Fmu(ctypes.Structure):
    _fields_ = [("component", ctypes.c_void_p), ("getReal", ctypes.c_void_p),
                ("setReal", ctypes.c_void_p), ("getBoolean", ctypes.c_void_p),
                ("setBoolean", ctypes.c_void_p), ("doStep", ctypes.c_void_p)]


class _Plan(ctypes.Structure):
    _fields_ = [("step", ctypes.c_double), ("duration", ctypes.c_double),
                ("after_contact", ctypes.c_double), ("closed_margin", ctypes.c_double),
                ("n_max", ctypes.c_size_t),
                ("plant_real", _VRS), ("n_plant_real", ctypes.c_size_t),
                ("i_contact", ctypes.c_size_t),
                ("sensor", ctypes.POINTER(ctypes.c_size_t)), ("detector_input", _VRS),
                ("n_sensor", ctypes.c_size_t),
                ("detector_real", _VRS), ("n_detector_real", ctypes.c_size_t),
                ("detector_boolean", _VRS), ("n_detector_boolean", ctypes.c_size_t),
                ("stop_flag", ctypes.c_long), ("stop_at_contact", ctypes.c_int),
                ("end_when_closed", ctypes.c_int),
                ("stop_vr", ctypes.c_uint), ("closed_vr", ctypes.c_uint)]


def _array(ctype, values):
    return (ctype * max(len(values), 1))(*values)


def _check_build(path: Path, md) -> None:
    """EngineError unless the FMU of model description `md` is an FMI 2.0 build the C loop can
    step: a pythonfmu build calls into the interpreter at every step."""
    if not md.fmiVersion.startswith("2"):
        raise EngineError(f"the native engine runs FMI 2.0 FMUs; {Path(path).name} is FMI "
                          f"{md.fmiVersion}: use engine fmpy")
    if (md.generationTool or "").startswith("PythonFMU"):
        raise EngineError(f"the native engine needs the native detector build "
                          f"(FeekfDetectorNative.fmu); {Path(path).name} is a pythonfmu build: "
                          "use engine fmpy")


def check_fmus(engine: str, plant_fmu: Path, detector_fmu: Path | None = None) -> None:
    """Before a run is planned: EngineError (one line) if `engine` cannot run these FMUs, or if
    its library is not beside the plant FMU."""
    from fmpy import read_model_description

    if check_engine(engine) == "native":
        for path in (plant_fmu, detector_fmu):
            if path is not None:
                _check_build(path, read_model_description(str(path)))
        library_beside(plant_fmu)


def _fmu(host) -> _Fmu:
    """The instance and FMI functions of an FmuHost, for the C loop; EngineError if the build
    cannot run there."""
    _check_build(host.path, host.model_description)
    functions = host.slave._functions

    def address(name):
        return ctypes.cast(functions[name], ctypes.c_void_p).value

    return _Fmu(host.slave.component, address("fmi2GetReal"), address("fmi2SetReal"),
                address("fmi2GetBoolean"), address("fmi2SetBoolean"), address("fmi2DoStep"))


class BatchEngine:
    """The C loop over a GateSystem's instances, with the system's connections and columns.

    Parameters
    ----------
    library : Path
        The compiled tools/fmi_batch.c (:func:`build_batch_engine`).
    plant, detector : FmuHost
        The system's instances (detector may be None); FMI 2.0 C builds.
    plant_real : list of str
        Recorded plant Reals, in column order; `sensors` and `contact` index into it.
    sensors : dict
        Plant output -> detector input, the connections of every step.
    detector_real, detector_boolean : list of str
        Recorded detector Reals and Booleans, in column order.
    """

    def __init__(self, library: Path, plant, detector, plant_real, sensors: dict, contact: str,
                 detector_real=(), detector_boolean=()):
        library = library_beside(library) if Path(library).is_dir() else Path(library)
        if not library.exists():
            raise EngineError(f"the native engine's library {library} is not built: run "
                              "python build_fmu.py engine")
        self._lib = ctypes.CDLL(str(library))
        self._run = self._lib.fmi_batch_closing
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.POINTER(_Fmu), ctypes.POINTER(_Fmu), ctypes.POINTER(_Plan),
                              ctypes.c_void_p, ctypes.POINTER(ctypes.c_size_t),
                              ctypes.POINTER(ctypes.c_double)]
        self._replay = self._lib.fmi_batch_replay
        self._replay.restype = ctypes.c_int
        self._replay.argtypes = [ctypes.POINTER(_Fmu), ctypes.POINTER(_Plan), ctypes.c_void_p,
                                 ctypes.c_size_t, ctypes.c_void_p,
                                 ctypes.POINTER(ctypes.c_size_t), ctypes.POINTER(ctypes.c_double)]
        self.plant, self.detector = plant, detector
        self._plant_fmu = _fmu(plant)
        self._detector_fmu = _fmu(detector) if detector else None
        self.width = 1 + len(plant_real) + (len(detector_real) + len(detector_boolean)
                                            if detector else 0)
        # the arrays the plan points to live as long as the engine
        self._arrays = {
            "plant_real": _array(ctypes.c_uint, [plant.vr[n] for n in plant_real]),
            "sensor": _array(ctypes.c_size_t, [list(plant_real).index(n) for n in sensors]),
            "detector_input": _array(ctypes.c_uint, [detector.vr[n] for n in sensors.values()]
                                     if detector else []),
            "detector_real": _array(ctypes.c_uint, [detector.vr[n] for n in detector_real]
                                    if detector else []),
            "detector_boolean": _array(ctypes.c_uint, [detector.vr[n] for n in detector_boolean]
                                       if detector else []),
        }
        self._plan = _Plan(
            plant_real=self._arrays["plant_real"], n_plant_real=len(plant_real),
            i_contact=list(plant_real).index(contact),
            sensor=self._arrays["sensor"], detector_input=self._arrays["detector_input"],
            n_sensor=len(sensors) if detector else 0,
            detector_real=self._arrays["detector_real"], n_detector_real=len(detector_real),
            detector_boolean=self._arrays["detector_boolean"],
            n_detector_boolean=len(detector_boolean),
            stop_vr=plant.vr["stop"], closed_vr=plant.vr["closed"])

    def run(self, step: float, duration: float, n_max: int, after_contact: float,
            closed_margin: float | None, stop_flag: int | None, stop_at_contact: bool,
            plant_only: bool = False) -> np.ndarray:
        """The rows of one closing, the instances initialised; shape (rows, width).

        `closed_margin` None: the closed position does not end the closing; `stop_flag`: index
        in the detector Booleans of the flag wired to the plant's stop, or None. `plant_only`:
        the detector is not stepped (a recording for :meth:`replay`); the rows have the time
        and the plant Reals only.
        """
        plan = self._plan
        plan.step, plan.duration, plan.n_max = step, duration, n_max
        plan.after_contact = after_contact
        plan.end_when_closed = closed_margin is not None
        plan.closed_margin = closed_margin or 0.0
        plan.stop_flag = -1 if stop_flag is None else stop_flag
        plan.stop_at_contact = bool(stop_at_contact)
        with_detector = self._detector_fmu is not None and not plant_only
        rows = np.empty((n_max, self.width if with_detector else 1 + plan.n_plant_real))
        n_rows, time = ctypes.c_size_t(), ctypes.c_double()
        detector = ctypes.byref(self._detector_fmu) if with_detector else None
        status = self._run(ctypes.byref(self._plant_fmu), detector, ctypes.byref(plan),
                           rows.ctypes.data, ctypes.byref(n_rows), ctypes.byref(time))
        if status:
            self._raise(status, time.value)
        return rows[:n_rows.value]

    def replay(self, step: float, trace: np.ndarray) -> np.ndarray:
        """The rows of a co-simulation of a recorded open-loop closing, the detector
        initialised: `trace` is a plant-only run's rows (time and the plant Reals), shape
        (rows, 1 + plant Reals)."""
        trace = np.ascontiguousarray(trace, dtype=np.float64)
        if trace.ndim != 2 or trace.shape[1] != 1 + self._plan.n_plant_real:
            raise EngineError(f"a trace has 1 + {self._plan.n_plant_real} columns, got shape "
                              f"{trace.shape}")
        self._plan.step = step
        rows = np.empty((len(trace), self.width))
        n_rows, time = ctypes.c_size_t(), ctypes.c_double()
        status = self._replay(ctypes.byref(self._detector_fmu), ctypes.byref(self._plan),
                              trace.ctypes.data, len(trace), rows.ctypes.data,
                              ctypes.byref(n_rows), ctypes.byref(time))
        if status:
            self._raise(status, time.value)
        return rows

    def _raise(self, status: int, t: float):
        from system.fmu_host import FmuError

        if status not in _FAILURES:
            raise EngineError(f"fmi_batch_closing failed (status {status}): more columns than "
                              "the engine holds")
        which, call = _FAILURES[status]
        host = self.plant if which == "plant" else self.detector
        at = f" at t = {t:.6g} s" if call == "fmi2DoStep" else ""
        raise FmuError(f"{host.path.name}: {call}{at} failed: {host.last_error()}")
