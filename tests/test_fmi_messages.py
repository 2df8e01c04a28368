"""A refused call names the variable, in both detector builds and in the same words.

The Python build's binary is the shim (fmu_src/PythonShim/pyshim.c): its argument checks read the
variable table from resources/pyshim.txt (system/build/shim.py), names included, so a host is told
"parameter mode is fixed after initialization", as by the native build (fmu_src/common/fmu_core.c),
not "parameter 37". Each fault goes through fmpy to both FMI 2.0 builds; the message the host's
logger gets is asserted to name the variable and to be the same for both. The FMI 3.0 native build
names it too (the core is shared); the pythonfmu build has no FMI 3.0 version.
"""
from __future__ import annotations

import ctypes
import zipfile

import pytest

from system.build.shim import ShimError, shim_config
from system.fmu_host import FmuError, FmuHost

BUILDS = ("detector_fmu", "native_fmu")


def _refusal(fmu, fault) -> str:
    """The Error message `fault(host)` gets from the FMU `fmu` (the call must fail)."""
    with FmuHost(fmu) as host:
        with pytest.raises(Exception):
            fault(host)
        message = host.last_error()
    assert message, "refused without a message"
    return message


def _fixed_parameter(host):
    host.start({})
    host.set(mode=1)


def _an_output(host):
    host.start({})
    host.set(c_hat=1.0)


def _wrong_type(host):
    host.start({})
    host.slave.setReal([host.vr["mode"]], [1.0])  # mode is an Integer


def _out_of_range(host):
    host.start({"mode": 7})


FAULTS = {
    "parameter set after initialisation": (
        _fixed_parameter, "fmi2SetInteger: parameter mode is fixed after initialization"),
    "output set": (_an_output, "fmi2SetReal: c_hat is an output and cannot be set"),
    "Integer set as a Real": (_wrong_type, "for this type (mode has another type)"),
    "parameter out of range": (_out_of_range, "parameter mode=7 is not 0 (learn)"),
}


@pytest.mark.parametrize("fault", FAULTS)
def test_a_refused_value_names_the_variable_in_both_builds_alike(request, fault):
    act, expected = FAULTS[fault]
    messages = {build: _refusal(request.getfixturevalue(build), act) for build in BUILDS}
    for build, message in messages.items():
        assert expected in message, f"{build}: {message}"
    assert messages["detector_fmu"] == messages["native_fmu"]


@pytest.mark.parametrize("build", BUILDS)
def test_an_unknown_value_reference_is_reported_as_a_number(request, build):
    def fault(host):
        host.start({})
        host.slave.getReal([100000])
    assert _refusal(request.getfixturevalue(build), fault).endswith(
        "fmi2GetReal: unknown value reference 100000 for this type")


def test_the_shim_configuration_carries_every_variables_name(detector_fmu):
    with FmuHost(detector_fmu) as host:
        names = {vr: name for name, vr in host.vr.items()}
    with zipfile.ZipFile(detector_fmu) as zf:
        text = zf.read("resources/pyshim.txt").decode()
    lines = [line.split("=", 1)[1].split() for line in text.splitlines()
             if line.startswith("variable=")]
    assert {int(vr): name for vr, _, _, _, name in lines} == names


def test_the_shim_configuration_refuses_a_name_it_could_not_read():
    md = ('<fmiModelDescription guid="{g}"><ModelVariables><ScalarVariable name="a b" '
          'valueReference="0" causality="input"><Real/></ScalarVariable></ModelVariables>'
          '</fmiModelDescription>').encode()
    with pytest.raises(ShimError, match="'a b'"):
        shim_config(md, "slave.so")


def test_the_fmi3_native_build_names_the_variable_of_a_mistyped_reference(native_fmu3):
    with FmuHost(native_fmu3) as host:
        host.start({})
        vr = (ctypes.c_uint * 1)(host.vr["mode"])
        f = host.slave._functions["fmi3SetFloat64"]
        assert f(host.slave.component, vr, 1, (ctypes.c_double * 1)(1.0), 1) > 1
        assert host.last_error() == ("fmi3SetFloat64: unknown value reference "
                                     f"{host.vr['mode']} for this type (mode has another type)")
        with pytest.raises(FmuError, match="fmi3SetInt32: parameter mode is fixed after"):
            host.set(mode=1)
