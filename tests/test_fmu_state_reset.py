"""fmi2SetFMUstate after fmi2Reset, in both detector builds.

FMI 2.0 (section 2.1.8): fmi2SetFMUstate restores the state as fmi2GetFMUstate saved it,
whatever was called in between. The fuzzer (tests/test_fuzz.py) once drew get_state, reset,
set_state and the Python build answered fmi2Error ("not initialised"): pythonfmu 0.7's fmi2Reset
makes a new slave object, which had no detector to restore into. Here that sequence runs in
the middle of a learning closing, with the state kept in memory and serialised, and after the
closing was terminated (its signature written) too: the second half of the closing and the
signature file must come out as they did the first time.
"""
from __future__ import annotations

import json

import pytest

from feekf_fmu import params
from feekf_fmu.params import TS
from short_closings import LEARN_SEED, short_closings
from system.detector_host import DetectorHost

BUILDS = {"python": "detector_fmu", "native": "native_fmu"}


def _feed(host, traces, start: int, stop: int, names) -> list:
    """Steps samples start..stop-1 of `traces`; the Real outputs `names` after each step."""
    write = host.real_writer(["i_m", "omega_m", "a_l"])
    read = host.real_reader(names)
    step = host.stepper()
    rows = []
    for k in range(start, stop):
        write(tuple(trace[k] for trace in traces))
        step(k * TS, TS)
        rows.append(tuple(read()))
    return rows


@pytest.mark.parametrize("serialised", [False, True], ids=["in memory", "serialised"])
@pytest.mark.parametrize("build", list(BUILDS))
def test_a_state_set_after_reset_replays_the_closing_and_its_signature(
        build, serialised, request, tmp_path):
    traces = short_closings(1, seed=LEARN_SEED).closing(0)
    half, end = len(traces[0]) // 2, len(traces[0])
    path = tmp_path / "signature.json"
    with DetectorHost(request.getfixturevalue(BUILDS[build]), f"reset-{build}") as host:
        names = [n for n in host.output_names if host.variables[n].type == "Real"]
        host.start(mode=params.MODE_LEARN, signature_file=str(path))
        _feed(host, traces, 0, half, names)
        state = host.slave.getFMUstate()
        if serialised:
            blob = host.slave.serializeFMUstate(state)
            host.slave.freeFMUstate(state)
        first = _feed(host, traces, half, end, names)
        host.terminate()
        written = json.loads(path.read_text())
        assert written["n_closings"] == 1
        path.unlink()

        host.slave.reset()
        if serialised:
            state = host.slave.deSerializeFMUstate(blob)
        host.slave.setFMUstate(state)  # raises on fmi2Error
        again = _feed(host, traces, half, end, names)
        host.terminate()
        host.slave.freeFMUstate(state)
    assert again == first
    assert json.loads(path.read_text()) == written
