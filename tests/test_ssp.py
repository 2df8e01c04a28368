"""GateSystem.ssp (SSP 1.0): its content, and the same detection time in libcosim, in fmpy's
simulate_ssp, in Ecos and in the project's own master (system.simulation.GateSystem).

libcosim without a step size and Ecos run in a subprocess: a host that crashes fails the test
instead of killing pytest."""

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from feekf_fmu import params
from system.build.registry import BUILDERS
from system.scenario import Scenario
from system.simulation import GateSystem, first_detection_time
from system.ssp import (DETECTOR, OMS3_DEFAULT_MASTER, OMS_NS, PARAMETER_SET, PLANT, SSC_NS, SSD_NS,
                        STEP_SIZE, SSV_NS, build_ssp,
                        bound_parameters, run_fmpy, run_libcosim)

ROOT = Path(__file__).resolve().parents[1]
IMPACTS = {"stiff": Scenario(impact="stiff", x_obstacle=1.5, seed=21, stop_on="feekf"),
           "soft": Scenario(impact="soft", x_obstacle=1.2, seed=22, stop_on="feekf")}


@pytest.fixture(scope="module")
def reference(plant_fmu, native_fmu, native_signature):
    """Detection times of the project's master on each impact scenario [s]."""
    out = {}
    with GateSystem(plant_fmu, native_fmu) as system:
        for name, scenario in IMPACTS.items():
            r = system.run(scenario, {"mode": params.MODE_DETECT, "signature_file": str(native_signature)})
            out[name] = first_detection_time(r, "feekf")
            assert math.isfinite(out[name]), name
    return out


def _ssp(fmu_dir, tmp_path, name, native_signature, t_stop, plant_fmu, native_fmu):
    return build_ssp(fmu_dir, IMPACTS[name],
                     {"mode": params.MODE_DETECT, "signature_file": str(native_signature)},
                     target=tmp_path / f"{name}.ssp", plant_fmu=plant_fmu,
                     detector_fmu=native_fmu, stop_time=t_stop)


def test_ssp_holds_both_fmus_the_connections_and_the_scenario_bindings(fmu_dir, plant_fmu,
                                                                        native_fmu, tmp_path):
    ssp = build_ssp(fmu_dir, IMPACTS["soft"],
                    {"mode": 1, "signature_file": "/x/sig.json", "use_accelerometer": False},
                    target=tmp_path / "g.ssp", plant_fmu=plant_fmu, detector_fmu=native_fmu)
    with zipfile.ZipFile(ssp) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd", "resources/FeekfDetectorNative.fmu",
                                         "resources/GatePlant.fmu"]
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    connections = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
                    c.get("endConnector")) for c in root.iter(f"{{{SSD_NS}}}Connection")}
    assert connections == {(PLANT, "i_meas", DETECTOR, "i_m"), (PLANT, "omega_meas", DETECTOR, "omega_m"),
                           (PLANT, "a_meas", DETECTOR, "a_l"), (DETECTOR, "impact_feekf", PLANT, "stop")}
    bound = {p.name: p.value for p in bound_parameters(ssp).parameters}  # also schema-validates
    assert bound["plant.obstacle"] == 2 and bound["plant.x_obstacle"] == 1.2
    assert bound["detector.mode"] == 1 and bound["detector.signature_file"] == "/x/sig.json"
    assert bound["detector.use_accelerometer"] is False  # typed: fmpy alone would set "false" true
    assert root.find(f"{{{SSD_NS}}}DefaultExperiment").get("stopTime") == "20.0"
    assert len(list(root.iter(f"{{{SSV_NS}}}ParameterSet"))) == 2


def test_build_fmu_builds_the_ssp_from_the_dist_folder(fmu_dir, plant_fmu, native_fmu):
    path = BUILDERS["ssp"](fmu_dir)
    assert path == fmu_dir / "GateSystem.ssp" and zipfile.is_zipfile(path)


@pytest.mark.parametrize("name", list(IMPACTS))
def test_every_host_detects_at_the_same_time_on_the_same_unmodified_ssp(
        fmu_dir, plant_fmu, native_fmu, native_signature, reference, tmp_path, name):
    """fmpy, libcosim (with and without an explicit step) and Ecos: one archive, one time."""
    t_ref = reference[name]
    t_stop = round(t_ref + 0.2, 3)
    ssp = _ssp(fmu_dir, tmp_path, name, native_signature, t_stop, plant_fmu, native_fmu)
    t = {"libcosim": run_libcosim(ssp, t_stop)["feekf"],
         "libcosim, step from the SSD": _in_subprocess(
             f"s.run_libcosim({str(ssp)!r}, {t_stop!r}, step_size=None)", tmp_path)["feekf"],
         "ecos": _in_subprocess(f"s.run_ecos({str(ssp)!r}, {t_stop!r})", tmp_path)["feekf"],
         "fmpy": run_fmpy(ssp, t_stop)["feekf"]}
    print(f"{name}: GateSystem {t_ref!r} s, " + ", ".join(f"{k} {v!r} s" for k, v in t.items()))
    # Ecos adds up its time, libcosim counts it in ns, fmpy multiplies: the detector's time is
    # its sample count, so all agree to the bit.
    assert len(set(t.values())) == 1, t
    # the project's master delivers the stop flag one step earlier; the detection is the same
    assert abs(t["fmpy"] - t_ref) <= STEP_SIZE + 1e-9


def test_ecos_applies_the_bindings_of_both_components(fmu_dir, plant_fmu, native_fmu, tmp_path):
    """Ecos applies one ParameterSet name per run: with the plant's and the detector's sets under
    one name, the stiff impact and the signature file both arrive (learn mode: the unarmed
    detector still detects it on c_max)."""
    sig = tmp_path / "sig.json"
    ssp = build_ssp(fmu_dir, IMPACTS["stiff"], {"mode": params.MODE_LEARN,
                                                 "signature_file": str(sig)},
                    target=tmp_path / "learn.ssp", plant_fmu=plant_fmu, detector_fmu=native_fmu,
                    stop_time=9.0)
    run = tmp_path / "cwd"
    run.mkdir()
    t_ecos = _in_subprocess(f"s.run_ecos({str(ssp)!r}, 9.0)", run)
    t_cosim = run_libcosim(ssp, 9.0)
    assert math.isfinite(t_ecos["feekf"]) and t_ecos["feekf"] == t_cosim["feekf"]
    assert list(run.iterdir()) == []  # nothing written to the working directory
    names = {p.get("name") for p in ET.fromstring(zipfile.ZipFile(ssp).read(
        "SystemStructure.ssd")).iter(f"{{{SSV_NS}}}ParameterSet")}
    assert names == {PARAMETER_SET}


def _in_subprocess(call: str, tmp_path, timeout: float = 300.0):
    """Runs `call` (Python source evaluating to a JSON-able value) in a fresh interpreter and
    returns its value: a host that crashes (segfault) fails the test instead of killing pytest."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    code = f"import json, system.ssp as s; print(json.dumps({call}))"
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, timeout=timeout,
                          capture_output=True, text=True)
    assert done.returncode == 0, (f"exit status {done.returncode}\n{done.stdout[-2000:]}"
                                  f"\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_ssd_puts_the_osp_step_annotation_under_the_default_experiment(fmu_dir, plant_fmu,
                                                                       native_fmu, tmp_path):
    ssp = build_ssp(fmu_dir, target=tmp_path / "g.ssp", plant_fmu=plant_fmu,
                    detector_fmu=native_fmu)
    with zipfile.ZipFile(ssp) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    osp = "{http://opensimulationplatform.com/SSP/OSPAnnotations}FixedStepAlgorithm"
    step = root.find(f"{{{SSD_NS}}}DefaultExperiment/{{{SSD_NS}}}Annotations//{osp}")
    assert step is not None and float(step.get("baseStepSize")) == STEP_SIZE
    assert root.find(f"{{{SSD_NS}}}Annotations") is None  # nothing left at the root


def test_ssd_carries_omsimulators_annotation_where_both_its_importers_read_it(
        fmu_dir, plant_fmu, native_fmu, tmp_path):
    """OMSimulator was not installable here (its PyPI package downloads its binaries from
    build.openmodelica.org at install time): this checks the SSD against what its sources read
    (system.ssp._openmodelica_annotation), not a run."""
    ssp = build_ssp(fmu_dir, target=tmp_path / "g.ssp", plant_fmu=plant_fmu,
                    detector_fmu=native_fmu)
    with zipfile.ZipFile(ssp) as zf:
        text = zf.read("SystemStructure.ssd")
    root = ET.fromstring(text)
    # OMSimulator 2 (Model::importFromSnapshot): any other child of the root is "wrong xml schema"
    assert {child.tag.split("}")[1] for child in root} <= {"System", "Units", "Enumerations",
                                                           "DefaultExperiment"}
    system = root.find(f"{{{SSD_NS}}}System")
    assert list(system)[-1].tag == f"{{{SSD_NS}}}Annotations"  # last, as the schema wants
    first = system.find(f"{{{SSD_NS}}}Annotations/{{{SSC_NS}}}Annotation")  # pugixml's child()
    assert first.get("type") == "org.openmodelica"
    information = first.find(f"{{{OMS_NS}}}Annotations/{{{OMS_NS}}}SimulationInformation")
    master = information.find(f"{{{OMS_NS}}}FixedStepMaster")
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == STEP_SIZE
    # OMSimulator 3 (OMSimulatorPython): the element's attributes are the default CS master
    assert information.get("name") == OMS3_DEFAULT_MASTER and information.get("method") == "oms_ma"
    assert float(information.get("fixedStepSize")) == STEP_SIZE
    # pugixml matches qualified names: the prefixes OMSimulator looks for, bound to its namespace
    assert f'xmlns:oms="{OMS_NS}"'.encode() in text
    for tag in (b"<ssd:System ", b"<ssc:Annotation ", b"<oms:SimulationInformation ",
                b"<oms:FixedStepMaster "):
        assert tag in text


def test_libcosim_from_ssp_file_without_a_step_size_takes_the_step_from_the_ssd(
        fmu_dir, plant_fmu, native_fmu, native_signature, reference, tmp_path):
    """What a user does first: CosimExecution.from_ssp_file(folder), no step given."""
    t_ref = reference["stiff"]
    t_stop = round(t_ref + 0.2, 3)
    ssp = _ssp(fmu_dir, tmp_path, "stiff", native_signature, t_stop, plant_fmu, native_fmu)
    t = _in_subprocess(f"s.run_libcosim({str(ssp)!r}, {t_stop!r}, step_size=None)", tmp_path)
    assert abs(t["feekf"] - t_ref) <= STEP_SIZE + 1e-9, t
