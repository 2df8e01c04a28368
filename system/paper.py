"""The paper's figures the studies compare with: its activation times and its order of methods.

One module for them, below the campaign and the figures that both read them.
"""

from __future__ import annotations

from feekf_fmu.methods import NAMES

#: The paper's activation times [ms]: (mean, std), Tables 1 and 2.
PAPER = {
    "stiff": {"feekf": (34, 3), "inertial": (22, 3), "motor": (186, 20)},
    "soft": {"feekf": (66, 15), "inertial": (386, 6), "motor": (193, 8)},
}
#: The relative deviation from the paper's means a calibration aims at (docs/calibration.md).
PAPER_TOLERANCE = 0.30
#: The paper's order of the methods in its tables, then the methods it does not have.
TABLE_ORDER = (*PAPER["stiff"], *(m for m in NAMES if m not in PAPER["stiff"]))
