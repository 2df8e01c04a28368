"""The core of the C FMUs' plumbing (fmu_src/common/fmu_core.c), seen through its two front ends,
fmi2_cosim.c and fmi3_cosim.c: one implementation, so the same host error gets the same message
in both versions but for the FMI call's name; and the FMU state it copies and serialises is the
same bytes for the same state (no uninitialised padding).
"""
import ctypes
import re

import pytest

from system.fmu_host import FmuHost

ERROR = 3  # fmi2Error == fmi3Error
C_BUILDS = ["plant_fmu", "native_fmu", "plant_fmu3", "native_fmu3"]
INPUTS = ("i_m", "omega_m", "a_l")  # the detector's sensor inputs (the plant has none of them)


def _run(host, n, start_values=None):
    """`n` steps of 1 ms from the start, with the same inputs in every run."""
    host.start(start_values)
    inputs = [name for name in INPUTS if name in host.vr]
    for k in range(n):
        if inputs:
            host.set(**{name: 0.5 + 0.01 * k for name in inputs})
        host.step(1e-3)


def _serialised(host):
    """The current state serialised from a new snapshot, then from the same snapshot taken again
    (the reused one of fmi2GetFMUstate / fmi3GetFMUState)."""
    s, f = host.slave, host.slave._functions
    name = "FMUstate" if host.fmi_version == 2 else "FMUState"
    serialise = getattr(s, f"serialize{name}")
    state = ctypes.c_void_p()
    blobs = []
    for _ in range(2):
        assert f[f"fmi{host.fmi_version}Get{name}"](s.component, ctypes.byref(state)) == 0
        blobs.append(bytes(serialise(state)))
    getattr(s, f"free{name}")(state)
    return blobs


@pytest.mark.parametrize("fixture", C_BUILDS)
def test_the_same_state_serialises_to_the_same_bytes_in_two_instances(request, fixture):
    fmu = request.getfixturevalue(fixture)
    blobs = []
    for _ in range(2):
        with FmuHost(fmu) as host:
            _run(host, 50)
            blobs.extend(_serialised(host))
    assert len(set(blobs)) == 1, "the serialised state holds bytes that are not the state"


@pytest.mark.parametrize("fixture", ["native_fmu", "native_fmu3"])
def test_a_reset_detector_serialises_as_a_new_one(request, fixture, native_signature, tmp_path):
    """The reset clears the detector's arrays only below their fill counters (fmu.h,
    FMU_HAS_BUFFERS): after a closing on an armed signature (its statistics, curves and buffers
    filled) and a reset, a closing on none leaves the bytes a new instance's leaves."""
    from feekf_fmu.params import Mode

    fmu = request.getfixturevalue(fixture)
    armed = {"mode": Mode.DETECT, "signature_file": str(native_signature)}
    bare = {"mode": Mode.LEARN, "signature_file": str(tmp_path / "none.json")}
    blobs = []
    for before in (armed, None):
        with FmuHost(fmu) as host:
            if before:
                _run(host, 400, before)
                assert host.get("armed_force")
            _run(host, 50, bare)
            blobs.extend(_serialised(host))
    assert len(set(blobs)) == 1, "a reset left bytes of the closing before"


def _refusals(host):
    """The messages of a fixed list of refused calls, each with the FMI call's name taken out."""
    s, f = host.slave, host.slave._functions
    p = f"fmi{host.fmi_version}"
    real = "Real" if host.fmi_version == 2 else "Float64"
    integer = "Integer" if host.fmi_version == 2 else "Int32"
    output = next(v.valueReference for v in host.variables.values()
                  if v.causality == "output" and v.type == real)
    vr = (ctypes.c_uint32 * 1)(output)
    param = next(v.valueReference for v in host.variables.values()
                 if v.causality == "parameter" and v.type == real)
    pvr = (ctypes.c_uint32 * 1)(param)
    n = () if host.fmi_version == 2 else (1,)  # FMI 3: nValues
    host.start()
    calls = [
        (f"{p}Set{real}", s.component, vr, 1, (ctypes.c_double * 1)(1.0), *n),   # an output
        (f"{p}Set{real}", s.component, pvr, 1, (ctypes.c_double * 1)(1.0), *n),  # fixed parameter
        (f"{p}Get{integer}", s.component, (ctypes.c_uint32 * 1)(9999), 1,
         (ctypes.c_int32 * 1)(), *n),                                             # unknown VR
        (f"{p}EnterInitializationMode", s.component, *(() if host.fmi_version == 2 else
                                                      (False, 0.0, 0.0, False, 0.0))),  # state
    ]
    messages = []
    for name, *args in calls:
        host._run_start = len(host.messages)
        assert f[name](*args) == ERROR, name
        messages.append(host.last_error())
    # A step that does not start at the FMU's time, one that ends off the model's grid.
    for t, h in ((0.5, 1e-3), (0.0, 1.05e-3)):
        host._run_start = len(host.messages)
        with pytest.raises(Exception):
            s.doStep(t, h)
        messages.append(host.last_error())
    return [re.sub(r"\bfmi[23]\w+", "<call>", m) for m in messages]


@pytest.mark.parametrize("pair", [("plant_fmu", "plant_fmu3"), ("native_fmu", "native_fmu3")])
def test_both_front_ends_refuse_the_same_calls_with_the_same_message(request, pair):
    messages = []
    for fixture in pair:
        with FmuHost(request.getfixturevalue(fixture)) as host:
            messages.append(_refusals(host))
    assert all(messages[0]), messages[0]
    assert messages[0] == messages[1]
    assert "is not a multiple of the" in messages[0][-1]


def test_fmi2_refuses_null_categories_and_a_reused_state_of_another_fmu(plant_fmu):
    with FmuHost(plant_fmu) as host:
        host.start()
        f, c = host.slave._functions, host.slave.component
        host._run_start = len(host.messages)
        assert f["fmi2SetDebugLogging"](c, 1, 2, None) == ERROR
        assert "NULL categories" in host.last_error()
        # Not a state of this FMU, yet large enough that writing a state into it would "work".
        size = ctypes.c_size_t()
        assert f["fmi2SerializedFMUstateSize"](c, None, ctypes.byref(size)) == 0
        foreign = ctypes.create_string_buffer(size.value)
        state = ctypes.c_void_p(ctypes.addressof(foreign))
        host._run_start = len(host.messages)
        assert f["fmi2GetFMUstate"](c, ctypes.byref(state)) == ERROR
        assert "*FMUstate is not a state of this FMU" in host.last_error()
        assert foreign.raw == bytes(size.value)  # nothing written into it
