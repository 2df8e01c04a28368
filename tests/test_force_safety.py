"""No adaptation of the force method that the world can use to hide a contact.

Through the real FMUs (native detector, fmpy master), on the session's ``native_signature``
(15 impact-free closings of the default plant, calm weather):

* the blanking of the drive's cut: a tailwind, or a person pushing the leaf along the closing
  (the plant's ``F_external``, + closing, 0 to 200 N), makes a drive that brakes against it pass
  through zero at every contact. The force method's latency stays within twice its calm-weather
  latency at every magnitude, for stiff and soft contacts in the cruise, the ramp-down and the
  crush zone; the other three methods are reported in the same table (the speed-masked ones are
  blind in the crush zone by design: expected failures, with that reason);
* each adaptation of docs/detector.md ("Safety argument of every adaptation") meets a contact that
  starts while it is active, and flags it within the margin stated there of calm weather.

Both builds blank the same samples: a tailwind closing with a contact in the crawl, through the
pythonfmu and the native detector, sample for sample.
"""
import shutil

import numpy as np
import pytest

from feekf_fmu import params
from feekf_fmu.methods import METHODS
from system.campaign import closing_metrics
from system.reliability import condition
from system.scenario import Scenario
from system.simulation import GateSystem

#: The steady force along the closing [N] (+ closing: a tailwind, or a person pushing the leaf
#: closed): up to the reliability campaign's 200 N wind; 100-150 N is where the drive's force
#: at the cruise (friction about 126 N) and at the creep (about 90 N) is near zero.
PUSHES = (0.0, 50.0, 100.0, 125.0, 150.0, 200.0)
#: Where the contact is: three phases of the cruise, the ramp-down, the crush zone (15 mm before
#: closed, the leaf crawling at 0.039 m/s, below v_min).
PHASES = {"cruise": (0.8, 1.5, 2.2), "ramp-down": (2.8,), "crush": (2.985,)}
IMPACTS = ("stiff", "soft")
#: A contact is flagged within this factor of its calm-weather latency (same place, same seed).
LATENCY_FACTOR = 2.0
#: ... or within this much of it [ms]: a 7 ms stiff contact may take one debounce more.
LATENCY_SLACK_MS = 5.0
BLIND_BELOW_V_MIN = ("speed-masked below v_min = 0.05 m/s by design: the leaf crawls at the "
                     "creep speed there (docs/detector.md, 'Which method where')")


@pytest.fixture(scope="module")
def system(plant_fmu, native_fmu):
    with GateSystem(plant_fmu, native_fmu) as s:
        yield s


@pytest.fixture(scope="module")
def signature(native_signature, tmp_path_factory):
    path = tmp_path_factory.mktemp("force_safety") / "signature.json"
    shutil.copy(native_signature, path)
    return path


def closing(system, signature, detector=None, **scenario):
    """One closing in detect mode: its recorded outputs and its campaign row."""
    sc = Scenario(duration=30.0, after_contact=1.0, **scenario)
    result = system.run(sc, {"mode": params.MODE_DETECT, "signature_file": str(signature),
                             **(detector or {})})
    return result, closing_metrics(sc, result)


def latencies(system, signature, detector=None, **scenario) -> dict:
    """Activation time [ms] of every method on one closing in detect mode (NaN: no flag)."""
    _, row = closing(system, signature, detector, **scenario)
    return {m.name: row[f"activation_ms_{m.name}"] for m in METHODS}


def run_push_table(system, signature) -> dict:
    """(push [N], impact, phase, x) -> latency [ms] of each method."""
    table = {}
    for j, (phase, xs) in enumerate(PHASES.items()):
        for x in xs:
            for impact in IMPACTS:
                for push in PUSHES:
                    table[push, impact, phase, x] = latencies(
                        system, signature, impact=impact, x_obstacle=x, seed=2900 + 10 * j,
                        plant={"F_external": push})
    return table


@pytest.fixture(scope="module")
def push_table(system, signature) -> dict:
    return run_push_table(system, signature)


def markdown(table) -> str:
    """The push table as docs/detector.md quotes it: latency [ms] per method, push and contact."""
    pushes = sorted({key[0] for key in table})
    lines = ["| impact | phase | x [m] | method | " + " | ".join(f"{p:g} N" for p in pushes) + " |",
             "|---|---|---|---|" + "---|" * len(pushes)]
    for impact in IMPACTS:
        for phase, xs in PHASES.items():
            for x in xs:
                for m in (method.name for method in METHODS):
                    cells = [table[p, impact, phase, x][m] for p in pushes]
                    lines.append(f"| {impact} | {phase} | {x:g} | {m} | " + " | ".join(
                        "miss" if c != c else f"{c:.0f}" for c in cells) + " |")
    return "\n".join(lines)


def within_calm(table, method, phase):
    """The contacts of `phase` whose `method` latency is not within the margin of calm weather."""
    slow = []
    for (push, impact, where, x), row in table.items():
        if where != phase or push == 0.0:
            continue
        calm = table[0.0, impact, phase, x][method]
        late = row[method]
        limit = max(LATENCY_FACTOR * calm, calm + LATENCY_SLACK_MS)
        if not late <= limit:  # NaN (a miss) fails
            slow.append((push, impact, x, calm, late))
    return slow


CASES = [pytest.param(m, phase, id=f"{m}-{phase}",
                      marks=[pytest.mark.xfail(reason=BLIND_BELOW_V_MIN, strict=True)]
                      if phase == "crush" and m != "force" else [])
         for m in (method.name for method in METHODS) for phase in PHASES]


@pytest.mark.parametrize("method,phase", CASES)
def test_a_tailwind_or_a_push_along_the_closing_keeps_each_method_within_twice_calm(
        push_table, method, phase):
    """A drive braking against 50-200 N along the closing passes through zero at the contact; the
    force method's blanking of the drive's cut does not follow it there (it is believed only where
    the leaf crawls and only while the drive stays cut), so its latency stays within twice calm
    weather's. Before the blanking was limited to a crawling leaf it was blanked for 0.1 s: 108-121 ms stiff, 112-248 ms soft where
    the drive's force crossed zero (this test fails on that rule). The other methods do not blank; they are in the same table."""
    for (push, impact, where, x), row in push_table.items():
        if where == phase and method == "force":
            assert row[method] == row[method], (push, impact, x, row)  # force never misses
    assert not within_calm(push_table, method, phase)


def test_the_calm_row_of_the_push_table_is_the_campaign_s_figure(push_table):
    """The reference of the push table: in calm weather the force method flags the cruise contacts
    as in the campaign (8-9 ms stiff, 24-36 ms soft here; 8 and 27 ms on average there)."""
    cruise = [push_table[0.0, impact, "cruise", x]["force"] for impact in IMPACTS
              for x in PHASES["cruise"]]
    assert all(3.0 < t < 40.0 for t in cruise), cruise


# ------------------------------------------- each adaptation meets a contact while it is active

#: The seeds of the contacts that meet an active adaptation; the latency compared is their mean.
#: (2932 is left out: in the 0.5 Hz gusts it alarms in the cruise before its contact, as 2-5 of 20
#: such closings do, docs/detector.md "Which settings survive a changing world".)
SEEDS = (2931, 2933, 2934)
HEADWIND = {"F_external": -200.0}          # the reliability campaign's stress_headwind_200N
GUSTS = condition("gusts_100N").plant      # 50 N rms at 0.1 Hz, the leaf's admittance included
FAST_GUSTS = condition("gusts_100N_0.5Hz").plant


def soft_contacts(system, signature, x, plant=None, detector=None, at_contact=None):
    """Mean force latency [ms] of a soft contact at `x` over SEEDS (NaN if one is missed or
    preceded by an alarm), and `at_contact(result, i)` of each closing at its first contact."""
    lat, seen = [], []
    for seed in SEEDS:
        result, row = closing(system, signature, detector, impact="soft", x_obstacle=x, seed=seed,
                              plant=plant or {})
        lat.append(row["activation_ms_force"])
        if at_contact:
            seen.append(at_contact(result, int(np.argmax(result["F_contact"] > 0))))
    return float(np.mean(lat)), seen


@pytest.mark.parametrize("impact", IMPACTS)
def test_a_contact_that_starts_in_the_offset_window_is_flagged_within_one_and_a_half_calm(
        system, signature, impact):
    """0.6 mm into the travel, the first of the offset window's 50 samples after the first bin,
    with 200 N of tailwind in it (F_offset below -150 N at the contact): the window is a mean, so it
    takes at most half of a force that rises through it, and never more than offset_max = 400 N.
    The contact is flagged within 1.5 times its latency in calm weather with no window at all
    (measured 1.2-1.3). Its bound is the mean itself, not a parameter: a window 100 times longer
    still takes half (soft 116 ms against 100)."""
    def mean_latency(plant, detector):
        lat, offsets = [], []
        for seed in SEEDS:
            result, row = closing(system, signature, detector, impact=impact, x_obstacle=0.0006,
                                  seed=seed, plant=plant)
            lat.append(row["activation_ms_force"])
            offsets.append(result["F_offset"][int(np.argmax(result["F_contact"] > 0))])
        return float(np.mean(lat)), offsets

    calm, _ = mean_latency({}, {"offset_window": 0})
    windy, offsets = mean_latency({"F_external": 200.0}, {})
    assert max(offsets) < -150.0, offsets
    assert windy <= 1.5 * calm, (windy, calm)


def test_a_contact_on_top_of_a_large_offset_is_flagged_as_in_calm_weather(system, signature):
    """The offset estimate follows a 200 N headwind (F_offset over 150 N at the contact). It moves
    by at most 0.5 band per offset_distance = 20 mm of travel (2.25 N/mm at the cruise band of
    about 90 N), and never by more than OFFSET_SLOPE_MAX = 5 N/mm, a quarter of the soft bumper's
    20 N/mm, however fast its parameters make it: the soft contact is flagged within 25 % + 2 ms of
    calm weather's latency on defaults and with offset_distance = 1 mm (45 N/mm without the bound,
    which then takes more than twice as long: 58 ms against 26)."""
    calm, _ = soft_contacts(system, signature, 1.5)
    windy, offsets = soft_contacts(system, signature, 1.5, HEADWIND,
                                   at_contact=lambda r, i: r["F_offset"][i])
    assert min(offsets) > 150.0, offsets
    assert windy <= 1.25 * calm + 2.0, (windy, calm)
    fast, _ = soft_contacts(system, signature, 1.5, HEADWIND, {"offset_distance": 0.001})
    assert fast <= 1.25 * calm + 2.0, (fast, calm)  # held by OFFSET_SLOPE_MAX


def test_a_contact_in_a_widened_band_is_flagged_within_twice_calm(system, signature):
    """Gusts of 50 N rms at 0.5 Hz widen the force band (factor over 1.1 at the contact). The
    spread moves with a 2 s time constant and a contact counts at most k^2 in it, so a contact
    widens its own band by a few percent before it is flagged, and the factor stops at 1.5: the
    soft contact is flagged within twice calm weather's latency. With the rate bound taken away
    (spread_time_constant 0.05 s, the contact's own residual widening its band within the
    debounce) and the size bound with it (force_band_max 1e6), it takes more than twice as long."""
    calm, _ = soft_contacts(system, signature, 2.2)
    gusty, factors = soft_contacts(system, signature, 2.2, FAST_GUSTS,
                                   at_contact=lambda r, i: r["force_band_factor"][i])
    assert min(factors) > 1.1, factors
    assert gusty <= 2.0 * calm, (gusty, calm)
    unbounded, _ = soft_contacts(system, signature, 2.2, FAST_GUSTS,
                                 {"spread_time_constant": 0.05, "force_band_max": 1.0e6})
    assert not unbounded <= 2.0 * calm, (unbounded, calm)


def test_a_contact_in_the_gusty_slow_approach_is_flagged_within_twice_calm(system, signature):
    """In the slow approach of a gusty closing (gust level over 0.5 at the contact, the leaf at
    about 0.06 m/s) the offset's low-pass runs at the floor of offset_speed_floor = 0.1 m/s: at most
    0.5 band * 0.1 m/s / 20 mm, some 160 N/s, and never more than OFFSET_RATE_MAX = 250 N/s, against
    the soft bumper's 20 N/mm * 0.06 m/s = 1200 N/s. The soft contact is flagged within twice calm
    weather's latency on defaults and with a floor of 1 m/s (1.6 kN/s without the bound, which then
    takes more than five times as long: 407 ms against 68)."""
    calm, _ = soft_contacts(system, signature, 2.965)
    gusty, levels = soft_contacts(system, signature, 2.965, GUSTS,
                                  at_contact=lambda r, i: r["gust_level"][i])
    assert min(levels) > 0.5, levels
    assert gusty <= 2.0 * calm, (gusty, calm)
    fast, _ = soft_contacts(system, signature, 2.965, GUSTS, {"offset_speed_floor": 1.0})
    assert fast <= 2.0 * calm, (fast, calm)  # held by OFFSET_RATE_MAX


def test_the_native_build_enforces_the_same_physical_bounds_of_the_offset():
    """model.h's FEEKF_OFFSET_SLOPE_MAX and FEEKF_OFFSET_RATE_MAX are params.py's."""
    import re
    from pathlib import Path

    header = (Path(__file__).resolve().parent.parent / "fmu_src" / "FeekfDetectorNative"
              / "model.h").read_text()
    for name in ("OFFSET_SLOPE_MAX", "OFFSET_RATE_MAX"):
        value = float(re.search(rf"#define FEEKF_{name} (\S+)", header).group(1))
        assert value == getattr(params, name), name


# ------------------------------------------------------- both builds blank the same samples

def test_both_builds_blank_the_same_samples_of_a_tailwind_contact_in_the_crawl(
        plant_alone, native_fmu, detector_fmu, learned_by_both):
    """125 N along the closing (the drive's force near zero at the creep) and a soft contact 30 mm
    before closed: both detector builds agree on every Real output to 1e-9 and on the detection
    time exactly, on their own signatures of the same 15 closings."""
    from system.detector_host import DetectorHost

    sc = Scenario(impact="soft", x_obstacle=2.97, seed=2950, after_contact=0.5,
                  plant={"F_external": 125.0})
    r = plant_alone.run(sc)
    record = ["F_hat", "F_offset", "threshold_force", "force_band_factor", "gust_level"]
    out = {}
    for build, fmu in (("python", detector_fmu), ("native", native_fmu)):
        with DetectorHost(fmu, build) as host:
            out[build] = host.run_closing(r["i_meas"].tolist(), r["omega_meas"].tolist(),
                                          r["a_meas"].tolist(), record=record,
                                          mode=params.MODE_DETECT,
                                          signature_file=str(learned_by_both["files"][build]))
    assert out["python"]["t_detect_force"] == out["native"]["t_detect_force"] > 0
    for name in record:
        a, b = np.asarray(out["python"][name]), np.asarray(out["native"][name])
        assert np.allclose(a, b, rtol=1e-9, atol=1e-9), name
