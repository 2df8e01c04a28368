"""The units of every FMU variable of the project, with their SI base-unit exponents.

One table for the plant and both detector builds: every model description's UnitDefinitions are
written from it by system/build/codegen.py (the pythonfmu build's too, system/build/python_fmu.py);
the build reads it, the FMUs carry only what it wrote. Unit names
follow FMI: ``N.m`` for newton metre, ``m/s2`` for m/s^2, ``1`` for dimensionless.
"""
from __future__ import annotations

UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "A": {"A": 1},
    "rad": {"rad": 1},
    "Hz": {"s": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/A": {"kg": 1, "m": 2, "s": -2, "A": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "m/rad": {"m": 1, "rad": -1},
    "A.s/rad": {"A": 1, "s": 1, "rad": -1},
    "A/rad": {"A": 1, "rad": -1},
    "(N.s/m)2": {"kg": 2, "s": -2},
    "N2": {"kg": 2, "m": 2, "s": -4},
    "m2/s4": {"m": 2, "s": -4},
    "m2/s2": {"m": 2, "s": -2},
    "m2": {"m": 2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
}
