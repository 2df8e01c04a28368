"""The short synthetic closings of the detector FMU tests (tests/test_detector_fmu.py,
tests/test_signature_store.py), and a signature learned from them through the FMU.

Not a test module: the tests import it (pytest puts tests/ on the path).
"""
from __future__ import annotations

import pytest

from feekf_fmu import params
from feekf_fmu.synthetic import simulate_closings
from system.detector_host import DetectorHost

DURATION = 4.0      # short synthetic closings keep the FMU tests fast [s]
STROKE = 0.7        # [m]
X_OBSTACLE = 0.4    # [m]
#: threshold factors for the synthetic stand-in plant (see test_detector_signature.py)
SYNTHETIC_K = dict(k_feekf=4.5, k_inertial=4.5)
LEARN_SEED = 40     # the seed of the closings every learned signature of these tests comes from


def short_closings(n: int, seed: int, **kwargs):
    """`n` synthetic closings of DURATION over STROKE (feekf_fmu.synthetic.simulate_closings;
    `kwargs` as there, e.g. an obstacle)."""
    return simulate_closings(n, seed=seed, duration=DURATION, stroke=STROKE, **kwargs)


def short_hit(seed: int, obstacle: str = "stiff"):
    """One short closing with an obstacle of kind `obstacle` at X_OBSTACLE."""
    return short_closings(1, seed, obstacle=obstacle, x_obstacle=X_OBSTACLE)


def host_fixture(fmu_fixture: str, name: str):
    """A module fixture: one DetectorHost called `name` on the FMU the fixture `fmu_fixture`
    gives, closed after the module."""

    @pytest.fixture(scope="module")
    def host(request):
        with DetectorHost(request.getfixturevalue(fmu_fixture), name) as h:
            yield h

    return host


def learn(host, folder, **values):
    """Learns N_MIN short closings (seed LEARN_SEED) into ``folder/signature.json`` through the
    detector FMU's `host`, with the parameters `values`.

    Returns
    -------
    path, closings, list of dict
        The signature file, the closings, and the FMU's outputs after each.
    """
    path = folder / "signature.json"
    closings = short_closings(params.N_MIN, LEARN_SEED)
    return path, closings, [host.run_closing(*closings.closing(j), mode=params.MODE_LEARN,
                                             signature_file=str(path), **values)
                            for j in range(params.N_MIN)]
