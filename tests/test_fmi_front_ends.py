"""The FMI front ends after a failed call: the shim's and fmu_src/common's state machines, and
FMI 3 instantiation's refusals at their boundaries.

A failed fmi2Terminate (the learned signature cannot be written: a file stands where its folder was) must leave
the instance in the Error state, for the Python build (fmu_src/PythonShim/pyshim.c in front of
pythonfmu) and the native one (fmu_src/common): no step, no second terminate, the outputs still
readable, and fmi2Reset the way back. FMI 3 instantiation refuses requested intermediate
variables from the first one on, and accepts none.
"""
from __future__ import annotations

import ctypes
import shutil

import pytest

from feekf_fmu import params
from feekf_fmu.synthetic import simulate_closings
from system.fmu_host import FmuError, FmuHost


@pytest.fixture(scope="module")
def clean_closing():
    """One synthetic impact-free closing (i_meas, omega_meas, a_meas), 16 s."""
    return simulate_closings(1, seed=3).closing(0)


def _learn_into(host, closing, signature, until=None):
    i, w, a = closing
    host.start({"mode": params.MODE_LEARN, "signature_file": str(signature),
                "signature_write_every": 1})
    write, step = host.real_writer(["i_m", "omega_m", "a_l"]), host.stepper()
    n = len(i) if until is None else until
    for k in range(n):
        write((i[k], w[k], a[k]))
        step(k * params.TS, params.TS)
    return write, step, n


@pytest.mark.parametrize("build", ["detector_fmu", "native_fmu"], ids=["python", "native"])
def test_after_a_failed_terminate_no_step_is_accepted_until_reset(request, build, clean_closing,
                                                                  tmp_path):
    fmu = request.getfixturevalue(build)
    folder = tmp_path / "gone"
    folder.mkdir()
    with FmuHost(fmu, build) as host:
        write, step, n = _learn_into(host, clean_closing, folder / "sig.json")
        shutil.rmtree(folder)
        folder.write_text("a file where the signature's folder was")
        with pytest.raises(FmuError, match="fmi2Terminate failed: .*sig.json"):
            host.terminate()
        # the state is Error: a step is refused, and says why
        with pytest.raises(FmuError, match="fmi2DoStep .*failed: .*fmi2DoStep"):
            step(n * params.TS, params.TS)
        with pytest.raises(FmuError, match="fmi2Terminate failed"):
            host.terminate()
        host.get("n_closings")  # outputs stay readable in the Error state
        # fmi2Reset is the way back: the same closing learns into a folder that exists
        folder.unlink()
        folder.mkdir()
        _learn_into(host, clean_closing, folder / "sig.json", until=50)
        step(50 * params.TS, params.TS)


def _fmi3_instantiate(host, required):
    s = host.slave
    vrs = (ctypes.c_uint * max(len(required), 1))(*required)
    return s._functions["fmi3InstantiateCoSimulation"](
        b"boundary", s.guid.encode(), None, False, True, False, False,
        vrs if required else None, len(required), None, s.logMessage, s.intermediateUpdate)


@pytest.mark.parametrize("fmu3", ["plant_fmu3", "native_fmu3"])
@pytest.mark.parametrize("n_required", [0, 1, 2])
def test_fmi3_instantiation_refuses_any_requested_intermediate_variable(request, fmu3, n_required):
    with FmuHost(request.getfixturevalue(fmu3)) as host:
        outputs = [v.valueReference for v in host.model_description.modelVariables
                   if v.causality == "output"][:n_required]
        host._run_start = len(host.messages)
        instance = _fmi3_instantiate(host, outputs)
        if n_required == 0:
            assert instance, host.messages[host._run_start:]
            host.slave._functions["fmi3FreeInstance"](instance)
        else:
            assert not instance, f"{n_required} intermediate variables accepted"
            assert "intermediate variables requested" in host.last_error()


@pytest.mark.parametrize("build", ["detector_fmu", "native_fmu"], ids=["python", "native"])
def test_a_failed_terminate_reports_no_closing_learned(request, build, clean_closing, tmp_path):
    folder = tmp_path / "gone"
    folder.mkdir()
    with FmuHost(request.getfixturevalue(build), build) as host:
        _learn_into(host, clean_closing, folder / "sig.json")
        shutil.rmtree(folder)
        folder.write_text("a file where the signature's folder was")
        with pytest.raises(FmuError):
            host.terminate()
        assert host.get("n_closings") == 0
