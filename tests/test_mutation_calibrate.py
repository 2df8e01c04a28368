"""feekf calibrate (system/calibrate.py) without the plant FMU: fast enough to run once per
planted mutant (bench/mutation.py).

The fit's loop is tested here on a synthetic gate that stands in for
:class:`system.simulation.GateSystem`: a closing of the plant's parameters by the same force
balance :func:`system.logs.check_log` holds recordings to (a smooth speed ramp to v_max, the drive
current that moves the equivalent mass against rolling and viscous friction), with the sensor
noise of the plant's sigma_* parameters when noise_enabled. Its recordings pass every physical
check, so the least squares, the noise estimate, the bounds and the residual checks run as on the
real plant; tests/test_calibrate.py runs the same round trip through GatePlant.fmu.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from system import calibrate as cal
from system import plant
from system.calibrate import CalibrationError
from system.logs import G

HIDDEN = {"m_leaf": 700.0, "mu_roll": 0.02, "sigma_current": 0.08}
#: the recordings' lengths [s]: two closings of different lengths
DURATIONS = {3: 1.5, 4: 1.2}
KNOWN = {"mass_variation": 0.0, "friction_variation": 0.0}
#: the share of the leaf's vibration force (m_leaf * vibration_rms) on the drive current: about
#: 0.05 A at v_max, beside the sensor's 0.08
SHAKE_SHARE = 0.07
FIELDS = ("time", "i_meas", "omega_meas", "a_meas", "x_leaf")


class SyntheticGate:
    """GateSystem's interface (a context manager whose run(scenario) gives the closing's
    columns) around the force balance of check_log."""

    runs: list = []

    def __init__(self, plant_fmu=None):
        self.plant_fmu = plant_fmu

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def run(self, scenario):
        SyntheticGate.runs.append({**scenario.plant, "(impact)": scenario.impact,
                                   "(duration)": scenario.duration, "(seed)": scenario.seed,
                                   "(fmu)": self.plant_fmu})
        p = {**plant.DEFAULTS, **scenario.plant}
        draw = np.random.default_rng(1000 + scenario.seed).normal(0.0, 1.0, 3)
        p["m_leaf"] *= 1 + p["mass_variation"] * draw[0]  # the per-closing variation
        p["mu_roll"] *= 1 + p["friction_variation"] * draw[1]
        t = np.arange(int(math.floor(scenario.duration / p["Ts"])) + 1) * p["Ts"]
        r = np.clip(t / p["t_ramp"], 0.0, 1.0)
        v = p["v_max"] * r * r * (3 - 2 * r)
        a = p["v_max"] * 6 * r * (1 - r) / p["t_ramp"]
        tau = plant.transmission_ratio(p)
        force = (plant.equivalent_mass(p) * a + p["mu_roll"] * p["m_leaf"] * G * np.sign(v)
                 + (p["b_leaf"] + p["b_motor"]) * v)
        i = force * tau / (p["K_t"] * p["efficiency"])
        omega = v / tau
        if p["noise_enabled"]:
            rng = np.random.default_rng(scenario.seed)
            i = i + rng.normal(0.0, p["sigma_current"], t.size)
            # the rolling vibration on the leaf, which the drive current follows: a random
            # source on i_m beside its sensor noise (the moment method subtracts it)
            shake = (SHAKE_SHARE * p["m_leaf"] * p["vibration_rms"] * (v / p["v_max"])
                     * rng.normal(0.0, 1.0, t.size))
            i = i + shake * tau / (p["K_t"] * p["efficiency"])
            omega = omega + rng.normal(0.0, p["sigma_speed"], t.size)
            a = a + rng.normal(0.0, p["sigma_accel"], t.size)
        out = np.zeros(t.size, dtype=[(name, float) for name in FIELDS])
        for name, column in zip(FIELDS, (t, i, omega, a, np.cumsum(v) * p["Ts"])):
            out[name] = column
        return out


@pytest.fixture
def synthetic(monkeypatch):
    import system.simulation

    monkeypatch.setattr(system.simulation, "GateSystem", SyntheticGate)
    SyntheticGate.runs = []
    return SyntheticGate


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Two recordings of the hidden gate (DURATIONS), with its noise, read back from CSV."""
    from system.scenario import Scenario

    folder = tmp_path_factory.mktemp("synthetic")
    paths = [cal.write_recording(folder / f"closing{seed}.csv", SyntheticGate().run(
        Scenario(impact="none", seed=seed, duration=duration, plant={**KNOWN, **HIDDEN})))
        for seed, duration in DURATIONS.items()]
    return [cal.read_recording(path) for path in paths]


def _fit(recordings, parameters=tuple(HIDDEN), **kwargs):
    return cal.calibrate(recordings, list(parameters), **{"base": KNOWN, "plant_fmu": "unused",
                                                          **kwargs})


def test_the_synthetic_recordings_pass_every_physical_check(recordings):
    assert cal.check_recordings(recordings, KNOWN) == []


def test_the_fit_recovers_the_hidden_gate_and_its_current_noise(synthetic, recordings):
    fit = _fit(recordings)
    assert list(fit.values) == list(HIDDEN) and list(fit.sigma) == list(HIDDEN)
    assert fit.values["m_leaf"] == pytest.approx(700.0, rel=2e-3)
    assert fit.values["mu_roll"] == pytest.approx(0.02, rel=1e-2)
    assert fit.values["sigma_current"] == pytest.approx(0.08, rel=0.03)
    # the Jacobian's 1 sigma, s^2 (J^T J)^-1, from the model's derivatives in closed form: only
    # the current depends on m_leaf and mu_roll, and each signal is scaled by its spread
    p = {**plant.DEFAULTS, **fit.plant}
    tau, k = plant.transmission_ratio(p), p["K_t"] * p["efficiency"]
    columns = {"m_leaf": [], "mu_roll": []}
    scaled = []
    for rec, sim in zip(recordings, fit.fitted):
        v = rec.signals["omega_m"] * 0 + np.interp(rec.time, sim["time"], sim["omega_meas"]) * tau
        a = np.interp(rec.time, sim["time"], sim["a_meas"])
        columns["m_leaf"].append((a + p["mu_roll"] * G * np.sign(v)) * tau / k)
        columns["mu_roll"].append(p["m_leaf"] * G * np.sign(v) * tau / k)
    spread = {n: np.std(np.concatenate([r.signals[n] for r in recordings]))
              for n in ("i_m", "omega_m", "a_l", "x")}
    outputs = {"i_m": "i_meas", "omega_m": "omega_meas", "a_l": "a_meas", "x": "x_leaf"}
    for rec, sim in zip(recordings, fit.fitted):
        for n, out in outputs.items():
            scaled.append((np.interp(rec.time, sim["time"], sim[out]) - rec.signals[n]) / spread[n])
    scaled = np.concatenate(scaled)
    s2 = float(scaled @ scaled) / (scaled.size - 2)
    A = np.column_stack([np.concatenate(c) for c in columns.values()]) / spread["i_m"]
    expected = np.sqrt(s2 * np.diag(np.linalg.inv(A.T @ A)))
    for name, want in zip(columns, expected):
        assert fit.sigma[name] == pytest.approx(want, rel=0.05), name
    samples = sum(len(r.time) for r in recordings)
    assert fit.sigma["sigma_current"] == pytest.approx(
        fit.values["sigma_current"] / math.sqrt(2 * samples), rel=0.05)
    assert fit.plant == {**KNOWN, **fit.values}
    assert fit.failed_checks == [] and fit.nfev > 0 and fit.cost > 0
    assert len(fit.fitted) == len(recordings) and fit.recordings == recordings
    # the residual is the noise: the sensor's and the vibration's on the current, what the
    # fitted plant's random sources leave on it
    assert fit.residual_rms["i_m"] > 0.085
    assert fit.noise_rms["i_m"] == pytest.approx(fit.residual_rms["i_m"], rel=0.05)
    assert set(fit.noise_rms) == {"i_m", "omega_m", "a_l"}
    assert set(fit.residual_rms) == {"i_m", "omega_m", "a_l", "x"}
    assert fit.residual_rms["x"] < 1e-9


def test_the_least_squares_run_noise_free_and_the_noise_is_estimated_with_it_off(synthetic,
                                                                                 recordings):
    _fit(recordings)
    fit_runs = [r for r in synthetic.runs if r.get("noise_enabled") is False]
    assert fit_runs and all(r["resolver_bits"] == 0 and r["mass_variation"] == 0.0
                            and r["friction_variation"] == 0.0 for r in fit_runs)
    estimate = [r for r in synthetic.runs if r.get("noise_enabled") is True]
    assert len(estimate) == len(recordings) and all(r["sigma_current"] == 0.0 for r in estimate)
    final = synthetic.runs[-len(recordings):]  # the fitted plant with its own noise
    assert all("noise_enabled" not in r for r in final)


def test_the_fit_starts_from_the_base_clipped_into_the_bounds(synthetic, recordings):
    fit = _fit(recordings, ["m_leaf"], bounds={"m_leaf": (600.0, 1000.0)},
               base={**KNOWN, "mu_roll": 0.02, "sigma_current": 0.08, "m_leaf": 1200.0})
    assert fit.values["m_leaf"] == pytest.approx(700.0, rel=2e-3)
    assert fit.plant["m_leaf"] == fit.values["m_leaf"] and fit.plant["mu_roll"] == 0.02
    first = synthetic.runs[0]["m_leaf"]
    assert 600.0 < first < 1000.0 and first == pytest.approx(1000.0, rel=1e-6)


def test_a_value_the_data_push_onto_its_bound_is_refused_or_marked(synthetic, recordings):
    with pytest.raises(CalibrationError) as error:
        _fit(recordings, ["m_leaf"], bounds={"m_leaf": (800.0, 900.0)},
             base={**KNOWN, "mu_roll": 0.02, "sigma_current": 0.08})
    message = str(error.value)
    assert message.startswith("m_leaf = 800 sits on its lower bound (plausible 800 to 900): the "
                              "recordings push it out of a plausible gate")
    fit = _fit(recordings, ["m_leaf"], bounds={"m_leaf": (500.0, 650.0)}, accept_poor_fit=True,
               base={**KNOWN, "mu_roll": 0.02, "sigma_current": 0.08})
    assert any(line.startswith("m_leaf = 650 sits on its upper bound") for line in
               fit.failed_checks)


def test_a_noise_estimate_outside_its_bounds_is_clipped_and_marked(synthetic, recordings):
    fit = _fit(recordings, ["sigma_current"], bounds={"sigma_current": (0.0, 0.05)},
               accept_poor_fit=True, base={**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02})
    assert fit.values["sigma_current"] == 0.05
    (line,) = [f for f in fit.failed_checks if f.startswith("sigma_current")]
    assert line.startswith("sigma_current: its estimate 0.08") and line.endswith(
        "is outside its bounds 0 to 0.05: the recorded i_m is not the plant's signal plus noise "
        "(check its unit)")
    assert fit.nfev == 0 and fit.cost == 0.0  # nothing for the least squares to fit


def test_a_residual_beyond_the_noise_names_the_signal_and_the_factor(synthetic, recordings):
    with pytest.raises(CalibrationError) as error:
        _fit(recordings, ["mu_roll"], base={**KNOWN, "m_leaf": 900.0, "sigma_current": 0.08})
    message = str(error.value)
    assert message.startswith("the residual rms of i_m, ")
    assert "times the" in message and "(at most 3): the plant cannot follow the recorded i_m" \
        in message


@pytest.mark.parametrize("parameters, bounds, message", [
    ([], None, "no parameter to fit given"),
    (["no_such"], None, "no_such is not a GatePlant parameter (docs/plant.md)"),
    (["noise_enabled"], None, "noise_enabled is not a Real GatePlant parameter; it cannot be "
                              "fitted"),
    (["x_leaf"], None, "x_leaf is not a Real GatePlant parameter; it cannot be fitted"),
    (["m_leaf"], {"m_leaf": (900.0, 800.0)}, "parameter m_leaf: bounds (900.0, 800.0) are not "
                                             "lower < upper"),
    (["m_leaf"], {"m_leaf": (800.0, 800.0)}, "parameter m_leaf: bounds (800.0, 800.0) are not "
                                             "lower < upper"),
])
def test_a_bad_request_is_refused_with_one_line_before_any_simulation(synthetic, recordings,
                                                                      parameters, bounds,
                                                                      message):
    with pytest.raises(CalibrationError) as error:
        _fit(recordings, parameters, bounds=bounds)
    assert str(error.value) == message
    assert synthetic.runs == []


def test_no_recording_and_a_parameter_without_a_range_are_refused(synthetic, recordings,
                                                                 monkeypatch):
    with pytest.raises(CalibrationError, match="^no recording given$"):
        cal.calibrate([], ["m_leaf"], plant_fmu="unused")
    monkeypatch.delitem(plant.PLAUSIBLE, "sigma_current")
    with pytest.raises(CalibrationError) as error:
        _fit(recordings, ["m_leaf", "sigma_current"])
    assert str(error.value) == ("parameter sigma_current has no plausible range in "
                                "system/plant.py PLAUSIBLE; give its bounds")
    assert synthetic.runs == []
    fit = _fit(recordings, ["sigma_current", "sigma_current"],
               bounds={"sigma_current": (0.0, 0.5)}, base={**KNOWN, "m_leaf": 700.0,
                                                           "mu_roll": 0.02})
    assert list(fit.values) == ["sigma_current"]  # a parameter named twice is fitted once


def test_recordings_that_fail_their_checks_are_refused_with_the_count(synthetic, recordings,
                                                                     tmp_path):
    import dataclasses

    slow = [dataclasses.replace(r, signals={**r.signals, "omega_m": r.signals["omega_m"] / 10})
            for r in recordings]
    problems = cal.check_recordings(slow, KNOWN)
    assert len(problems) == 2
    with pytest.raises(CalibrationError) as error:
        _fit(slow)
    assert str(error.value) == (problems[0] + " (and 1 more failed check(s); --accept-poor-fit "
                                "writes the fit anyway)")
    assert cal.refuse_failed_checks(problems[:1], True) == problems[:1]
    with pytest.raises(CalibrationError) as error:
        cal.refuse_failed_checks(problems[:1], False)
    assert str(error.value) == problems[0]
    assert cal.refuse_failed_checks([], False) == []


def test_without_a_plant_fmu_the_dist_ones_are_used_built_if_missing(synthetic, recordings,
                                                                    monkeypatch):
    import system.build.registry
    from system.build.codegen import DIST

    asked = []
    monkeypatch.setattr(system.build.registry, "ensure_fmus", lambda dist: asked.append(dist) or
                        {"plant": "dist-plant.fmu"})
    opened = []
    def opening(self, fmu=None):
        opened.append(fmu)
        self.plant_fmu = fmu

    monkeypatch.setattr(SyntheticGate, "__init__", opening)
    base = {**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02}
    cal.calibrate(recordings, ["sigma_current"], base=base)
    assert asked == [DIST] and opened == ["dist-plant.fmu"]
    cal.calibrate(recordings, ["sigma_current"], base=base, plant_fmu="mine.fmu")
    assert asked == [DIST] and opened == ["dist-plant.fmu", "mine.fmu"]


def test_a_trial_point_the_plant_refuses_is_one_line(synthetic, recordings, monkeypatch):
    from system.fmu_host import FmuError

    def refuse(self, scenario):
        raise FmuError("fmi2DoStep failed")

    monkeypatch.setattr(SyntheticGate, "run", refuse)
    with pytest.raises(CalibrationError) as error:
        _fit(recordings, ["m_leaf"])
    assert str(error.value) == "the plant could not simulate a trial point: fmi2DoStep failed"


def test_the_start_values_are_the_fmus_under_the_base():
    from system.build.models import gate_plant_model

    overrides = gate_plant_model().start_overrides
    name = next(iter(overrides))
    start = cal._start_values({"m_leaf": 1.0}, ["m_leaf", name, "mu_roll"])
    assert start == {"m_leaf": 1.0, name: overrides[name], "mu_roll": plant.DEFAULTS["mu_roll"]}


# ------------------------------------------------------------------ what is written

@pytest.fixture(scope="module")
def result(recordings):
    """A result as a fit of the hidden gate gives it, made by hand (no fit: these tests are of
    what is written)."""
    from system.scenario import Scenario

    values = {"m_leaf": 700.123456789, "mu_roll": 0.0199876, "sigma_current": 0.0797}
    fitted = [SyntheticGate().run(Scenario(impact="none", duration=float(r.time[-1]),
                                           plant={**KNOWN, **values, "noise_enabled": False}))
              for r in recordings]
    return cal.CalibrationResult(
        values=values, sigma={"m_leaf": 0.0123456, "mu_roll": 4.2e-5, "sigma_current": 0.00104},
        plant={**KNOWN, **values}, residual_rms={"i_m": 0.0801, "omega_m": 0.2, "a_l": 0.02,
                                                 "x": 1.5e-12},
        fitted=fitted, recordings=recordings, cost=12.5, nfev=17,
        noise_rms={"i_m": 0.0799, "omega_m": 0.19, "a_l": 0.021})


def test_the_fitted_table_is_a_scenario_with_units_and_uncertainties(result, tmp_path):
    from system.scenario import load_scenario

    text = result.plant_toml()
    lines = text.splitlines()
    assert lines[0] == ("# Fitted by feekf calibrate (system/calibrate.py) from 2 recorded "
                        "closing(s): closing3.csv, closing4.csv")
    assert lines[1].startswith("# Uncertainties: 1 sigma from the Jacobian")
    assert lines[2] == "[plant]" and text.endswith("\n")
    assert f"m_leaf = {result.values['m_leaf']!r}  # kg, fitted, +- " \
           f"{result.sigma['m_leaf']:.3g} (1 sigma)" in lines
    assert "mass_variation = 0.0  # 1" in lines
    path = tmp_path / "fitted.toml"
    path.write_text(text)
    assert load_scenario(path).plant == result.plant


def test_a_poor_fit_and_a_short_gate_are_marked_in_the_table(result):
    import dataclasses

    poor = dataclasses.replace(result, failed_checks=["one", "two"],
                               plant={**result.plant, "stroke": 1.0, "noise_enabled": False})
    lines = poor.plant_toml().splitlines()
    assert lines[2] == "# POOR FIT, written by --accept-poor-fit: 2 check(s) failed (report.md)"
    assert lines[3:7] == ["[scenario]", "x_obstacle = 0.5  # m, within this gate's stroke (the "
                          "default lies beyond it)", "", "[plant]"]
    assert "noise_enabled = false  # -" in lines and "stroke = 1.0  # m" in lines
    assert "[scenario]" not in result.plant_toml()
    long = dataclasses.replace(result, plant={**result.plant, "stroke": 1.5})
    assert "[scenario]" not in long.plant_toml()  # the obstacle at 1.5 m is on this travel


def test_the_report_lists_every_value_and_signal_and_marks_a_poor_fit(result):
    import dataclasses

    lines = result.report().splitlines()
    samples = sum(len(r.time) for r in result.recordings)
    assert lines[0] == (f"# Calibration: 2 recorded closing(s), {samples} samples, {result.nfev} "
                        "evaluations of the least squares (finite-difference Jacobians apart)")
    low, high = plant.PLAUSIBLE["m_leaf"]
    assert (f"| `m_leaf` | {result.values['m_leaf']:.6g} | {result.sigma['m_leaf']:.3g} | kg | "
            f"{low:.6g} to {high:.6g} |") in lines
    assert (f"| `i_m` | {result.residual_rms['i_m']:.4g} | {result.noise_rms['i_m']:.4g} | A |"
            in lines)
    assert f"| `x` | {result.residual_rms['x']:.4g} | - | m |" in lines
    assert "Recordings used:" not in lines
    poor = dataclasses.replace(result, failed_checks=["a check"], recordings=[
        dataclasses.replace(r, notes=["cut at 1 s"]) for r in result.recordings])
    lines = poor.report().splitlines()
    assert lines[:4] == ["**POOR FIT, written by --accept-poor-fit.** These checks failed:", "",
                         "- a check", ""]
    assert lines[-4:] == ["Recordings used:", "", "- cut at 1 s", "- cut at 1 s"]


def test_the_outputs_are_the_table_the_report_and_a_plot(result, tmp_path):
    paths = cal.write_outputs(result, tmp_path / "out")
    assert paths == {"toml": tmp_path / "out" / "fitted.toml",
                     "report": tmp_path / "out" / "report.md", "plot": tmp_path / "out" / "fit.png"}
    assert paths["toml"].read_text() == result.plant_toml()
    assert paths["report"].read_text() == result.report()
    assert paths["plot"].read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["fit.png", "fitted.toml",
                                                                    "report.md"]


# ------------------------------------------------------------------ the fit's details

def test_every_simulation_is_an_impact_free_closing_as_long_as_its_recording(synthetic,
                                                                            recordings):
    _fit(recordings, ["sigma_current"], base={**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02})
    ends = [float(r.time[-1]) + 1e-9 for r in recordings]
    assert synthetic.runs and all(run["(impact)"] == "none" for run in synthetic.runs)
    assert [run["(duration)"] for run in synthetic.runs] == ends * (len(synthetic.runs) // 2)


def test_recordings_given_by_path_are_read_as_recordings(synthetic, recordings):
    base = {**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02}
    by_path = _fit([str(r.path) for r in recordings], ["sigma_current"], base=base)
    assert by_path.values == _fit(recordings, ["sigma_current"], base=base).values
    assert [r.path for r in by_path.recordings] == [r.path for r in recordings]


def test_the_checks_judge_the_recordings_against_the_base_plant(synthetic, recordings):
    assert cal.check_recordings(recordings) == []
    slow_gate = {"v_max": 0.05}  # a gate four times slower than the recorded one
    problems = cal.check_recordings(recordings, slow_gate)
    assert len(problems) == 2 and all("top speed" in line for line in problems)
    with pytest.raises(CalibrationError, match="top speed"):
        _fit(recordings, ["sigma_current"], base={**KNOWN, **slow_gate})


def test_failed_checks_accepted_are_kept_first_in_the_result(synthetic, recordings):
    import dataclasses

    slow = [dataclasses.replace(r, signals={**r.signals, "omega_m": r.signals["omega_m"] / 10})
            for r in recordings]
    fit = _fit(slow, ["sigma_current"], base={**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02},
               accept_poor_fit=True)
    assert fit.failed_checks[:2] == cal.check_recordings(slow, KNOWN)


def test_a_parameter_starting_at_zero_is_scaled_by_its_range_and_fitted(synthetic, recordings):
    fit = _fit(recordings, ["b_motor"], base={**KNOWN, **HIDDEN, "b_motor": 0.0})
    low, high = plant.PLAUSIBLE["b_motor"]
    first = synthetic.runs[0]["b_motor"]
    assert first == pytest.approx(low + 1e-9 * (high - low), rel=1e-6)
    assert fit.values["b_motor"] == pytest.approx(plant.DEFAULTS["b_motor"], rel=0.05)


@pytest.mark.parametrize("start, first", [(800.0, 800.0), (500.0, 600.0 + 4e-7),
                                          (1200.0, 1000.0 - 4e-7)])
def test_the_first_trial_is_the_start_moved_just_inside_the_bounds(synthetic, recordings, start,
                                                                   first):
    _fit(recordings, ["m_leaf"], bounds={"m_leaf": (600.0, 1000.0)},
         base={**KNOWN, "mu_roll": 0.02, "sigma_current": 0.08, "m_leaf": start})
    assert synthetic.runs[0]["m_leaf"] == pytest.approx(first, abs=1e-9)


def test_a_value_near_its_bound_but_off_it_is_no_failure(synthetic, recordings):
    """The margin is ON_BOUND of the bounds' span (0.01 kg of 700 to 710), not of their sum."""
    fit = _fit(recordings, ["m_leaf"], bounds={"m_leaf": (700.0, 710.0)},
               base={**KNOWN, "mu_roll": 0.02, "sigma_current": 0.08})
    assert 700.01 < fit.values["m_leaf"] < 701.41 and fit.failed_checks == []


def test_a_noise_estimate_below_its_lower_bound_is_raised_to_it_and_marked(synthetic, recordings):
    fit = _fit(recordings, ["sigma_current"], bounds={"sigma_current": (0.1, 0.5)},
               accept_poor_fit=True, base={**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02})
    assert fit.values["sigma_current"] == 0.1
    assert any(line.startswith("sigma_current: its estimate 0.08") for line in fit.failed_checks)


def test_a_recording_without_sensor_noise_gives_an_estimate_of_zero_which_is_marked(synthetic,
                                                                                   tmp_path):
    from system.scenario import Scenario

    quiet = [cal.read_recording(cal.write_recording(tmp_path / f"quiet{seed}.csv",
                                                    SyntheticGate().run(Scenario(
                                                        impact="none", seed=seed, duration=1.0,
                                                        plant={**KNOWN, **HIDDEN,
                                                               "sigma_current": 0.0}))))
             for seed in (5, 6)]
    fit = _fit(quiet, ["sigma_current"], accept_poor_fit=True,
               base={**KNOWN, "m_leaf": 700.0, "mu_roll": 0.02})
    assert fit.values["sigma_current"] == 0.0
    assert any(line.startswith("sigma_current: its estimate 0 is outside its bounds 0 to 0.5")
               for line in fit.failed_checks)


def test_the_residual_check_gives_the_rms_the_noise_and_their_ratio_in_units(synthetic,
                                                                           recordings):
    import re

    fit = _fit(recordings, ["mu_roll"], accept_poor_fit=True,
               base={**KNOWN, "m_leaf": 900.0, "sigma_current": 0.08})
    (line,) = [f for f in fit.failed_checks if f.startswith("the residual rms of i_m")]
    match = re.match(r"the residual rms of i_m, (\S+) A, is (\S+) times the (\S+) A the fitted "
                     r"plant's noise leaves on it \(at most 3\)", line)
    assert match, line
    rms, ratio, level = map(float, match.groups())
    assert rms == pytest.approx(fit.residual_rms["i_m"], rel=1e-3)
    assert level == pytest.approx(fit.noise_rms["i_m"], rel=1e-3)
    assert ratio == pytest.approx(rms / level, rel=1e-2) and ratio > 3


def test_recorded_closings_are_impact_free_csv_files_of_the_plant_given(synthetic, tmp_path):
    paths = cal.record_closings("gate.fmu", tmp_path / "new" / "rec", {"m_leaf": 650.0})
    assert paths == [tmp_path / "new" / "rec" / "closing3.csv",
                     tmp_path / "new" / "rec" / "closing4.csv"]
    for path, run, seed in zip(paths, synthetic.runs, (3, 4)):
        rec = cal.read_recording(path)
        assert rec.time[-1] == pytest.approx(2.5, abs=1e-3)
        assert run["m_leaf"] == 650.0 and run["(impact)"] == "none"
        assert (run["(seed)"], run["(fmu)"]) == (seed, "gate.fmu")
    again = cal.record_closings("gate.fmu", tmp_path / "new" / "rec", {"m_leaf": 650.0},
                                seeds=(5,), duration=1.0)  # into the folder made before
    assert again == [tmp_path / "new" / "rec" / "closing5.csv"]
    assert cal.read_recording(again[0]).time[-1] == pytest.approx(1.0, abs=1e-3)


def test_a_recording_with_a_contact_is_refused_unless_cut_and_columns_are_mapped(tmp_path,
                                                                                recordings):
    rec = recordings[0]
    n = len(rec.time)
    rows = ["time [s],I_motor [A],omega_m [rad/s],a_l [m/s2],F_contact [N]"] + [
        ",".join(repr(float(rec.signals[c][k])) for c in ("time", "i_m", "omega_m", "a_l"))
        + f",{100.0 if k >= n - 100 else 0.0}" for k in range(n)]
    path = tmp_path / "hit.csv"
    path.write_text("\n".join(rows) + "\n")
    columns = {"i_m": "I_motor"}
    with pytest.raises(CalibrationError) as error:
        cal.read_recording(path, columns)
    assert str(error.value) == (f"{path}: line {n - 100 + 2}: F_contact > 0; a recording must be "
                                "an impact-free closing (feekf simulate --impact none)")
    cut = cal.read_recording(path, columns, contact="cut")
    assert len(cut.time) == n - 100
    assert np.array_equal(cut.signals["i_m"], rec.signals["i_m"][:n - 100])
    with pytest.raises(CalibrationError, match="missing column"):
        cal.read_recording(path, contact="cut")  # without the mapping: no i_m


def test_the_obstacle_of_a_short_gate_is_put_halfway_to_a_tenth_of_a_millimetre(result):
    import dataclasses

    short = dataclasses.replace(result, plant={**result.plant, "stroke": 1.23457})
    assert "x_obstacle = 0.6173  # m, within this gate's stroke (the default lies beyond it)" \
        in short.plant_toml().splitlines()


def test_the_report_reads_as_written(result):
    import dataclasses

    small = dataclasses.replace(
        result, values={"m_leaf": 700.123456789, "v_max": 0.2}, sigma={"m_leaf": 0.0123456,
                                                                       "v_max": 0.001},
        residual_rms={"i_m": 0.0801, "x": 1.5e-12}, noise_rms={"i_m": 0.0799},
        recordings=[dataclasses.replace(r, notes=[f"note {j}"])
                    for j, r in enumerate(result.recordings)])
    samples = sum(len(r.time) for r in result.recordings)
    low, high = plant.PLAUSIBLE["m_leaf"]
    assert small.report() == "\n".join([
        f"# Calibration: 2 recorded closing(s), {samples} samples, 17 evaluations of the least "
        "squares (finite-difference Jacobians apart)", "",
        "| parameter | fitted | 1 sigma | unit | plausible range |", "|---|---|---|---|---|",
        f"| `m_leaf` | 700.123 | 0.0123 | kg | {low:.6g} to {high:.6g} |",
        "| `v_max` | 0.2 | 0.001 | m/s | nan to nan |",  # no plausible range: none given
        "", "| signal | residual RMS (recorded - fitted, noise-free) | fitted plant's noise RMS | "
        "unit |", "|---|---|---|---|",
        "| `i_m` | 0.0801 | 0.0799 | A |", "| `x` | 1.5e-12 | - | m |",
        "", "Recordings used:", "", "- note 0", "- note 1"]) + "\n"
    poor = dataclasses.replace(small, failed_checks=["a check", "another"])
    assert poor.report() == ("**POOR FIT, written by --accept-poor-fit.** These checks failed:\n\n"
                             "- a check\n- another\n\n" + small.report())


def test_the_outputs_go_into_a_new_nested_folder_or_an_existing_one(result, tmp_path):
    nested = tmp_path / "a" / "b"
    cal.write_outputs(result, nested)
    again = cal.write_outputs(result, nested)  # the folder exists now
    assert again["report"].read_text() == result.report()


def test_the_plot_shows_each_signal_recorded_against_fitted_on_one_time_axis(result, tmp_path,
                                                                            monkeypatch):
    import struct

    import matplotlib.pyplot as plt

    closed = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: (closed.append(fig), real_close(fig)))
    path = cal.plot_fit(result, tmp_path / "fit.png")
    (fig,) = closed
    axes = fig.axes
    names = list(result.residual_rms)
    assert len(axes) == len(names)
    rec, fitted = result.recordings[0], result.fitted[0]
    for ax, name in zip(axes, names):
        recorded, model = ax.get_lines()
        assert np.array_equal(recorded.get_xdata(), rec.time)
        assert np.array_equal(recorded.get_ydata(), rec.signals[name])
        assert np.array_equal(model.get_xdata(), fitted["time"])
        assert np.array_equal(model.get_ydata(), fitted[cal.COLUMNS[name][1]])
        assert (recorded.get_label(), model.get_label()) == ("recorded", "fitted (noise-free)")
        assert ax.get_ylabel() == f"{name} [{cal.COLUMNS[name][0]}]"
        assert ax.get_shared_x_axes().joined(ax, axes[0])
    assert axes[0].get_legend() is not None and axes[1].get_legend() is None
    assert axes[-1].get_xlabel() == "time [s]" and axes[0].get_xlabel() == ""
    assert fig._suptitle.get_text() == "feekf calibrate: closing3.csv"
    width, height = struct.unpack(">II", path.read_bytes()[16:24])  # the PNG's IHDR
    assert (width, height) == (880, round(2.2 * len(names) * 110))  # 8 in wide, at 110 dpi
