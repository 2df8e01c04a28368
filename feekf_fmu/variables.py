"""The FeekfDetector FMU's variables: one table, from which the slave registers its
variables and the build writes units and descriptions into modelDescription.xml.

Each row: (name, type, causality, unit, description, default).  ``unit`` is the FMI unit
name (declared in :data:`system.build.units.UNITS` with SI base-unit exponents) or None for
Boolean, Integer counters and String.  Defaults come from :mod:`feekf_fmu.params`.
"""
from __future__ import annotations

from . import detector as _d
from . import params as _p
from .methods import METHODS as _METHODS

INPUT, OUTPUT, PARAMETER = "input", "output", "parameter"

VARIABLES = [
    # --- inputs (sampled once per doStep) ---
    ("i_m", "Real", INPUT, "A", "Measured motor current i_m", 0.0),
    ("omega_m", "Real", INPUT, "rad/s", "Measured motor speed omega_m (resolver)", 0.0),
    ("a_l", "Real", INPUT, "m/s2",
     "Measured leaf acceleration a_l, positive in the closing direction", 0.0),
    # --- parameters: model (eq. 1, 4, 5) ---
    ("K_t", "Real", PARAMETER, "N.m/A", "Motor torque constant, T_m = K_t*i_m", _p.K_T),
    ("tau", "Real", PARAMETER, "m/rad",
     "Transmission ratio, leaf speed = tau*omega_m (pinion radius / gear ratio)", _p.TAU),
    ("J", "Real", PARAMETER, "kg",
     "Equivalent mass in the linear frame, m_leaf + J_m/tau^2", _p.J),
    ("Ts", "Real", PARAMETER, "s", "Sampling time of the EKF (one doStep)", _p.TS),
    # --- parameters: covariances (eq. 8) ---
    ("Q_c", "Real", PARAMETER, "(N.s/m)2", "Process noise variance of c (Q11)", _p.Q_C),
    ("Q_omega_dot", "Real", PARAMETER, "m2/s4",
     "Process noise variance of the acceleration (Q22)", _p.Q_OMEGA_DOT),
    ("Q_omega", "Real", PARAMETER, "m2/s2",
     "Process noise variance of the speed (Q33)", _p.Q_OMEGA),
    ("R_omega_dot", "Real", PARAMETER, "m2/s4",
     "Measurement noise variance of the acceleration (R11); above the white noise "
     "because of coloured rolling vibration", _p.R_OMEGA_DOT),
    ("R_omega", "Real", PARAMETER, "m2/s2",
     "Measurement noise variance of the leaf speed (R22)", _p.R_OMEGA),
    ("Q_F", "Real", PARAMETER, "N2",
     "Process noise variance of the resisting force F_r of the force filter (its Q11; it shares "
     "Q22, Q33 and R with the FEEKF)", _p.Q_F),
    ("use_accelerometer", "Boolean", PARAMETER, None,
     "Use the accelerometer in the EKF and the inertial baseline", True),
    # --- parameters: signature and detection (section 4.3) ---
    *[(f"k_{m.name}", "Real", PARAMETER, "1",
       f"Threshold factor k of mean + k*std, {m.label} ({m.signal})", m.k) for m in _METHODS],
    ("debounce", "Integer", PARAMETER, None,
     "Consecutive samples over the threshold needed to raise a flag", _p.DEBOUNCE),
    ("std_window", "Integer", PARAMETER, None,
     "Half-width in samples of the window over which the signature variance is "
     "averaged", _p.STD_WINDOW),
    ("v_min", "Real", PARAMETER, "m/s",
     "Detection masked while the measured leaf speed is below v_min (every method but "
     + ", ".join(m.name for m in _METHODS if not m.speed_masked) + ")", _p.V_MIN),
    ("c_max", "Real", PARAMETER, "N.s/m",
     "Absolute limit on c used before the signature is armed", _d.C_MAX),
    ("F_max", "Real", PARAMETER, "N",
     "Absolute limit on the force filter's F_hat wherever the force signature has no threshold "
     "(before arming, past the samples it reaches)", _p.F_MAX),
    ("F_drive_min", "Real", PARAMETER, "N",
     "The drive is cut when its force |K_t*i_m/tau| falls below this while the leaf is slower "
     "than v_min; it pushes again when its force is this or more on two samples in a row",
     _p.F_DRIVE_MIN),
    ("cut_blanking", "Real", PARAMETER, "s",
     "The force method does not look at the samples of a cut of the drive (the force filter's "
     "transient on the cut) while the drive stays cut, for at most this long", _p.CUT_BLANKING),
    ("n_min", "Integer", PARAMETER, None,
     "Impact-free closings in the signature before detection is armed", _p.N_MIN),
    ("forgetting", "Real", PARAMETER, "1",
     "Forgetting factor of the signature running statistics (1: Welford)",
     _p.FORGETTING),
    ("signature_resolution", "Real", PARAMETER, "m",
     "Width of the signature's travel bins: samples are compared with the signature where the "
     "leaf is (the measured speed integrated)", _p.SIGNATURE_RESOLUTION),
    ("start_duration", "Real", PARAMETER, "s",
     "Start of a closing indexed by time, not travel (the drive's start and the speed ramp-up; "
     "longer while the leaf has not travelled one bin)", _p.START_DURATION),
    ("dwell_duration", "Real", PARAMETER, "s",
     "Longest standstill after motion indexed by the time since it began (the stop at the closed "
     "position)", _p.DWELL_DURATION),
    ("v_still", "Real", PARAMETER, "m/s",
     "Below this measured leaf speed a leaf that has not reached a new bin stands still",
     _p.V_STILL),
    ("offset_window", "Integer", PARAMETER, None,
     "Samples of the running-mean start of the estimate of the closing's own resisting-force "
     "offset from its signature, once the leaf moves (0: no offset estimate)", _p.OFFSET_WINDOW),
    ("offset_distance", "Real", PARAMETER, "m",
     "Travel constant of the offset estimate's low-pass after its window: it settles over this "
     "travel of the leaf, at any speed, and stands still with the leaf", _p.OFFSET_DISTANCE),
    ("offset_speed_floor", "Real", PARAMETER, "m/s",
     "In gusts, below this leaf speed (and above v_still) the offset estimate's low-pass runs at "
     f"this speed's gain, times gust_level/GUST_LEVEL_FULL ({_p.GUST_LEVEL_FULL:g}; at most 1): "
     "none in calm weather", _p.OFFSET_SPEED_FLOOR),
    ("offset_max", "Real", PARAMETER, "N", "Largest resisting-force offset the estimate accepts",
     _p.OFFSET_MAX),
    ("spread_time_constant", "Real", PARAMETER, "s",
     "Time constant of the low-pass of the closing's squared force residual in units of its "
     f"signature's std (the spread, {_p.SPREAD_CALM:g} at the start of the closing), while the "
     "leaf moves at v_min or more", _p.SPREAD_TIME_CONSTANT),
    ("force_band_max", "Real", PARAMETER, "1",
     "Largest factor on the force method's band (threshold - mean), "
     f"sqrt(spread/{_p.SPREAD_CALM:g}) where above 1 (1: no widening)", _p.FORCE_BAND_MAX),
    ("mode", "Integer", PARAMETER, None, _p.mode_description(), _p.MODE_LEARN),
    ("signature_file", "String", PARAMETER, None,
     "Signature file (JSON); relative paths are relative to the working directory; empty: "
     "learn and relearn modes write a temporary file, logged (detect modes need a file)",
     ""),
    # --- outputs ---
    ("c_hat", "Real", OUTPUT, "N.s/m", "FEEKF estimate of the global viscous coefficient c",
     _p.C0),
    ("F_hat", "Real", OUTPUT, "N",
     "Force filter's estimate of the resisting force F_r on the leaf (friction plus any contact)",
     _p.F0),
    ("travel", "Real", OUTPUT, "m",
     "Leaf travel since the start of the closing, the measured speed integrated (the "
     "signature's index)", 0.0),
    ("F_offset", "Real", OUTPUT, "N",
     "This closing's estimated extra resisting force (wind, cold, wear) against its signature, "
     "removed from every method before the comparison (c by F_offset/v, T_m by F_offset*tau)",
     0.0),
    ("force_band_factor", "Real", OUTPUT, "1",
     "Factor on the force method's band (threshold - mean) from this closing's measured spread: "
     "1 in calm weather, up to force_band_max in gusts", 1.0),
    ("gust_level", "Real", OUTPUT, "1",
     "How gusty this closing is: the mean square of the offset estimate's wander about its own "
     "low-pass (time constant spread_time_constant), in units of the signature's std, while the "
     "leaf moves at v_min or more; 0 at the start of the closing, near 0 in calm weather", 0.0),
    *[(f"threshold_{m.name}", "Real", OUTPUT, m.unit,
       f"Current {m.label} threshold mean + k*std on {m.signal}; 0 where armed_{m.name} is false",
       _p.THRESHOLD_UNARMED) for m in _METHODS],
    *[(f"impact_{m.name}", "Boolean", OUTPUT, None, f"Impact flag of the {m.label} method (latched)",
       False) for m in _METHODS],
    *[(f"t_detect_{m.name}", "Real", OUTPUT, "s",
       f"Time of the first {m.label} detection, -1 if none", -1.0) for m in _METHODS],
    ("sensor_fault", "Boolean", OUTPUT, None,
     "Sensor fault seen in this closing (latched; the closing is not learned)", False),
    ("n_closings", "Integer", OUTPUT, None,
     "Impact-free closings in the signature in use", 0),
    *[(f"armed_{m.name}", "Boolean", OUTPUT, None,
       f"threshold_{m.name} is the signature's threshold at this sample (false: none here; "
       f"the {m.label} method: {m.unarmed})", False) for m in _METHODS],
    ("signature_write_every", "Integer", PARAMETER, None,
     "Learn and detect-and-update modes: the signature file is written when this many merged "
     "closings are pending (1: after every one); the closings in between stay in this "
     "process's memory, where the next closing on the same file reads them", 1),
    # --- appended: what detect and update may learn (docs/learning.md) ---
    ("merge_residual_max", "Real", PARAMETER, "1",
     "Detect and update (mode 2): a method whose residual (signal - mean)/(threshold - mean) stays "
     "at or above this on debounce consecutive samples of a closing does not learn it (nor does "
     "a method that flagged it)", _p.MERGE_RESIDUAL_MAX),
    ("drift_step_max", "Real", PARAMETER, "1",
     "Detect and update (mode 2): largest move of the learned mean at an index per closing, in "
     "bands (threshold - mean) of the commissioned signature there", _p.DRIFT_STEP_MAX),
    ("drift_total_max", "Real", PARAMETER, "1",
     "Where the learned mean or threshold is more than this many commissioned bands from the "
     "commissioned one, the commissioned threshold applies, the index is not adapted and "
     "service is raised", _p.DRIFT_TOTAL_MAX),
    ("service", "Boolean", OUTPUT, None,
     "The learned signature has drifted beyond drift_total_max from the commissioned one "
     "somewhere: the commissioned threshold applies there and it is not adapted; a maintainer "
     "relearns (mode 3)", False),
    *[(f"service_{m.name}", "Boolean", OUTPUT, None,
       f"service for the {m.label} method alone: its learned signature has drifted beyond "
       f"drift_total_max somewhere (wire the maintenance call of the method wired to the stop)",
       False) for m in _METHODS],
]

#: The parameters the slave keeps (the signature file and the mode, which gives the Detector's
#: ``adapt``); every other parameter is a keyword of :class:`feekf_fmu.detector.Detector`, of
#: its own name but for those of DETECTOR_KEYWORDS and COVARIANCES.
SLAVE_PARAMETERS = ("mode", "signature_file", "signature_write_every")
DETECTOR_KEYWORDS = {"signature_resolution": "resolution"}
#: The parameters gathered, in this order, into the Detector's keywords Q and R.
COVARIANCES = {"Q": ("Q_c", "Q_omega_dot", "Q_omega"), "R": ("R_omega_dot", "R_omega")}

#: The native build's ModelData members of the per-method variables: elements of per-method
#: arrays indexed by the generated SIG_* enum (system/build/codegen.py maps each to its value reference).
C_MEMBERS = {f"{variable}_{m.name}": f"{member}[SIG_{m.name.upper()}]" for m in _METHODS
             for variable, member in (("k", "k_factor"), ("threshold", "threshold"),
                                      ("impact", "impact"), ("t_detect", "t_detect"),
                                      ("armed", "armed"), ("service", "service_method"))}

#: Per method, in the table's order: its outputs threshold_, armed_, impact_ and t_detect_, from
#: the Detector's lists threshold (NaN where none: a finite output and armed false), impact and
#: t_detect
METHOD_OUTPUTS = tuple((f"threshold_{m.name}", f"armed_{m.name}", f"impact_{m.name}",
                        f"t_detect_{m.name}") for m in _METHODS)

#: The other outputs, the Detector's attributes of the same name, copied after every step
DETECTOR_OUTPUTS = tuple(row[0] for row in VARIABLES if row[2] == OUTPUT
                         and row[0] not in {name for group in METHOD_OUTPUTS for name in group})

NAMES = [row[0] for row in VARIABLES]


def variable_table_markdown() -> str:
    """The table of docs/detector.md: every variable with its type, causality, unit and default."""
    lines = ["| name | type | causality | unit | default | description |", "|---|---|---|---|---|---|"]
    for name, type_, causality, unit, description, default in VARIABLES:
        lines.append(f"| `{name}` | {type_} | {causality} | {unit or ''} | {default} | {description} |")
    return "\n".join(lines) + "\n"
