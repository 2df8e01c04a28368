"""One FMU instance hosted by fmpy, loaded once and reset between runs.

This is FMPy's ``examples/efficient_loops.py`` pattern: extract and load the binary once, then
``reset()`` and set new start values for each closing, instead of loading and freeing the library
per run (which FMPy users report to crash after about a thousand cycles).

FMI 2.0 and FMI 3.0 co-simulation FMUs are hosted the same way (the version is read from the model
description): the FMI 3 builds of the C models in ``dist/fmi3/`` run in the same master loops.
"""

from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

#: The FMI type of each variable type, by FMI version: (getter/setter suffix, ctypes buffer type).
_TYPES = {
    2: {"Real": ("Real", ctypes.c_double), "Integer": ("Integer", ctypes.c_int),
        "Boolean": ("Boolean", ctypes.c_int), "String": ("String", ctypes.c_char_p)},
    3: {"Float64": ("Float64", ctypes.c_double), "Int32": ("Int32", ctypes.c_int32),
        "Boolean": ("Boolean", ctypes.c_bool), "String": ("String", ctypes.c_char_p)},
}


class FmuError(RuntimeError):
    """An FMI call failed; the message carries what the FMU logged."""


class FmuHost:
    """An FMI 2.0 or 3.0 co-simulation FMU, instantiated once and reused across runs.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    instance_name : str, optional
        Instance name passed to ``fmi2Instantiate`` / ``fmi3InstantiateCoSimulation``.

    Attributes
    ----------
    fmi_version : int
        2 or 3, from the model description.
    vr : dict
        Value reference of every variable, by name.
    messages : list of (status, category, message)
        Everything the FMU logged, most recent last.
    """

    def __init__(self, path: str | Path, instance_name: str | None = None):
        self.path = Path(path)
        self.model_description = read_model_description(str(self.path))
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.vr: dict[str, int] = {name: v.valueReference for name, v in self.variables.items()}
        self.messages: list[tuple[str, str, str]] = []
        self._run_start = 0  # index in messages where the current run began
        self._unzipdir = extract(str(self.path))
        md = self.model_description
        self.fmi_version = 3 if md.fmiVersion.startswith("3") else 2
        self._prefix = f"fmi{self.fmi_version}"
        kwargs = dict(guid=md.guid, unzipDirectory=self._unzipdir,
                      modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=instance_name or md.coSimulation.modelIdentifier)
        if self.fmi_version == 2:
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
            self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
            self._callbacks.freeMemory = defaultCallbacks.freeMemory
            self.slave = FMU2Slave(**kwargs)
            self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        else:
            self.slave = FMU3Slave(**kwargs)
            self.slave.instantiate(loggingOn=True, logMessage=self._log3)
        self._used = False
        self.time = 0.0

    def _log(self, env, instance, status, category, message):
        self.messages.append((STATUS_NAMES[status] if 0 <= status < 6 else str(status),
                              (category or b"").decode(errors="replace"),
                              (message or b"").decode(errors="replace").replace("%%", "%")))

    def _log3(self, env, status, category, message):
        # FMI 3 messages are plain text, not printf formats: no '%%' to undo.
        self.messages.append((STATUS_NAMES[status] if 0 <= status < 6 else str(status),
                              (category or b"").decode(errors="replace"),
                              (message or b"").decode(errors="replace")))

    def last_error(self) -> str:
        """The most recent Error message of the current run (else Fatal), or ''.

        An Error message names the problem; a Fatal one, as pythonfmu logs after any Python
        exception, only says that one occurred.
        """
        run = self.messages[self._run_start:]
        for wanted in ("Error", "Fatal"):
            for status, _, message in reversed(run):
                if status == wanted:
                    return message
        return ""

    def _call(self, what: str, function, *args):
        try:
            return function(*args)
        except Exception as error:  # fmpy raises a bare Exception on fmi2Error
            raise FmuError(f"{self.path.name}: {what} failed: {self.last_error() or error}") from None

    def _accessor(self, verb: str, type_: str):
        """fmpy's getter or setter of an FMI type (``getReal`` or ``getFloat64``, ...)."""
        return getattr(self.slave, verb + _TYPES[self.fmi_version][type_][0])

    def set(self, **values) -> None:
        """Sets variables by name, dispatching on their FMI type."""
        for name, value in values.items():
            v = self.variables.get(name)
            if v is None:
                raise KeyError(f"{self.path.name} has no variable {name!r}")
            if v.type in ("Integer", "Int32"):
                value = int(value)
            elif v.type == "Boolean":
                value = bool(value)
            elif v.type == "String":
                value = str(value)  # fmpy's setString encodes
            self._call(f"setting {name} = {value!r}", self._accessor("set", v.type),
                       [v.valueReference], [value])

    def get(self, name: str):
        """One variable's value by name."""
        v = self.variables[name]
        return self._call(f"getting {name}", self._accessor("get", v.type), [v.valueReference])[0]

    # Fast accessors for master loops. fmpy's getReal/setReal build ctypes arrays and check
    # their arguments on every call (about 3 us each here); these call the FMI function directly
    # on buffers made once (under 1 us). bench/bench_plant.py measures both; a test checks that
    # a system run through them equals the same run through fmpy's API.

    def _raw(self, verb: str, type_: str, vrs):
        name, buffer_type = _TYPES[self.fmi_version][type_]
        function = f"{self._prefix}{verb}{name}"
        f = self.slave._functions[function]
        n = len(vrs)
        refs = (ctypes.c_uint * n)(*vrs)
        buffer = (buffer_type * n)()
        component = self.slave.component
        # FMI 3 getters and setters also take the number of values.
        args = (component, refs, n, buffer) + ((n,) if self.fmi_version == 3 else ())

        def call():
            if f(*args) > 1:  # worse than Warning
                raise FmuError(f"{self.path.name}: {function} failed: {self.last_error()}")
            return buffer

        return call, buffer

    def _type(self, kind: str) -> str:
        """The type name of this FMI version for `kind`, named as in FMI 2 (Real, Boolean)."""
        return kind if self.fmi_version == 2 else {"Real": "Float64", "Boolean": "Boolean"}[kind]

    def real_reader(self, names):
        """A function returning the current values of the Real variables `names` (a buffer)."""
        return self._raw("Get", self._type("Real"), [self.vr[n] for n in names])[0]

    def boolean_reader(self, names):
        """A function returning the current values of the Boolean variables `names` (a buffer)."""
        return self._raw("Get", self._type("Boolean"), [self.vr[n] for n in names])[0]

    def real_writer(self, names):
        """A function setting the Real variables `names` from a sequence of floats."""
        call, buffer = self._raw("Set", self._type("Real"), [self.vr[n] for n in names])

        def write(values):
            buffer[:] = values
            call()

        return write

    def stepper(self):
        """A function ``step(t, h)``: fmi2DoStep / fmi3DoStep from `t` over `h` seconds."""
        function = f"{self._prefix}DoStep"
        f = self.slave._functions[function]
        component = self.slave.component
        if self.fmi_version == 2:
            args = (1,)
        else:
            # noSetFMUStatePriorToCurrentPoint, then the out-arguments: eventHandlingNeeded,
            # terminateSimulation, earlyReturn (all false from these FMUs), lastSuccessfulTime.
            flags = [ctypes.c_bool() for _ in range(3)]
            args = (True, *(ctypes.byref(b) for b in flags), ctypes.byref(ctypes.c_double()))

        def step(t, h):
            if f(component, t, h, *args) > 1:
                raise FmuError(f"{self.path.name}: {function} at t = {t:.6g} s failed: "
                               f"{self.last_error()}")

        return step

    def start(self, start_values: dict | None = None, start_time: float = 0.0) -> None:
        """Resets the instance if it ran before, applies start values and initialises it."""
        p = self._prefix
        if self._used:
            self._call(f"{p}Reset", self.slave.reset)
        self._used = True
        self._run_start = len(self.messages)
        self.set(**(start_values or {}))
        if self.fmi_version == 2:
            self._call("fmi2SetupExperiment", self.slave.setupExperiment, None, start_time)
            self._call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)
        else:
            self._call("fmi3EnterInitializationMode", self.slave.enterInitializationMode, None,
                       start_time)
        self._call(f"{p}ExitInitializationMode", self.slave.exitInitializationMode)
        self.time = start_time

    def step(self, h: float) -> None:
        """One communication step of `h` seconds from the current time."""
        self._call(f"{self._prefix}DoStep at t = {self.time:.6g} s", self.slave.doStep,
                   self.time, h)
        self.time += h

    def terminate(self) -> None:
        self._call(f"{self._prefix}Terminate", self.slave.terminate)

    def close(self) -> None:
        """Frees the instance, unloads the library and removes the extracted files."""
        if self.slave is not None:
            self.slave.freeInstance()
            self.slave = None
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
