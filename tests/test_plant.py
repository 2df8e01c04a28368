"""The GatePlant FMU through fmpy: physics, controller, FMI behaviour and bad input."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from scipy.integrate import solve_ivp

from system import plant
from system.controller import design_speed_controller
from system.fmu_host import FmuError, FmuHost

QUIET = {"noise_enabled": False, "mass_variation": 0.0, "friction_variation": 0.0}
IDEAL = {**QUIET, "resolver_bits": 0}
OUTPUTS = [v.name for v in plant.OUTPUTS]


def run(plant_fmu, stop_time, step=1e-3, **start_values):
    return simulate_fmu(str(plant_fmu), start_values=start_values, stop_time=stop_time,
                        output_interval=step, output=OUTPUTS)


@pytest.fixture(scope="module")
def closing(plant_fmu):
    """One impact-free closing on defaults (with noise)."""
    return run(plant_fmu, 20.0)


@pytest.fixture
def host(plant_fmu):
    with FmuHost(plant_fmu) as h:
        yield h


# ----------------------------------------------------------------------------- FMI quality

def test_designed_gains_are_the_fmu_start_values(plant_fmu):
    md = read_model_description(str(plant_fmu))
    start = {v.name: float(v.start) for v in md.modelVariables if v.name in ("Kp", "Ki")}
    design = design_speed_controller()
    assert start == pytest.approx({"Kp": design.Kp, "Ki": design.Ki}, rel=1e-12)


def test_fmu_carries_its_sources(plant_fmu):
    import zipfile

    from xml.etree import ElementTree as ET

    with zipfile.ZipFile(plant_fmu) as zf:
        names = zf.namelist()
        xml = ET.fromstring(zf.read("modelDescription.xml"))
    for source in ("sources/model.c", "sources/model.h", "sources/fmi2_cosim.c",
                   "sources/fmu_core.c", "sources/variables.c", "sources/fmi2Functions.h"):
        assert source in names
    listed = {f.get("name") for f in xml.iter("File")}
    assert listed == {"fmi2_cosim.c", "fmu_core.c", "model.c", "variables.c"}


# ---------------------------------------------------------------------------- the closing

def test_impact_free_closing_cruises_at_max_speed_and_ends_at_stroke(closing):
    t, v = closing["time"], closing["v_true"]
    cruise = (t > 2.0) & (t < 12.0)
    assert np.all(np.abs(v[cruise] - 0.2) <= 0.02 * 0.2)
    assert closing["closed"][-1]
    assert closing["x_leaf"][-1] == pytest.approx(3.0, abs=5e-3)
    assert np.all(closing["F_contact"] == 0)


def test_sensors_are_noisy_and_noise_switch_silences_them(plant_fmu, closing):
    quiet = run(plant_fmu, 5.0, **QUIET)
    cruise = (closing["time"] > 3.0) & (closing["time"] < 5.0)
    noisy_a = closing["a_meas"][cruise] - closing["a_true"][cruise]
    assert 0.03 < noisy_a.std() < 0.3
    quiet_cruise = (quiet["time"] > 3.0) & (quiet["time"] < 5.0)
    assert np.all(quiet["a_meas"][quiet_cruise] == quiet["a_true"][quiet_cruise])


def test_seed_changes_noise_and_per_closing_variation(plant_fmu):
    a = run(plant_fmu, 1.0, seed=1)
    b = run(plant_fmu, 1.0, seed=2)
    again = run(plant_fmu, 1.0, seed=1)
    assert np.array_equal(a, again)
    assert not np.array_equal(a["i_meas"], b["i_meas"])
    assert a["m_leaf_actual"][-1] != b["m_leaf_actual"][-1]
    assert a["friction_factor"][-1] != b["friction_factor"][-1]


# ----------------------------------------------------- independent reference integration

def reference_trajectory(p, t_end):
    """The documented equations of docs/plant.md integrated by scipy's solve_ivp between the
    samples, with the sampled PI controller and profile re-implemented here from the docs: the
    smooth ones (the supply's limit and the end stops included); the stick state is a state
    machine, tested against its own law in tests/test_plant_limits.py."""
    tau = p["r_pinion"] / p["gear_ratio"]
    m_m, m_l = p["J_motor"] / tau**2, p["m_leaf"]
    Ts = p["Ts"]
    g = 9.80665

    def rhs(_t, s, i_applied):
        x_m, v_m, x_l, v_l, i = s
        F_motor = p["efficiency"] * p["K_t"] * i / tau
        F_roll = (p["mu_roll"] * m_l * g * (1 + p["ripple_amplitude"] * math.sin(
            2 * math.pi * x_l / p["ripple_wavelength"])) * math.tanh(v_l / p["v_coulomb"]))
        F_s = p["k_drive"] * (x_m - x_l) + p["d_drive"] * (v_m - v_l)
        in_zone = p["drag_start"] <= x_l < p["drag_end"]
        F_world = p["F_external"] - (p["drag_force"] * math.tanh(v_l / p["v_coulomb"]) if in_zone else 0)
        k_e, d_e = p["k_endstop"], p["d_endstop"]
        F_end = (max(-k_e * x_l - d_e * v_l, 0.0) if x_l < 0 else
                 min(-k_e * (x_l - p["stroke"]) - d_e * v_l, 0.0) if x_l > p["stroke"] else 0.0)
        target = i_applied
        if p["V_supply"] > 0:  # what the supply drives against the back-EMF K_t omega_m
            emf = p["K_t"] * v_m / tau
            target = min((p["V_supply"] - emf) / p["R_winding"],
                         max((-p["V_supply"] - emf) / p["R_winding"], target))
        return [v_m, (F_motor - p["b_motor"] * v_m - F_s) / m_m,
                v_l, (F_s - F_roll - p["b_leaf"] * v_l + F_world + F_end) / m_l,
                (target - i) / p["T_current"]]

    s = np.zeros(5)
    theta_prev, integrator, i_applied, i_cmd = 0.0, 0.0, 0.0, 0.0
    samples = []
    for k in range(int(round(t_end / Ts)) + 1):
        t = k * Ts
        theta = s[0] / tau
        omega_meas = (theta - theta_prev) / Ts
        theta_prev = theta
        remaining = p["stroke"] - theta * tau
        v_ref = min(p["v_max"], p["v_max"] * t / p["t_ramp"],
                    max(math.sqrt(2 * p["a_decel"] * max(remaining, 0)), p["v_creep"]))
        e = v_ref / tau - omega_meas
        integrator += p["Ki"] * Ts * e
        command = p["Kp"] * e + integrator
        hi, lo = p["i_max"], -p["i_max"]
        if p["V_supply"] > 0:
            emf = p["K_t"] * omega_meas
            hi = min(hi, (p["V_supply"] - emf) / p["R_winding"])
            lo = max(lo, (-p["V_supply"] - emf) / p["R_winding"])
        if command > hi or command < lo:
            command = hi if command > hi else lo
            integrator = max(lo, min(hi, command - p["Kp"] * e))
        i_applied, i_cmd = i_cmd, command
        samples.append((t, s[2], s[3]))
        sol = solve_ivp(rhs, (t, t + Ts), s, args=(i_applied,), method="DOP853",
                        rtol=1e-10, atol=1e-12)
        s = sol.y[:, -1]
    return np.array(samples)


@pytest.mark.parametrize("world", [{}, {"F_external": -150.0, "drag_force": 60.0,
                                         "drag_start": 0.1, "drag_end": 0.2}],
                         ids=["defaults", "headwind and drag zone"])
def test_noise_free_trajectory_matches_solve_ivp_reference(plant_fmu, world):
    md = read_model_description(str(plant_fmu))
    p = {v.name: float(v.start) for v in md.modelVariables
         if v.causality == "parameter" and v.type == "Real"}
    smooth = {"breakaway_ratio": 0.0}  # the stick state is not in the reference (its docstring)
    p.update(world, **smooth)
    t_end = 1.5  # ramp-up and the start of the cruise
    ref = reference_trajectory(p, t_end)
    fmu = run(plant_fmu, t_end, **IDEAL, **world, **smooth)
    # Stated tolerance: 1 um in position and 1e-5 m/s in speed (RK4 at Ts/10 vs DOP853).
    assert np.max(np.abs(fmu["x_leaf"] - ref[:, 1])) < 1e-6
    assert np.max(np.abs(fmu["v_true"] - ref[:, 2])) < 1e-5


# ------------------------------------------------------------------------------ obstacles

def contact_phase(result):
    i0 = int(np.argmax(result["F_contact"] > 0))
    assert result["F_contact"][i0] > 0, "no contact"
    return i0


def initial_force_slope(result, i0, samples=20):
    """dF/dt over the first samples of contact, after the damper's jump at touch-down [N/s]."""
    F, t = result["F_contact"], result["time"]
    return (F[i0 + samples] - F[i0]) / (t[i0 + samples] - t[i0])


def test_stiff_impact_force_rises_at_k_times_v(plant_fmu):
    r = run(plant_fmu, 8.5, step=1e-4, obstacle=1, x_obstacle=1.5, **QUIET)
    i0 = contact_phase(r)
    v0 = r["v_true"][i0 - 1]
    assert initial_force_slope(r, i0) == pytest.approx(5e5 * v0, rel=0.1)
    assert r["F_contact"].max() > 1000.0  # a stiff obstacle stops the gate hard


def test_soft_impact_shows_the_bumper_then_the_rigid_stop(plant_fmu):
    r = run(plant_fmu, 9.0, step=1e-4, obstacle=2, x_obstacle=1.5, **QUIET)
    i0 = contact_phase(r)
    v0 = r["v_true"][i0 - 1]
    bumper = initial_force_slope(r, i0)
    assert bumper == pytest.approx(2e4 * v0, rel=0.1)  # step 1: the bumper compresses
    F, t = r["F_contact"], r["time"]
    bottomed = F[:-1] > 1.2 * 2e4 * 0.03  # beyond the bumper's force at full travel
    assert bottomed.any(), "the bumper never bottoms out"
    slope = np.diff(F) / np.diff(t)
    assert np.max(slope[bottomed]) > 10 * bumper  # step 2: the load cell behind it


def test_stop_input_brings_the_gate_to_rest(host):
    host.start({**QUIET, "reverse_enabled": False})
    while host.time < 5.0 - 1e-9:
        host.step(1e-3)
    host.set(stop=True)
    while host.time < 6.5 - 1e-9:
        host.step(1e-3)
    assert host.get("stopped")
    assert abs(host.get("v_true")) < 1e-3
    x_stop = host.get("x_leaf")
    host.step(0.5)
    assert host.get("x_leaf") == pytest.approx(x_stop, abs=1e-3)


def test_stop_with_reversal_moves_the_gate_back(host):
    host.start(QUIET)
    host.step(5.0)
    x_at_stop = host.get("x_leaf")
    host.set(stop=True)
    host.step(5.0)
    assert host.get("x_leaf") < x_at_stop - 0.15


# ---------------------------------------------------------------------------- controller

@pytest.mark.parametrize("crossover, phase_margin", [(10.0, 45.0), (30.0, 60.0), (60.0, 70.0)])
def test_controller_design_meets_its_phase_margin(crossover, phase_margin):
    d = design_speed_controller(crossover=crossover, phase_margin=phase_margin)
    assert d.phase_margin == pytest.approx(phase_margin, abs=1.0)
    assert d.crossover == pytest.approx(crossover, rel=0.01)
    assert d.gain_margin > 2.0


def test_controller_design_rejects_unreachable_specifications():
    with pytest.raises(ValueError, match="crossover"):
        design_speed_controller(crossover=5000.0)
    with pytest.raises(ValueError, match="phase_margin"):
        design_speed_controller(phase_margin=120.0)


def test_higher_crossover_tracks_the_ramp_closer(plant_fmu):
    def ramp_error(crossover):
        d = design_speed_controller(crossover=crossover)
        r = run(plant_fmu, 1.0, Kp=d.Kp, Ki=d.Ki, **QUIET)
        return np.max(np.abs(r["v_ref"] - r["v_true"]))

    assert ramp_error(60.0) < ramp_error(10.0)


# -------------------------------------------------------------------------- FMI behaviour

def test_trajectory_is_independent_of_the_communication_step(plant_fmu):
    fine = run(plant_fmu, 10.0, step=1e-3, obstacle=1, x_obstacle=1.0)
    coarse = run(plant_fmu, 10.0, step=1e-2, obstacle=1, x_obstacle=1.0)
    for name in OUTPUTS:
        assert np.array_equal(fine[name][::10], coarse[name]), name


@pytest.mark.parametrize("world", [{}, {"gust_rms": 80.0, "F_external": 50.0}], ids=["calm", "gusts"])
def test_restore_and_replay_is_bit_identical(host, world):
    host.start({"obstacle": 2, "x_obstacle": 1.0, **world})
    host.step(4.0)
    state = host.slave.getFMUstate()
    serialized = host.slave.serializeFMUstate(state)
    names = ["i_meas", "a_meas", "omega_meas", "F_contact", "x_leaf", "F_wind"]

    def replay():
        out = []
        for _ in range(2000):
            host.step(1e-3)
            out.append([host.get(n) for n in names])
        return np.array(out)

    first = replay()
    host.slave.setFMUstate(state)
    host.time = 4.0
    second = replay()
    host.slave.setFMUstate(host.slave.deSerializeFMUstate(serialized))
    host.time = 4.0
    third = replay()
    host.slave.freeFMUstate(state)
    assert np.array_equal(first, second)
    assert np.array_equal(first, third)


def test_reset_reruns_identically(host):
    def closing_start():
        host.start({"seed": 7})
        out = []
        for _ in range(500):
            host.step(1e-3)
            out.append(host.get("i_meas"))
        return out

    assert closing_start() == closing_start()


def test_two_instances_are_independent(plant_fmu):
    with FmuHost(plant_fmu, "a") as a, FmuHost(plant_fmu, "b") as b:
        a.start({"seed": 1})
        b.start({"seed": 2, "obstacle": 1, "x_obstacle": 0.3})
        interleaved_a, interleaved_b = [], []
        for _ in range(3000):
            a.step(1e-3)
            b.step(1e-3)
            interleaved_a.append(a.get("i_meas"))
            interleaved_b.append(b.get("i_meas"))
        a.start({"seed": 1})
        alone = []
        for _ in range(3000):
            a.step(1e-3)
            alone.append(a.get("i_meas"))
    assert interleaved_a == alone
    assert interleaved_a != interleaved_b


# ------------------------------------------------------------------------------ bad input

@pytest.mark.parametrize("name, value, fragment", [
    ("m_leaf", -620.0, "m_leaf"),
    ("m_leaf", 0.0, "m_leaf"),
    ("Ts", -1e-3, "Ts"),
    ("efficiency", 1.5, "efficiency"),
    ("x_obstacle", 3.5, "x_obstacle"),
    ("resolver_bits", 40, "resolver_bits"),
    ("sensor_period", 1.5e-3, "sensor_period"),
    ("torque_report_delay", 3.0, "torque_report_delay"),
    ("torque_report_lag", -0.01, "torque_report_lag"),
    ("speed_report_delay", -1e-3, "speed_report_delay"),
    ("accel_lag", -0.01, "accel_lag"),
    ("gust_rms", -1.0, "gust_rms"),
    ("gust_bandwidth", 0.0, "gust_bandwidth"),
    ("gust_bandwidth", 501.0, "gust_bandwidth"),
    ("drag_force", -10.0, "drag_force"),
    ("drag_start", -0.1, "drag_start"),
    ("drag_end", 0.5, "drag_end"),
])
def test_invalid_parameter_fails_initialisation_naming_it(host, name, value, fragment):
    with pytest.raises(FmuError, match=f"ExitInitializationMode failed: invalid parameter {fragment}"):
        host.start({"obstacle": 1, name: value})
    host.start({})  # the instance recovers through fmi2Reset
    host.step(1e-3)


def test_nan_parameter_is_refused(host):
    with pytest.raises(FmuError, match="m_leaf = nan is not a finite number"):
        host.start({"m_leaf": float("nan")})


def test_calls_in_the_wrong_state_return_error(plant_fmu):
    with FmuHost(plant_fmu) as h:
        with pytest.raises(Exception):
            h.slave.doStep(0.0, 1e-3)  # before initialisation
        assert "must not be called" in h.last_error()
        h.start({})
        with pytest.raises(FmuError, match="fixed after initialization"):
            h.set(m_leaf=700.0)
        with pytest.raises(FmuError, match="output and cannot be set"):
            h.set(v_true=1.0)


def test_unknown_value_reference_returns_error(host):
    host.start({})
    with pytest.raises(Exception):
        host.slave.getReal([100000])
    assert "unknown value reference 100000" in host.last_error()


@pytest.mark.parametrize("h, fragment", [(0.0, "positive"), (-1e-3, "positive"),
                                         (1.5e-5, "multiple"), (1e6, "limit")])
def test_bad_step_sizes_return_error(host, h, fragment):
    host.start({})
    with pytest.raises(FmuError, match=fragment):
        host.step(h)


def test_wrong_communication_point_returns_error(host):
    host.start({})
    with pytest.raises(Exception):
        host.slave.doStep(1.0, 1e-3)
    assert "communication point" in host.last_error()


def test_docs_parameter_table_is_generated_from_the_variable_table():
    from system.docs import DOCS, plant_table

    assert plant_table() in (DOCS / "plant.md").read_text(), "run: python -m system.docs"


def test_build_without_a_compiler_fails_with_one_line(tmp_path, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc, gcc or clang on it
    result = subprocess.run([sys.executable, "build_fmu.py", "plant"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parent.parent)
    assert result.returncode == 1
    assert result.stderr.strip() == ("build_fmu.py: error: no C compiler found: install gcc "
                                     "(e.g. apt install gcc) or set CC")


def test_reversal_stops_at_the_open_position(host):
    host.start({**QUIET, "reverse_delay": 0.0})
    host.step(0.4)  # still in the ramp-up, 35 mm from the open position
    host.set(stop=True)
    host.step(3.0)
    assert host.get("stopped")
    assert host.get("x_leaf") > -0.005  # not run past the open position by the 0.2 m reversal


# ---------------------------------------------------------------------- contact force law

def documented_contact_force(kind: str, x, v, x_obstacle: float, p=plant.DEFAULTS):
    """The obstacle's force law of docs/plant.md, on arrays of leaf position x [m] and speed v [m/s]."""
    d = x - x_obstacle
    if kind == "stiff":
        f = p["k_stiff"] * d + p["d_stiff"] * v
    else:
        travel = p["bumper_travel"]
        f = np.where(d <= travel, p["k_bumper"] * d + p["d_bumper"] * v,
                     p["k_bumper"] * travel + p["k_stiff"] * (d - travel) + p["d_stiff"] * v)
    return np.where(d > 0, np.maximum(f, 0.0), 0.0)


@pytest.mark.parametrize("kind", ["stiff", "soft"])
def test_contact_force_follows_the_documented_law_on_every_sample(plant_fmu, kind):
    """F_contact against the piecewise law evaluated on the FMU's own x_leaf and v_true, through
    touch-down, the bumper's compression, its bottoming-out and the push at the current limit."""
    x_obstacle = 1.5
    r = run(plant_fmu, 10.0, obstacle={"stiff": plant.OBSTACLE_STIFF, "soft": plant.OBSTACLE_SOFT}[kind], x_obstacle=x_obstacle, **QUIET)
    want = documented_contact_force(kind, r["x_leaf"], r["v_true"], x_obstacle)
    np.testing.assert_allclose(r["F_contact"], want, rtol=1e-9, atol=1e-9)
    d = r["x_leaf"] - x_obstacle
    assert (d > 0).sum() > 100  # in contact for the last part of the run
    if kind == "soft":
        travel = plant.DEFAULTS["bumper_travel"]
        assert ((d > 0) & (d <= travel)).sum() > 10, "the bumper is never compressed"
        assert (d > travel).sum() > 10, "the bumper never bottoms out"


# ---------------------------------------------------------------------------- anti-windup

def test_after_pushing_at_the_current_limit_a_stop_releases_the_obstacle_at_once(host):
    """Held against a stiff obstacle for 2 s, the PI loop sits at the current limit. The clamping
    anti-windup keeps its integrator there, so the stop's reversal pulls the leaf off within the
    reversal delay plus a few samples and never presses again. A wound-up integrator would keep
    the drive pushing long after the stop."""
    i_max = plant.DEFAULTS["i_max"]
    host.start({**QUIET, "obstacle": plant.OBSTACLE_STIFF, "x_obstacle": 1.5})
    while host.get("F_contact") <= 0:
        host.step(1e-3)
    host.step(2.0)
    assert host.get("i_cmd") == pytest.approx(i_max)  # pushing at the current limit
    host.set(stop=True)
    trace = []
    for _ in range(3000):
        host.step(1e-3)
        trace.append((host.time, host.get("i_cmd"), host.get("F_contact")))
    t0 = trace[0][0]
    released = [t - t0 for t, _, F in trace if F == 0.0]
    assert released and released[0] < plant.DEFAULTS["reverse_delay"] + 0.1
    after = [F for t, _, F in trace if t - t0 >= released[0]]
    assert max(after) == 0.0, "the leaf pressed on the obstacle again after the stop"
    ramp_down = plant.DEFAULTS["v_max"] / plant.DEFAULTS["stop_decel"]  # v_ref reaches 0 [s]
    held = [i for t, i, _ in trace if t - t0 >= ramp_down + 0.1]
    assert held[0] < 0.75 * i_max, "the drive stays at the current limit after the stop"


# ------------------------------------------------------------------ the drive's speed check

def glitch_run(plant_fmu, limit: float, glitch: float = 0.02, seed: int = 501):
    """A closing with one resolver glitch at t = 5 s (noise on) to t = 5.05 s."""
    return run(plant_fmu, 5.05, seed=seed, fault_kind=plant.FAULTS["resolver_glitch"], fault_time=5.0,
               resolver_glitch=glitch, speed_slew_limit=limit)


def test_drive_speed_check_holds_a_glitch_beyond_its_limit_and_not_the_return_after_one_below(plant_fmu):
    Ts = plant.DEFAULTS["Ts"]
    # the case under test needs a glitch whose return jump is the larger one (noise and the
    # resolver's quantisation decide): the first seed from 501 that gives one, the check off
    for seed in range(501, 531):
        free = glitch_run(plant_fmu, 0.0, seed=seed)  # the drive reacts to the glitch
        k = int(np.flatnonzero(np.abs(free["time"] - 5.0) < 1e-9)[0])
        w = free["omega_meas"]
        spike, back = w[k] - w[k - 1], w[k] - w[k + 1]
        if 0 < spike < back:
            break
    assert 0 < spike < back, "no seed in 501-530 gives a return jump larger than the spike"
    clean = run(plant_fmu, 5.05, seed=seed)
    assert not np.array_equal(free["i_cmd"], clean["i_cmd"])  # the glitch disturbs an unchecked drive
    # a limit between the two jumps: the spike passes, and the return to the sample before it
    # must pass too (holding it would give the drive a second kick)
    between = glitch_run(plant_fmu, (spike + back) / 2 / Ts, seed=seed)
    np.testing.assert_array_equal(between["i_cmd"], free["i_cmd"])
    # a limit below both: the spike is held (the drive uses the previous speed for that sample), so
    # the current command barely differs from a closing without the glitch
    limit = 0.9 * spike / Ts
    below = glitch_run(plant_fmu, limit, seed=seed)
    clean_checked = run(plant_fmu, 5.05, seed=seed, speed_slew_limit=limit)
    window = slice(k, k + 5)
    kick = np.max(np.abs(free["i_cmd"][window] - clean["i_cmd"][window]))
    residue = np.max(np.abs(below["i_cmd"][window] - clean_checked["i_cmd"][window]))
    assert kick > 2.0 and residue < 0.1 * kick


# ------------------------------------------------------------- what the drive reports

def test_report_delay_lag_and_sensor_period_act_on_the_outputs_only(plant_fmu):
    """torque_report_delay shifts i_meas and speed_report_delay omega_meas by whole samples,
    torque_report_lag filters i_meas and accel_lag a_meas, sensor_period holds every sensor
    output; none of them changes the motion."""
    base = run(plant_fmu, 2.0, **QUIET)
    delayed = run(plant_fmu, 2.0, **QUIET, torque_report_delay=0.17)
    lagged = run(plant_fmu, 2.0, **QUIET, torque_report_lag=0.02)
    held = run(plant_fmu, 2.0, **QUIET, sensor_period=0.01)
    speed = run(plant_fmu, 2.0, **QUIET, speed_report_delay=0.05)
    noisy = run(plant_fmu, 2.0, noise_enabled=True)
    filtered = run(plant_fmu, 2.0, noise_enabled=True, accel_lag=0.01)
    assert np.array_equal(filtered["x_leaf"], noisy["x_leaf"])
    assert np.std(np.diff(filtered["a_meas"])) < 0.3 * np.std(np.diff(noisy["a_meas"]))
    assert np.array_equal(speed["omega_meas"][50:], base["omega_meas"][:-50])
    for r in (delayed, lagged, held, speed):
        assert np.array_equal(r["x_leaf"], base["x_leaf"])
    assert np.array_equal(delayed["i_meas"][170:], base["i_meas"][:-170])
    assert np.array_equal(delayed["omega_meas"], base["omega_meas"])
    # the lag smooths the ramp-up's current step: a first-order filter of it, never above it
    dt, T = 1e-3, 0.02
    expected = [base["i_meas"][0]]
    for i in base["i_meas"][1:]:
        expected.append(expected[-1] - math.expm1(-dt / T) * (i - expected[-1]))
    assert np.allclose(lagged["i_meas"], expected, atol=1e-12)
    assert np.abs(lagged["i_meas"] - base["i_meas"]).max() > 0.5
    for name in ("i_meas", "omega_meas", "a_meas", "x_meas"):
        assert np.array_equal(held[name][::10], base[name][::10])
        assert np.array_equal(np.repeat(held[name][::10], 10)[:len(held)], held[name])


# ------------------------------------------------------------ the world: wind, gusts, drag

def cruise_mean(result, name, lo=3.0, hi=6.0):
    t = result["time"]
    return float(result[name][(t > lo) & (t < hi)].mean())


@pytest.mark.parametrize("force", [200.0, -200.0])
def test_a_constant_external_force_shifts_the_cruise_current_by_its_drive_equivalent(plant_fmu, force):
    """Positive F_external pushes the leaf towards closed: the drive needs F tau / (eta K_t) less
    current at cruise (the PI's integrator takes it up); a headwind needs as much more."""
    base = run(plant_fmu, 6.0, **QUIET)
    wind = run(plant_fmu, 6.0, **QUIET, F_external=force)
    p = plant.DEFAULTS
    expected = -force * plant.transmission_ratio() / (p["efficiency"] * p["K_t"])
    shift = cruise_mean(wind, "i_meas") - cruise_mean(base, "i_meas")
    assert shift == pytest.approx(expected, rel=0.02)
    assert np.all(wind["F_wind"] == force)
    assert cruise_mean(wind, "v_true") == pytest.approx(0.2, rel=1e-3)  # the speed loop holds


def test_gusts_have_the_documented_rms_and_bandwidth_and_their_own_stream(plant_fmu):
    """Without the admittance, F_wind's rms is gust_rms, its autocorrelation exp(-2 pi f_b lag);
    a seed gives the same gusts bit for bit, another seed others; the main stream (sensor noise)
    is untouched. With the admittance (corner f_a) the rms is still gust_rms, the autocorrelation
    that of the free stream through the first-order low-pass, (b e^(-a lag) - a e^(-b lag))/(b - a)
    with a = 2 pi f_b and b = 2 pi f_a, and the force changes far less from sample to sample."""
    gusts = {"gust_rms": 100.0, "gust_bandwidth": 5.0, "gust_admittance": 0.0}
    quiet_sensors = {"vibration_rms": 0.0, "mass_variation": 0.0, "friction_variation": 0.0}
    a = run(plant_fmu, 20.0, seed=4, **gusts, **quiet_sensors)
    again = run(plant_fmu, 20.0, seed=4, **gusts, **quiet_sensors)
    other = run(plant_fmu, 20.0, seed=5, **gusts, **quiet_sensors)
    calm = run(plant_fmu, 20.0, seed=4, **quiet_sensors)
    silent = run(plant_fmu, 20.0, seed=4, **gusts, **QUIET)
    assert np.array_equal(a, again)
    assert not np.array_equal(a["F_wind"], other["F_wind"])
    assert np.array_equal(a["F_wind"], silent["F_wind"])  # noise_enabled does not switch gusts
    # the accelerometer's white noise comes from the main stream: the same draws with gusts
    # (equal up to the rounding of the subtraction, a_true differs)
    assert np.allclose(a["a_meas"] - a["a_true"], calm["a_meas"] - calm["a_true"], rtol=0, atol=1e-12)
    g = a["F_wind"]
    # correlation time 1/(2 pi 5 Hz) = 32 ms: ~600 independent stretches in 20 s, the rms
    # estimate's sd is ~3 %
    assert np.sqrt(np.mean(g**2)) == pytest.approx(100.0, rel=0.12)
    lag = 32  # samples of 1 ms, about one correlation time
    rho = np.corrcoef(g[:-lag], g[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-2 * math.pi * 5.0 * lag * 1e-3), abs=0.12)
    assert not np.array_equal(a["x_leaf"], calm["x_leaf"])  # the gusts push the leaf
    y = run(plant_fmu, 20.0, seed=4, **{**gusts, "gust_admittance": 2.0}, **quiet_sensors)["F_wind"]
    assert np.sqrt(np.mean(y**2)) == pytest.approx(100.0, rel=0.15)
    fa, fb = 2 * math.pi * 5.0, 2 * math.pi * 2.0
    tau = lag * 1e-3
    expected = (fb * math.exp(-fa * tau) - fa * math.exp(-fb * tau)) / (fb - fa)
    assert np.corrcoef(y[:-lag], y[lag:])[0, 1] == pytest.approx(expected, abs=0.12)
    assert np.std(np.diff(y)) < 0.3 * np.std(np.diff(g))


def test_the_gusts_start_in_their_stationary_distribution(host):
    """At t = 0 the force on the leaf already has variance gust_rms^2, with the admittance too: a
    start from zero (or from the free stream's larger variance, 3.5 times here) would not."""
    gusts = {"gust_rms": 100.0, "gust_bandwidth": 5.0}
    for admittance in (0.0, 2.0):
        first = []
        for seed in range(200):
            host.start({**gusts, "gust_admittance": admittance, "seed": seed})
            first.append(host.get("F_wind"))
        # 200 draws: the variance estimate's sd is 10 %
        assert np.var(first) / 100.0**2 == pytest.approx(1.0, abs=0.3), admittance


def test_the_drag_zone_raises_the_drive_current_only_inside_it(plant_fmu):
    drag = {"drag_force": 150.0, "drag_start": 1.0, "drag_end": 1.5}
    base = run(plant_fmu, 12.0, **QUIET)
    dragged = run(plant_fmu, 12.0, **QUIET, **drag)
    p = plant.DEFAULTS
    per_newton = plant.transmission_ratio() / (p["efficiency"] * p["K_t"])
    # both at 0.2 m/s here: compare at the same times, away from the zone's edges (the PI settles)
    t = base["time"]
    inside = (dragged["x_leaf"] > 1.15) & (dragged["x_leaf"] < 1.45)
    before = (t > 2.0) & (dragged["x_leaf"] < 0.98)
    assert np.array_equal(dragged["i_meas"][before], base["i_meas"][before])
    shift = dragged["i_meas"][inside].mean() - base["i_meas"][inside].mean()
    assert shift == pytest.approx(150.0 * per_newton, rel=0.05)
    assert np.all(dragged["F_drag"][inside] == pytest.approx(150.0, rel=1e-6))
    assert np.all(dragged["F_drag"][(dragged["x_leaf"] < 1.0) | (dragged["x_leaf"] >= 1.5)] == 0)


def test_a_scenario_file_sets_the_world_like_any_plant_parameter(plant_fmu):
    from system.scenario import load_scenario

    scenario = load_scenario(Path(__file__).parent.parent / "examples" / "headwind.toml")
    r = run(plant_fmu, 12.0, **scenario.plant_start_values())
    assert np.mean(r["F_wind"]) == pytest.approx(-150.0, abs=40.0)  # mean wind, gusts of 50 N rms
    assert np.std(r["F_wind"]) > 10.0
    zone = (r["x_leaf"] >= 2.0) & (r["x_leaf"] < 2.3)
    assert zone.any() and np.all(r["F_drag"][zone] > 0) and np.all(r["F_drag"][~zone] == 0)


def test_libm_tanh_is_one_where_the_plant_skips_it():
    """GatePlant's rolling friction takes tanh(v / v_coulomb) as +-1 without calling tanh where
    the quotient is at least 22, and without dividing where v exceeds 22.5 v_coulomb (rounded):
    the same bits only if libm's tanh is +-1 there, and if such a v gives a quotient of 22 at
    least."""
    xs = np.concatenate([np.linspace(22.0, 1e3, 20001), np.geomspace(1e3, 1e308, 2000)])
    assert all(math.tanh(x) == 1.0 and math.tanh(-x) == -1.0 for x in xs)
    v_coulomb = np.geomspace(1e-300, 1e300, 20001)
    slowest_skipped = np.nextafter(22.5 * v_coulomb, np.inf)  # the slowest v not divided
    assert np.all(slowest_skipped / v_coulomb >= 22.0)
