"""The gate plant's variables: the one source of truth for names, units, defaults and value references.

Everything else is derived from the table in this module: the FMU's ``modelDescription.xml``, the C
variable table compiled into the FMU (``variables.c``, generated at build time), the parameter table
in ``docs/plant.md`` and the Python wrappers.

Reference frame
---------------
The gate's linear frame. ``x`` is the leaf's travel from the open position, positive in the closing
direction; speeds and accelerations are positive while closing. Forces are positive when they push
the leaf towards the closed position, so friction and the obstacle's contact force act with negative
sign on a closing leaf. Motor quantities are referred to this frame with the transmission ratio

    tau = r_pinion / gear_ratio   [m/rad],   v = tau * omega_m,   F_drive = efficiency * T_m / tau.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

MODEL_IDENTIFIER = "GatePlant"

Causality = Literal["parameter", "input", "output"]
VarType = Literal["Real", "Integer", "Boolean"]


@dataclass(frozen=True)
class Variable:
    """One FMI variable of the plant: a field of the C ``ModelData`` struct of the same name."""

    name: str
    type: VarType
    causality: Causality
    unit: str
    start: float | int | bool | None
    description: str
    source: str = ""  # where a parameter's default comes from

    @property
    def variability(self) -> str:
        if self.causality == "parameter":
            return "fixed"
        if self.type == "Real":
            return "continuous"
        return "discrete"


def _p(name, unit, start, description, source="", type_: VarType = "Real"):
    return Variable(name, type_, "parameter", unit, start, description, source)


def _out(name, unit, description, type_: VarType = "Real"):
    return Variable(name, type_, "output", unit, None, description)


# Obstacle kinds, the values of the `obstacle` parameter.
OBSTACLE_NONE, OBSTACLE_STIFF, OBSTACLE_SOFT = 0, 1, 2

# Injected sensor faults, the values of the `fault_kind` parameter (FAULT_* in model.h).
FAULTS = {"none": 0, "accel_dropout": 1, "accel_stuck": 2, "accel_saturation": 3,
          "current_spikes": 4, "resolver_glitch": 5, "lost_sample": 6}
FAULT_NONE = FAULTS["none"]

#: Plant parameters. The controller gains Kp, Ki have no default here: build_fmu.py writes the
#: python-control design (system.controller.design_speed_controller) into the FMU as their start.
PARAMETERS: tuple[Variable, ...] = (
    # --- mechanics -------------------------------------------------------------------------
    _p("m_leaf", "kg", 620.0, "Mass of the gate leaf", "paper, section 5"),
    _p("J_motor", "kg.m2", 1.0e-4,
       "Rotor plus gearbox-input inertia on the motor shaft; reflected mass J_motor/tau^2",
       "catalogue value for a 400 W brushless servo motor with gearhead"),
    _p("r_pinion", "m", 0.03, "Pitch radius of the rack pinion", "module-4 pinion, 15 teeth"),
    _p("gear_ratio", "1", 30.0, "Gearbox reduction ratio (motor speed / pinion speed)",
       "typical worm/helical gearhead of sliding-gate operators"),
    _p("efficiency", "1", 0.85, "Gearbox and rack efficiency applied to the drive force",
       "helical gearhead, catalogue"),
    _p("K_t", "N.m/A", 0.12, "Motor torque constant, T_m = K_t * i (eq. 1)",
       "24 V brushless motor, catalogue"),
    _p("rigid_drivetrain", "", False,
       "true: motor and leaf rigidly coupled (one mass); false: two-mass model", type_="Boolean"),
    _p("k_drive", "N/m", 2.0e6,
       "Drivetrain stiffness (gearbox, shaft, rack and pinion) in the linear frame",
       "gives a 24 Hz drivetrain mode, as measured on gate operators"),
    _p("d_drive", "N.s/m", 3000.0, "Drivetrain damping in the linear frame",
       "damping ratio about 0.1 of the drivetrain mode"),
    # --- resistances ---------------------------------------------------------------------------
    _p("mu_roll", "1", 0.015, "Rolling friction coefficient of the leaf on its wheels (Coulomb)",
       "steel wheels on a steel rail, 0.01-0.02"),
    _p("b_leaf", "N.s/m", 100.0, "Viscous friction of the leaf (wheel bearings, guide rollers)"),
    _p("b_motor", "N.s/m", 50.0,
       "Viscous loss of motor and gearbox (oil churning), referred to the linear frame"),
    _p("v_coulomb", "m/s", 1.0e-3,
       "Speed below which Coulomb friction is smoothed (tanh) for the integrator"),
    _p("ripple_amplitude", "1", 0.1,
       "Relative amplitude of the position-dependent ripple of the rail friction"),
    _p("ripple_wavelength", "m", 0.5, "Wavelength of the rail friction ripple (rail joints)"),
    _p("mass_variation", "1", 0.01,
       "Relative standard deviation of the leaf mass from closing to closing (drawn from seed)"),
    _p("friction_variation", "1", 0.05,
       "Relative standard deviation of the rolling and viscous friction from closing to closing "
       "(drawn from seed)"),
    # --- closing profile -----------------------------------------------------------------------
    _p("stroke", "m", 3.0, "Travel from the open to the closed position"),
    _p("v_max", "m/s", 0.2, "Cruise speed of the closing", "paper: 12 m/min maximum speed"),
    _p("t_ramp", "s", 0.5, "Duration of the speed ramp-up from rest to v_max"),
    _p("a_decel", "m/s2", 0.05,
       "Deceleration of the ramp-down, v_ref = sqrt(2*a_decel*remaining travel)",
       "gives a 0.4 m slow-down zone before the closed position"),
    _p("v_creep", "m/s", 0.01, "Minimum speed of the ramp-down until the closed position"),
    # --- drive electronics ---------------------------------------------------------------------
    _p("Ts", "s", 1.0e-3, "Sample time of controller and sensors; the model integrates at Ts/10"),
    _p("Kp", "A.s/rad", None, "Proportional gain of the speed PI controller (on motor speed)",
       "designed by system.controller.design_speed_controller at build time"),
    _p("Ki", "A/rad", None, "Integral gain of the speed PI controller (on motor speed)",
       "designed by system.controller.design_speed_controller at build time"),
    _p("i_max", "A", 12.0, "Current limit of the drive"),
    _p("T_current", "s", 5.0e-4, "Time constant of the inner current loop (first-order lag)"),
    _p("speed_slew_limit", "rad/s2", 2.0e4,
       "Plausibility limit of the drive's speed feedback: a sample of omega_meas that jumps by "
       "more than speed_slew_limit*Ts from the value the controller used last and from each of "
       "the two previous samples is ignored for that sample (a resolver glitch); 0 disables",
       "Twice the largest jump of omega_meas measured in impact-free closings and stiff and "
       "soft impacts, 9.6 rad/s per sample at crossovers of 5-60 rad/s with and without the stop "
       "(bench/measure_speed_slew.py, docs/generated/speed_slew.md)"),
    # --- sensors ---------------------------------------------------------------------------------
    _p("noise_enabled", "", True,
       "false switches every random source off (sensor noise and rolling vibration)",
       type_="Boolean"),
    _p("seed", "", 1, "Seed of every random source of the plant", type_="Integer"),
    _p("sigma_current", "A", 0.05, "Standard deviation of the current measurement noise"),
    _p("resolver_bits", "", 12,
       "Resolution of the resolver angle per motor revolution; 0 means an ideal resolver",
       type_="Integer"),
    _p("sigma_speed", "rad/s", 0.2, "Standard deviation of the resolver speed noise"),
    _p("sigma_accel", "m/s2", 0.02, "Standard deviation of the accelerometer white noise"),
    _p("vibration_rms", "m/s2", 0.1, "RMS of the rolling vibration on the leaf at v_max"),
    _p("vibration_frequency", "Hz", 25.0, "Centre frequency of the rolling vibration"),
    _p("vibration_damping", "1", 0.2, "Damping ratio of the rolling vibration resonance"),
    # --- obstacle --------------------------------------------------------------------------------
    _p("obstacle", "", OBSTACLE_NONE, "Obstacle kind: 0 none, 1 stiff, 2 soft", type_="Integer"),
    _p("x_obstacle", "m", 1.5, "Position of the obstacle's face along the travel"),
    _p("k_stiff", "N/m", 5.0e5, "Stiffness of the load cell (stiff obstacle and rigid stop)",
       "paper, section 4.2: 500 N/mm, approximates a human cranium"),
    _p("d_stiff", "N.s/m", 500.0, "Damping of the load cell contact"),
    _p("k_bumper", "N/m", 2.0e4, "Stiffness of the rubber bumper (soft obstacle)",
       "EN 12453 test bodies use soft elements of 25 N/mm and less"),
    _p("bumper_travel", "m", 0.03, "Travel of the bumper before the rigid stop"),
    _p("d_bumper", "N.s/m", 300.0, "Damping of the rubber bumper"),
    # --- reaction to the stop input ----------------------------------------------------------------
    _p("stop_decel", "m/s2", 2.0, "Deceleration of the speed reference after a stop request"),
    _p("reverse_enabled", "", True,
       "Reverse after a stop request (UL 325 Type A: reversal within 2 s)", type_="Boolean"),
    _p("reverse_delay", "s", 0.3, "Delay from the stop request to the start of the reversal"),
    _p("reverse_speed", "m/s", 0.1, "Speed of the reversal"),
    _p("reverse_distance", "m", 0.2, "Travel of the reversal, after which the drive is switched off"),
    # --- injected sensor faults (docs/reliability.md); none draws a random number ----------------
    _p("fault_kind", "", FAULT_NONE,
       "Injected sensor fault: 0 none, 1 accelerometer dropout (a_meas = 0), 2 accelerometer "
       "stuck (a_meas frozen), 3 accelerometer saturation (a_meas clipped to +-accel_range), "
       "4 current spikes (i_meas + current_spike), 5 resolver glitch (angle jump of "
       "resolver_glitch at fault_time, kept), 6 lost sample (every sensor output holds its "
       "previous value for one sample)", type_="Integer"),
    _p("fault_time", "s", 5.0, "Start of the fault window (first sample at or after it)"),
    _p("fault_duration", "s", 1.0,
       "Length of the fault window (dropout, stuck, saturation, spikes, lost samples)"),
    _p("fault_period", "s", 0.0,
       "Spikes and lost samples repeat every fault_period in the window; 0: one event at "
       "fault_time"),
    _p("accel_range", "m/s2", 2.0, "Saturation limit of the accelerometer under fault 3"),
    _p("current_spike", "A", 20.0, "Amplitude of a current spike on i_meas under fault 4"),
    _p("resolver_glitch", "rad", 0.5, "Jump of the measured resolver angle under fault 5"),
)

INPUTS: tuple[Variable, ...] = (
    Variable("stop", "Boolean", "input", "", False,
             "Stop request from a detector; latched until reset"),
)

OUTPUTS: tuple[Variable, ...] = (
    _out("i_meas", "A", "Measured motor current (sampled at Ts)"),
    _out("omega_meas", "rad/s", "Motor speed derived from the resolver (sampled at Ts)"),
    _out("a_meas", "m/s2", "Longitudinal acceleration measured on the leaf (sampled at Ts)"),
    _out("x_meas", "m", "Leaf position from the resolver angle (sampled at Ts)"),
    _out("x_leaf", "m", "True leaf position"),
    _out("v_true", "m/s", "True leaf speed"),
    _out("a_true", "m/s2", "True leaf acceleration"),
    _out("omega_true", "rad/s", "True motor speed"),
    _out("F_contact", "N", "Contact force on the obstacle (the load cell), >= 0"),
    _out("v_ref", "m/s", "Speed reference of the controller"),
    _out("i_cmd", "A", "Current command of the speed controller, after the current limit"),
    _out("T_cmd", "N.m", "Torque command, K_t * i_cmd"),
    _out("m_leaf_actual", "kg", "Leaf mass of this closing (with per-closing variation)"),
    _out("friction_factor", "1", "Friction multiplier of this closing (per-closing variation)"),
    _out("closed", "", "The leaf has reached the closed position", type_="Boolean"),
    _out("stopped", "", "A stop request has been received", type_="Boolean"),
)

VARIABLES: tuple[Variable, ...] = PARAMETERS + INPUTS + OUTPUTS

#: Value references: the position in VARIABLES, per type, as in the Reference FMUs' enum.
VALUE_REFERENCES: dict[str, int] = {v.name: i for i, v in enumerate(VARIABLES)}

DEFAULTS: dict[str, float | int | bool] = {v.name: v.start for v in PARAMETERS}


def variable(name: str) -> Variable:
    """The plant variable called `name` (KeyError naming it if there is none)."""
    for v in VARIABLES:
        if v.name == name:
            return v
    raise KeyError(f"GatePlant has no variable {name!r}")


def transmission_ratio(params: dict | None = None) -> float:
    """tau = r_pinion / gear_ratio [m/rad]: leaf speed per motor speed."""
    p = {**DEFAULTS, **(params or {})}
    return p["r_pinion"] / p["gear_ratio"]


def equivalent_mass(params: dict | None = None) -> float:
    """J = m_leaf + J_motor / tau^2 [kg]: the rigid-body inertia in the linear frame (the paper's J)."""
    p = {**DEFAULTS, **(params or {})}
    tau = transmission_ratio(p)
    return p["m_leaf"] + p["J_motor"] / tau**2


def closing_time(params: dict | None = None) -> float:
    """An upper bound on the duration of an impact-free closing of the speed profile [s].

    The ramp-up, the travel at v_max, the extra time of the ramp-down sqrt(2*a_decel*remaining)
    (v_max / (2*a_decel)) and of the creep at v_creep at its end, plus 2 s for the controller's lag
    and the friction spread. 19.6 s on defaults (the closing takes 17.3 s).
    """
    p = {**DEFAULTS, **(params or {})}
    v, a = p["v_max"], p["a_decel"]
    creep = min(p["v_creep"] ** 2 / (2 * a), p["stroke"]) / p["v_creep"]
    return p["t_ramp"] + p["stroke"] / v + v / (2 * a) + creep + 2.0


def variable_table_markdown(start_overrides: dict | None = None) -> str:
    """The Markdown table of docs/plant.md, generated from this module (a test keeps them equal).

    Parameters
    ----------
    start_overrides : dict, optional
        Start values that replace the table's, e.g. the designed controller gains.
    """
    overrides = start_overrides or {}
    rows = ["| name | causality | type | unit | default | description | source |",
            "|---|---|---|---|---|---|---|"]
    for v in VARIABLES:
        start = overrides.get(v.name, v.start)
        if start is None:
            text = ""
        elif v.type == "Boolean":
            text = str(start).lower()
        elif v.type == "Real":
            text = f"{start:.6g}"
        else:
            text = str(start)
        rows.append(f"| `{v.name}` | {v.causality} | {v.type} | {v.unit or '-'} | {text} | "
                    f"{v.description} | {v.source} |")
    return "\n".join(rows) + "\n"
