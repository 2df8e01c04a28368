"""The co-simulation master: GatePlant and FeekfDetector stepped together by fmpy at 1 ms.

Connections at every communication point t_k::

    plant.i_meas     -> detector.i_m
    plant.omega_meas -> detector.omega_m
    plant.a_meas     -> detector.a_l
    detector.impact_<stop_on> -> plant.stop      (only when the scenario wires it)

The detector is stepped first on the plant's samples at t_k (its outputs at t_k are its verdict on
sample k); its flag then reaches the plant's stop input before the plant steps to t_{k+1}, so the
drive reacts at its next controller sample. One instance of each FMU is kept and reset between
closings (FMPy's efficient_loops pattern).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from system.atomic import atomic_path
from feekf_fmu.params import DWELL_DURATION, TS
from system.plant import DEFAULTS
from system.fmu_host import FmuHost
from feekf_fmu.methods import METHODS
from system.scenario import STOP_AT_CONTACT, Scenario

PLANT_TO_DETECTOR = {"i_meas": "i_m", "omega_meas": "omega_m", "a_meas": "a_l"}
PLANT_RECORDED = ("i_meas", "omega_meas", "a_meas", "x_leaf", "v_true", "a_true", "F_contact",
                  "v_ref", "i_cmd")
#: the estimates and the gust treatment's state, then each method's threshold (feekf_fmu.methods)
DETECTOR_RECORDED = ("c_hat", "F_hat", "F_offset", "force_band_factor", "gust_level",
                     *(f"threshold_{m.name}" for m in METHODS))
FLAGS = {m.name: f"impact_{m.name}" for m in METHODS}  # the detector's flag outputs
#: whether each threshold_<method> column is the signature's threshold (else it reads 0)
ARMED = {m.name: f"armed_{m.name}" for m in METHODS}
#: Simulated after an impact-free closing reports closed [s]: the detector's whole standstill
#: index (feekf_fmu.params.DWELL_DURATION) and a margin, so that a learning closing gives every
#: method a threshold over the whole dwell. A leaf stalled against a body mid-travel is indexed by
#: that dwell; where learning had stopped at 0.1 s it had no threshold, and a method watching at
#: standstill (v_min = 0, the paper rig) was blind from then on.
CLOSED_MARGIN = DWELL_DURATION + 0.1


def detector_ratio(detector_period: float, step: float) -> int:
    """Plant steps per detector sample: the detector runs at its own period Ts [s], a whole
    multiple of the communication step [s] (ValueError naming both otherwise)."""
    ratio = round(float(detector_period) / step)
    if ratio < 1 or abs(ratio * step - detector_period) > 1e-9 * max(detector_period, step):
        raise ValueError(f"detector period Ts = {detector_period:g} s is not a whole multiple of "
                         f"the communication step {step:g} s")
    return ratio


class GateSystem:
    """Plant and (optionally) detector FMUs, loaded once and run closing after closing.

    Parameters
    ----------
    plant_fmu : path
        GatePlant.fmu.
    detector_fmu : path, optional
        FeekfDetector.fmu; without it only the plant runs.
    step : float
        Communication step [s]; by default the plant's sample time Ts, which the detector's
        sampling time equals (tests/test_definitions.py).
    engine : {"fmpy", "native"}
        Who makes the per-step calls (:mod:`system.batch`): this module's Python loop, the
        reference, or the same loop in C (FMI 2.0 C builds only; the rows are bit for bit the
        same).
    engine_library : path, optional
        The native engine's compiled library; by default ``libfmi_batch.so`` beside the plant
        FMU (where ``python build_fmu.py`` puts both).
    """

    def __init__(self, plant_fmu, detector_fmu=None, step: float = DEFAULTS["Ts"],
                 engine: str = "fmpy", engine_library=None):
        from system.batch import check_engine

        self.engine = check_engine(engine)
        self.step_size = step
        self.plant = FmuHost(plant_fmu, "plant")
        self.detector = FmuHost(detector_fmu, "detector") if detector_fmu else None
        p = self.plant
        self._read_plant = p.real_reader(PLANT_RECORDED)
        self._plant_closed = p.boolean_reader(["closed"])
        self._step_plant = p.stepper()
        self._sensors = [PLANT_RECORDED.index(n) for n in PLANT_TO_DETECTOR]
        self._i_contact = PLANT_RECORDED.index("F_contact")
        if self.detector:
            d = self.detector
            self._write_detector = d.real_writer(list(PLANT_TO_DETECTOR.values()))
            self._read_detector = d.real_reader(DETECTOR_RECORDED)
            # one call for the flags and the armed outputs (the flags first); an FMU built
            # before the armed outputs existed is still run, without those columns
            self._armed = [a for a in ARMED.values() if a in d.vr]
            self._read_flags = d.boolean_reader([*FLAGS.values(), *self._armed])
            self._step_detector = d.stepper()
        self._batch = None
        if engine == "native":
            from system.batch import LIBRARY, BatchEngine

            try:
                self._batch = BatchEngine(
                    engine_library or Path(plant_fmu).parent / LIBRARY, p, self.detector, PLANT_RECORDED,
                    PLANT_TO_DETECTOR, "F_contact", DETECTOR_RECORDED,
                    [*FLAGS.values(), *self._armed] if self.detector else ())
            except Exception:
                self.close()
                raise

    @property
    def columns(self) -> list[str]:
        names = ["time", *PLANT_RECORDED]
        if self.detector:
            names += [*DETECTOR_RECORDED, *FLAGS.values(), *self._armed]
        return names

    def run(self, scenario: Scenario, detector_values: dict | None = None) -> np.ndarray:
        """Simulates one closing.

        Parameters
        ----------
        scenario : Scenario
        detector_values : dict, optional
            Detector start values added to the scenario's (e.g. mode and signature_file).

        Returns
        -------
        numpy.ndarray
            Structured array, one row per communication point from t = 0, with the columns of
            :attr:`columns` (SI units as in the FMUs' model descriptions).
        """
        h = self.step_size
        plant, det = self.plant, self.detector
        values = {**scenario.detector, **(detector_values or {})}
        ratio = detector_ratio(values.get("Ts", TS), h) if det else 1
        if ratio != 1 and self._batch:
            raise ValueError(f"the native engine steps the detector at the plant's step of {h:g} s; "
                             f"a detector period Ts of {values['Ts']:g} s needs the fmpy engine")
        plant.start(scenario.plant_start_values())
        if det:
            det.start(values)
        stop_flag = list(FLAGS).index(scenario.stop_on) if det and scenario.stop_on in FLAGS else None
        stop_at_contact = scenario.stop_on == STOP_AT_CONTACT
        n_max = int(round(scenario.duration / h)) + 1
        rows = np.empty((n_max, len(self.columns)))
        n_plant, n_det = len(PLANT_RECORDED), len(DETECTOR_RECORDED)
        i_contact, sensors = self._i_contact, self._sensors
        if self._batch:
            rows = self._batch.run(h, scenario.duration, n_max, scenario.after_contact,
                                   CLOSED_MARGIN if scenario.impact == "none" else None,
                                   stop_flag, stop_at_contact)
            return self._finish(rows, len(rows) - 1)
        t_end = scenario.duration
        ending = False  # t_end was brought forward by a contact or by the closed position
        stop_sent = False
        k = 0
        while True:
            t = k * h
            y = self._read_plant()
            row = rows[k]
            row[0] = t
            row[1:1 + n_plant] = y
            if det and k % ratio == 0:
                self._write_detector([y[i] for i in sensors])
                self._step_detector(t, h * ratio)
                row[1 + n_plant:1 + n_plant + n_det] = self._read_detector()
                flags = self._read_flags()
                row[1 + n_plant + n_det:] = flags
                detector_time = t + h * ratio
                if stop_flag is not None and flags[stop_flag] and not stop_sent:
                    plant.set(stop=True)
                    stop_sent = True
            elif det:  # between the detector's samples its outputs hold, as a sampled device's
                row[1 + n_plant:] = rows[k - 1, 1 + n_plant:]
            if stop_at_contact and not stop_sent and y[i_contact] > 0:
                plant.set(stop=True)
                stop_sent = True
            if not ending:
                if scenario.after_contact > 0 and y[i_contact] > 0:
                    t_end, ending = min(t_end, t + scenario.after_contact), True
                elif scenario.impact == "none" and self._plant_closed()[0]:
                    t_end, ending = min(t_end, t + CLOSED_MARGIN), True
            if k + 1 >= n_max or t >= t_end - 1e-12:
                break
            self._step_plant(t, h)
            k += 1
        return self._finish(rows[:k + 1], k, detector_time if det and ratio != 1 else None)

    def record(self, scenario: Scenario) -> np.ndarray:
        """The plant's part of :meth:`run` on an open-loop `scenario`, the detector not stepped
        (native engine): the time and :data:`PLANT_RECORDED` columns, for :meth:`replay`."""
        if scenario.stop_on in FLAGS or not self._batch:
            raise ValueError("record needs the native engine and an open-loop scenario")
        self.plant.start(scenario.plant_start_values())
        h = self.step_size
        rows = self._batch.run(h, scenario.duration, int(round(scenario.duration / h)) + 1,
                               scenario.after_contact,
                               CLOSED_MARGIN if scenario.impact == "none" else None, None,
                               scenario.stop_on == STOP_AT_CONTACT, plant_only=True)
        self.plant.time = (len(rows) - 1) * h
        self.plant.terminate()
        return self._records(np.array(rows), ["time", *PLANT_RECORDED])  # a copy: its rows only

    def replay(self, trace: np.ndarray, scenario: Scenario,
               detector_values: dict | None = None) -> np.ndarray:
        """The result of :meth:`run` on `scenario`, from a recording of its plant: `trace` is
        the result of a plant-only GateSystem's ``run(scenario)``.

        Only the detector runs (native engine), so a sweep of detector parameters simulates
        each open-loop closing's plant once. The rows are bit for bit those of :meth:`run`
        (tests/test_engine.py), because the plant does not depend on the detector when no flag
        is wired to its stop; a closed-loop scenario (``stop_on`` a detector) is refused.
        """
        if scenario.stop_on in FLAGS:
            raise ValueError(f"scenario stop_on={scenario.stop_on!r} wires the detector to the "
                             "plant: a closed loop is co-simulated, not replayed")
        if not (self._batch and self.detector):
            raise ValueError("replay needs the native engine and a detector")
        plant_columns = ["time", *PLANT_RECORDED]
        if list(trace.dtype.names) != plant_columns:
            raise ValueError(f"a trace has the columns {plant_columns}")
        self.detector.start({**scenario.detector, **(detector_values or {})})
        plain = np.asarray(trace).view(np.float64).reshape(len(trace), len(plant_columns))
        rows = self._batch.replay(self.step_size, plain)
        self.detector.time = len(rows) * self.step_size
        self.detector.terminate()
        return self._records(rows)

    def _finish(self, rows: np.ndarray, k: int, detector_time: float | None = None) -> np.ndarray:
        """Terminates both instances after communication point `k` (the detector at
        `detector_time`, by default one step after it); the rows as a record array."""
        h = self.step_size
        self.plant.time = k * h
        if self.detector:
            self.detector.time = (k + 1) * h if detector_time is None else detector_time
            self.detector.terminate()
        self.plant.terminate()
        return self._records(rows)

    def _records(self, rows: np.ndarray, columns=None) -> np.ndarray:
        """Rows (one per communication point, `columns`: by default :attr:`columns`) as a record
        array: a view, since they are already the records' memory, not np.rec.fromarrays' copy
        of every column (about 10 ms a closing)."""
        dtype = np.dtype([(name, np.float64) for name in columns or self.columns])
        return np.ascontiguousarray(rows).view(dtype)[:, 0].view(np.recarray)

    def close(self) -> None:
        self.plant.close()
        if self.detector:
            self.detector.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class TraceCache:
    """Plant recordings of open-loop closings, by scenario, for detector-parameter sweeps by
    replay: a closing's plant is simulated once per worker, its detector once per setting.

    Parameters
    ----------
    max_bytes : int
        Memory held at most [bytes]; the least recently used recordings go first (a 20 s
        closing's is about 1.6 MB).
    """

    def __init__(self, max_bytes: int = 256 * 2**20):
        from collections import OrderedDict

        self.max_bytes = max_bytes
        self._traces: OrderedDict = OrderedDict()
        self.recorded = 0  # closings recorded, for tests and benchmarks

    @staticmethod
    def _key(scenario: Scenario) -> str:
        import json
        from dataclasses import asdict

        return json.dumps(asdict(scenario), sort_keys=True, default=str)

    def add(self, scenario: Scenario, trace: np.ndarray) -> None:
        """Keeps `trace`, the recording of `scenario` (``GateSystem.record``, e.g. made by
        another process), as the most recently used."""
        self._keep(self._key(scenario), trace)

    def _keep(self, key: str, trace: np.ndarray) -> None:
        self._traces.pop(key, None)
        self._traces[key] = trace
        while sum(t.nbytes for t in self._traces.values()) > self.max_bytes and len(self._traces) > 1:
            self._traces.popitem(last=False)

    def simulate(self, system: GateSystem, scenario: Scenario, values: dict | None = None):
        """``system.run(scenario, values)``, by replay of a recording where the loop is open."""
        if system.engine != "native" or not system.detector or scenario.stop_on in FLAGS:
            return system.run(scenario, values)
        key = self._key(scenario)
        trace = self._traces.get(key)
        if trace is None:
            trace = system.record(scenario)
            self.recorded += 1
        self._keep(key, trace)
        return system.replay(trace, scenario, values)


def simulate(system: GateSystem, scenario: Scenario, values: dict | None = None,
             traces: TraceCache | None = None) -> np.ndarray:
    """``system.run(scenario, values)``; with `traces`, by replay where the loop is open."""
    return system.run(scenario, values) if traces is None else traces.simulate(system, scenario,
                                                                               values)


# ------------------------------------------------------------------------------- results

def write_csv(path: str | Path, result: np.ndarray) -> Path:
    """Writes a result in fmpy's CSV format (header of column names), atomically.

    The bytes of ``fmpy.util.write_csv`` (tests/test_system.py): a result of float64 columns,
    as every run's is, is written row by row from Python floats, whose repr is numpy's str of
    a float64: about 7 times faster than fmpy's loop over numpy scalars (2.3 s for a 20 s
    closing)."""
    from fmpy.util import write_csv as fmpy_write_csv

    names = result.dtype.names
    with atomic_path(path, ".csv") as tmp:
        if all(result.dtype[name] == np.float64 for name in names):
            table = np.stack([result[name] for name in names], axis=1).tolist() if len(result) \
                else []
            with open(tmp, "w") as f:
                f.write(",".join(f'"{n}"' for n in names) + "\n")
                f.writelines(",".join(map(repr, row)) + "\n" for row in table)
        else:
            fmpy_write_csv(str(tmp), result)
    return Path(path)


def first_contact_time(result: np.ndarray) -> float:
    """First instant with a contact force > 0 [s], or NaN."""
    hits = np.flatnonzero(result["F_contact"] > 0)
    return float(result["time"][hits[0]]) if hits.size else float("nan")


def first_detection_time(result: np.ndarray, method: str) -> float:
    """First instant at which `method`'s impact flag is raised [s], or NaN."""
    hits = np.flatnonzero(result[FLAGS[method]] > 0.5)
    return float(result["time"][hits[0]]) if hits.size else float("nan")
