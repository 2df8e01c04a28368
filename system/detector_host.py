"""The FeekfDetector FMU fed from recorded sensor traces, one simulation per closing.

Used by the detector's tests and benchmark: the same :class:`system.fmu_host.FmuHost` as the
co-simulation master, plus a loop that feeds traces instead of a plant FMU.

Example::

    with DetectorHost(fmu_path) as host:
        out = host.run_closing(i_m, omega_m, a_l, mode=0, signature_file="sig.json")
"""

from __future__ import annotations

from typing import Dict, Sequence

from feekf_fmu.params import TS
from system.fmu_host import FmuHost


class DetectorHost(FmuHost):
    """One detector instance, reused with ``fmi2Reset`` between closings."""

    @property
    def output_names(self) -> list[str]:
        return [v.name for v in self.variables.values() if v.causality == "output"]

    def start(self, start_values: dict | None = None, start_time: float = 0.0, **parameters) -> None:
        """Resets (if used before), sets parameters given as a dict or keywords, initialises."""
        super().start({**(start_values or {}), **parameters}, start_time)

    def outputs(self) -> Dict[str, object]:
        """Every output by name (Booleans as bool)."""
        out = {}
        for name in self.output_names:
            value = self.get(name)
            out[name] = bool(value) if self.variables[name].type == "Boolean" else value
        return out

    def run_closing(self, i_m: Sequence[float], omega_m: Sequence[float], a_l: Sequence[float],
                    Ts: float = TS, record: Sequence[str] = (), terminate: bool = True,
                    **parameters) -> Dict[str, object]:
        """Simulates one closing on the given traces [A, rad/s, m/s2], one sample per step.

        Returns the final outputs, plus the Real outputs named in `record` at every step (as
        lists under their names).
        """
        self.start(Ts=Ts, **parameters)
        write = self.real_writer(["i_m", "omega_m", "a_l"])
        read = self.real_reader(record) if record else None
        step = self.stepper()
        traces = [[] for _ in record]
        for k in range(len(i_m)):
            write((i_m[k], omega_m[k], a_l[k]))
            step(k * Ts, Ts)
            if read:
                for trace, value in zip(traces, read()):
                    trace.append(value)
        self.time = len(i_m) * Ts
        out = self.outputs()
        if terminate:
            self.terminate()
        out.update(zip(record, traces))
        return out
