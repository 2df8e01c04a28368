"""The detection methods: the one table from which the detector's variables, its signature file,
the native build's enumeration and every campaign table are derived.

Each method compares one signal of the closing with its signature (mean + k*std per sample,
section 4.3) and raises ``impact_<name>``. Adding a method is a row here plus its signal (and
when it watches a sample) in :meth:`feekf_fmu.detector.Detector.step` and in the native build's
``detector_step``, and its docs: both builds keep their per-method values in arrays in this
table's order, and their variables follow (tests/test_new_kinds.py builds a fifth method).
"""
from __future__ import annotations

from dataclasses import dataclass

from . import params as _p


@dataclass(frozen=True)
class Method:
    """One detection method.

    Attributes
    ----------
    name : str
        Suffix of its FMU variables (``k_<name>``, ``impact_<name>``, ...) and its key in the
        signature file.
    label : str
        Its name in tables and plots.
    signal : str
        What is compared with the signature.
    unit : str
        Unit of the signal and of its threshold (an FMI unit of :mod:`system.build.units`).
    k : float
        Default threshold factor k of mean + k*std [-].
    speed_masked : bool
        Whether detection is masked below v_min (the methods whose signal is singular or
        meaningless at standstill).
    unarmed : str
        What the method does where its signature has no threshold (``armed_<name>`` false).
    """

    name: str
    label: str
    signal: str
    unit: str
    k: float
    speed_masked: bool = True
    unarmed: str = "it does not detect there"


METHODS: tuple[Method, ...] = (
    Method("feekf", "FEEKF", "the FEEKF's estimate c(k|k) of the global viscous coefficient",
           "N.s/m", _p.K_FEEKF,
           unarmed="with fewer than n_min closings learned it watches c against c_max, past them "
                   "it does not detect"),
    Method("motor", "Motor-side", "the motor torque T_m = K_t*i_m", "N.m", _p.K_MOTOR),
    Method("inertial", "Pure inertial", "the leaf deceleration -a_l", "m/s2", _p.K_INERTIAL),
    Method("force", "Force", "the force filter's estimate F_hat of the resisting force F_r", "N",
           _p.K_FORCE, speed_masked=False, unarmed="it watches F_hat against F_max there"),
)

LABELS: dict[str, str] = {m.name: m.label for m in METHODS}
#: A thin alias of the table's names for bench/ (bench/common.py, tune_signature.py,
#: learning_drift.py, world_changes.py), to go when those read ``METHODS``.
NAMES: tuple[str, ...] = tuple(m.name for m in METHODS)


def method(name: str) -> Method:
    """The method called `name` (KeyError naming the known ones otherwise)."""
    for m in METHODS:
        if m.name == name:
            return m
    raise KeyError(f"no detection method {name!r}; the methods are {', '.join(m.name for m in METHODS)}")
