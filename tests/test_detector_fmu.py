"""FeekfDetector FMU end to end in fmpy: FMI quality, learn then detect, state restore,
independent instances, bad inputs and bad signature files."""
import json
import math
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from feekf_fmu import params
from system.build.python_fmu import build_detector_fmu
from feekf_fmu.detector import Detector
from system.detector_host import DetectorHost
from system.fmu_host import FmuError
from feekf_fmu.synthetic import simulate_closings
from short_closings import SYNTHETIC_K, host_fixture, learn, short_closings, short_hit

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build_detector_fmu(tmp_path_factory.mktemp("dist"))


host = host_fixture("fmu", "det_main")


@pytest.fixture(scope="module")
def learned(host, tmp_path_factory):
    """15 closings learned by the FMU, and the same learned by the Python core."""
    path, cl, outs = learn(host, tmp_path_factory.mktemp("sig"))
    assert [(out["n_closings"], out["impact_feekf"]) for out in outs] == \
        [(j, False) for j in range(params.N_MIN)]
    sig = Detector().signature
    for j in range(params.N_MIN):
        det = Detector(signature=sig)
        i, w, a = cl.closing(j)
        for k in range(len(i)):
            det.step(i[k], w[k], a[k], k * params.TS)
        assert det.merge_into_signature()
    return path, sig


def test_the_fmu_carries_the_detector_package_without_its_offline_modules(fmu):
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
    assert "resources/requirements.txt" in names
    assert "resources/feekf_fmu/ekf.py" in names
    assert "resources/feekf_fmu/synthetic.py" not in names


def test_build_is_idempotent(fmu):
    again = build_detector_fmu(fmu.parent)
    assert again == fmu and validate_fmu(str(again)) == []
    assert [p.name for p in fmu.parent.iterdir()] == ["FeekfDetector.fmu"]


def test_fmu_learns_the_same_signature_as_the_python_core(learned):
    path, sig = learned
    doc = json.loads(path.read_text())
    assert doc["n_closings"] == params.N_MIN
    assert doc["parameters"]["K_t"] == params.K_T and doc["parameters"]["Q"][0] == params.Q_C
    assert doc["signals"]["feekf"]["mean"] == sig.stats["feekf"].mean


def test_detect_mode_raises_no_false_alarm_and_leaves_the_file_alone(host, learned):
    path, _ = learned
    before = path.read_bytes()
    cl = short_closings(3, 41)
    for j in range(3):
        out = host.run_closing(*cl.closing(j), mode=params.MODE_DETECT,
                               signature_file=str(path), record=["threshold_feekf"],
                               **SYNTHETIC_K)
        assert not (out["impact_feekf"] or out["impact_motor"] or out["impact_inertial"])
        assert out["t_detect_feekf"] == -1.0 and out["n_closings"] == params.N_MIN
        assert out["threshold_feekf"][2000] > 0  # armed there: the signature's threshold
    assert path.read_bytes() == before


@pytest.mark.parametrize("obstacle", ["stiff", "soft"])
def test_fmu_detects_an_impact_like_the_python_core(host, learned, obstacle):
    path, sig = learned
    cl = short_hit(42, obstacle)
    out = host.run_closing(*cl.closing(0), mode=params.MODE_DETECT,
                           signature_file=str(path), record=["c_hat"])
    det = Detector(signature=sig)
    i, w, a = cl.closing(0)
    for k in range(len(i)):
        det.step(i[k], w[k], a[k], k * params.TS)
    t_contact = cl.t[np.argmax(cl.F_contact[0] > 0)]
    assert out["impact_feekf"]
    assert 0 < out["t_detect_feekf"] - t_contact < 0.2
    assert out["t_detect_feekf"] == det.t_detect_feekf
    assert out["t_detect_motor"] == det.t_detect_motor
    assert out["t_detect_inertial"] == det.t_detect_inertial
    assert out["c_hat"][-1] == det.c_hat


def test_detect_and_update_adds_clean_closings_but_not_impacts(host, learned, tmp_path):
    path = tmp_path / "sig.json"
    shutil.copy(learned[0], path)
    clean = short_closings(1, 43)
    hit = short_hit(44)
    host.run_closing(*clean.closing(0), mode=params.MODE_DETECT_AND_UPDATE,
                     signature_file=str(path))
    assert json.loads(path.read_text())["n_closings"] == params.N_MIN + 1
    before = path.read_bytes()
    out = host.run_closing(*hit.closing(0), mode=params.MODE_DETECT_AND_UPDATE,
                           signature_file=str(path))
    assert out["impact_feekf"] and path.read_bytes() == before


def test_learning_closing_with_an_impact_does_not_write_the_signature(host, tmp_path):
    path = tmp_path / "new.json"
    hit = short_hit(45)
    out = host.run_closing(*hit.closing(0), mode=params.MODE_LEARN,
                           signature_file=str(path))
    assert out["impact_feekf"] and not path.exists()
    assert any("not updated" in m for _, _, m in host.messages[-3:])


@pytest.mark.parametrize("channel", ["i_m", "omega_m", "a_l"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e12])
def test_bad_input_raises_sensor_fault_and_no_impact(host, tmp_path, channel, bad):
    path = tmp_path / "s.json"
    cl = simulate_closings(1, seed=46, duration=1.0)
    i, w, a = (list(x) for x in cl.closing(0))
    {"i_m": i, "omega_m": w, "a_l": a}[channel][600] = bad
    n_log = len(host.messages)
    out = host.run_closing(i, w, a, mode=params.MODE_LEARN, signature_file=str(path),
                           record=["c_hat"])
    assert out["sensor_fault"] and not out["impact_feekf"]
    assert out["c_hat"][600] == out["c_hat"][599]          # estimate held
    assert all(math.isfinite(c) for c in out["c_hat"])
    warnings = [m for s, _, m in host.messages[n_log:] if s == "Warning" and m.startswith("sensor fault")]
    assert len(warnings) == 1
    assert not path.exists()                                 # closing not learned


@pytest.mark.parametrize("content, words", [
    (None, "does not exist"),
    ("garbage{", "not readable JSON"),
    ("mismatch", "learned with other parameters"),
])
def test_bad_signature_file_in_detect_mode_fails_initialisation(fmu, learned, tmp_path,
                                                                content, words):
    path = tmp_path / "sig.json"
    if content == "mismatch":
        shutil.copy(learned[0], path)
    elif content is not None:
        path.write_text(content)
    with DetectorHost(fmu, "det_bad") as h:
        with pytest.raises(FmuError):
            h.start(mode=params.MODE_DETECT, signature_file=str(path),
                    K_t=0.2 if content == "mismatch" else params.K_T)
        text = " ".join(m for _, _, m in h.messages)
        assert str(path) in text and words in text


def test_state_restore_and_replay_gives_identical_outputs(host, learned):
    path, _ = learned
    cl = short_hit(47)
    i, w, a = cl.closing(0)
    host.start(mode=params.MODE_DETECT, signature_file=str(path))
    fmu = host.slave
    vr_in = [host.vr[n] for n in ("i_m", "omega_m", "a_l")]
    vr_out = [host.vr[n] for n in ("c_hat", "threshold_feekf", "t_detect_feekf", "F_offset",
                                   "force_band_factor", "gust_level", "threshold_force")]
    vr_flags = [host.vr[n] for n in ("impact_feekf", "impact_motor", "sensor_fault")]
    k_snap = 1000

    def run(k0):
        out = []
        for k in range(k0, len(i)):
            fmu.setReal(vr_in, [i[k], w[k], a[k]])
            fmu.doStep(k * params.TS, params.TS)
            out.append((tuple(fmu.getReal(vr_out)), tuple(fmu.getBoolean(vr_flags))))
        return out

    host.start(mode=params.MODE_DETECT, signature_file=str(path))
    for k in range(k_snap):
        fmu.setReal(vr_in, [i[k], w[k], a[k]])
        fmu.doStep(k * params.TS, params.TS)
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)
    first = run(k_snap)
    assert any(f[1][0] for f in first)       # the impact is in the replayed part
    fmu.setFMUstate(state)
    assert run(k_snap) == first
    fmu.setFMUstate(fmu.deSerializeFMUstate(blob))
    assert run(k_snap) == first
    fmu.freeFMUstate(state)
    fmu.terminate()


def test_two_instances_in_one_process_are_independent(fmu, learned):
    path, _ = learned
    a_cl = simulate_closings(1, seed=48, duration=2.0)
    b_cl = simulate_closings(1, seed=49, obstacle="step", t_step=1.0, F_step=400.0,
                             duration=2.0)
    ref = {}
    for name, cl in (("a", a_cl), ("b", b_cl)):
        h = DetectorHost(fmu, f"solo_{name}")
        ref[name] = h.run_closing(*cl.closing(0), mode=params.MODE_DETECT,
                                  signature_file=str(path), record=["c_hat"])["c_hat"]
        h.close()
    ha, hb = DetectorHost(fmu, "pair_a"), DetectorHost(fmu, "pair_b")
    try:
        for h in (ha, hb):
            h.start(mode=params.MODE_DETECT, signature_file=str(path))
        got = {"a": [], "b": []}
        vr_c = [ha.vr["c_hat"]]
        vr_in = [ha.vr[n] for n in ("i_m", "omega_m", "a_l")]
        ia, ib = a_cl.closing(0), b_cl.closing(0)
        for k in range(len(ia[0])):            # interleaved stepping
            for name, h, x in (("a", ha, ia), ("b", hb, ib)):
                h.slave.setReal(vr_in, [x[0][k], x[1][k], x[2][k]])
                h.slave.doStep(k * params.TS, params.TS)
                got[name].append(h.slave.getReal(vr_c)[0])
        assert got == ref
    finally:
        ha.close()
        hb.close()


def test_on_plant_traces_learn_15_then_detect_a_soft_impact_first_with_feekf(
        fmu, plant_closings, learned_by_both):
    """The signature the pythonfmu build learned on 15 GatePlant closings, no FEEKF flag on any
    (conftest's learned_by_both): a clean closing raises no flag, a soft impact the FEEKF's
    first, within 100 ms of the contact."""
    path = learned_by_both["files"]["python"]
    with DetectorHost(fmu, "det_plant") as h:
        i_m, omega_m, a_l, _ = plant_closings["detect"][0]
        clean = h.run_closing(i_m, omega_m, a_l, mode=params.MODE_DETECT, signature_file=str(path))
        assert not (clean["impact_feekf"] or clean["impact_motor"] or clean["impact_inertial"])
        i_m, omega_m, a_l, t_contact = plant_closings["detect"][3]
        out = h.run_closing(i_m, omega_m, a_l, mode=params.MODE_DETECT, signature_file=str(path))
    assert out["impact_feekf"] and 0 < out["t_detect_feekf"] - t_contact < 0.1
    for other in ("t_detect_motor", "t_detect_inertial"):
        assert out[other] < 0 or out["t_detect_feekf"] <= out[other]


def test_an_impact_after_a_sensor_fault_is_still_detected(host, learned):
    path, _ = learned
    hit = short_hit(48)
    i, w, a = (list(x) for x in hit.closing(0))
    i[600] = float("nan")  # long before the contact
    out = host.run_closing(i, w, a, mode=params.MODE_DETECT, signature_file=str(path),
                           **SYNTHETIC_K)
    t_contact = hit.t[np.argmax(hit.F_contact[0] > 0)]
    assert out["sensor_fault"]
    assert out["impact_feekf"] and out["t_detect_feekf"] > t_contact
