"""FEEKF detector: friction-estimating EKF, signatures, impact flags, and its FMU.

Modules
-------
params     default parameters (SI, gate's linear frame)
ekf        the FEEKF (closed-form pure-Python step) and the filterpy reference
signature  per-sample running statistics, thresholds, debounce, signature files
detector   the detector core run by the FMU (FEEKF + motor-side + inertial baselines)
variables  the FMU's variable table (single source of names, units, descriptions)
build      ``build_detector_fmu(dist_dir)``
synthetic  synthetic closings for tests (numpy; never imported by the FMU)
"""
__version__ = "0.1.0"
