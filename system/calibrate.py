"""Fitting GatePlant parameters to recorded closings of a real gate: ``feekf calibrate``.

A recording is one impact-free closing from rest, as a CSV log of :mod:`system.logs` (the
columns, their units, the names of ``feekf simulate``'s CSV and the ``--columns`` mapping are
there, shared with ``feekf replay``). A closing with a contact force (``F_contact > 0``) is
refused by :func:`read_recording`, or cut before the contact on request (the CLI does).

Checks: before the fit, :func:`system.logs.check_log` holds each recording against physics (time
step, start from rest, speed, acceleration and current scales); after it, each signal's residual
must be within :data:`NOISE_FACTOR` of the noise the fitted plant leaves on it, and no fitted
value may sit on its bound (:data:`ON_BOUND`). A failing check raises :class:`CalibrationError`
with one line naming the likely mistake; ``accept_poor_fit`` keeps the result, its report marked.

Method: the plant FMU simulates each recorded closing noise-free and without per-closing
variation, and :func:`scipy.optimize.least_squares` moves the chosen parameters within their
plausible ranges (:data:`system.plant.PLAUSIBLE`) to minimise the recorded-minus-simulated
signals, each divided by the recording's standard deviation of that signal so that no unit
dominates. The sensor noise levels (``sigma_current``, ``sigma_speed``, ``sigma_accel``) are not
least-squares parameters: each is the recorded residual variance of its signal less the variance
that the other random sources of the fitted plant leave on it (a simulation of the fitted plant
with that noise switched off), the method of moments through the plant.

The 1-sigma uncertainties come from the Jacobian at the solution, ``s^2 (J^T J)^-1``. They assume
white residuals; the residuals of a closed loop are coloured, so they are lower bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from system import plant
from system.logs import (ALIASES, COLUMNS, CONTACT, MAX_START, MIN_SAMPLES, REQUIRED, Log,  # noqa: F401
                         LogError, check_log, read_log)

#: Noise parameters estimated from the residual of their signal (method of moments).
NOISE = {"sigma_current": "i_m", "sigma_speed": "omega_m", "sigma_accel": "a_l"}
#: The least squares simulate without per-closing draw, random source or resolver quantisation: a
#: smooth objective (the quantisation of the recording stays in its residual, as noise).
FIT_SETTINGS = {"noise_enabled": False, "mass_variation": 0.0, "friction_variation": 0.0,
                "resolver_bits": 0}
#: After the fit, each signal's residual rms (recorded - fitted, noise-free) may be at most this
#: many times the rms the fitted plant's own random sources leave on it: "a few times" its noise.
#: A sound fit gives about 1; speed in rpm gives thousands.
NOISE_FACTOR = 3.0
#: A fitted value closer to a bound than this fraction of the bounds' span sits on the bound: the
#: data pushed it out of the plausible range.
ON_BOUND = 1e-3


#: The round trip's hidden gate (tests/test_calibrate.py, bench/calibrate_round_trip.py): a
#: heavier leaf, more rolling friction, a lower speed-loop gain and a noisier current sensor than
#: the defaults (620 kg, 0.015, the designed Kp of 0.19 A.s/rad, 0.05 A); KNOWN, the values the
#: fit is given.
HIDDEN = {"m_leaf": 700.0, "mu_roll": 0.02, "Kp": 0.15, "sigma_current": 0.08}
KNOWN = {"mass_variation": 0.0, "friction_variation": 0.0}


class CalibrationError(LogError):
    """A recording or a fit request is invalid, or a check failed; the message is one line
    naming the problem."""


#: One recorded closing (:class:`system.logs.Log`): the columns present in the file, SI units.
Recording = Log


@dataclass
class CalibrationResult:
    """What :func:`calibrate` found.

    Attributes
    ----------
    values : dict
        Fitted parameter -> value [SI unit of the parameter table].
    sigma : dict
        Fitted parameter -> 1-sigma uncertainty [same unit].
    plant : dict
        Every GatePlant start value of the fitted plant: the fixed ones and the fitted ones.
    residual_rms : dict
        Signal -> RMS of recorded minus simulated over every recording [unit of the signal].
    fitted : list of numpy.ndarray
        The fitted plant's noise-free simulation of each recording, on its time base.
    recordings : list of Recording
    cost, nfev : float, int
        Final least-squares cost and function evaluations.
    noise_rms : dict
        Signal -> RMS the fitted plant's random sources leave on it [unit of the signal], what
        the residual is checked against.
    failed_checks : list of str
        The checks that failed and were accepted (``accept_poor_fit``); empty on a sound fit.
    """

    values: dict
    sigma: dict
    plant: dict
    residual_rms: dict
    fitted: list = field(repr=False)
    recordings: list = field(repr=False)
    cost: float = 0.0
    nfev: int = 0
    noise_rms: dict = field(default_factory=dict)
    failed_checks: list = field(default_factory=list)

    def plant_toml(self) -> str:
        """A scenario TOML ``[plant]`` table of the fitted plant, uncertainties as comments."""
        lines = ["# Fitted by feekf calibrate (system/calibrate.py) from "
                 f"{len(self.recordings)} recorded closing(s): "
                 + ", ".join(r.path.name for r in self.recordings),
                 "# Uncertainties: 1 sigma from the Jacobian, white residuals assumed (a lower bound).",
                 *([f"# POOR FIT, written by --accept-poor-fit: {len(self.failed_checks)} check(s) "
                    "failed (report.md)"] if self.failed_checks else []),
                 "[plant]"]
        from system.scenario import Scenario

        stroke = self.plant.get("stroke", plant.DEFAULTS["stroke"])
        if not Scenario.x_obstacle <= stroke:  # the scenario's default obstacle is off this travel
            lines[-1:-1] = ["[scenario]", f"x_obstacle = {round(stroke / 2, 4)!r}  # m, within "
                            "this gate's stroke (the default lies beyond it)", ""]
        for name, value in self.plant.items():
            v = plant.variable(name)
            text = str(value).lower() if v.type == "Boolean" else repr(value)
            note = f"  # {v.unit or '-'}"
            if name in self.values:
                note += f", fitted, +- {self.sigma[name]:.3g} (1 sigma)"
            lines.append(f"{name} = {text}{note}")
        return "\n".join(lines) + "\n"

    def report(self) -> str:
        """The fit report (Markdown): fitted values with uncertainties, residual RMS per signal."""
        lines = [f"# Calibration: {len(self.recordings)} recorded closing(s), "
                 f"{sum(len(r.time) for r in self.recordings)} samples, {self.nfev} evaluations "
                 "of the least squares (finite-difference Jacobians apart)", "",
                 "| parameter | fitted | 1 sigma | unit | plausible range |", "|---|---|---|---|---|"]
        for name, value in self.values.items():
            low, high = plant.PLAUSIBLE.get(name, (float("nan"), float("nan")))
            lines.append(f"| `{name}` | {value:.6g} | {self.sigma[name]:.3g} | "
                         f"{plant.variable(name).unit or '-'} | {low:.6g} to {high:.6g} |")
        lines += ["", "| signal | residual RMS (recorded - fitted, noise-free) | fitted plant's "
                  "noise RMS | unit |", "|---|---|---|---|"]
        for name, rms in self.residual_rms.items():
            level = self.noise_rms.get(name)
            lines.append(f"| `{name}` | {rms:.4g} | {'-' if level is None else f'{level:.4g}'} | "
                         f"{COLUMNS[name][0]} |")
        notes = [note for rec in self.recordings for note in rec.notes]
        if notes:
            lines += ["", "Recordings used:", "", *(f"- {note}" for note in notes)]
        if self.failed_checks:
            lines[0:0] = ["**POOR FIT, written by --accept-poor-fit.** These checks failed:", "",
                          *(f"- {line}" for line in self.failed_checks), ""]
        return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- recordings

def read_recording(path: str | Path, columns: dict | None = None,
                   contact: str = "refuse") -> Recording:
    """Reads one recorded closing (:func:`system.logs.read_log`, the columns of
    docs/replay.md); by default a closing with a contact (``F_contact > 0``) is refused, with
    ``contact="cut"`` its samples before the contact are kept.

    Raises
    ------
    CalibrationError
        One line naming the file and the problem: missing file or column, wrong unit, a value
        that is not a finite number, too few samples, time not increasing.
    """
    try:
        return read_log(path, columns, contact)
    except LogError as error:
        raise CalibrationError(str(error)) from None


def write_recording(path: str | Path, result: np.ndarray) -> Path:
    """Writes a simulated closing (:meth:`GateSystem.run`) as a recording, atomically."""
    from system.atomic import write_rows

    rows = [{f"{name} [{unit}]": float(result[output][k]) if output else float(result["time"][k])
             for name, (unit, output) in COLUMNS.items()} for k in range(len(result))]
    write_rows(Path(path), rows)
    return Path(path)


def record_closings(plant_fmu, folder: str | Path, values: dict, seeds=(3, 4),
                    duration: float = 2.5) -> list[Path]:
    """Recordings of impact-free closings of the plant FMU with start values `values` (a gate
    whose parameters a round trip hides from :func:`calibrate`), one CSV per seed."""
    from system.scenario import Scenario
    from system.simulation import GateSystem

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with GateSystem(plant_fmu) as system:
        return [write_recording(folder / f"closing{seed}.csv",
                                system.run(Scenario(impact="none", seed=seed, duration=duration,
                                                    plant=values)))
                for seed in seeds]


# ----------------------------------------------------------------------------------- fit

def _bounds(names, bounds) -> tuple[np.ndarray, np.ndarray]:
    low, high = [], []
    for name in names:
        span = (bounds or {}).get(name, plant.PLAUSIBLE.get(name))
        if span is None:
            raise CalibrationError(f"parameter {name} has no plausible range in system/plant.py "
                                   "PLAUSIBLE; give its bounds")
        if not span[0] < span[1]:
            raise CalibrationError(f"parameter {name}: bounds {span} are not lower < upper")
        low.append(float(span[0]))
        high.append(float(span[1]))
    return np.array(low), np.array(high)


def check_recordings(recordings, base: dict | None = None) -> list[str]:
    """The failed physical checks of every recording (:func:`system.logs.check_log`) against
    the plant of `base` (its [plant] table over the defaults), one line each."""
    return [line for rec in recordings for line in check_log(rec, base)]


def refuse_failed_checks(problems: list[str], accept_poor_fit: bool) -> list[str]:
    """`problems` to keep in the report, or the first raised as the one line of the error."""
    if problems and not accept_poor_fit:
        more = len(problems) - 1
        raise CalibrationError(problems[0] + (f" (and {more} more failed check(s); "
                                              "--accept-poor-fit writes the fit anyway)"
                                              if more else ""))
    return problems


def calibrate(recordings, parameters, bounds: dict | None = None, base: dict | None = None,
              plant_fmu: str | Path | None = None,
              accept_poor_fit: bool = False) -> CalibrationResult:
    """Fits GatePlant parameters to recorded closings.

    Parameters
    ----------
    recordings : list of path or Recording
        Recorded impact-free closings from rest (:func:`read_recording`).
    parameters : list of str
        GatePlant parameters to fit: Real parameters of the table, or the noise levels of
        :data:`NOISE` (estimated from the residuals).
    bounds : dict, optional
        name -> (lower, upper) replacing the plausible range of :data:`system.plant.PLAUSIBLE`.
    base : dict, optional
        The fixed GatePlant start values (e.g. a scenario's [plant] table); the fit starts from
        them (or from the defaults), clipped into the bounds.
    plant_fmu : path, optional
        GatePlant.fmu (default: dist/GatePlant.fmu, built if missing).
    accept_poor_fit : bool
        Keep a result whose checks failed (the recordings' physical checks, the residuals
        against the noise, a value on its bound), each failure listed in
        :attr:`CalibrationResult.failed_checks` and marked in the report; by default the first
        failure raises.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        A bad recording, an unknown or non-Real parameter, bounds that do not hold the range, a
        failed check (one line naming the likely mistake).
    """
    from scipy.optimize import least_squares

    from system.fmu_host import FmuError
    from system.scenario import Scenario, ScenarioError
    from system.simulation import GateSystem

    recs = [r if isinstance(r, Recording) else read_recording(r) for r in recordings]
    if not recs:
        raise CalibrationError("no recording given")
    params = list(dict.fromkeys(parameters))
    if not params:
        raise CalibrationError("no parameter to fit given")
    base = dict(base or {})
    for name in params:
        try:
            v = plant.variable(name)
        except KeyError:
            raise CalibrationError(f"{name} is not a GatePlant parameter (docs/plant.md)") from None
        if v.causality != "parameter" or v.type != "Real":
            raise CalibrationError(f"{name} is not a Real GatePlant parameter; it cannot be fitted")
    failed = refuse_failed_checks(check_recordings(recs, base), accept_poor_fit)
    noise = [p for p in params if p in NOISE]
    fitted_names = [p for p in params if p not in NOISE]
    start_values = _start_values(base, params)
    _bounds(params, bounds)  # every parameter has bounds, before any simulation
    low, high = _bounds(fitted_names, bounds)
    if plant_fmu is None:
        from system.build.registry import DIST, ensure_fmus

        plant_fmu = ensure_fmus(DIST)["plant"]
    signals = [n for n in COLUMNS if n != "time" and all(n in r.signals for r in recs)]
    scales = {n: max(float(np.std(np.concatenate([r.signals[n] for r in recs]))), 1e-12)
              for n in signals}

    with GateSystem(plant_fmu) as system:
        def simulate(values: dict, extra: dict | None = None) -> list[np.ndarray]:
            out = []
            for rec in recs:
                scenario = Scenario(impact="none", duration=float(rec.time[-1]) + 1e-9,
                                    plant={**values, **(extra or {})})
                out.append(system.run(scenario))
            return out

        def on_recording(result: np.ndarray, rec: Recording, name: str) -> np.ndarray:
            # the simulation ends on the closed position; after it the plant stands still
            return np.interp(rec.time, result["time"], result[COLUMNS[name][1]])

        def residuals(values: dict) -> np.ndarray:
            parts = []
            for rec, result in zip(recs, simulate(values, FIT_SETTINGS)):
                for name in signals:
                    parts.append((on_recording(result, rec, name) - rec.signals[name]) / scales[name])
            return np.concatenate(parts)

        x0 = np.array([start_values[n] for n in fitted_names], dtype=float)
        n_fit = len(fitted_names)
        scale = np.where(np.abs(x0) > 0, np.abs(x0), (high - low) / 2)
        values = dict(start_values)
        nfev, cost = 0, 0.0
        sigma = {}
        if fitted_names:
            lo, hi = low / scale, high / scale
            z0 = np.clip(x0 / scale, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))

            def objective(z):
                return residuals({**start_values, **dict(zip(fitted_names, z * scale))})

            try:
                solution = least_squares(objective, z0, bounds=(lo, hi), diff_step=1e-4,
                                         x_scale="jac", xtol=1e-10, ftol=1e-10)
            except (FmuError, ScenarioError) as error:  # the plant refused a trial point
                raise CalibrationError(f"the plant could not simulate a trial point: {error}") from None
            values.update(zip(fitted_names, (float(v) for v in solution.x * scale)))
            nfev, cost = int(solution.nfev), float(solution.cost)
            dof = max(solution.fun.size - n_fit, 1)
            variance = 2 * solution.cost / dof
            try:
                covariance = variance * np.linalg.inv(solution.jac.T @ solution.jac)
                spread = np.sqrt(np.clip(np.diag(covariance), 0, None)) * scale
            except np.linalg.LinAlgError:
                spread = np.full(n_fit, math.inf)
            sigma.update(zip(fitted_names, (float(s) for s in spread)))
            for name, low_, high_ in zip(fitted_names, low, high):
                edge = ON_BOUND * (high_ - low_)
                if not low_ + edge < values[name] < high_ - edge:
                    side = "lower" if values[name] <= low_ + edge else "upper"
                    failed.append(f"{name} = {values[name]:.6g} sits on its {side} bound "
                                  f"(plausible {low_:g} to {high_:g}): the recordings push it out "
                                  "of a plausible gate (check their units and signs)")
        clean = simulate(values, FIT_SETTINGS)
        residual = {name: np.concatenate([on_recording(result, rec, name) - rec.signals[name]
                                          for rec, result in zip(recs, clean)])
                    for name in signals}
        for name in noise:
            column = NOISE[name]
            others = simulate(values, {"mass_variation": 0.0, "friction_variation": 0.0,
                                       "noise_enabled": True, name: 0.0})
            left = np.concatenate([on_recording(o, rec, column) - on_recording(c, rec, column)
                                   for rec, o, c in zip(recs, others, clean)])
            variance = float(np.mean(residual[column] ** 2) - np.mean(left ** 2))
            estimate = math.sqrt(max(variance, 0.0))
            (lower,), (upper,) = _bounds([name], bounds)
            values[name] = float(np.clip(estimate, lower, upper))
            sigma[name] = estimate / math.sqrt(2 * residual[column].size)
            if not lower < estimate < upper:
                failed.append(f"{name}: its estimate {estimate:.4g} is outside its bounds "
                              f"{lower:g} to {upper:g}: the recorded {column} is not the plant's "
                              "signal plus noise (check its unit)")
        # what the fitted plant's own random sources leave on each signal: its noise
        noisy = simulate(values)
        noise_rms = {name: float(np.sqrt(np.mean(np.concatenate(
            [on_recording(o, rec, name) - on_recording(c, rec, name)
             for rec, o, c in zip(recs, noisy, clean)]) ** 2)))
            for name in signals if name in NOISE.values()}
    rms = {name: float(np.sqrt(np.mean(r ** 2))) for name, r in residual.items()}
    for name, level in noise_rms.items():
        if not rms[name] <= NOISE_FACTOR * level:
            failed.append(f"the residual rms of {name}, {rms[name]:.4g} {COLUMNS[name][0]}, is "
                          f"{rms[name] / level:.3g} times the {level:.4g} {COLUMNS[name][0]} the "
                          f"fitted plant's noise leaves on it (at most {NOISE_FACTOR:g}): the plant "
                          f"cannot follow the recorded {name}: a unit, a sign, or a fixed "
                          "parameter (--plant) that is not this gate's, such as its stroke")
    refuse_failed_checks(failed, accept_poor_fit)
    fitted = {n: values[n] for n in params}
    plant_values = {**base, **fitted}
    return CalibrationResult(values=fitted, sigma={n: sigma[n] for n in params}, plant=plant_values,
                             residual_rms=rms, fitted=clean, recordings=recs, cost=cost, nfev=nfev,
                             noise_rms=noise_rms, failed_checks=failed)


def _start_values(base: dict, names) -> dict:
    """`base`, plus the start value of each parameter of `names` it lacks: the FMU's (the
    designed gains included)."""
    from system.build.models import gate_plant_model

    defaults = {**plant.DEFAULTS, **gate_plant_model().start_overrides}
    return {**{n: defaults[n] for n in names}, **base}


def write_outputs(result: CalibrationResult, output: str | Path) -> dict[str, Path]:
    """Writes ``fitted.toml``, ``report.md`` and ``fit.png`` into `output`, atomically."""
    from system.atomic import atomic_path

    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    paths = {"toml": output / "fitted.toml", "report": output / "report.md",
             "plot": output / "fit.png"}
    for key, text in (("toml", result.plant_toml()), ("report", result.report())):
        with atomic_path(paths[key], paths[key].suffix) as tmp:
            Path(tmp).write_text(text)
    plot_fit(result, paths["plot"])
    return paths


def plot_fit(result: CalibrationResult, path: Path) -> Path:
    """Recorded against fitted signals of the first recording, one panel per signal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from system.atomic import atomic_path

    rec, fit = result.recordings[0], result.fitted[0]
    names = list(result.residual_rms)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), names):
        ax.plot(rec.time, rec.signals[name], lw=0.6, color="0.5", label="recorded")
        ax.plot(fit["time"], fit[COLUMNS[name][1]], lw=1.0, color="C3", label="fitted (noise-free)")
        ax.set_ylabel(f"{name} [{COLUMNS[name][0]}]")
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.suptitle(f"feekf calibrate: {rec.path.name}")
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
