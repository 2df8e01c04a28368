"""One FMU instance hosted by fmpy, loaded once and reset between runs.

This is FMPy's ``examples/efficient_loops.py`` pattern: extract and load the binary once, then
``reset()`` and set new start values for each closing, instead of loading and freeing the library
per run (which FMPy users report to crash after about a thousand cycles).
"""

from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class FmuError(RuntimeError):
    """An FMI call failed; the message carries what the FMU logged."""


class FmuHost:
    """An FMI 2.0 co-simulation FMU, instantiated once and reused across runs.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    instance_name : str, optional
        Instance name passed to ``fmi2Instantiate``.

    Attributes
    ----------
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
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self._callbacks.freeMemory = defaultCallbacks.freeMemory
        md = self.model_description
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=instance_name or md.coSimulation.modelIdentifier)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        self._used = False
        self.time = 0.0

    def _log(self, env, instance, status, category, message):
        self.messages.append((STATUS_NAMES[status] if 0 <= status < 6 else str(status),
                              (category or b"").decode(errors="replace"),
                              (message or b"").decode(errors="replace").replace("%%", "%")))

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

    def set(self, **values) -> None:
        """Sets variables by name, dispatching on their FMI type."""
        for name, value in values.items():
            v = self.variables.get(name)
            if v is None:
                raise KeyError(f"{self.path.name} has no variable {name!r}")
            setter = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                      "Boolean": self.slave.setBoolean, "String": self.slave.setString}[v.type]
            if v.type == "Integer":
                value = int(value)
            elif v.type == "Boolean":
                value = bool(value)
            elif v.type == "String":
                value = str(value)  # fmpy's setString encodes
            self._call(f"setting {name} = {value!r}", setter, [v.valueReference], [value])

    def get(self, name: str):
        """One variable's value by name."""
        v = self.variables[name]
        getter = {"Real": self.slave.getReal, "Integer": self.slave.getInteger,
                  "Boolean": self.slave.getBoolean, "String": self.slave.getString}[v.type]
        return self._call(f"getting {name}", getter, [v.valueReference])[0]

    # Fast accessors for master loops. fmpy's getReal/setReal build ctypes arrays and check
    # their arguments on every call (about 3 us each here); these call the FMI function directly
    # on buffers made once (under 1 us). bench/bench_plant.py measures both; a test checks that
    # a system run through them equals the same run through fmpy's API.

    def _raw(self, function: str, vrs, buffer_type):
        f = self.slave._functions[function]
        n = len(vrs)
        refs = (ctypes.c_uint * n)(*vrs)
        buffer = (buffer_type * n)()
        component = self.slave.component

        def call():
            if f(component, refs, n, buffer) > 1:  # worse than fmi2Warning
                raise FmuError(f"{self.path.name}: {function} failed: {self.last_error()}")
            return buffer

        return call, buffer

    def real_reader(self, names):
        """A function returning the current values of the Real variables `names` (a buffer)."""
        return self._raw("fmi2GetReal", [self.vr[n] for n in names], ctypes.c_double)[0]

    def boolean_reader(self, names):
        """A function returning the current values of the Boolean variables `names` (a buffer)."""
        return self._raw("fmi2GetBoolean", [self.vr[n] for n in names], ctypes.c_int)[0]

    def real_writer(self, names):
        """A function setting the Real variables `names` from a sequence of floats."""
        call, buffer = self._raw("fmi2SetReal", [self.vr[n] for n in names], ctypes.c_double)

        def write(values):
            buffer[:] = values
            call()

        return write

    def stepper(self):
        """A function ``step(t, h)``: fmi2DoStep from `t` over `h` seconds."""
        f = self.slave._functions["fmi2DoStep"]
        component = self.slave.component

        def step(t, h):
            if f(component, t, h, 1) > 1:
                raise FmuError(f"{self.path.name}: fmi2DoStep at t = {t:.6g} s failed: "
                               f"{self.last_error()}")

        return step

    def start(self, start_values: dict | None = None, start_time: float = 0.0) -> None:
        """Resets the instance if it ran before, applies start values and initialises it."""
        if self._used:
            self._call("fmi2Reset", self.slave.reset)
        self._used = True
        self._run_start = len(self.messages)
        self.set(**(start_values or {}))
        self._call("fmi2SetupExperiment", self.slave.setupExperiment, None, start_time)
        self._call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)
        self._call("fmi2ExitInitializationMode", self.slave.exitInitializationMode)
        self.time = start_time

    def step(self, h: float) -> None:
        """One communication step of `h` seconds from the current time."""
        self._call(f"fmi2DoStep at t = {self.time:.6g} s", self.slave.doStep, self.time, h)
        self.time += h

    def terminate(self) -> None:
        self._call("fmi2Terminate", self.slave.terminate)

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
