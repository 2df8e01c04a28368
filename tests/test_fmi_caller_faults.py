"""Error paths of the FMI callers the project ships: the C host (tools/fmi_host.c) and the Python
host (system/fmu_host.py under GateSystem's fmpy loop), FMI 2.0 and 3.0, one case per FMI call
they make.

Each case builds a faulty copy of a real FMU (tests/faulty_fmu.py: the binary wrapped, one call
failing on its n-th use) and asserts that the caller stops at that call (no FMI call after it
but the cleanup), that its message names that call, and that nothing after the failure is
recorded: the C host prints only the rows completed before it, whole. The C host's cases are
generated from the list of functions it loads (FMI2_FUNCTIONS in tools/fmi_host.c). The native
engine's per-step calls are in test_engine_errors.py.
"""
from __future__ import annotations

import re
import subprocess

import pytest

from faulty_fmu import CLEANUP, make_faulty
from system.build.codegen import REPO, find_compiler
from system.fmu_host import FmuError, FmuHost
from system.scenario import Scenario
from system.simulation import GateSystem

HOST_SOURCE = REPO / "tools" / "fmi_host.c"
N_ROWS = 6  # input rows of the C host's runs


def host_functions(version=2) -> list[str]:
    """The FMI functions tools/fmi_host.c loads, from its FMI2_FUNCTIONS / FMI3_FUNCTIONS."""
    text = HOST_SOURCE.read_text()
    body = re.search(rf"#define FMI{version}_FUNCTIONS\(X\)((?:[^\n]*\\\n)*[^\n]*)", text).group(1)
    return re.findall(r"X\((fmi\d\w+)\)", body)


# The C host on the native detector: --set mode (Integer), k_feekf (Real), use_accelerometer
# (Boolean), signature_file (String), in that order; outputs c_hat (Real), n_closings (Integer),
# impact_feekf (Boolean); N_ROWS rows of the three Real inputs. For each call: which of its calls
# fails, and the data rows printed before it (the row after initialisation counts). FMI 3 names
# the same operations by its types (Float64, Int32) and has no fmi3SetupExperiment.
HOST_CASES = {2: {
    "fmi2Instantiate": (1, 0, "fmi2Instantiate failed"),
    "fmi2SetInteger": (1, 0, "fmi2SetInteger mode failed"),
    "fmi2SetReal": (4, 3, "fmi2SetReal failed"),  # the --set, then rows 0 and 1 go through
    "fmi2SetBoolean": (1, 0, "fmi2SetBoolean use_accelerometer failed"),
    "fmi2SetString": (1, 0, "fmi2SetString signature_file failed"),
    "fmi2SetupExperiment": (1, 0, "fmi2SetupExperiment failed"),
    "fmi2EnterInitializationMode": (1, 0, "fmi2EnterInitializationMode failed"),
    "fmi2ExitInitializationMode": (1, 0, "fmi2ExitInitializationMode failed"),
    "fmi2GetReal": (3, 2, "fmi2GetReal c_hat failed"),
    "fmi2GetInteger": (3, 2, "fmi2GetInteger n_closings failed"),
    "fmi2GetBoolean": (3, 2, "fmi2GetBoolean impact_feekf failed"),
    "fmi2DoStep": (3, 3, "fmi2DoStep at t=0.002 failed"),
    "fmi2Terminate": (1, N_ROWS + 1, "fmi2Terminate failed"),
}, 3: {
    "fmi3InstantiateCoSimulation": (1, 0, "fmi3InstantiateCoSimulation failed"),
    "fmi3SetInt32": (1, 0, "fmi3SetInt32 mode failed"),
    "fmi3SetFloat64": (4, 3, "fmi3SetFloat64 failed"),
    "fmi3SetBoolean": (1, 0, "fmi3SetBoolean use_accelerometer failed"),
    "fmi3SetString": (1, 0, "fmi3SetString signature_file failed"),
    "fmi3EnterInitializationMode": (1, 0, "fmi3EnterInitializationMode failed"),
    "fmi3ExitInitializationMode": (1, 0, "fmi3ExitInitializationMode failed"),
    "fmi3GetFloat64": (3, 2, "fmi3GetFloat64 c_hat failed"),
    "fmi3GetInt32": (3, 2, "fmi3GetInt32 n_closings failed"),
    "fmi3GetBoolean": (3, 2, "fmi3GetBoolean impact_feekf failed"),
    "fmi3DoStep": (3, 3, "fmi3DoStep at t=0.002 failed"),
    "fmi3Terminate": (1, N_ROWS + 1, "fmi3Terminate failed"),
}}
INSTANTIATE = ("fmi2Instantiate", "fmi3InstantiateCoSimulation")
DETECTOR = {2: "native_fmu", 3: "native_fmu3"}
PLANT = {2: "plant_fmu", 3: "plant_fmu3"}


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory):
    exe = tmp_path_factory.mktemp("c_host") / "fmi_host"
    subprocess.run([find_compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror",
                    "-I", str(REPO / "fmu_src" / "include"), "-o", str(exe), str(HOST_SOURCE),
                    "-ldl"], check=True, capture_output=True, text=True)
    return exe


@pytest.mark.parametrize("version", [2, 3])
def test_every_call_the_c_host_makes_has_a_case(version):
    calls = [c for c in host_functions(version) if c not in CLEANUP]
    assert sorted(calls) == sorted(HOST_CASES[version])


@pytest.mark.parametrize("version, call", [(v, c) for v in (2, 3) for c in sorted(HOST_CASES[v])])
def test_the_c_host_stops_at_a_failed_call_names_it_and_prints_only_whole_rows_before_it(
        request, host_exe, tmp_path, version, call):
    import zipfile

    nth, rows_before, said = HOST_CASES[version][call]
    faulty = make_faulty(request.getfixturevalue(DETECTOR[version]), tmp_path / "fmu", call, nth)
    unzipped = tmp_path / "unzipped"
    with zipfile.ZipFile(faulty) as zf:
        zf.extractall(unzipped)
    inputs = tmp_path / "inputs.csv"
    inputs.write_text("time,i_m,omega_m,a_l\n" + "".join(
        f"{k * 1e-3!r},1.5,10.0,0.0\n" for k in range(N_ROWS)))
    command = [str(host_exe), str(unzipped), str(inputs), "--set", "mode=0", "--set",
               "k_feekf=6", "--set", "use_accelerometer=1", "--set",
               f"signature_file={tmp_path / 'sig.json'}", "--outputs",
               "c_hat,n_closings,impact_feekf"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stderr
    last = [line for line in result.stderr.splitlines() if line.startswith("fmi_host:")]
    status = "" if call in INSTANTIATE else " (status 3)"  # a NULL instance, no status
    assert last == [f"fmi_host: {said}{status}"], result.stderr
    assert "called after the failed" not in result.stderr, result.stderr
    lines = result.stdout.splitlines()
    rows = lines[1:] if lines else []
    assert len(rows) == rows_before, result.stdout
    assert all(len(row.split(",")) == 4 for row in rows), "a partial row was printed"


# ------------------------------------------------------------------ the Python host (fmpy)

# GateSystem on the plant alone, fmpy engine: a stiff obstacle at 5 cm, the stop at contact, so
# every call is made: (which call fails, what the FmuError names). FMI 3 has no
# fmi3SetupExperiment (its start time goes with fmi3EnterInitializationMode).
PYTHON_CASES = {2: {
    "fmi2SetInteger": (1, "setting obstacle = 1 failed"),
    "fmi2SetReal": (1, "setting x_obstacle = 0.05 failed"),
    "fmi2SetBoolean": (1, "setting stop = True failed"),
    "fmi2SetupExperiment": (1, "fmi2SetupExperiment failed"),
    "fmi2EnterInitializationMode": (1, "fmi2EnterInitializationMode failed"),
    "fmi2ExitInitializationMode": (1, "fmi2ExitInitializationMode failed"),
    "fmi2GetReal": (30, "fmi2GetReal failed"),
    "fmi2GetBoolean": (30, "fmi2GetBoolean failed"),  # closed: asked on a clean closing
    "fmi2DoStep": (30, "fmi2DoStep at t = 0.029 s failed"),
    "fmi2Terminate": (1, "fmi2Terminate failed"),
    "fmi2Reset": (1, "fmi2Reset failed"),
}, 3: {
    "fmi3SetInt32": (1, "setting obstacle = 1 failed"),
    "fmi3SetFloat64": (1, "setting x_obstacle = 0.05 failed"),
    "fmi3SetBoolean": (1, "setting stop = True failed"),
    "fmi3EnterInitializationMode": (1, "fmi3EnterInitializationMode failed"),
    "fmi3ExitInitializationMode": (1, "fmi3ExitInitializationMode failed"),
    "fmi3GetFloat64": (30, "fmi3GetFloat64 failed"),
    "fmi3GetBoolean": (30, "fmi3GetBoolean failed"),
    "fmi3DoStep": (30, "fmi3DoStep at t = 0.029 s failed"),
    "fmi3Terminate": (1, "fmi3Terminate failed"),
    "fmi3Reset": (1, "fmi3Reset failed"),
}}
STIFF_NEAR = Scenario(impact="stiff", x_obstacle=0.05, stop_on="contact", after_contact=0.1,
                      duration=2.0)
CLEAN = Scenario(impact="none", duration=2.0)


@pytest.mark.parametrize("version, call",
                         [(v, c) for v in (2, 3) for c in sorted(PYTHON_CASES[v])])
def test_the_python_host_stops_at_a_failed_call_and_names_it(request, tmp_path, version, call):
    nth, said = PYTHON_CASES[version][call]
    faulty = make_faulty(request.getfixturevalue(PLANT[version]), tmp_path / "fmu", call, nth)
    with GateSystem(faulty) as system:
        library = system.plant.slave.dll
        runs = 2 if call.endswith("Reset") else 1  # a reset comes before the second run only
        with pytest.raises(FmuError) as error:
            for _ in range(runs):
                system.run(CLEAN if call.endswith("GetBoolean") else STIFF_NEAR)
        assert library.planted_fault_failed() == 1
        assert said in str(error.value), str(error.value)
        assert str(error.value).startswith(faulty.name + ":")
        assert library.planted_fault_calls_after() == 0


@pytest.mark.parametrize("version", [2, 3])
def test_the_python_host_refuses_an_fmu_that_does_not_instantiate(request, tmp_path, version):
    faulty = make_faulty(request.getfixturevalue(PLANT[version]), tmp_path / "fmu",
                         INSTANTIATE[version - 2], 1)
    with pytest.raises(Exception, match="(?i)instantiate"):
        FmuHost(faulty)
