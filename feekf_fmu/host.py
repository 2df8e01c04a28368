"""Run the FeekfDetector FMU in fmpy, one simulation per closing (offline helper).

Used by the tests and the benchmark; never bundled in the FMU.

Example::

    host = DetectorHost(fmu_path)
    out = host.run_closing(i_m, omega_m, a_l, mode=0, signature_file="sig.json")
    host.close()
"""
from __future__ import annotations

from ctypes import byref
from typing import Dict, Optional, Sequence

from .variables import VARIABLES

OUTPUT_NAMES = [row[0] for row in VARIABLES if row[2] == "output"]


class DetectorHost:
    """One fmpy ``FMU2Slave`` instance of the detector, reused with ``reset()``.

    Parameters
    ----------
    fmu_path : str or Path
        The FeekfDetector FMU.
    instance_name : str
        FMI instance name.
    unzip_dir : str, optional
        Already extracted FMU (shared between hosts); extracted if None.
    """

    def __init__(self, fmu_path, instance_name: str = "detector",
                 unzip_dir: Optional[str] = None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(str(fmu_path))
        self.unzip_dir = unzip_dir or extract(str(fmu_path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.log = []

        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        def logger(env, name, status, category, message):
            self.log.append((int(status), message.decode("utf-8", "replace")
                             if isinstance(message, bytes) else str(message)))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:                   # pragma: no cover - older fmpy
            pass
        self._callbacks = cb
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(loggingOn=True, callbacks=cb)
        self._fresh = True

    def set(self, **values) -> None:
        """Set parameters or inputs by name (type taken from the model description)."""
        for name, value in values.items():
            vr = [self.vr[name]]
            typ = self.types[name]
            if typ == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif typ == "Integer":
                self.fmu.setInteger(vr, [int(value)])
            elif typ == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            else:
                self.fmu.setString(vr, [str(value)])

    def start(self, Ts: float = 1e-3, **parameters) -> None:
        """Reset (if used before), set parameters, initialise."""
        if not self._fresh:
            self.fmu.reset()
        self._fresh = False
        self.fmu.setupExperiment(startTime=0.0)
        self.set(Ts=Ts, **parameters)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def outputs(self) -> Dict[str, float]:
        out = {}
        for name in OUTPUT_NAMES:
            vr = [self.vr[name]]
            typ = self.types[name]
            if typ == "Real":
                out[name] = self.fmu.getReal(vr)[0]
            elif typ == "Integer":
                out[name] = self.fmu.getInteger(vr)[0]
            else:
                out[name] = bool(self.fmu.getBoolean(vr)[0])
        return out

    def run_closing(self, i_m: Sequence[float], omega_m: Sequence[float],
                    a_l: Sequence[float], Ts: float = 1e-3, record: Sequence[str] = (),
                    terminate: bool = True, **parameters) -> Dict[str, object]:
        """Simulate one closing; returns the final outputs plus recorded Real outputs.

        ``record`` names Real outputs to record at every step (lists under the name).
        """
        self.start(Ts=Ts, **parameters)
        fmu = self.fmu
        vr_in = [self.vr["i_m"], self.vr["omega_m"], self.vr["a_l"]]
        vr_rec = [self.vr[n] for n in record]
        traces = [[] for _ in record]
        t = 0.0
        for k in range(len(i_m)):
            t = k * Ts
            fmu.setReal(vr_in, [i_m[k], omega_m[k], a_l[k]])
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=Ts)
            if vr_rec:
                for tr, v in zip(traces, fmu.getReal(vr_rec)):
                    tr.append(v)
        out = self.outputs()
        if terminate:
            fmu.terminate()
        out.update(zip(record, traces))
        return out

    def close(self) -> None:
        self.fmu.freeInstance()
