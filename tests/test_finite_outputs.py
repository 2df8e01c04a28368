"""No detector output is ever non-finite, in either build: where a method has no threshold at a
sample (no signature yet, or past the samples n_min closings reached) its threshold output reads
params.THRESHOLD_UNARMED and its armed_<method> output is false. Hosts such as OMSimulator
reject NaN outputs (the fuzzing of the FMI interface)."""

import math

import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.synthetic import simulate_closings
from feekf_fmu.variables import METHOD_OUTPUTS
from system.fmu_host import FmuHost

DURATION = 3.0   # s, the learned closings; the detected one runs 1 s longer
STROKE = 0.5     # m
TS = params.TS


def _closing(host: FmuHost, traces, values: dict):
    """Runs one closing through fmpy; every Real output and every armed output at every step."""
    host.start(values)
    reals = [v.name for v in host.variables.values()
             if v.causality == "output" and v.type == "Real"]
    armed_names = [armed for _, armed, _, _ in METHOD_OUTPUTS]
    write, step = host.real_writer(["i_m", "omega_m", "a_l"]), host.stepper()
    read_real, read_armed = host.real_reader(reals), host.boolean_reader(armed_names)
    n = len(traces[0])
    out = {name: np.empty(n) for name in reals + armed_names}
    for k in range(n):
        write((traces[0][k], traces[1][k], traces[2][k]))
        step(k * TS, TS)
        for name, value in zip(reals, read_real()):
            out[name][k] = value
        for name, value in zip(armed_names, read_armed()):
            out[name][k] = value
    host.terminate()
    return reals, out


@pytest.mark.parametrize("build", ["native", "pythonfmu"])
def test_outputs_are_finite_and_armed_says_where_the_threshold_is_the_signatures(
        build, native_fmu, detector_fmu, tmp_path):
    fmu = native_fmu if build == "native" else detector_fmu
    sig = tmp_path / "signature.json"
    learn = simulate_closings(params.N_MIN, seed=60, duration=DURATION, stroke=STROKE)
    longer = simulate_closings(1, seed=61, duration=DURATION + 1.0, stroke=STROKE)
    n_sig = round(DURATION / TS)
    with FmuHost(fmu, build) as host:
        for j in range(params.N_MIN):
            reals, out = _closing(host, learn.closing(j),
                                  {"mode": params.MODE_LEARN, "signature_file": str(sig)})
            for name in reals:
                assert np.isfinite(out[name]).all(), (j, name)
            for threshold, armed, _, _ in METHOD_OUTPUTS:
                # while learning the signature has fewer than n_min closings: never armed
                assert not out[armed].any() and (out[threshold] == params.THRESHOLD_UNARMED).all()
        reals, out = _closing(host, longer.closing(0),
                              {"mode": params.MODE_DETECT, "signature_file": str(sig)})
    for name in reals:
        assert np.isfinite(out[name]).all(), name
    for threshold, armed, _, _ in METHOD_OUTPUTS:
        a = out[armed] > 0.5
        assert a[:n_sig].any(), armed
        assert not a[n_sig:].any(), armed  # past the signature's end: no threshold
        assert (out[threshold][~a] == params.THRESHOLD_UNARMED).all()
        assert (out[threshold][a] != params.THRESHOLD_UNARMED).all()
    assert out["armed_feekf"][: n_sig].mean() > 0.5
    assert math.isfinite(out["c_hat"][-1])
