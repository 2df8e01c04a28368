"""GatePlant's real drive limits (docs/plant.md "The drive's limits"), each against its
law on the real FMU through fmpy: static friction with breakaway and a stick state, the end stops,
the supply's voltage limit with the back-EMF, the holding brake, the wind from physics; and the
plant before them, bit for bit, when they are set to their neutral values."""

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from system import plant
from system.fmu_host import FmuError, FmuHost

REPO = Path(__file__).resolve().parent.parent
QUIET = {"noise_enabled": False, "mass_variation": 0.0, "friction_variation": 0.0}
OUTPUTS = [v.name for v in plant.OUTPUTS]
P = plant.DEFAULTS
G = 9.80665
TAU = plant.transmission_ratio()
PER_NEWTON = TAU / (P["efficiency"] * P["K_t"])  # drive current per newton along the travel [A/N]
COULOMB = P["mu_roll"] * P["m_leaf"] * G  # the rolling friction on QUIET, without the ripple [N]


def run(plant_fmu, stop_time, outputs=OUTPUTS, **start_values):
    return simulate_fmu(str(plant_fmu), start_values=start_values, stop_time=stop_time,
                        output_interval=1e-3, output=outputs)


def coulomb_level(x, v, p=P, f=1.0, m_leaf=None, guide=0.0):
    """The documented Coulomb level: (mu m g f (1 + r sin(2 pi x / lambda)) + F_guide) times the
    Stribeck factor 1 + (breakaway_ratio - 1) exp(-(v / v_stribeck)^2)."""
    m_leaf = p["m_leaf"] if m_leaf is None else m_leaf
    level = p["mu_roll"] * m_leaf * G * f * (
        1 + p["ripple_amplitude"] * np.sin(2 * np.pi * x / p["ripple_wavelength"])) + guide
    if p["breakaway_ratio"] > 0:
        level = level * (1 + (p["breakaway_ratio"] - 1) * np.exp(-(v / p["v_stribeck"]) ** 2))
    return level


@pytest.fixture
def host(plant_fmu):
    with FmuHost(plant_fmu) as h:
        yield h


def after_closing(host, start_values, seconds):
    """Closes the gate, then steps `seconds` more with the drive off; the leaf's positions [m]
    from the first sample after the drive switched off (closed), one per 10 ms."""
    host.start(start_values)
    while not host.get("closed"):
        host.step(1e-3)
        assert host.time < 30.0, "never closed"
    host.step(0.5)  # the leaf comes to rest
    xs = []
    for _ in range(round(seconds / 0.01)):
        host.step(0.01)
        xs.append(host.get("x_leaf"))
    return np.array(xs)


# ------------------------------------------------------------ the plant before, bit for bit

#: The last commit of the plant without these mechanisms (the fork point of this work).
PLANT_BEFORE_LIMITS = "485e9374a6ad537c80aa47b5e34ca95389c07a01"


@pytest.fixture(scope="module")
def plant_before(tmp_path_factory) -> Path:
    """GatePlant.fmu built from the sources of PLANT_BEFORE_LIMITS (git archive into a temporary
    folder, its own build_fmu.py) on this machine and compiler: the old plant itself, not a
    recording of it, so the comparison holds on any platform the suite runs on. It is built in
    this process's environment: the speed controller's gains are designed at build time with
    numpy/scipy, whose BLAS kernel (e.g. OPENBLAS_CORETYPE) can move their last bits."""
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not installed: the plant before the limits cannot be rebuilt")
    known = subprocess.run([git, "-C", str(REPO), "cat-file", "-e", PLANT_BEFORE_LIMITS + "^{commit}"],
                           capture_output=True)
    if known.returncode != 0:
        pytest.skip(f"commit {PLANT_BEFORE_LIMITS[:10]} is not in this checkout (shallow clone?)")
    src = tmp_path_factory.mktemp("plant_before_src")
    archive = subprocess.run([git, "-C", str(REPO), "archive", PLANT_BEFORE_LIMITS],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    dist = tmp_path_factory.mktemp("plant_before_dist")
    subprocess.run([sys.executable, "-c", "import sys; from pathlib import Path; "
                    "from system.build import build_plant; build_plant(Path(sys.argv[1]))",  # the old tree
                    str(dist)], cwd=src, env={**os.environ, "PYTHONPATH": str(src)},
                   check=True, capture_output=True)
    return dist / "GatePlant.fmu"


OLD_OUTPUTS = [n for n in OUTPUTS if n not in ("F_endstop", "F_friction", "stuck", "braked")]


@pytest.mark.parametrize("case", [
    {},
    {"obstacle": plant.OBSTACLE_STIFF, "seed": 3},
    {"obstacle": plant.OBSTACLE_SOFT, "x_obstacle": 1.2, "seed": 4},
    {"F_external": -150.0, "gust_rms": 50.0, "gust_bandwidth": 0.5, "drag_force": 80.0,
     "drag_start": 2.0, "drag_end": 2.3, "seed": 11},
    {"rigid_drivetrain": True, "obstacle": plant.OBSTACLE_STIFF, "x_obstacle": 2.995},
], ids=["impact-free", "stiff", "soft", "headwind example", "rigid, stiff at 5 mm before closed"])
def test_neutral_values_give_the_plant_before_the_limits_bit_for_bit(plant_fmu, plant_before, case):
    """With plant.NEUTRAL (no stick state, no end stops, no supply limit, no brake, no wind) every
    output the old plant has is the old plant's, bit for bit, sample for sample, on closings
    with noise, impacts, the world's forces and the rigid drivetrain."""
    old = run(plant_before, 20.0, OLD_OUTPUTS, **case)
    new = run(plant_fmu, 20.0, OLD_OUTPUTS, **case, **plant.NEUTRAL)
    for name in OLD_OUTPUTS:
        assert np.array_equal(old[name], new[name]), name


def test_neutral_values_give_the_old_stop_and_reversal_bit_for_bit(plant_fmu, plant_before):
    """The same through a stop and the reversal in a headwind (where the old plant's leaf, off
    the drive, blows open without end: the motion the limits stop)."""
    world = {"F_external": -150.0, "gust_rms": 50.0, "gust_bandwidth": 0.5, "seed": 11}
    with FmuHost(plant_before) as a, FmuHost(plant_fmu) as b:
        a.start(world)
        b.start({**world, **plant.NEUTRAL})
        for k in range(12000):
            if k == 5000:
                a.set(stop=True)
                b.set(stop=True)
            a.step(1e-3)
            b.step(1e-3)
            if k % 7 == 0:
                assert [a.get(n) for n in OLD_OUTPUTS] == [b.get(n) for n in OLD_OUTPUTS], k
        assert not a.get("closed") and a.get("v_true") < -0.01  # the old leaf blows open


# ------------------------------------------------------ static friction, breakaway, stick state

def test_friction_follows_its_law_on_every_sample_stuck_or_slipping(plant_fmu):
    """Slipping: F_friction = Coulomb level (Stribeck factor included) * tanh(v / v_coulomb).
    Stuck: the leaf does not move (v = 0 exactly, x frozen) and the static friction balancing the
    net force stays within the breakaway, breakaway_ratio times the Coulomb level. Exercised at
    the start, through a stop and the reversal, and in gusts after the drive is off (no brake)."""
    world = {"gust_rms": 60.0, "gust_bandwidth": 0.5, "F_external": -60.0, "brake_torque": 0.0,
             "seed": 5}
    r = run(plant_fmu, 20.0, **world)  # no stop: closes, then the gusts load the resting leaf
    with FmuHost(plant_fmu) as h:  # and one with a stop and the reversal
        h.start(world)
        rows = []
        for k in range(14000):
            if k == 6000:
                h.set(stop=True)
            h.step(1e-3)
            rows.append([h.get(n) for n in ("x_leaf", "v_true", "F_friction", "stuck")])
    rev = np.array(rows)
    for x, v, F, stuck, f, m_leaf in [
            (r["x_leaf"], r["v_true"], r["F_friction"], r["stuck"], r["friction_factor"][0],
             r["m_leaf_actual"][0]),
            (rev[:, 0], rev[:, 1], rev[:, 2], rev[:, 3].astype(bool), r["friction_factor"][0],
             r["m_leaf_actual"][0])]:
        assert stuck.any() and (~stuck).any()
        slip = ~stuck
        law = coulomb_level(x, v, f=f, m_leaf=m_leaf) * np.tanh(v / P["v_coulomb"])
        np.testing.assert_allclose(F[slip], law[slip], rtol=1e-9, atol=1e-9)
        breakaway = coulomb_level(x, 0.0, f=f, m_leaf=m_leaf)
        assert np.all(np.abs(F[stuck]) <= breakaway[stuck] * (1 + 1e-12))
        assert np.all(v[stuck] == 0.0)
        both = stuck[1:] & stuck[:-1]
        assert np.all(np.diff(x)[both] == 0.0)  # a stuck leaf does not creep
    # the stick state was left and re-entered while the drive was off (the gusts' breakaways)
    closed = r["closed"]
    assert np.count_nonzero(np.diff(r["stuck"][closed].astype(int)) == 1) >= 1


@pytest.mark.parametrize("fraction, moves", [(0.8 * COULOMB / (P["breakaway_ratio"] * COULOMB), False),
                                             (0.97, False), (1.03, True)],
                         ids=["below Coulomb", "just below breakaway", "just above breakaway"])
def test_a_leaf_at_rest_stays_put_below_the_breakaway_and_slides_above(host, fraction, moves):
    """After the drive switches off at closed (no brake, no end stops, so that friction alone
    holds), a constant opening force of `fraction` times the breakaway: below it the leaf stays
    exactly where it stopped; above it, it slides open. The rigid drivetrain, so that the leaf
    comes to rest: with the two masses, the shaft's spring unloads into the leaf at the cut and
    a leaf moving under a load above the Coulomb friction keeps moving, as it should."""
    breakaway = P["breakaway_ratio"] * COULOMB  # the ripple's sin at the closed position is ~0
    xs = after_closing(host, {**QUIET, "brake_torque": 0.0, "k_endstop": 0.0,
                              "rigid_drivetrain": True, "F_external": -fraction * breakaway}, 5.0)
    assert host.get("stuck") != moves
    if moves:
        assert xs[-1] < xs[0] - 0.1
    else:
        assert np.all(xs == xs[0])


def test_the_smoothed_coulomb_law_alone_lets_the_resting_leaf_creep(host):
    """The plant before (breakaway_ratio = 0): under 0.8 of the Coulomb friction the leaf creeps
    at about v_coulomb atanh(0.8) = 1.1 mm/s, the motion the stick state removes."""
    xs = after_closing(host, {**QUIET, "brake_torque": 0.0, "k_endstop": 0.0,
                              "breakaway_ratio": 0.0, "F_external": -0.8 * COULOMB}, 5.0)
    creep = (xs[0] - xs[-1]) / 5.0
    assert creep == pytest.approx(P["v_coulomb"] * math.atanh(0.8), rel=0.1)


# ------------------------------------------------------------------------------ end stops

def test_end_stop_force_follows_its_law_and_holds_the_leaf_in_the_travel(plant_fmu, host):
    """examples/headwind.toml with a (false) stop at 8 s and the reversal, the brake off: the old
    plant's leaf blows open without end (tested above: past -0.5 m); here the end stop at x = 0
    holds it within its compression, F_endstop = max(-k x - d v, 0) there (and
    min(-k (x - stroke) - d v, 0) beyond stroke), 0 inside the travel."""
    from system.scenario import load_scenario

    values = {**load_scenario(REPO / "examples" / "headwind.toml").plant_start_values(),
              "brake_torque": 0.0}
    host.start(values)
    rows = []
    for k in range(40000):
        if k == 8000:
            host.set(stop=True)
        host.step(1e-3)
        rows.append([host.get(n) for n in ("x_leaf", "v_true", "F_endstop")])
    x, v, F = np.array(rows).T
    k_e, d_e, stroke = P["k_endstop"], P["d_endstop"], P["stroke"]
    law = np.where(x < 0, np.maximum(-k_e * x - d_e * v, 0.0),
                   np.where(x > stroke, np.minimum(-k_e * (x - stroke) - d_e * v, 0.0), 0.0))
    np.testing.assert_allclose(F, law, rtol=1e-12, atol=1e-9)
    assert (x < 0).any(), "the leaf never reached the open end stop"
    compression = 5e-3  # m: the 150 N headwind and its gusts press the stop by well under 1 mm
    assert x.min() > -compression and x.max() < stroke + compression
    assert x[-1] == pytest.approx(0.0, abs=compression)


def test_a_closing_force_presses_the_closed_end_stop_by_its_stiffness(host):
    """A 1 kN force pushing the leaf shut after closed (the brake off) presses the stop at
    x = stroke by F / k_endstop, to within what the static friction takes (breakaway / k)."""
    F = 1000.0
    xs = after_closing(host, {**QUIET, "F_external": F, "brake_torque": 0.0}, 1.0)
    friction = P["breakaway_ratio"] * COULOMB
    assert xs[-1] - P["stroke"] == pytest.approx(F / P["k_endstop"], abs=friction / P["k_endstop"])
    assert host.get("F_endstop") == pytest.approx(-F, abs=friction)


# ----------------------------------------------------------------------------- supply limit

def top_speed(V, p=P):
    """Steady speed at which the supply's current (V - K_t v / tau) / R drives the leaf's
    resistance mu m g + (b_leaf + b_motor) v (no ripple): eta K_t i / tau = F(v)."""
    gain = p["efficiency"] * p["K_t"] / (p["R_winding"] * TAU)  # N per V of headroom
    return (gain * V - COULOMB) / (p["b_leaf"] + p["b_motor"] + gain * p["K_t"] / TAU)


def test_a_low_supply_saturates_the_drive_at_its_back_emf_speed(plant_fmu):
    """At V_supply = 22 V the 0.2 m/s cruise needs more than the supply has (the back-EMF is
    24 V there): the leaf cruises at the speed where (V - K_t omega)/R just drives it, the current
    command stays within (V - K_t omega_meas)/R, and the PI does not wind up (the leaf follows the
    ramp-down once the reference falls below that speed)."""
    V = 22.0
    r = run(plant_fmu, 20.0, **QUIET, resolver_bits=0, ripple_amplitude=0.0, V_supply=V)
    t, v = r["time"], r["v_true"]
    cruise = (t > 4.0) & (t < 10.0)
    assert np.mean(v[cruise]) == pytest.approx(top_speed(V), rel=2e-3)
    assert np.mean(v[cruise]) < 0.95 * P["v_max"]
    on = ~r["closed"] & (t > 0.01)
    limit = (V - P["K_t"] * r["omega_meas"]) / P["R_winding"]
    assert np.all(r["i_cmd"][on] <= limit[on] + 1e-9)
    # no wind-up: 0.5 s after v_ref falls below the saturated speed, the leaf follows it
    below = np.argmax((r["v_ref"] < top_speed(V) - 0.01) & (t > 5.0))
    later = slice(below + 500, below + 1500)
    assert np.max(np.abs(v[later] - r["v_ref"][later])) < 2e-3


def test_the_default_supply_has_headroom_at_cruise_so_it_never_binds(plant_fmu):
    """30 V at the 24 V back-EMF of 0.2 m/s: 30 - 24 - R i_cruise = 5.6 V of headroom, 20 A
    available against the 12 A limit, so on defaults the closing is the one without the supply
    limit, bit for bit (it binds above 0.22 m/s)."""
    i_cruise = (COULOMB + (P["b_leaf"] + P["b_motor"]) * P["v_max"]) * PER_NEWTON
    emf = P["K_t"] * P["v_max"] / TAU
    assert emf == pytest.approx(24.0)
    assert P["V_supply"] - emf - P["R_winding"] * i_cruise == pytest.approx(5.6, abs=0.05)
    assert (P["V_supply"] - emf) / P["R_winding"] > P["i_max"]
    a = run(plant_fmu, 20.0)
    b = run(plant_fmu, 20.0, V_supply=0.0)
    for name in OUTPUTS:
        assert np.array_equal(a[name], b[name]), name


# ------------------------------------------------------------------------------ the brake

def test_the_brake_holds_the_closed_leaf_in_a_storm_and_friction_alone_does_not(host):
    """The 200 N stress headwind with 50 N gusts after closed: with the brake the leaf moves by
    the drivetrain's compliance only (200 N / k_drive = 0.1 mm); without it, the static friction
    (119 N) lets it blow open (to the open end stop)."""
    storm = {**QUIET, "F_external": -200.0, "gust_rms": 50.0, "gust_bandwidth": 0.5, "seed": 2}
    held = after_closing(host, storm, 10.0)
    assert host.get("braked")
    assert np.ptp(held) < 0.5e-3
    free = after_closing(host, {**storm, "brake_torque": 0.0}, 10.0)
    assert free[-1] < free[0] - 1.0


@pytest.mark.parametrize("fraction, moves", [(0.8, False), (1.2, True)])
def test_the_brake_holds_up_to_its_torque_over_tau(host, fraction, moves):
    """A weak brake, 0.3 N.m = 300 N at the leaf, behind the leaf's own static friction: a
    constant opening force of 0.8 times (F_hold + breakaway) after closed is held, 1.2 times is
    not."""
    torque = 0.3
    hold = torque / TAU + P["breakaway_ratio"] * COULOMB
    xs = after_closing(host, {**QUIET, "brake_torque": torque, "F_external": -fraction * hold}, 3.0)
    if moves:
        assert xs[-1] < xs[0] - 0.1
    else:
        assert np.ptp(xs) < 1e-3


# -------------------------------------------------------------------------------- the wind

def test_the_wind_law_gives_about_30_n_at_10_m_s_and_120_n_at_20_m_s():
    """Along the travel: the direct part cd_along A q plus the normal load cd_normal A q on the
    guides times mu_roll (q = 0.5 rho U^2, rho = 1.25 kg/m3, A = 6 m2): about 30 and 120 N."""
    for speed, expected in ((10.0, 30.0), (20.0, 120.0)):
        along, normal = plant.wind_load(speed)
        assert along + P["mu_roll"] * normal == pytest.approx(expected, rel=0.05)
    assert plant.wind_load(-20.0)[0] == -plant.wind_load(20.0)[0]


@pytest.mark.parametrize("speed", [20.0, -20.0])
def test_the_wind_shifts_the_cruise_current_by_its_along_travel_load(plant_fmu, speed):
    """F_wind carries the direct part (+ closing with the sign of wind_speed); the normal load
    resists through the guides with mu_roll, whichever side it blows from: the cruise current
    shifts by (-along + mu_roll normal) tau / (eta K_t)."""
    base = run(plant_fmu, 6.0, **QUIET)
    windy = run(plant_fmu, 6.0, **QUIET, wind_speed=speed)
    along, normal = plant.wind_load(speed)
    assert np.all(windy["F_wind"] == pytest.approx(along, rel=1e-12))
    t = base["time"]
    cruise = (t > 3.0) & (t < 6.0)
    shift = windy["i_meas"][cruise].mean() - base["i_meas"][cruise].mean()
    assert shift == pytest.approx((-along + P["mu_roll"] * normal) * PER_NEWTON, rel=0.03)


# ----------------------------------------------------------------------- parameter checks

@pytest.mark.parametrize("name, value", [
    ("breakaway_ratio", 0.5), ("breakaway_ratio", 3.5), ("breakaway_ratio", -1.0),
    ("v_stribeck", 0.0), ("k_endstop", -1.0), ("d_endstop", -1.0), ("V_supply", -24.0),
    ("R_winding", 0.0), ("brake_torque", -1.0), ("wind_speed", 100.0), ("leaf_area", 0.0),
    ("cd_normal", -1.0), ("cd_along", -0.1),
])
def test_an_invalid_limit_parameter_fails_initialisation_naming_it(host, name, value):
    with pytest.raises(FmuError, match=f"ExitInitializationMode failed: invalid parameter {name} "):
        host.start({name: value})
    host.start({})  # the instance recovers through fmi2Reset
    host.step(1e-3)
