"""Ecos (PyPI ``ecospy``) as a third FMI host: GatePlant and each detector build coupled in Ecos
give, sample for sample, what fmpy gives under the project's master (system.simulation).

Ecos is a fixed-step Jacobi master that adds up its time in floating point (after 9 000 steps of
1 ms its clock is not exactly 9 s); both C FMUs follow it by their step rule, and the detection
time is the detector's sample count times Ts. GateSystem.ssp in Ecos: tests/test_ssp.py.
"""

import numpy as np
import pytest
from fmpy import read_model_description

from feekf_fmu import params
from system.scenario import Scenario
from system.simulation import PLANT_TO_DETECTOR, GateSystem
from system.ssp import load_ecospy

SCENARIO = Scenario(impact="stiff", x_obstacle=1.5, seed=21, stop_on="none", duration=9.0)
H = 1e-3  # s
CONVERT = {"Real": float, "Integer": int, "Boolean": bool, "String": str}


def _typed(fmu, instance, values):
    """Start values keyed ``instance::name`` with the Python type of their FMI type: Ecos's
    parameter set dispatches on the Python type."""
    types = {v.name: v.type for v in read_model_description(str(fmu)).modelVariables}
    return {f"{instance}::{k}": CONVERT[types[k]](v) for k, v in values.items()}


@pytest.fixture(scope="module")
def ecospy():
    return load_ecospy()


@pytest.mark.parametrize("build", ["native", "python"])
def test_plant_and_detector_in_ecos_equal_fmpy_sample_for_sample(ecospy, plant_fmu, build,
                                                                 request, tmp_path):
    """Both detector builds: the Python one runs inside this process's interpreter, loaded by
    Ecos's own FMI loader (its shim finds the Python C API already in the process)."""
    detector = request.getfixturevalue("native_fmu" if build == "native" else "detector_fmu")
    detector_values = {"mode": params.MODE_LEARN, "signature_file": str(tmp_path / "sig.json")}
    with GateSystem(plant_fmu, detector) as system:
        reference = system.run(SCENARIO, detector_values)
    n = len(reference) - 1

    ecospy.EcosLib.set_log_level("err")
    structure = ecospy.EcosSimulationStructure()
    structure.add_model("plant", str(plant_fmu))
    structure.add_model("detector", str(detector))
    for out, inp in PLANT_TO_DETECTOR.items():
        structure.make_real_connection(f"plant::{out}", f"detector::{inp}")
    structure.add_parameter_set("run", {
        **_typed(plant_fmu, "plant", SCENARIO.plant_start_values()),
        **_typed(detector, "detector", {**SCENARIO.detector, **detector_values})})
    sim = ecospy.EcosSimulation(structure=structure, step_size=H)
    try:
        assert sim.init(parameter_set="run"), ecospy.EcosLib.get_last_error()
        c_hat, x_leaf = np.empty(n), np.empty(n)
        for k in range(n):
            sim.step(1)
            c_hat[k] = sim.get_real("detector::c_hat")
            x_leaf[k] = sim.get_real("plant::x_leaf")
        t_ecos = sim.get_time()
        t_detect = {m: sim.get_real(f"detector::t_detect_{m}") for m in ("feekf", "motor")}
        sim.terminate()
    finally:
        sim.free()
        structure.free()

    assert t_ecos != n * H and abs(t_ecos - n * H) < 1e-9  # Ecos adds up its time
    # Ecos's detector output after step k is the verdict on sample k, as the master's row k;
    # its plant output after step k is the master's row k + 1.
    assert np.array_equal(c_hat, reference["c_hat"][:n])
    assert np.array_equal(x_leaf, reference["x_leaf"][1:])
    hits = np.flatnonzero(reference["impact_feekf"] > 0)
    assert hits.size and t_detect["feekf"] == reference["time"][hits[0]]
    assert t_detect["motor"] == -1.0 or t_detect["motor"] == reference["time"][
        np.flatnonzero(reference["impact_motor"] > 0)[0]]
