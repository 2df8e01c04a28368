"""Runs FMI call sequences on one FMU through fmpy's FMU2Slave or FMU3Slave, printing every status.

Used by tests/test_fuzz.py in a subprocess, so that a crash (segfault, abort) or a hang of the FMU
is seen by the test as a dead or silent child, not as a dead test session::

    python tests/fmi_fuzz_driver.py < batch.json

The batch is JSON: ``{"fmu": "path/to.fmu", "workdir": "folder", "sequences": [[op, ...], ...]}``
(``workdir`` defaults to a new temporary folder).
Each sequence is run on a fresh instance of the FMU (the shared library is loaded once per batch),
in its own working directory ``workdir/seq<i>``, and ends with the instance freed; after an
fmi2Fatal the sequence stops there (the standard allows no other call), unless the batch says
``"continue_after_fatal": true`` (to reproduce what a careless host does). An op is a list
``[name, *args]``:

=======================================  =====================================================
``["instantiate"]``                      fmi2Instantiate with loggingOn (first op of a sequence)
``["debug", on]``                        fmi2SetDebugLogging
``["setup", start_time]``                fmi2SetupExperiment
``["enter"]``, ``["exit"]``              fmi2Enter/ExitInitializationMode
``["terminate"]``, ``["reset"]``         fmi2Terminate, fmi2Reset
``["set", type, [vr...], [value...]]``   fmi2SetReal/Integer/Boolean/String
``["get", type, [vr...]]``               fmi2GetReal/Integer/Boolean/String
``["step", offset, h]``                  fmi2DoStep(now + offset, h); now is the start time plus
                                         the steps that returned OK or Warning
``["get_state", slot]``                  fmi2GetFMUstate into a slot (reuses a held state)
``["set_state", slot]``                  fmi2SetFMUstate from a slot (NULL if empty)
``["free_state", slot]``                 fmi2FreeFMUstate of a slot
``["serialize", slot, blob]``            fmi2SerializedFMUstateSize + fmi2SerializeFMUstate
``["deserialize", blob, slot]``          fmi2DeSerializeFMUstate of a blob into a slot
``["garbage", nbytes, blob]``            puts nbytes of 0xA5 in a blob (a bogus serialised state)
``["null", function]``                   fmi2<function> with NULL arrays / out-pointers (C FMUs)
``["free"]``                             fmi2FreeInstance; ends the sequence
=======================================  =====================================================

An FMI 3.0 FMU (read from its model description) runs the same ops with the fmi3 functions; the
types keep their FMI 2 names in the ops (Real is Float64, Integer is Int32). FMI 3 has no
fmi2SetupExperiment: ``["setup", t]`` only records the start time that the next ``["enter"]``
passes to fmi3EnterInitializationMode (no FMU call, status OK), and ``["null", "DoStep"]`` calls
fmi3DoStep with NULL out-pointers.

After a sequence ended by fmi2Fatal the driver runs no further sequence (the standard allows no
call to any instance of that FMU), prints ``{"fatal_stop": i}`` and exits normally; the caller
runs the rest of the batch in a new process.

Output, one JSON object per line, flushed: ``{"begin": i}`` before sequence i, then per op
``{"s": i, "i": j, "op": name, "status": code, "log": [[status, message], ...]}`` with the FMI
status (0 OK .. 4 Fatal; -1: the FMU returned no instance / NULL) and the messages the FMU logged
during that call, and ``{"done": true}`` at the end. Non-finite numbers are written as NaN,
Infinity, -Infinity (Python's json).
"""
from __future__ import annotations

import ctypes
import json
import os
import pathlib
import sys
import tempfile

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, defaultCallbacks, fmi2Byte, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2FMUstate)
from fmpy.fmi3 import (FMU3Slave, fmi3Byte, fmi3FMUState, fmi3IntermediateUpdateCallback,
                       fmi3LogMessageCallback)


class Driver:
    """The ops on an FMI 2.0 co-simulation FMU. :class:`Driver3` runs them on FMI 3.0: the two
    differ in the names of the functions, the FMU-state type and the callbacks, given here as
    class attributes and a few hooks."""

    SLAVE = FMU2Slave
    STATE = fmi2FMUstate
    BYTE = fmi2Byte
    #: the op's type name -> fmpy's (the ops keep FMI 2's names), and how its values convert
    TYPES = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String"}
    CONVERT = {"Real": float, "Integer": int, "Boolean": int, "String": str}
    #: the slave's functions the ops call, by what they do (FMI 3 spells FMUState, Deserialize)
    FUNCTIONS = {"get_state": "fmi2GetFMUstate", "set_state": "fmi2SetFMUstate",
                 "free_state": "fmi2FreeFMUstate", "state_size": "fmi2SerializedFMUstateSize",
                 "deserialize": "fmi2DeSerializeFMUstate", "serialize": "serializeFMUstate",
                 "free_instance": "fmi2FreeInstance"}

    def __init__(self, fmu: str):
        md = read_model_description(fmu)
        self.unzipdir = extract(fmu)
        self.log: list = []
        self._make_callbacks()
        self.slave = self.SLAVE(guid=md.guid, unzipDirectory=self.unzipdir,
                                modelIdentifier=md.coSimulation.modelIdentifier,
                                instanceName="fuzz")
        self.alive = False
        self.continue_after_fatal = False

    def _make_callbacks(self) -> None:
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
        self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self._callbacks.freeMemory = defaultCallbacks.freeMemory

    def _logger(self, env, instance, status, category, message):
        self._log(status, message)

    def _log(self, status, message):
        self.log.append([int(status), (message or b"").decode(errors="replace")])

    def _fmi(self, what: str):
        """The slave's function that does `what` (a key of :attr:`FUNCTIONS`)."""
        return getattr(self.slave, self.FUNCTIONS[what])

    # ------------------------------------------------------------------ one sequence
    def run(self, index: int, ops: list) -> None:
        self.states: dict = {}
        self.blobs: dict = {}
        self.now = 0.0
        self.start = 0.0
        self.saved_time: dict = {}
        for j, op in enumerate(ops):
            name, args = op[0], op[1:]
            self.log = []
            status = self.call(name, args)
            print(json.dumps({"s": index, "i": j, "op": name, "status": status,
                              "log": self.log}), flush=True)
            # The sequence ends with fmi2FreeInstance, a failed instantiation, or fmi2Fatal
            # (after which the standard allows no further call but freeing the instance).
            if name == "free" or (name == "instantiate" and status != 0) or \
                    (status == 4 and not self.continue_after_fatal):
                break
        if self.alive:  # sequences always end with the instance freed
            self._free()
        return status

    def _free(self) -> None:
        s = self.slave
        for state in self.states.values():
            if state:
                try:
                    self._fmi("free_state")(s.component, ctypes.byref(state))
                except FMICallException:
                    pass
        self.states = {}
        self._fmi("free_instance")(s.component)
        self.alive = False

    def call(self, name: str, args: list) -> int:
        try:
            getattr(self, "op_" + name)(*args)
        except FMICallException as error:
            return int(error.status)
        return 0

    # ------------------------------------------------------------------ ops
    def op_instantiate(self):
        s = self.slave
        s.component = s.fmi2Instantiate(b"fuzz", 1, s.guid.encode(),
                                        pathlib.Path(self.unzipdir, "resources").as_uri().encode(),
                                        ctypes.byref(self._callbacks), 0, 1)
        if not s.component:
            raise FMICallException("fmi2Instantiate", -1)
        self.alive = True

    def op_free(self):
        self._free()

    def op_debug(self, on):
        self.slave.fmi2SetDebugLogging(self.slave.component, 1 if on else 0, 0, None)

    def op_setup(self, start_time):
        self.slave.setupExperiment(startTime=float(start_time))
        self.start = self.now = float(start_time)

    def op_enter(self):
        self.slave.enterInitializationMode()

    def op_exit(self):
        self.slave.exitInitializationMode()

    def op_terminate(self):
        self.slave.terminate()

    def op_reset(self):
        self.slave.reset()
        self.start = self.now = 0.0

    def op_set(self, type_, vrs, values):
        convert = self.CONVERT[type_]
        getattr(self.slave, "set" + self.TYPES[type_])(vrs, [convert(v) for v in values])

    def op_get(self, type_, vrs):
        getattr(self.slave, "get" + self.TYPES[type_])(vrs)

    def op_step(self, offset, h):
        self.slave.doStep(self.now + float(offset), float(h))
        self.now = self.now + float(offset) + float(h)

    def op_get_state(self, slot):
        state = self.states.get(slot) or self.STATE()
        self._fmi("get_state")(self.slave.component, ctypes.byref(state))
        self.states[slot] = state
        self.saved_time[slot] = self.now

    def op_set_state(self, slot):
        self._fmi("set_state")(self.slave.component, self.states.get(slot) or self.STATE())
        self.now = self.saved_time.get(slot, self.now)

    def op_free_state(self, slot):
        state = self.states.get(slot) or self.STATE()
        self._fmi("free_state")(self.slave.component, ctypes.byref(state))
        self.states[slot] = state  # NULL after a successful free

    def op_serialize(self, slot, blob):
        self.blobs[blob] = self._fmi("serialize")(self.states.get(slot) or self.STATE())
        self.saved_time[("blob", blob)] = self.saved_time.get(slot, self.now)

    def op_deserialize(self, blob, slot):
        c = self.slave.component
        data = self.blobs.get(blob, b"")
        old = self.states.get(slot)
        if old:  # the FMU allocates a new state: free the old one first, as a host would
            self._fmi("free_state")(c, ctypes.byref(old))
        state = self.STATE()
        buffer = ctypes.create_string_buffer(data, size=max(len(data), 1))
        self._fmi("deserialize")(c, ctypes.cast(buffer, ctypes.POINTER(self.BYTE)), len(data),
                                 ctypes.byref(state))
        self.states[slot] = state
        self.saved_time[slot] = self.saved_time.get(("blob", blob), self.now)

    def op_null(self, function):
        """An FMI function called with NULL where it needs an array or an out-pointer."""
        c = self.slave.component
        verb, type_ = function[:3], function[3:]
        if verb in ("Get", "Set") and type_ in self.TYPES:
            self._null_accessor(verb + self.TYPES[type_])
        elif function == "GetFMUstate":
            self._fmi("get_state")(c, None)
        elif function == "SerializedFMUstateSize":
            self._fmi("state_size")(c, self.STATE(), None)
        elif function == "DeSerializeFMUstate":
            self._fmi("deserialize")(c, None, 16, None)
        else:
            self._null_other(function)

    def _null_accessor(self, accessor: str) -> None:
        """fmi2<accessor> (GetReal, SetString, ...) of one value with NULL arrays."""
        getattr(self.slave, "fmi2" + accessor)(self.slave.component, None, 1, None)

    def _null_other(self, function: str) -> None:
        raise ValueError(function)

    def op_garbage(self, nbytes, blob):
        self.blobs[blob] = b"\xa5" * int(nbytes)
        self.saved_time[("blob", blob)] = self.now


class Driver3(Driver):
    """The same ops on an FMI 3.0 co-simulation FMU."""

    SLAVE = FMU3Slave
    STATE = fmi3FMUState
    BYTE = fmi3Byte
    TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    CONVERT = {**Driver.CONVERT, "Boolean": bool}
    FUNCTIONS = {"get_state": "fmi3GetFMUState", "set_state": "fmi3SetFMUState",
                 "free_state": "fmi3FreeFMUState", "state_size": "fmi3SerializedFMUStateSize",
                 "deserialize": "fmi3DeserializeFMUState", "serialize": "serializeFMUState",
                 "free_instance": "fmi3FreeInstance"}

    def __init__(self, fmu: str):
        super().__init__(fmu)
        self.pending_start = 0.0

    def _make_callbacks(self) -> None:
        self._log_message = fmi3LogMessageCallback(self._logger3)
        self._no_update = fmi3IntermediateUpdateCallback()

    def _logger3(self, env, status, category, message):
        self._log(status, message)

    def op_instantiate(self):
        s = self.slave
        resources = os.path.join(self.unzipdir, "resources") + os.path.sep
        s.component = s.fmi3InstantiateCoSimulation(
            b"fuzz", s.guid.encode(), resources.encode(), False, True, False, False, None, 0,
            None, self._log_message, self._no_update)
        if not s.component:
            raise FMICallException("fmi3InstantiateCoSimulation", -1)
        self.alive = True
        self.pending_start = 0.0

    def op_debug(self, on):
        self.slave.fmi3SetDebugLogging(self.slave.component, bool(on), 0, None)

    def op_setup(self, start_time):
        self.pending_start = float(start_time)  # no FMU call: FMI 3 passes it to Enter...

    def op_enter(self):
        self.slave.enterInitializationMode(startTime=self.pending_start)
        self.start = self.now = self.pending_start

    def op_reset(self):
        self.slave.reset()
        self.start = self.now = self.pending_start = 0.0

    def _null_accessor(self, accessor: str) -> None:
        getattr(self.slave, "fmi3" + accessor)(self.slave.component, None, 1, None, 1)

    def _null_other(self, function: str) -> None:
        if function != "DoStep":
            raise ValueError(function)
        self.slave.fmi3DoStep(self.slave.component, self.now, 1e-3, True, None, None, None, None)


def main() -> int:
    batch = json.load(sys.stdin)
    fmi3 = read_model_description(batch["fmu"]).fmiVersion.startswith("3")
    driver = (Driver3 if fmi3 else Driver)(batch["fmu"])
    driver.continue_after_fatal = bool(batch.get("continue_after_fatal"))
    workdir = pathlib.Path(batch.get("workdir") or tempfile.mkdtemp(prefix="fuzz-")).resolve()
    for index, ops in enumerate(batch["sequences"]):
        # Each sequence in its own working directory: files an FMU writes there (the
        # detector's signature) do not leak into the next sequence.
        folder = workdir / f"seq{index}"
        folder.mkdir(parents=True, exist_ok=True)
        os.chdir(folder)
        print(json.dumps({"begin": index}), flush=True)
        if driver.run(index, ops) == 4 and not driver.continue_after_fatal:
            # fmi2Fatal: "not possible to call any other function for any of the FMU
            # instances". This process stops using the FMU; the caller runs the remaining
            # sequences in a new process.
            print(json.dumps({"fatal_stop": index}), flush=True)
            break
    print(json.dumps({"done": True}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
