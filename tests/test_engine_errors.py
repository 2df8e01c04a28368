"""The native engine's error paths (tools/fmi_batch.c, system/batch.py), one case per FMI call.

The cases are generated from the failure codes that tools/fmi_batch.c declares: for each call the
loop makes, the real FMUs' function is wrapped (a ctypes callback that calls through, and returns
fmi2Error or fmi2Discard on the chosen call), so the loop runs on the real GatePlant and
FeekfDetectorNative instances until that one call fails. Each case asserts that the engine stops
at that call (no FMI call of either FMU after it), that it names that call and its FMU, and that
no row from the failed communication point on is counted as recorded. A Warning is a success.
"""
from __future__ import annotations

import ctypes
import re

import numpy as np
import pytest

from system.batch import SOURCE, _FAILURES
from system.fmu_host import FmuError
from system.scenario import Scenario
from system.simulation import GateSystem

FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR = 1, 2, 3

_VRS = ctypes.POINTER(ctypes.c_uint)
PROTOTYPES = {
    "getReal": ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, _VRS, ctypes.c_size_t,
                                ctypes.POINTER(ctypes.c_double)),
    "setReal": ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, _VRS, ctypes.c_size_t,
                                ctypes.POINTER(ctypes.c_double)),
    "getBoolean": ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, _VRS, ctypes.c_size_t,
                                   ctypes.POINTER(ctypes.c_int)),
    "setBoolean": ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, _VRS, ctypes.c_size_t,
                                   ctypes.POINTER(ctypes.c_int)),
    "doStep": ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                               ctypes.c_int),
}


def failure_codes() -> dict:
    """BATCH_* name -> value, read from the enum in tools/fmi_batch.c (BATCH_OK = 0, then in
    order), so that a new call the loop makes gets its case here without editing this file."""
    body = re.search(r"enum\s*\{([^}]*)\}", SOURCE.read_text()).group(1)
    names = re.findall(r"BATCH_[A-Z_]+", body)
    assert names[0] == "BATCH_OK"
    return {name: i for i, name in enumerate(names)}


# The call of each code, written from the C source's calls, not from system/batch.py's table:
# (FMU, struct field the loop calls, what the message must name).
CALLS = {
    "BATCH_PLANT_GET_REAL": ("plant", "getReal", "fmi2GetReal"),
    "BATCH_PLANT_GET_BOOLEAN": ("plant", "getBoolean", "fmi2GetBoolean"),
    "BATCH_PLANT_SET_STOP": ("plant", "setBoolean", "stop = True"),
    "BATCH_PLANT_DO_STEP": ("plant", "doStep", "fmi2DoStep at t = "),
    "BATCH_DETECTOR_SET_REAL": ("detector", "setReal", "fmi2SetReal"),
    "BATCH_DETECTOR_DO_STEP": ("detector", "doStep", "fmi2DoStep at t = "),
    "BATCH_DETECTOR_GET_REAL": ("detector", "getReal", "fmi2GetReal"),
    "BATCH_DETECTOR_GET_BOOLEAN": ("detector", "getBoolean", "fmi2GetBoolean"),
}
FILES = {"plant": "GatePlant.fmu", "detector": "FeekfDetectorNative.fmu"}
H = 1e-3  # s, the plant's Ts


def test_every_failure_code_of_the_c_loop_has_a_case_and_a_name():
    codes = failure_codes()
    calls = {name for name in codes if name not in ("BATCH_OK", "BATCH_TOO_MANY_COLUMNS")}
    assert calls == set(CALLS), "a call of the loop without a test case, or a stale case"
    assert set(_FAILURES) == {codes[name] for name in calls}, "system/batch.py's names are stale"
    for name, value in codes.items():
        if name in CALLS:
            fmu, _, said = CALLS[name]
            assert _FAILURES[value][0] == fmu, name
            assert said.split(" at ")[0] in _FAILURES[value][1], name


class Faults:
    """Every FMI function the loop calls on both instances, wrapped: calls through, counts the
    calls in order, and returns `status` instead on the `nth` call of (`fmu`, `field`)."""

    def __init__(self, system: GateSystem):
        self.engine = system._batch
        self.log = []        # (fmu, field) of every call, in order
        self.target = None   # (fmu, field, nth, status)
        self._keep = []      # the callbacks, alive as long as the structs point to them
        for fmu, struct in (("plant", self.engine._plant_fmu), ("detector", self.engine._detector_fmu)):
            for field, prototype in PROTOTYPES.items():
                real = prototype(getattr(struct, field))
                callback = prototype(self._wrap(fmu, field, real))
                self._keep.append(callback)
                setattr(struct, field, ctypes.cast(callback, ctypes.c_void_p).value)

    def _wrap(self, fmu, field, real):
        def call(*args):
            self.log.append((fmu, field))
            if self.target and self.target[:2] == (fmu, field):
                if sum(1 for c in self.log if c == (fmu, field)) == self.target[2]:
                    if self.target[3] == FMI2_WARNING:
                        real(*args)
                    return self.target[3]
            return real(*args)
        return call


@pytest.fixture(scope="module")
def faulty(plant_fmu, native_fmu, engine_library, tmp_path_factory):
    """A native-engine GateSystem with every per-step call wrapped, and a signature learned on
    three clean closings (n_min 3), so that a detecting run is armed."""
    folder = tmp_path_factory.mktemp("engine-errors")
    signature = folder / "sig.json"
    with GateSystem(plant_fmu, native_fmu, engine="native") as system:
        faults = Faults(system)
        for seed in (1, 2, 3):
            system.run(Scenario(impact="none", seed=seed, duration=3.0),
                       {"mode": 0, "n_min": 3, "signature_file": str(signature)})
        yield system, faults, {"mode": 1, "n_min": 3, "signature_file": str(signature)}


def _spy_on_counts(engine, captured):
    """Keeps n_rows and time that the C loop returns, before system/batch.py raises."""
    real_run, real_replay = engine._run, engine._replay

    def run(*args):
        status = real_run(*args)
        captured.update(status=status, n_rows=args[4]._obj.value, time=args[5]._obj.value)
        return status

    def replay(*args):
        status = real_replay(*args)
        captured.update(status=status, n_rows=args[5]._obj.value, time=args[6]._obj.value)
        return status

    engine._run, engine._replay = run, replay
    return real_run, real_replay


# which call of the function fails: late enough that rows were recorded before it
NTH = 40


def _scenario(code):
    if code == "BATCH_PLANT_SET_STOP":  # the stop is set at the first contact, early in travel
        return Scenario(impact="stiff", x_obstacle=0.05, stop_on="contact", after_contact=0.2,
                        duration=3.0), 1
    if code == "BATCH_PLANT_GET_BOOLEAN":  # the closed position is asked only on clean closings
        return Scenario(impact="none", duration=3.0), NTH
    return Scenario(impact="none", duration=3.0), NTH


@pytest.mark.parametrize("status", [FMI2_ERROR, FMI2_DISCARD], ids=["Error", "Discard"])
@pytest.mark.parametrize("code", sorted(CALLS))
def test_a_failed_call_stops_the_engine_names_it_and_records_nothing_after_it(faulty, code, status):
    system, faults, values = faulty
    fmu, field, said = CALLS[code]
    scenario, nth = _scenario(code)
    captured = {}
    saved = _spy_on_counts(faults.engine, captured)
    faults.log.clear()
    faults.target = (fmu, field, nth, status)
    try:
        with pytest.raises(FmuError) as error:
            system.run(scenario, values)
    finally:
        faults.target = None
        faults.engine._run, faults.engine._replay = saved
    message = str(error.value)
    assert message.startswith(FILES[fmu] + ":") and said in message, message
    assert captured["status"] == failure_codes()[code]
    # the caller stops: the failed call is the last FMI call the loop made
    failing = [i for i, c in enumerate(faults.log) if c == (fmu, field)][nth - 1]
    assert failing == len(faults.log) - 1, f"{faults.log[failing + 1:][:5]} called after the failure"
    # nothing from the failed communication point on is counted: one plant getReal per row
    k = sum(1 for c in faults.log if c == ("plant", "getReal")) - 1
    assert captured["n_rows"] == k and captured["time"] == pytest.approx(k * H, abs=1e-12)
    if " at t = " in said:
        assert f"at t = {k * H:.6g} s" in message


@pytest.mark.parametrize("code", [c for c in sorted(CALLS) if CALLS[c][0] == "detector"])
def test_a_failed_detector_call_stops_a_replay_and_names_it(faulty, code, plant_fmu, engine_library):
    system, faults, values = faulty
    _, field, said = CALLS[code]
    with GateSystem(plant_fmu, engine="native") as plant_only:
        trace = plant_only.run(Scenario(impact="none", duration=0.5))
    captured = {}
    saved = _spy_on_counts(faults.engine, captured)
    faults.log.clear()
    faults.target = ("detector", field, NTH, FMI2_ERROR)
    try:
        with pytest.raises(FmuError) as error:
            system.replay(trace, Scenario(impact="none", duration=0.5), values)
    finally:
        faults.target = None
        faults.engine._run, faults.engine._replay = saved
    assert str(error.value).startswith("FeekfDetectorNative.fmu:") and said in str(error.value)
    failing = [i for i, c in enumerate(faults.log) if c == ("detector", field)][NTH - 1]
    assert failing == len(faults.log) - 1
    assert captured["n_rows"] == NTH - 1 and captured["time"] == pytest.approx((NTH - 1) * H)


def test_a_warning_is_a_success_and_the_closing_runs_to_its_end(faulty):
    system, faults, values = faulty
    scenario = Scenario(impact="none", duration=0.3)
    reference = system.run(scenario, values)
    for fmu in ("plant", "detector"):
        for field in ("getReal", "doStep"):
            faults.target = (fmu, field, 5, FMI2_WARNING)
            try:
                rows = system.run(scenario, values)
            finally:
                faults.target = None
            assert np.array_equal(rows.view(float), reference.view(float), equal_nan=True)
