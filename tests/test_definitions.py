"""One fact, one place: the facts that cross Python and C, or the plant and the detector, are
defined once and the other places are derived from them or checked against them here."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from feekf_fmu import params, variables
from feekf_fmu.detector import Detector
from system import plant, reliability, scenario, simulation
from system.build.models import generate_detector_params_h
from system.scenario import Scenario, ScenarioError
from feekf_fmu.methods import NAMES


NATIVE = Path(__file__).resolve().parent.parent / "fmu_src" / "FeekfDetectorNative"


def test_every_module_reads_its_methods_from_the_method_table():
    assert list(simulation.FLAGS) == list(NAMES)
    # one export of the table (feekf_fmu.methods: METHODS, and its NAMES and LABELS): no module
    # derives or re-exports a list of the methods of its own
    repo = Path(__file__).resolve().parent.parent
    derived = re.compile(r"tuple\(m\.name for m in|\b(DETECTORS|SIGNALS|METHOD_NAMES)\s*=")
    offenders = [f"{path.relative_to(repo)}:{n}" for folder in ("feekf_fmu", "system", "bench", "tests")
                 for path in sorted((repo / folder).rglob("*.py")) if path.name != "methods.py"
                 for n, line in enumerate(path.read_text().splitlines(), 1) if derived.search(line)]
    assert not offenders, offenders
    for method in NAMES:
        for output in (f"impact_{method}", f"threshold_{method}", f"t_detect_{method}"):
            assert output in variables.NAMES, output


def test_the_native_build_takes_its_methods_from_the_method_table():
    from system.build.models import generate_detector_params_h

    header = generate_detector_params_h()
    enum = re.search(r"enum \{ ([^}]*)\};", header).group(1)
    assert [e.strip() for e in enum.split(",")][:-1] == [f"SIG_{m.upper()}" for m in NAMES]
    names = re.search(r"FEEKF_SIGNAL_NAMES \{([^}]*)\}", header)
    assert [n.strip().strip('"') for n in names.group(1).split(",")] == list(NAMES)
    for source in NATIVE.glob("*.[ch]"):  # no list of its own
        assert not re.search(r'"(feekf|motor|inertial|force)"', source.read_text()), source.name


def test_modes_are_one_enumeration():
    assert [int(m) for m in params.Mode] == [0, 1, 2, 3]
    assert (params.MODE_LEARN, params.MODE_DETECT, params.MODE_DETECT_AND_UPDATE,
            params.MODE_RELEARN) == tuple(params.Mode)
    mode = next(v for v in variables.VARIABLES if v[0] == "mode")
    assert mode[-1] == params.Mode.LEARN
    # both builds name the modes from the enumeration in their error message
    assert params.mode_choices() == "0 (learn), 1 (detect), 2 (detect and update) or 3 (relearn)"
    assert f'#define FEEKF_MODE_COUNT {len(params.Mode)} ' in generate_detector_params_h()


def test_the_detector_defaults_are_the_plants_drive():
    """K_t, tau and J of the detector's model are the plant's own, in the one linear frame."""
    assert params.K_T == plant.DEFAULTS["K_t"]
    assert params.TAU == pytest.approx(plant.transmission_ratio(), rel=1e-12)
    assert params.J == pytest.approx(plant.equivalent_mass(), rel=1e-12)
    assert params.TS == plant.DEFAULTS["Ts"]


def test_scenario_detector_keys_are_detector_parameters():
    with pytest.raises(ScenarioError, match=r"\[detector\] k_feek is not a FeekfDetector parameter"):
        Scenario(detector={"k_feek": 3.0})
    with pytest.raises(ScenarioError, match=r"\[detector\] c_hat is not a FeekfDetector parameter"):
        Scenario(detector={"c_hat": 3.0})
    Scenario(detector={"k_feekf": 3.0, "mode": params.Mode.DETECT})


def test_the_plants_enumerations_reach_its_c_source_generated():
    """obstacle and fault_kind values are defined in system/plant.py; model.c reads the generated
    header, and no bare number stands for a kind."""
    header = plant.plant_params_h()
    for prefix, table in (("OBSTACLE", plant.OBSTACLES), ("FAULT", plant.FAULTS)):
        for name, value in table.items():
            assert f"{prefix}_{name.upper()} = {value}," in header
        assert f"{prefix}_KINDS = {len(table)}" in header
    source = (NATIVE.parent / "GatePlant" / "model.c").read_text()
    assert not re.search(r"\b(obstacle|fault_kind)\s*[=!]=\s*\d", source)
    assert not re.search(r"\bcase\s+\d", source)
    assert scenario.IMPACTS == plant.OBSTACLES


def test_every_unit_of_every_fmu_variable_is_in_the_one_unit_table():
    from system.build.units import UNITS

    used = {v.unit for v in (*plant.PARAMETERS, *plant.INPUTS, *plant.OUTPUTS) if v.unit}
    used |= {row[3] for row in variables.VARIABLES if row[3]}
    assert used <= set(UNITS), sorted(used - set(UNITS))


def test_the_impact_kinds_are_the_plants_obstacle_kinds_everywhere():
    """A new obstacle kind is a row of plant.OBSTACLES (and its force law in model.c): the
    campaign's phases, the sweep's and the envelope's obstacles follow from IMPACT_KINDS."""
    from system import campaign, envelope

    assert plant.IMPACT_KINDS == tuple(k for k in plant.OBSTACLES if k != "none")
    assert campaign.IMPACT_PHASES[:len(plant.IMPACT_KINDS)] == plant.IMPACT_KINDS
    assert envelope.OBSTACLES == plant.IMPACT_KINDS
    assert reliability.chain_phases(reliability.ReliabilityConfig(learn=1, free=1, impacts=2)) == [
        "learn", "free", *(kind for kind in plant.IMPACT_KINDS for _ in range(2))]
    for name in ("campaign", "sweep", "envelope", "plots", "reliability"):
        source = (NATIVE.parent.parent / "system" / f"{name}.py").read_text()
        assert not re.search(r'\(\s*"stiff",\s*"soft"\s*\)', source), name


def test_no_hand_list_of_the_methods_parameters():
    """k_<method> and the per-method outputs come from feekf_fmu.methods, not a list by hand."""
    from system import sweep

    assert sweep.DETECTION_ONLY[:len(NAMES)] == tuple(f"k_{m}" for m in NAMES)
    # the Python detector takes one k_<name> per method of the table, and no other
    ks = {m: 1.0 + i for i, m in enumerate(NAMES)}
    assert Detector(**{f"k_{m}": k for m, k in ks.items()}).k_factors == ks
    with pytest.raises(TypeError, match="k_bogus"):
        Detector(k_bogus=1.0)
    for source in (NATIVE.parent.parent / "system").glob("*.py"):
        assert not re.search(r'"k_feekf",\s*"k_motor"', source.read_text()), source.name
