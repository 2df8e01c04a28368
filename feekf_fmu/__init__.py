"""FEEKF detector: friction-estimating EKF, signatures, impact flags: the Python sources that the
FMU FeekfDetector.fmu carries (built by system/build/python_fmu.py).

Modules
-------
params     default parameters (SI, gate's linear frame)
ekf        the FEEKF (closed-form pure-Python step) and the filterpy reference
signature  per-sample running statistics, thresholds, debounce, signature files
detector   the detector core run by the FMU (FEEKF + motor-side + inertial baselines)
variables  the FMU's variable table (single source of names, units, descriptions)
synthetic  synthetic closings for tests (numpy; left out of the FMU)
"""
__version__ = "0.1.0"
