"""tools/fmi_host.c, a minimal C FMI 2.0 / 3.0 host, compiled here with the system compiler: both
detector builds run in it with an empty environment (env -i) and give fmpy's outputs (the Python
build's binary is the shim of fmu_src/PythonShim, which loads libpython itself); so does the
plant; the FMI 3.0 builds give in it what their FMI 2.0 twins give."""

import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract

from feekf_fmu import params
from system.build.codegen import REPO, find_compiler
from system.detector_host import DetectorHost
from system.fmu_host import FmuHost
from system.scenario import Scenario

HOST_SOURCE = REPO / "tools" / "fmi_host.c"
DETECTOR_OUTPUTS = ["c_hat", "threshold_feekf", "threshold_motor", "threshold_inertial",
                    "impact_feekf", "impact_motor", "impact_inertial", "t_detect_feekf",
                    "t_detect_motor", "t_detect_inertial", "sensor_fault", "n_closings",
                    "armed_feekf"]
PLANT_OUTPUTS = ["i_meas", "omega_meas", "a_meas", "x_leaf", "v_true", "F_contact", "closed"]


def compile_host(folder: Path) -> Path:
    exe = folder / "fmi_host"
    subprocess.run([find_compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror",
                    "-I", str(REPO / "fmu_src" / "include"), "-o", str(exe), str(HOST_SOURCE),
                    "-ldl"], check=True, capture_output=True, text=True)
    return exe


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory):
    return compile_host(tmp_path_factory.mktemp("c_host"))




@pytest.fixture(scope="module")
def unzipped(tmp_path_factory):
    folders = []

    def unzip(fmu):
        folder = extract(str(fmu), unzipdir=str(tmp_path_factory.mktemp(Path(fmu).stem)))
        folders.append(folder)
        return Path(folder)

    yield unzip


@pytest.fixture(scope="module")
def traces(plant_alone):
    """Sensor traces of 3 impact-free closings and one soft impact."""
    out = []
    for scenario in [Scenario(impact="none", seed=s) for s in (41, 42, 43)] + [
            Scenario(impact="soft", seed=44, x_obstacle=1.2, after_contact=0.3)]:
        r = plant_alone.run(scenario)
        out.append(np.column_stack([r["i_meas"], r["omega_meas"], r["a_meas"]]))
    return out


def write_inputs(path: Path, names, values, step=1e-3) -> Path:
    with open(path, "w") as f:
        f.write(",".join(["time", *names]) + "\n")
        for k, row in enumerate(values):
            f.write(",".join([repr(k * step), *(repr(float(x)) for x in row)]) + "\n")
    return path


def run_host(exe, fmu_dir, inputs, sets=(), outputs=None, env=None, timeout=60):
    command = [str(exe), str(fmu_dir), str(inputs)]
    for name, value in sets:
        command += ["--set", f"{name}={value}"]
    if outputs:
        command += ["--outputs", ",".join(outputs)]
    if env is not None:
        command = ["env", "-i", *(f"{k}={v}" for k, v in env.items()), *command]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout)


def parse_csv(text):
    lines = text.strip().splitlines()
    return lines[0].split(","), np.array([[float(x) for x in line.split(",")] for line in lines[1:]])


@pytest.fixture(scope="module")
def small_signature(native_fmu, traces, tmp_path_factory):
    """A native signature of 3 closings (armed with n_min = 3), learned through fmpy."""
    path = tmp_path_factory.mktemp("host_sig") / "sig3.json"
    with DetectorHost(native_fmu, "learn3") as host:
        for trace in traces[:3]:
            host.run_closing(*trace.T.tolist(), mode=params.MODE_LEARN, signature_file=str(path))
    return path


def fmpy_detector_rows(fmu, trace, **parameters):
    with DetectorHost(fmu, "fmpy") as host:
        reals = [n for n in DETECTOR_OUTPUTS if host.variables[n].type == "Real"]
        out = host.run_closing(*trace.T.tolist(), record=reals, terminate=False, **parameters)
        final = host.outputs()
        host.terminate()
        return out, final, reals


def test_native_detector_learns_in_the_c_host_with_an_empty_environment_like_in_fmpy(
        host_exe, native_fmu, unzipped, traces, tmp_path):
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], traces[0])
    sig_host, sig_fmpy = tmp_path / "host.json", tmp_path / "fmpy.json"
    res = run_host(host_exe, unzipped(native_fmu), inputs,
                   [("mode", 0), ("signature_file", sig_host)], DETECTOR_OUTPUTS, env={})
    assert res.returncode == 0, res.stderr
    header, rows = parse_csv(res.stdout)
    assert header == ["time", *DETECTOR_OUTPUTS] and len(rows) == len(traces[0]) + 1
    out, final, reals = fmpy_detector_rows(native_fmu, traces[0], mode=0,
                                           signature_file=str(sig_fmpy))
    for name in reals:
        np.testing.assert_array_equal(rows[1:, header.index(name)], out[name], err_msg=name)
    # the same binary in two hosts: the same signature file, byte for byte
    assert sig_host.read_text() == sig_fmpy.read_text()


def test_native_detector_detects_in_the_c_host_like_in_fmpy(host_exe, native_fmu, unzipped,
                                                            traces, small_signature, tmp_path):
    impact = traces[3]
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], impact)
    sets = [("mode", 1), ("n_min", 3), ("signature_file", small_signature)]
    res = run_host(host_exe, unzipped(native_fmu), inputs, sets, DETECTOR_OUTPUTS, env={})
    assert res.returncode == 0, res.stderr
    header, rows = parse_csv(res.stdout)
    out, final, reals = fmpy_detector_rows(native_fmu, impact, mode=1, n_min=3,
                                           signature_file=str(small_signature))
    for name in reals:
        np.testing.assert_array_equal(rows[1:, header.index(name)], out[name], err_msg=name)
    last = dict(zip(header, rows[-1]))
    assert last["impact_feekf"] == 1 and last["t_detect_feekf"] == final["t_detect_feekf"] > 0
    assert rows[1:, header.index("armed_feekf")].any()  # armed
    assert np.isfinite(rows[1:, [header.index(n) for n in reals]]).all()


@pytest.mark.parametrize("fmu_fixture, fmi", [("native_fmu", "fmi2"), ("native_fmu3", "fmi3")])
def test_a_bad_signature_file_stops_the_c_host_with_the_fmus_message(
        host_exe, unzipped, traces, tmp_path, request, fmu_fixture, fmi):
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], traces[0][:10])
    missing = tmp_path / "missing.json"
    res = run_host(host_exe, unzipped(request.getfixturevalue(fmu_fixture)), inputs,
                   [("mode", 1), ("signature_file", missing)], env={})
    assert res.returncode == 1
    assert f"signature file '{missing}' does not exist" in res.stderr
    assert f"{fmi}ExitInitializationMode failed" in res.stderr


def test_plant_runs_in_the_c_host_like_in_fmpy(host_exe, plant_fmu, unzipped, tmp_path):
    n = 3000
    stop = np.zeros((n, 1))
    stop[2000:] = 1  # the stop input from 2 s on
    inputs = write_inputs(tmp_path / "plant.csv", ["stop"], stop)
    sets = [("seed", 7), ("obstacle", 1), ("x_obstacle", 0.25)]
    res = run_host(host_exe, unzipped(plant_fmu), inputs, sets, PLANT_OUTPUTS, env={})
    assert res.returncode == 0, res.stderr
    header, rows = parse_csv(res.stdout)
    with FmuHost(plant_fmu, "plant") as plant:
        plant.start(dict(sets))
        expected = [[plant.get(name) for name in PLANT_OUTPUTS]]
        for k in range(n):
            plant.set(stop=bool(stop[k, 0]))
            plant.step(1e-3)
            expected.append([plant.get(name) for name in PLANT_OUTPUTS])
    np.testing.assert_array_equal(rows[:, 1:], np.array(expected, float))
    assert rows[:, header.index("F_contact")].max() > 0  # the obstacle was reached


def _python_build_version():
    return f"{sys.version_info.major}.{sys.version_info.minor}"


@pytest.mark.parametrize("mode", ["learn", "detect"])
def test_python_build_runs_in_the_c_host_with_an_empty_environment_like_native_and_fmpy(
        mode, host_exe, detector_fmu, native_fmu, unzipped, traces, small_signature, tmp_path):
    """No LD_PRELOAD, PYTHONHOME or PYTHONPATH: the FMU's shim finds libpython itself."""
    trace = traces[0] if mode == "learn" else traces[3]
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], trace)
    if mode == "learn":
        params_of = {b: {"mode": 0, "signature_file": tmp_path / f"{b}.json"}
                     for b in ("py_host", "native_host", "py_fmpy")}
    else:
        params_of = {b: {"mode": 1, "n_min": 3, "signature_file": small_signature}
                     for b in ("py_host", "native_host", "py_fmpy")}
    rows = {}
    for build, fmu in (("py_host", detector_fmu), ("native_host", native_fmu)):
        res = run_host(host_exe, unzipped(fmu), inputs, list(params_of[build].items()),
                       DETECTOR_OUTPUTS, env={}, timeout=300)
        assert res.returncode == 0, res.stderr
        header, rows[build] = parse_csv(res.stdout)
        assert len(rows[build]) == len(trace) + 1
    out, final, reals = fmpy_detector_rows(
        detector_fmu, trace, **{k: str(v) if k == "signature_file" else v
                                for k, v in params_of["py_fmpy"].items()})
    for name in reals:
        column = header.index(name)
        # the same Python code in two hosts: equal to the bit
        np.testing.assert_array_equal(rows["py_host"][1:, column], out[name], err_msg=name)
        # the two builds: as tests/test_native_detector.py
        np.testing.assert_allclose(rows["py_host"][:, column], rows["native_host"][:, column],
                                   rtol=1e-9, atol=0, err_msg=name)
    flags = [header.index(n) for n in DETECTOR_OUTPUTS if n.startswith(("impact", "t_detect"))]
    np.testing.assert_array_equal(rows["py_host"][:, flags], rows["native_host"][:, flags])
    if mode == "learn":
        assert (tmp_path / "py_host.json").read_text() == (tmp_path / "py_fmpy.json").read_text()
    else:
        last = dict(zip(header, rows["py_host"][-1]))
        assert last["impact_feekf"] == 1 and last["t_detect_feekf"] == final["t_detect_feekf"] > 0


def test_python_build_without_libpython_returns_null_from_instantiate_with_what_was_searched(
        host_exe, detector_fmu, unzipped, traces, tmp_path):
    folder = unzipped(detector_fmu)
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], traces[0][:10])
    missing = tmp_path / "nowhere" / "libpython.so"
    res = run_host(host_exe, folder, inputs, env={"FEEKF_LIBPYTHON": missing})
    assert res.returncode == 1, res.stderr  # a clean exit of the host, not a signal
    assert (f"fmi2Instantiate: no libpython{_python_build_version()} found; searched: "
            f"{missing} ($FEEKF_LIBPYTHON)") in res.stderr
    assert "fmi_host: fmi2Instantiate failed" in res.stderr
    # a library that is not libpython: refused by its version, not loaded as one
    libc = next(Path(p) for p in ("/lib/x86_64-linux-gnu/libc.so.6", "/usr/lib/libc.so.6",
                                  "/lib64/libc.so.6") if Path(p).exists())
    res = run_host(host_exe, folder, inputs, env={"FEEKF_LIBPYTHON": libc})
    assert res.returncode == 1 and f"not {_python_build_version()}" in res.stderr, res.stderr


@pytest.mark.parametrize("bad", ["signature file", "parameter"])
def test_python_build_refuses_bad_input_with_fmi2error_in_the_c_host(
        bad, host_exe, detector_fmu, unzipped, traces, tmp_path):
    """As the native build: fmi2Error (status 3, not 4: Fatal) with the FMU's message."""
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], traces[0][:10])
    missing = tmp_path / "missing.json"
    sets = [("mode", 1 if bad == "signature file" else 7), ("signature_file", missing)]
    res = run_host(host_exe, unzipped(detector_fmu), inputs, sets, env={})
    assert res.returncode == 1
    assert (f"signature file '{missing}' does not exist" if bad == "signature file" else
            "parameter mode=7 is not 0 (learn), 1 (detect), 2 (detect and update) or 3") in res.stderr, res.stderr
    assert "[Error]" in res.stderr and "[Fatal]" not in res.stderr
    assert "fmi2ExitInitializationMode failed (status 3)" in res.stderr


def test_python_build_runs_on_another_python_of_its_minor_version(host_exe, detector_fmu,
                                                                   unzipped, traces, tmp_path):
    """The FMU needs a CPython of its minor version, not the one it was built with: here the
    distribution's, if this machine has one besides the build's (a pyenv or venv build)."""
    version = _python_build_version()
    built_with = Path(sysconfig.get_config_var("LIBDIR") or "/").resolve()
    others = [p for p in (Path(f"/usr/lib/x86_64-linux-gnu/libpython{version}.so.1.0"),
                          Path(f"/usr/lib64/libpython{version}.so.1.0"))
              if p.exists() and p.resolve().parent != built_with]
    if not others:
        pytest.skip(f"no second libpython{version} on this machine")
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], traces[0][:2000])
    sets = [("mode", 0), ("signature_file", tmp_path / "other.json")]
    res = run_host(host_exe, unzipped(detector_fmu), inputs, sets, ["c_hat"],
                   env={"FEEKF_LIBPYTHON": others[0]}, timeout=120)
    assert res.returncode == 0, res.stderr
    _, rows = parse_csv(res.stdout)
    with DetectorHost(detector_fmu, "py") as host:
        out = host.run_closing(*traces[0][:2000].T.tolist(), record=["c_hat"], mode=0,
                               signature_file=str(tmp_path / "fmpy.json"))
    np.testing.assert_array_equal(rows[1:, 1], out["c_hat"])


def test_python_build_refuses_a_wrong_guid_with_a_null_instance(host_exe, detector_fmu, unzipped,
                                                               traces, tmp_path):
    """As the native build (pythonfmu alone checks no GUID): the host's model description says
    another GUID than the FMU's."""
    import re
    import shutil
    folder = shutil.copytree(unzipped(detector_fmu), tmp_path / "fmu")
    md = folder / "modelDescription.xml"
    md.write_text(re.sub(r'guid="[^"]*"', 'guid="{00000000-0000-0000-0000-000000000000}"',
                         md.read_text(), count=1))
    inputs = write_inputs(tmp_path / "in.csv", ["i_m", "omega_m", "a_l"], traces[0][:10])
    res = run_host(host_exe, folder, inputs, env={})
    assert res.returncode == 1
    assert "fmi2Instantiate: GUID {00000000-0000-0000-0000-000000000000} does not match" in res.stderr


# ------------------------------------------------------------------------ the FMI 3.0 builds

def test_native_detector_fmi3_learns_and_detects_in_the_c_host_as_its_fmi2_twin(
        host_exe, native_fmu, native_fmu3, unzipped, traces, small_signature, tmp_path):
    learn = write_inputs(tmp_path / "learn.csv", ["i_m", "omega_m", "a_l"], traces[0])
    impact = write_inputs(tmp_path / "impact.csv", ["i_m", "omega_m", "a_l"], traces[3])
    out = {}
    for version, fmu in ((2, native_fmu), (3, native_fmu3)):
        folder = unzipped(fmu)
        signature = tmp_path / f"fmi{version}.json"
        learned = run_host(host_exe, folder, learn, [("mode", 0), ("signature_file", signature)],
                           DETECTOR_OUTPUTS, env={})
        assert learned.returncode == 0, learned.stderr
        detected = run_host(host_exe, folder, impact, [("mode", 1), ("n_min", 3),
                                                       ("signature_file", small_signature)],
                            DETECTOR_OUTPUTS, env={})
        assert detected.returncode == 0, detected.stderr
        out[version] = (learned.stdout, signature.read_text(), detected.stdout)
    assert out[3] == out[2]  # every printed digit, and the signature file byte for byte
    header, rows = parse_csv(out[3][2])
    assert rows[-1, header.index("impact_feekf")] == 1  # the soft impact is detected


def test_plant_fmi3_runs_in_the_c_host_as_its_fmi2_twin(host_exe, plant_fmu, plant_fmu3,
                                                         unzipped, tmp_path):
    stop = np.zeros((3000, 1))
    stop[2000:] = 1
    inputs = write_inputs(tmp_path / "plant.csv", ["stop"], stop)
    sets = [("seed", 7), ("obstacle", 1), ("x_obstacle", 0.25)]
    runs = [run_host(host_exe, unzipped(fmu), inputs, sets, PLANT_OUTPUTS, env={})
            for fmu in (plant_fmu, plant_fmu3)]
    assert all(r.returncode == 0 for r in runs), [r.stderr for r in runs]
    assert runs[1].stdout == runs[0].stdout


