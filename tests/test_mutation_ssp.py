"""The SSP writer (system/ssp.py) without building or running an FMU: fast enough to run once
per planted mutant (bench/mutation.py).

The writer reads only the FMUs' model descriptions, so the archives here are written around
stand-ins: zip files holding the modelDescription.xml that the build would write
(system.codegen.generate_model_description of the models in system/build.py), and nothing else.
The runners (libcosim, fmpy, Ecos) are tested on real FMUs in tests/test_ssp.py and
tests/test_ecos.py.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from feekf_fmu.params import Mode
from system import ssp
from system.scenario import Scenario
from system.ssp import OSP_NS, SSC_NS, SSD_NS, SSV_NS

FIXED_DATE = (1980, 1, 1, 0, 0, 0)


#: FMU name -> its generated model description, made once per process (about 3 s): mutmut forks
#: its runs from a process that ran these tests, so each mutant's run finds it made
_DESCRIPTIONS: dict = {}


def _descriptions() -> dict:
    if not _DESCRIPTIONS:
        from system.build.models import detector_native_model, gate_plant_model
        from system.build.codegen import generate_model_description

        for name, model in (("GatePlant", gate_plant_model()),
                            ("FeekfDetectorNative", detector_native_model())):
            _DESCRIPTIONS[name] = generate_model_description(model, [])
    return _DESCRIPTIONS


@pytest.fixture(scope="module")
def stand_ins(tmp_path_factory) -> Path:
    """A dist/ folder of GatePlant.fmu and FeekfDetectorNative.fmu holding their model
    descriptions only."""
    folder = tmp_path_factory.mktemp("stand_ins")
    for name, description in _descriptions().items():
        with zipfile.ZipFile(folder / f"{name}.fmu", "w") as zf:
            zf.writestr("modelDescription.xml", description)
    return folder


def _ssd(archive: Path) -> ET.Element:
    with zipfile.ZipFile(archive) as zf:
        return ET.fromstring(zf.read("SystemStructure.ssd"))


def _components(root) -> dict:
    return {c.get("name"): c for c in root.iter(f"{{{SSD_NS}}}Component")}


def _bindings(component) -> dict:
    """name -> (type tag, value text) of the component's one ParameterSet."""
    out = {}
    for p in component.iter(f"{{{SSV_NS}}}Parameter"):
        (value,) = list(p)
        out[p.get("name")] = (value.tag.split("}")[1], value.get("value"))
    return out


def _connections(root) -> set:
    return {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
             c.get("endConnector")) for c in root.iter(f"{{{SSD_NS}}}Connection")}


SENSORS = {("plant", "i_meas", "detector", "i_m"), ("plant", "omega_meas", "detector", "omega_m"),
           ("plant", "a_meas", "detector", "a_l")}


def test_the_default_archive_is_dist_gate_system_with_both_fmus_byte_for_byte(stand_ins):
    archive = ssp.build_system_ssp(stand_ins)
    assert archive == stand_ins / "GateSystem.ssp"
    with zipfile.ZipFile(archive) as zf:
        assert zf.namelist() == ["SystemStructure.ssd", "resources/GatePlant.fmu",
                                 "resources/FeekfDetectorNative.fmu"]
        for info in zf.infolist():
            assert info.date_time == FIXED_DATE, info.filename  # the same bytes every build
        for name in ("GatePlant", "FeekfDetectorNative"):
            info = zf.getinfo(f"resources/{name}.fmu")
            assert info.compress_type == zipfile.ZIP_STORED
            assert zf.read(info) == (stand_ins / f"{name}.fmu").read_bytes()
    first = archive.read_bytes()
    assert ssp.build_ssp(stand_ins).read_bytes() == first
    assert _connections(_ssd(archive)) == SENSORS | {("detector", "impact_feekf", "plant", "stop")}


def test_fmus_given_by_path_are_taken_from_there_and_the_archive_written_where_asked(
        stand_ins, tmp_path, monkeypatch):
    import shutil

    def no_build(dist):
        raise AssertionError(f"an FMU was built into {dist}")

    monkeypatch.setattr(ssp, "build_plant", no_build)
    monkeypatch.setattr(ssp, "build_detector_native", no_build)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    plant = shutil.copy(stand_ins / "GatePlant.fmu", elsewhere / "GatePlant.fmu")
    detector = shutil.copy(stand_ins / "FeekfDetectorNative.fmu", elsewhere / "Other.fmu")
    empty = tmp_path / "empty"
    empty.mkdir()
    target = tmp_path / "out" / "mine.ssp"
    assert ssp.build_ssp(empty, target=target, plant_fmu=str(plant),
                         detector_fmu=str(detector)) == target
    assert sorted(p.name for p in empty.iterdir()) == []  # nothing built, nothing written there
    with zipfile.ZipFile(target) as zf:
        assert zf.namelist() == ["SystemStructure.ssd", "resources/GatePlant.fmu",
                                 "resources/Other.fmu"]
        assert zf.read("resources/Other.fmu") == detector.read_bytes()
    assert _components(_ssd(target))["detector"].get("source") == "resources/Other.fmu"


def test_the_ssd_declares_the_system_its_experiment_and_the_osp_step(stand_ins, tmp_path):
    archive = ssp.build_ssp(stand_ins, Scenario(duration=7.5), target=tmp_path / "g.ssp")
    with zipfile.ZipFile(archive) as zf:
        text = zf.read("SystemStructure.ssd")
    assert text.startswith(b'<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructure')
    assert b"\n  <ssd:System " in text  # indented
    root = ET.fromstring(text)
    assert root.tag == f"{{{SSD_NS}}}SystemStructureDescription"
    assert (root.get("version"), root.get("name"), root.get("generationTool")) == (
        "1.0", "GateSystem", "feekf-gate system/ssp.py")
    system = root.find(f"{{{SSD_NS}}}System")
    assert system.get("name") == "GateSystem"
    assert system.get("description") == "Sliding gate (GatePlant) and FEEKF impact detector"
    experiment = root.find(f"{{{SSD_NS}}}DefaultExperiment")
    assert (experiment.get("startTime"), experiment.get("stopTime")) == ("0.0", "7.5")
    annotation = experiment.find(f"{{{SSD_NS}}}Annotations/{{{SSC_NS}}}Annotation")
    assert annotation.get("type") == "com.opensimulationplatform"
    step = annotation.find(f"{{{OSP_NS}}}Algorithm/{{{OSP_NS}}}FixedStepAlgorithm")
    assert step.get("baseStepSize") == repr(ssp.STEP_SIZE) == "0.001"
    short = ssp.build_ssp(stand_ins, Scenario(duration=7.5), target=tmp_path / "s.ssp",
                          stop_time=2)
    assert _ssd(short).find(f"{{{SSD_NS}}}DefaultExperiment").get("stopTime") == "2.0"


@pytest.mark.parametrize("stop_on", ["feekf", "motor", "force", None])
def test_the_stop_loop_is_the_chosen_flag_or_open(stand_ins, tmp_path, stop_on):
    root = _ssd(ssp.build_ssp(stand_ins, target=tmp_path / "g.ssp", stop_on=stop_on))
    loop = {("detector", f"impact_{stop_on}", "plant", "stop")} if stop_on else set()
    assert _connections(root) == SENSORS | loop
    plant = [c.get("name") for c in _components(root)["plant"].iter(f"{{{SSD_NS}}}Connector")]
    assert plant == [*ssp.PLANT_OUTPUTS] + (["stop"] if stop_on else [])


def test_every_component_names_its_fmu_and_its_connectors_kind_and_type(stand_ins, tmp_path):
    from fmpy import read_model_description

    root = _ssd(ssp.build_ssp(stand_ins, target=tmp_path / "g.ssp"))
    expected = {"plant": ("GatePlant", [*ssp.PLANT_OUTPUTS, "stop"]),
                "detector": ("FeekfDetectorNative", ["i_m", "omega_m", "a_l",
                                                     *ssp.DETECTOR_OUTPUTS])}
    components = _components(root)
    assert list(components) == ["plant", "detector"]
    for name, (fmu, connectors) in expected.items():
        component = components[name]
        assert component.get("type") == "application/x-fmu-sharedlibrary"
        assert component.get("source") == f"resources/{fmu}.fmu"
        variables = {v.name: v for v in
                     read_model_description(str(stand_ins / f"{fmu}.fmu")).modelVariables}
        found = list(component.iter(f"{{{SSD_NS}}}Connector"))
        assert [c.get("name") for c in found] == connectors
        for c in found:
            v = variables[c.get("name")]
            assert c.get("kind") == v.causality
            assert [e.tag for e in c] == [f"{{{SSC_NS}}}{v.type}"]


def test_bindings_are_one_parameter_set_per_component_with_typed_values(stand_ins, tmp_path):
    scenario = Scenario(impact="soft", x_obstacle=1.2, seed=22, plant={"mass_variation": 0.02})
    archive = ssp.build_ssp(stand_ins, scenario,
                            {"mode": 1, "signature_file": "/x/sig.json", "use_accelerometer": False,
                             "k_feekf": 5, "debounce": 3.0}, target=tmp_path / "g.ssp")
    components = _components(_ssd(archive))
    for component in components.values():
        (pset,) = component.iter(f"{{{SSV_NS}}}ParameterSet")
        assert (pset.get("version"), pset.get("name")) == ("1.0", ssp.PARAMETER_SET)
    assert _bindings(components["plant"]) == {
        "mass_variation": ("Real", "0.02"), "obstacle": ("Integer", "2"),
        "x_obstacle": ("Real", "1.2"), "seed": ("Integer", "22")}
    assert _bindings(components["detector"]) == {
        "mode": ("Integer", "1"), "signature_file": ("String", "/x/sig.json"),
        "use_accelerometer": ("Boolean", "false"), "k_feekf": ("Real", "5.0"),
        "debounce": ("Integer", "3")}
    on = ssp.build_ssp(stand_ins, Scenario(), {"use_accelerometer": True},
                       target=tmp_path / "t.ssp")
    assert _bindings(_components(_ssd(on))["detector"])["use_accelerometer"] == ("Boolean", "true")


@pytest.mark.parametrize("table, explicit, mode", [
    ({}, None, Mode.LEARN), ({}, {"mode": 2}, 2), ({"mode": 1}, None, 1),
    ({"mode": 1}, {"mode": 2}, 2)])
def test_the_mode_is_explicit_over_the_scenarios_table_over_learn(stand_ins, tmp_path, table,
                                                                 explicit, mode):
    archive = ssp.build_ssp(stand_ins, Scenario(detector={**table, "k_feekf": 4.5}), explicit,
                            target=tmp_path / "g.ssp")
    bound = _bindings(_components(_ssd(archive))["detector"])
    assert bound == {"mode": ("Integer", str(int(mode))), "k_feekf": ("Real", "4.5")}


def test_a_component_with_no_values_has_no_bindings_and_an_unknown_one_is_refused(stand_ins):
    plant, detector = stand_ins / "GatePlant.fmu", stand_ins / "FeekfDetectorNative.fmu"
    root = ET.fromstring(ssp.generate_ssd(plant, detector, Scenario(), {}, 3.0))
    assert _connections(root) == SENSORS | {("detector", "impact_feekf", "plant", "stop")}
    assert _components(root)["detector"].find(f"{{{SSD_NS}}}ParameterBindings") is None
    assert _components(root)["plant"].find(f"{{{SSD_NS}}}ParameterBindings") is not None
    with pytest.raises(KeyError) as error:
        ssp.generate_ssd(plant, detector, Scenario(), {"no_such": 1.0}, 3.0)
    assert error.value.args[0] == "resources/FeekfDetectorNative.fmu has no variable 'no_such'"


def test_missing_fmus_are_built_into_the_dist_folder_first(stand_ins, tmp_path, monkeypatch):
    import shutil

    built = []

    def builder(name):
        def build(dist):
            built.append((name, dist))
            shutil.copy(stand_ins / f"{name}.fmu", dist / f"{name}.fmu")
        return build

    monkeypatch.setattr(ssp, "build_plant", builder("GatePlant"))
    monkeypatch.setattr(ssp, "build_detector_native", builder("FeekfDetectorNative"))
    dist = tmp_path / "dist"
    dist.mkdir()
    assert ssp.build_ssp(dist) == dist / "GateSystem.ssp"
    assert built == [("GatePlant", dist), ("FeekfDetectorNative", dist)]
    ssp.build_ssp(dist)
    assert len(built) == 2  # present now: not built again


def test_the_bound_parameters_read_back_as_fmpy_parameters_of_their_type(stand_ins, tmp_path):
    archive = ssp.build_ssp(stand_ins, Scenario(seed=5),
                            {"mode": 1, "signature_file": "s.json", "use_accelerometer": False,
                             "k_feekf": 4.5}, target=tmp_path / "g.ssp")
    bound = ssp.bound_parameters(archive)
    assert bound.name == "bindings"
    values = {p.name: (p.type, p.value) for p in bound.parameters}
    assert values["plant.seed"] == ("Integer", 5) and values["plant.x_obstacle"] == ("Real", 1.5)
    assert values["detector.mode"] == ("Integer", 1)
    assert values["detector.signature_file"] == ("String", "s.json")
    assert values["detector.use_accelerometer"] == ("Boolean", False)
    assert values["detector.k_feekf"] == ("Real", 4.5)
    assert [type(v) for _, v in values.values()] == [
        {"Real": float, "Integer": int, "Boolean": bool, "String": str}[t]
        for t, _ in values.values()]


@pytest.mark.parametrize("type_, text, value", [
    ("Real", "2.5", 2.5), ("Integer", "7", 7), ("Boolean", "true", True),
    ("Boolean", " TRUE ", True), ("Boolean", "1", True), ("Boolean", "false", False),
    ("Boolean", "0", False), ("String", "a b", "a b")])
def test_an_ssv_value_is_read_as_its_type(type_, text, value):
    got = ssp._typed(type_, text)
    assert got == value and type(got) is type(value)
