"""The native C build of the detector (FeekfDetectorNative.fmu) against the pythonfmu build.

The Python detector is the source of truth: on full GatePlant closings both builds learn 15
closings (each its own signature file), then detect on impact-free and impact closings; outputs
must agree sample for sample (relative difference <= 1e-9), flags and detection times exactly,
and each build must read the other's signature file.
"""

import json
import math
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description

from feekf_fmu import params
from feekf_fmu import signature
from feekf_fmu.signature import RunningStats, SignatureSet
from feekf_fmu.detector import learned_with
from feekf_fmu.variables import OUTPUT, VARIABLES
from system.build.models import detector_native_model
from system.detector_host import DetectorHost
from system.fmu_host import FmuError
from feekf_fmu.methods import NAMES


REL_TOL = 1e-9
# every Real output recorded sample for sample, every other output compared at the end: the
# variable table decides, so a new method is compared without touching this file
RECORD = [row[0] for row in VARIABLES if row[2] == OUTPUT and row[1] == "Real"
          and not row[0].startswith("t_detect_")]
FINAL = [row[0] for row in VARIABLES if row[2] == OUTPUT and row[0] not in RECORD]




@pytest.fixture
def closings(plant_closings):
    """The session's GatePlant traces (conftest): 15 to learn; 600, 601 clean, 602 stiff, 603 soft,
    604 in gusts."""
    return plant_closings


def assert_close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, what
    assert np.array_equal(np.isnan(a), np.isnan(b)), f"{what}: NaN at different samples"
    ok = ~np.isnan(a)
    rel = np.abs(a[ok] - b[ok]) / np.maximum(np.maximum(np.abs(a[ok]), np.abs(b[ok])), 1e-300)
    worst = float(rel.max()) if rel.size else 0.0
    assert worst <= REL_TOL, f"{what}: max relative difference {worst:.3g}"
    return worst


@pytest.fixture
def learned(learned_by_both):
    """Both builds' signatures of those 15 closings, and c_hat of the first (conftest)."""
    return learned_by_both


# ------------------------------------------------------------------------- the FMU itself

def test_native_fmu_carries_its_sources_and_needs_no_execution_tool(native_fmu):
    names = zipfile.ZipFile(native_fmu).namelist()
    for source in ("model.c", "model.h", "signature_file.c", "signature_file.h", "feekf_params.h",
                   "variables.c", "fmi2_cosim.c", "fmu.h", "fmi2Functions.h"):
        assert f"sources/{source}" in names
    md = read_model_description(str(native_fmu))
    assert md.coSimulation.needsExecutionTool is False
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert "model.c" in zipfile.ZipFile(native_fmu).read("modelDescription.xml").decode()


def _start(v):
    if v.start is None:
        return None
    if v.type == "Real":
        x = float(v.start)
        return "NaN" if math.isnan(x) else x
    if v.type == "Boolean":
        return str(v.start).lower() in ("true", "1")
    if v.type == "Integer":
        return int(v.start)
    return v.start


def test_native_fmu_has_the_variables_of_the_python_fmu(native_fmu, detector_fmu):
    def table(fmu):
        md = read_model_description(str(fmu))
        return [(v.name, v.type, v.causality, v.variability, v.unit, _start(v), v.description)
                for v in md.modelVariables]

    assert table(native_fmu) == table(detector_fmu)


def test_native_variable_table_is_derived_from_feekf_fmu_variables():
    from feekf_fmu.variables import VARIABLES

    model = detector_native_model()
    assert [v.name for v in model.variables] == [row[0] for row in VARIABLES]


# ------------------------------------------------------------------ equality with Python

def test_learned_signatures_are_equal_and_c_hat_matches(learned):
    assert_close(learned["c_hat_first"]["native"], learned["c_hat_first"]["python"], "c_hat")
    py, nat = (json.loads(learned["files"][b].read_text()) for b in ("python", "native"))
    assert nat["format"] == py["format"] and nat["format_version"] == py["format_version"]
    assert nat["parameters"] == py["parameters"] and nat["n_closings"] == py["n_closings"] == 15
    for name in NAMES:
        for column in RunningStats.COLUMNS:
            assert_close(nat["signals"][name][column], py["signals"][name][column],
                         f"{name}.{column}")


def run_detect(fmu, closing, signature_file, name):
    i_m, omega_m, a_l, _ = closing
    with DetectorHost(fmu, name) as host:
        return host.run_closing(i_m, omega_m, a_l, record=RECORD, mode=params.MODE_DETECT,
                                signature_file=str(signature_file))


@pytest.mark.parametrize("index", [0, 1, 2, 3, 4], ids=["clean600", "clean601", "stiff", "soft",
                                                  "gusts"])
def test_detect_outputs_equal_sample_for_sample(native_fmu, detector_fmu, closings, learned, index):
    closing = closings["detect"][index]
    py = run_detect(detector_fmu, closing, learned["files"]["python"], "py")
    nat = run_detect(native_fmu, closing, learned["files"]["native"], "nat")
    for name in RECORD:
        assert_close(nat[name], py[name], name)
    assert {k: nat[k] for k in FINAL} == {k: py[k] for k in FINAL}
    if index < 2:
        assert not (nat["impact_feekf"] or nat["impact_motor"] or nat["impact_inertial"])
    elif index == 4:  # gusty enough for the floor in full, and the force method silent
        assert np.max(nat["gust_level"]) > params.GUST_LEVEL_FULL and not nat["impact_force"]
    else:  # an impact: the FEEKF flags it, shortly after the contact
        assert nat["impact_feekf"] and 0 < nat["t_detect_feekf"] - closing[3] < 0.1
    if index == 3:  # the soft impact: the FEEKF first (the Python build's end-to-end test)
        for other in ("t_detect_motor", "t_detect_inertial"):
            assert nat[other] < 0 or nat["t_detect_feekf"] <= nat[other]


def test_each_build_reads_the_other_builds_signature_file(native_fmu, detector_fmu, closings,
                                                          learned):
    files = learned["files"]
    expected = learned_with(params.K_T, params.TAU, params.J, params.TS,
                            (params.Q_C, params.Q_OMEGA_DOT, params.Q_OMEGA),
                            (params.R_OMEGA_DOT, params.R_OMEGA), True)
    assert SignatureSet.load(str(files["native"]), expected, 1.0).n_closings == 15
    closing = closings["detect"][3]
    own = run_detect(native_fmu, closing, files["native"], "own")
    nat_on_py = run_detect(native_fmu, closing, files["python"], "nat_py")
    py_on_nat = run_detect(detector_fmu, closing, files["native"], "py_nat")
    for out in (nat_on_py, py_on_nat):
        assert {k: out[k] for k in FINAL} == {k: own[k] for k in FINAL}
        assert_close(out["threshold_feekf"], own["threshold_feekf"], "threshold_feekf")


# ------------------------------------------------------------------ modes and file handling

def test_detect_and_update_adds_a_clean_closing_but_not_an_impact(native_fmu, closings, learned,
                                                                  tmp_path):
    path = tmp_path / "sig.json"
    path.write_bytes(learned["files"]["native"].read_bytes())
    with DetectorHost(native_fmu, "upd") as host:
        i_m, omega_m, a_l, _ = closings["detect"][0]
        out = host.run_closing(i_m, omega_m, a_l, mode=params.MODE_DETECT_AND_UPDATE,
                               signature_file=str(path))
        assert out["n_closings"] == 15 and host.get("n_closings") == 16
        assert json.loads(path.read_text())["n_closings"] == 16
        i_m, omega_m, a_l, _ = closings["detect"][2]
        out = host.run_closing(i_m, omega_m, a_l, mode=params.MODE_DETECT_AND_UPDATE,
                               signature_file=str(path))
        assert out["impact_feekf"]
        assert json.loads(path.read_text())["n_closings"] == 16
        assert any("not updated" in m for _, _, m in host.messages)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sig.json"]  # no temporary file left


def test_learning_with_forgetting_matches_python(native_fmu, detector_fmu, closings, tmp_path):
    out = {}
    for build, fmu in (("python", detector_fmu), ("native", native_fmu)):
        path = tmp_path / f"{build}.json"
        with DetectorHost(fmu, build) as host:
            for i_m, omega_m, a_l, _ in closings["learn"][:3]:
                host.run_closing(i_m, omega_m, a_l, mode=0, forgetting=0.9, signature_file=str(path))
        out[build] = json.loads(path.read_text())["signals"]
    for column in RunningStats.COLUMNS:
        assert_close(out["native"]["feekf"][column], out["python"]["feekf"][column], column)


def _bad_files(tmp_path, good):
    d = json.loads(good.read_text())
    cases = {}
    cases["missing"] = (tmp_path / "nope.json", "does not exist")
    p = tmp_path / "corrupt.json"
    p.write_text(good.read_text()[:5000])
    cases["corrupt"] = (p, "not readable JSON")
    p = tmp_path / "version.json"
    p.write_text(json.dumps({**d, "format_version": 2}))  # a time-indexed file of the last release
    cases["version"] = (p, f"format_version 2, expected {signature.FORMAT_VERSION}")
    p = tmp_path / "other.json"
    p.write_text(json.dumps({"format": "something-else"}))
    cases["format"] = (p, "is not a feekf-signature file")
    p = tmp_path / "params.json"
    p.write_text(json.dumps({**d, "parameters": {**d["parameters"], "J": 650.0}}))
    cases["parameters"] = (p, "learned with other parameters: J=650")
    p = tmp_path / "indented.json"  # leading whitespace and indentation are still JSON
    p.write_text("\n  " + json.dumps({**d, "format_version": 99}, indent=1))
    cases["indented"] = (p, "format_version 99")
    p = tmp_path / "too_long.json"
    n = 30001  # one more than FEEKF_MAX_SAMPLES
    long = {**d, "signals": {name: {c: [1.0] * n for c in RunningStats.COLUMNS}
                             for name in NAMES}}
    p.write_text(json.dumps(long))
    cases["too_long"] = (p, "longer than the 30000 samples")
    p = tmp_path / "lengths.json"
    bad = json.loads(json.dumps(d))
    bad["signals"]["motor"]["S"] = bad["signals"]["motor"]["S"][:-1]
    p.write_text(json.dumps(bad))
    cases["lengths"] = (p, "corrupt")
    return cases


@pytest.mark.parametrize("case", ["missing", "corrupt", "version", "format", "parameters",
                                  "indented", "too_long", "lengths"])
def test_bad_signature_file_in_detect_mode_fails_initialisation_naming_file_and_problem(
        native_fmu, learned, tmp_path, case):
    path, problem = _bad_files(tmp_path, learned["files"]["native"])[case]
    with DetectorHost(native_fmu, "bad") as host:
        with pytest.raises(FmuError) as error:
            host.start(mode=params.MODE_DETECT, signature_file=str(path))
        message = str(error.value)
        assert str(path) in message and problem in message
        assert host.messages[-1][0] == "Error"  # fmi2Error, not fmi2Fatal


@pytest.mark.parametrize("parameters, problem", [
    ({"mode": 5}, "mode=5"), ({"forgetting": 0.0}, "forgetting"), ({"debounce": 0}, "debounce"),
    ({"J": -1.0}, "J="), ({"Q_c": -1.0}, "Q needs"),
    ({"signature_file": "", "mode": params.MODE_DETECT}, "signature_file is empty: mode=1")])
def test_invalid_parameters_fail_initialisation(native_fmu, parameters, problem):
    with DetectorHost(native_fmu, "badp") as host:
        with pytest.raises(FmuError, match=problem):
            host.start(**parameters)


@pytest.mark.parametrize("channel", ["i_m", "omega_m", "a_l"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e12])
def test_bad_input_raises_sensor_fault_no_impact_and_is_not_learned(native_fmu, closings, tmp_path,
                                                                    channel, bad):
    i_m, omega_m, a_l, _ = (list(x) if isinstance(x, list) else x for x in closings["learn"][0])
    trace = {"i_m": i_m, "omega_m": omega_m, "a_l": a_l}[channel]
    trace[5000] = bad
    path = tmp_path / "sig.json"
    with DetectorHost(native_fmu, "fault") as host:
        out = host.run_closing(i_m, omega_m, a_l, record=["c_hat"], mode=0,
                               signature_file=str(path))
        assert out["sensor_fault"] and not out["impact_feekf"]
        assert out["c_hat"][5000] == out["c_hat"][4999]  # estimate held
        assert sum(m.startswith("sensor fault at") for _, _, m in host.messages) == 1
    assert not path.exists()


def test_state_restore_and_serialisation_replay_identically(native_fmu, closings, learned):
    i_m, omega_m, a_l, _ = closings["detect"][3]
    with DetectorHost(native_fmu, "state") as host:
        host.start(mode=params.MODE_DETECT, signature_file=str(learned["files"]["native"]))
        write, step = host.real_writer(["i_m", "omega_m", "a_l"]), host.stepper()
        read = host.real_reader(RECORD)
        n = len(i_m)

        def run(k0):
            out = []
            for k in range(k0, n):
                write((i_m[k], omega_m[k], a_l[k]))
                step(k * 1e-3, 1e-3)
                out.append(list(read()) + [host.get("impact_feekf")])
            return out

        k0 = n // 2
        for k in range(k0):
            write((i_m[k], omega_m[k], a_l[k]))
            step(k * 1e-3, 1e-3)
        state = host.slave.getFMUstate()
        blob = host.slave.serializeFMUstate(state)
        first = run(k0)
        host.slave.setFMUstate(state)
        assert np.array_equal(np.array(run(k0), float), np.array(first, float), equal_nan=True)
        restored = host.slave.deSerializeFMUstate(blob)
        host.slave.setFMUstate(restored)
        assert np.array_equal(np.array(run(k0), float), np.array(first, float), equal_nan=True)
        host.slave.freeFMUstate(state)
        host.slave.freeFMUstate(restored)
        # the flat ModelData: 15 arrays of 30 000 doubles per method (the learned and the
        # commissioned signature's five columns each, the mean in use, the thresholds, the
        # commissioned band, the closing's means and M2), one of bytes (pinned), and the
        # closing's counts and settled flags
        size = (15 * 8 + 2) * 30_000 * len(NAMES) + 30_000 * 4
        assert size < len(blob) < 1.05 * size


def test_two_instances_in_one_process_are_independent(native_fmu, closings, learned):
    sig = str(learned["files"]["native"])
    a, b = DetectorHost(native_fmu, "a"), DetectorHost(native_fmu, "b")
    try:
        a.start(mode=params.MODE_DETECT, signature_file=sig)
        b.start(mode=params.MODE_DETECT, signature_file=sig)
        (ia, wa, aa, _), (ib, wb, ab, _) = closings["detect"][0], closings["detect"][2]
        wa_, wb_ = a.real_writer(["i_m", "omega_m", "a_l"]), b.real_writer(["i_m", "omega_m", "a_l"])
        sa, sb = a.stepper(), b.stepper()
        for k in range(min(len(ia), len(ib))):
            wa_((ia[k], wa[k], aa[k]))
            sa(k * 1e-3, 1e-3)
            wb_((ib[k], wb[k], ab[k]))
            sb(k * 1e-3, 1e-3)
        assert not a.get("impact_feekf") and b.get("impact_feekf")
        alone = run_detect(native_fmu, closings["detect"][2], sig, "alone")
        assert b.get("t_detect_feekf") == alone["t_detect_feekf"]
    finally:
        a.close()
        b.close()


def test_a_closing_longer_than_the_buffers_is_processed_but_not_learned(native_fmu, tmp_path):
    # FEEKF_MAX_SAMPLES = 30 000 indices: 200 time-indexed samples, then 1 mm bins; at 1 m/s
    # (1000 rad/s, 1 mm per sample) 30 010 samples travel past the last bin
    n = 30010
    path = tmp_path / "sig.json"
    with DetectorHost(native_fmu, "long") as host:
        out = host.run_closing([0.0] * n, [1000.0] * n, [0.0] * n, mode=0,
                               signature_file=str(path))
        assert not out["sensor_fault"] and not out["impact_feekf"]
        assert any("longer than 30000 signature indices" in m for _, _, m in host.messages)
    assert not path.exists()
