"""The FMI 3.0 builds (dist/fmi3/) of GatePlant and FeekfDetectorNative against their FMI 2.0 twins.

Both versions are compiled from the same model.c and the same variable table; only the plumbing
(fmu_src/common/fmi2_cosim.c or fmi3_cosim.c) differs. So the FMI 3 builds must validate, describe
the same variables, and run equal to the FMI 2 builds sample for sample (exactly, not to a
tolerance) through fmpy: learning closings, then a clean closing and a stiff and a soft impact
detected. The FMU state, reset and the calls FMI 3 adds and these FMUs do not support are tested
here; the random call sequences are in test_fuzz.py, the C host in test_c_host.py.
"""

import ctypes
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi3 import fmi3Boolean, fmi3Float64, fmi3FMUState

from feekf_fmu import params
from system.build.codegen import find_compiler, platform_tuple
from system.fmu_host import FmuHost
from system.scenario import Scenario
from system.simulation import GateSystem

FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
# Three learning closings, armed with n_min = 3 (as test_c_host.py): the detector learns, then
# detects, at a fifth of the time of the default 15 closings.
N_LEARN = 3
LEARN_SEEDS = range(700, 700 + N_LEARN)
DETECT = {"clean": Scenario(impact="none", seed=720),
          "stiff": Scenario(impact="stiff", seed=721, x_obstacle=1.5, after_contact=0.3),
          "soft": Scenario(impact="soft", seed=722, x_obstacle=1.2, after_contact=0.3)}
ERROR = 3


@pytest.fixture(params=["GatePlant", "FeekfDetectorNative"])
def twins(request):
    """(FMI 2.0 build, FMI 3.0 build) of one C model."""
    if request.param == "GatePlant":
        return request.getfixturevalue("plant_fmu"), request.getfixturevalue("plant_fmu3")
    return request.getfixturevalue("native_fmu"), request.getfixturevalue("native_fmu3")


# ------------------------------------------------------------------------- the FMUs themselves

def _start(v):
    return None if v.start is None else str(v.start).lower()


def test_model_description_describes_the_fmi2_variables_with_fmi3_types(twins):
    md2, md3 = (read_model_description(str(f)) for f in twins)
    assert md3.fmiVersion == "3.0" and md3.instantiationToken == md2.guid
    table3 = {v.valueReference: v for v in md3.modelVariables}
    (time,) = [v for v in md3.modelVariables if v.causality == "independent"]
    assert (time.name, time.type, time.unit, time.valueReference) == \
        ("time", "Float64", "s", len(md2.modelVariables))
    for v2 in md2.modelVariables:  # same references, names, causality, units, starts
        v3 = table3[v2.valueReference]
        assert (v3.name, v3.type, v3.causality, v3.variability, v3.initial, v3.description) == \
            (v2.name, FMI3_TYPE[v2.type], v2.causality, v2.variability, v2.initial,
             v2.description)
        assert v3.unit == v2.unit and _start(v3) == _start(v2), v2.name
        if v2.type == "Real":
            assert v3.unit, f"{v2.name} has no unit"
    assert {u.name for u in md3.unitDefinitions} == {u.name for u in md2.unitDefinitions}
    assert [o.variable.valueReference for o in md3.outputs] == \
        [o.variable.valueReference for o in md2.outputs]
    assert [u.variable.valueReference for u in md3.initialUnknowns] == \
        [u.variable.valueReference for u in md2.initialUnknowns]
    cs = md3.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and not cs.needsExecutionTool
    xml = zipfile.ZipFile(twins[1]).read("modelDescription.xml").decode()
    for flag in ("canReturnEarlyAfterIntermediateUpdate", "mightReturnEarlyFromDoStep",
                 "hasEventMode", "providesIntermediateUpdate"):
        assert f'{flag}="false"' in xml


def test_fmu_carries_its_sources_and_rebuilds_from_its_build_description(twins, tmp_path):
    fmu2, fmu3 = twins
    names = zipfile.ZipFile(fmu3).namelist()
    for source in ("model.c", "model.h", "variables.c", "fmu.h", "fmi3_cosim.c", "fmu_core.c",
                   "fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h",
                   "buildDescription.xml"):
        assert f"sources/{source}" in names
    assert "sources/fmi2_cosim.c" not in names and "sources/fmi2Functions.h" not in names
    md = read_model_description(str(fmu3))
    (config,) = md.buildConfigurations
    files = [f for s in config.sourceFileSets for f in s.sourceFiles]
    assert {"fmi3_cosim.c", "fmu_core.c", "model.c"} <= set(files)
    # Rebuild the binary from sources/ as a user on another platform would, swap it in, rerun.
    folder = tmp_path / "unzipped"
    extract(str(fmu3), unzipdir=str(folder))
    library = folder / "binaries" / platform_tuple() / f"{config.modelIdentifier}.so"
    library.unlink()
    src = folder / "sources"
    subprocess.run([find_compiler(), "-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden",
                    "-I", str(src), "-o", str(library), *(str(src / f) for f in files), "-lm"],
                   check=True, capture_output=True, text=True)
    rebuilt = tmp_path / fmu3.name
    shutil.make_archive(str(rebuilt.with_suffix("")), "zip", folder)
    rebuilt.with_suffix(".zip").rename(rebuilt)
    np.testing.assert_array_equal(_steps(rebuilt, 50), _steps(fmu3, 50))


def _steps(fmu, n):
    """Every output after each of n default steps."""
    with FmuHost(fmu) as host:
        outputs = [v.name for v in host.variables.values() if v.causality == "output"]
        host.start()
        rows = []
        for _ in range(n):
            host.step(1e-3)
            rows.append([float(host.get(name)) for name in outputs])
        return np.array(rows)


def test_the_fmi3_binary_exports_fmi3_functions_only(twins, tmp_path):
    folder = Path(extract(str(twins[1]), unzipdir=str(tmp_path / "x")))
    md = read_model_description(str(twins[1]))
    lib = ctypes.CDLL(str(folder / "binaries" / platform_tuple() /
                          f"{md.coSimulation.modelIdentifier}.so"))
    for name in ("fmi3InstantiateCoSimulation", "fmi3DoStep", "fmi3GetFMUState",
                 "fmi3SerializeFMUState", "fmi3Reset", "fmi3InstantiateModelExchange"):
        assert hasattr(lib, name), name
    for name in ("fmi2Instantiate", "fmi2DoStep", "fmu_log", "model_do_step"):
        assert not hasattr(lib, name), name


# --------------------------------------------------------------- equal to FMI 2, sample for sample

@pytest.fixture(scope="module")
def runs(plant_fmu, native_fmu, plant_fmu3, native_fmu3, tmp_path_factory):
    """Per FMI version: N_LEARN learning closings (mode learn, one signature file per version),
    then the clean, stiff and soft closings in detect mode, each as GateSystem's recorded array."""
    folder = tmp_path_factory.mktemp("fmi3_vs_fmi2")
    out = {}
    for version, (plant, detector) in ((2, (plant_fmu, native_fmu)),
                                       (3, (plant_fmu3, native_fmu3))):
        signature = folder / f"signature_fmi{version}.json"
        with GateSystem(plant, detector) as system:
            assert (system.plant.fmi_version, system.detector.fmi_version) == (version, version)
            learn = [system.run(Scenario(impact="none", seed=s),
                                {"mode": params.MODE_LEARN, "signature_file": str(signature)})
                     for s in LEARN_SEEDS]
            n_closings = system.detector.get("n_closings")
            detect = {name: system.run(s, {"mode": params.MODE_DETECT, "n_min": N_LEARN,
                                            "signature_file": str(signature)})
                      for name, s in DETECT.items()}
        out[version] = {"learn": learn, "detect": detect, "signature": signature.read_bytes(),
                        "n_closings": n_closings}
    return out


def _assert_equal(a, b, what):
    assert a.dtype.names == b.dtype.names and a.shape == b.shape, what
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=f"{what}: {name}")


def test_learning_closings_are_equal_sample_for_sample_and_write_the_same_signature(runs):
    for k, (a, b) in enumerate(zip(runs[2]["learn"], runs[3]["learn"])):
        _assert_equal(a, b, f"learning closing {k}")
    assert runs[3]["n_closings"] == runs[2]["n_closings"] == N_LEARN
    assert runs[3]["signature"] == runs[2]["signature"]


@pytest.mark.parametrize("name", list(DETECT))
def test_detecting_is_equal_sample_for_sample_and_flags_the_stiff_and_soft_impacts(runs, name):
    a, b = runs[2]["detect"][name], runs[3]["detect"][name]
    _assert_equal(a, b, name)
    flagged = np.flatnonzero(b["impact_feekf"] > 0.5)
    assert b["armed_feekf"].any()  # armed: the closings were learned
    if name == "clean":
        assert flagged.size == 0
    else:
        contact = b["time"][np.argmax(b["F_contact"] > 0)]
        assert flagged.size and 0 < b["time"][flagged[0]] - contact < 0.1


# ------------------------------------------------------------------------ FMU state and reset

@pytest.mark.parametrize("fixture", ["plant_fmu3", "native_fmu3"])
def test_fmu_state_restores_and_serialises_exactly(request, fixture):
    fmu = request.getfixturevalue(fixture)
    with FmuHost(fmu) as host:
        s = host.slave
        outputs = [host.vr[v.name] for v in host.variables.values()
                   if v.causality == "output" and v.type == "Float64"]
        host.start()
        inputs = [n for n in ("i_m", "omega_m", "a_l") if n in host.vr]

        def run(n):
            rows = []
            for k in range(n):
                if inputs:
                    host.set(**{name: 0.5 + 0.01 * k for name in inputs})
                host.step(1e-3)
                rows.append(s.getFloat64(outputs) + s.getFloat64([host.vr["time"]]))
            return rows

        run(100)
        t0 = host.time
        state = s.getFMUState()
        blob = s.serializeFMUState(state)
        first = run(200)
        s.setFMUState(state)
        host.time = t0
        np.testing.assert_array_equal(run(200), first)
        restored = s.deserializeFMUState(blob)
        s.setFMUState(restored)
        host.time = t0
        np.testing.assert_array_equal(run(200), first)
        assert first[-1][-1] == pytest.approx(t0 + 0.2, abs=1e-12)  # `time` follows the steps
        s.freeFMUState(state)
        s.freeFMUState(restored)
        assert state.value is None and restored.value is None


def test_a_state_serialised_by_the_fmi2_build_is_refused_with_a_message(plant_fmu, plant_fmu3):
    with FmuHost(plant_fmu) as fmi2:
        fmi2.start()
        blob = fmi2.slave.serializeFMUstate(fmi2.slave.getFMUstate())
    with FmuHost(plant_fmu3) as host:
        host.start()
        status = _raw(host, "fmi3DeserializeFMUState", host.slave.component,
                      (ctypes.c_uint8 * len(blob)).from_buffer_copy(blob), len(blob),
                      ctypes.byref(fmi3FMUState()))
        assert status == ERROR and "not a serialised state of this FMU" in host.last_error()


def test_reset_returns_to_the_start_values(plant_fmu3):
    with FmuHost(plant_fmu3) as host:
        start = float(host.variables["x_obstacle"].start)
        host.start({"x_obstacle": 0.7})
        for _ in range(10):
            host.step(1e-3)
        host.slave.reset()
        host.slave.enterInitializationMode(startTime=0.0)
        assert host.get("x_obstacle") == start and host.get("time") == 0.0


def test_do_step_completes_with_no_event_no_termination_and_no_early_return(native_fmu3):
    with FmuHost(native_fmu3) as host:
        host.start()
        for k in range(3):
            assert host.slave.doStep(k * 1e-3, 1e-3) == (False, False, False,
                                                         pytest.approx((k + 1) * 1e-3, abs=1e-15))


# ------------------------------------------------------------------------ refused calls

def _raw(host, function, *args):
    """The status of one FMI call (fmpy raises on Error; the tests need the code itself)."""
    host._run_start = len(host.messages)
    return host.slave._functions[function](*args)


def _refused(host, function, *args):
    status = _raw(host, function, host.slave.component, *args)
    assert status == ERROR, f"{function} returned {status}"
    assert host.last_error(), f"{function} refused without a message"
    return host.last_error()


def test_calls_fmi3_adds_and_these_fmus_do_not_support_are_refused_with_a_message(native_fmu3):
    with FmuHost(native_fmu3) as host:
        host.start()
        b, d = fmi3Boolean(), fmi3Float64()
        vr = (ctypes.c_uint * 1)(host.vr["c_hat"])
        values = (ctypes.c_double * 2)()
        assert "event mode" in _refused(host, "fmi3EnterEventMode")
        assert "Step Mode" in _refused(host, "fmi3EnterStepMode")
        assert "structural" in _refused(host, "fmi3EnterConfigurationMode")
        assert "event mode" in _refused(host, "fmi3UpdateDiscreteStates", *[ctypes.byref(b)] * 5,
                                        ctypes.byref(d))
        assert "co-simulation only" in _refused(host, "fmi3SetTime", 0.0)
        assert "2 values for 1" in _refused(host, "fmi3GetFloat64", vr, 1, values, 2)
        time_vr = (ctypes.c_uint * 1)(host.vr["time"])
        assert "independent" in _refused(host, "fmi3SetFloat64", time_vr, 1, values, 1)
        assert "NULL" in _refused(host, "fmi3DoStep", 0.0, 1e-3, True, None, None, None, None)
        assert "unknown value reference" in _refused(host, "fmi3GetInt64", vr, 1,
                                                     (ctypes.c_int64 * 1)(), 1)
        assert "providesDirectionalDerivatives" in _refused(
            host, "fmi3GetDirectionalDerivative", vr, 1, vr, 1, values, 1, values, 1)
        host.step(1e-3)  # the refused calls changed nothing


def test_event_mode_and_model_exchange_instances_are_refused_with_a_message(native_fmu3):
    with FmuHost(native_fmu3) as host:
        s = host.slave
        for function, args in (
                ("fmi3InstantiateCoSimulation", (b"x", s.guid.encode(), None, False, True, True,
                                                  False, None, 0, None, s.logMessage,
                                                  s.intermediateUpdate)),
                ("fmi3InstantiateCoSimulation", (b"x", b"{wrong}", None, False, True, False,
                                                  False, None, 0, None, s.logMessage,
                                                  s.intermediateUpdate)),
                ("fmi3InstantiateModelExchange", (b"x", s.guid.encode(), None, False, True, None,
                                                   s.logMessage))):
            host._run_start = len(host.messages)
            assert not s._functions[function](*args), function
            assert host.last_error(), function
