"""Recorded closings of a gate drive (CSV logs): reading, the sample period, and the physical checks
a log must pass before anything is fitted to it or replayed on it.

One column mapping serves ``feekf calibrate`` (:mod:`system.calibrate`) and ``feekf replay``
(:mod:`system.replay`). A log is a CSV file whose header row names these columns, in any order
(other columns are ignored)::

    time [s], i_m [A], omega_m [rad/s], a_l [m/s2], x [m]

``time`` from the start of the closing, ``i_m`` the motor current the drive reports, ``omega_m``
the motor speed, ``a_l`` the leaf's acceleration, positive while closing, and optionally ``x`` the
leaf's travel from the open position. The unit in brackets may be left out; when it is given it
must be the SI unit above (a file in mA or rpm is refused, not converted). A UTF-8 byte-order
mark, as spreadsheet programs write it, is read as such.

The CSV of ``feekf simulate`` is a log as it is: its GatePlant output names (:data:`ALIASES`:
``i_meas``, ``omega_meas``, ``a_meas``, ``x_leaf``) stand for the columns above where the file has
no column of that name, and its contact force ``F_contact`` tells where a contact began. Any
other header is mapped with ``columns`` (``--columns i_m=I_motor,omega_m=speed``).

A header says nothing about what was written under it: motor speed in rpm under ``[rad/s]``
passes every reading check. :func:`check_log` therefore holds the data against physics they must
obey, each check with a stated tolerance (docs/replay.md, "The checks").
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from system import plant

#: Logged columns: name -> (SI unit, GatePlant output the co-simulation gives for it).
COLUMNS = {"time": ("s", None), "i_m": ("A", "i_meas"), "omega_m": ("rad/s", "omega_meas"),
           "a_l": ("m/s2", "a_meas"), "x": ("m", "x_leaf")}
REQUIRED = ("time", "i_m", "omega_m", "a_l")
#: The GatePlant output names of a ``feekf simulate`` CSV -> the logged column they stand for.
ALIASES = {output: name for name, (_, output) in COLUMNS.items() if output}
#: A column of a simulated closing: the load-cell force [N], above 0 from the first contact on.
CONTACT = "F_contact"
MIN_SAMPLES = 100  # a closing shorter than 0.1 s at 1 ms says nothing about the drive
MAX_START = 1.0    # s: a later first sample is a clock that does not count from the closing
_HEADER = re.compile(r"^\s*([A-Za-z_]\w*)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")

# --- the physical checks (check_log); each tolerance is a factor on what physics predicts ---------
#: Plausible time step of a drive's log [s]: 0.1 to 20 ms. Time in ms gives 1 "s" steps.
TIME_STEP_RANGE = (1e-4, 2e-2)
#: Window of the moving average under which a_l and tau*d(omega_m)/dt are compared [s]: it spans
#: the rolling vibration (25 Hz) and the drivetrain mode (24 Hz), which the motor does not share.
SMOOTHING = 0.04
#: The slope of a_l against tau*d(omega_m)/dt is 1 on a sound log; accepted within this range.
#: A backwards accelerometer gives -1, acceleration in g 1/9.81.
ACCEL_SLOPE_RANGE = (0.5, 2.0)
#: The drive force K_t*efficiency*i_m/tau over the force the leaf needs (m_eq*a + friction), rms
#: over the moving samples: accepted within this factor either way. A mass or friction 30 % off,
#: or a headwind of 100 N, stays well within it; current in mA is a factor of 1000.
FORCE_FACTOR = 3.0
#: The leaf's top speed tau*omega_m over the reference's (v_max, or less if the log ends in the
#: ramp-up): accepted within this factor either way. Speed in rpm is a factor of 9.55.
SPEED_FACTOR = 3.0
#: A closing starts from rest: the mean leaf speed over the first START_WINDOW is below
#: START_SPEED of the cruise speed v_max.
START_WINDOW = 0.02  # s
START_SPEED = 0.1
#: Unit mistakes a check names when its ratio is near theirs (within UNIT_MATCH either way).
UNIT_MATCH = 1.5
G = 9.80665  # m/s2, standard gravity


class LogError(ValueError):
    """A log is unreadable or fails a check; the message is one line naming file and problem."""


@dataclass(frozen=True)
class Log:
    """One recorded closing: the columns of :data:`COLUMNS` the file has, in SI units.

    Attributes
    ----------
    path : Path
    signals : dict
        Column name -> samples (numpy arrays of equal length).
    contact : float or None
        Time of the first sample with ``F_contact > 0`` [s], if the file has that column.
    notes : list of str
        What was done to the file's samples (a cut before the contact, a resampling), one line
        each, for the reports.
    """

    path: Path
    signals: dict
    contact: float | None = None
    notes: list = field(default_factory=list)

    @property
    def time(self) -> np.ndarray:
        return self.signals["time"]

    @property
    def period(self) -> float:
        """The median time step [s]."""
        return float(np.median(np.diff(self.time)))

    def until(self, t_end: float, note: str) -> "Log":
        """The samples before `t_end` [s], with `note` added."""
        keep = self.time < t_end
        return Log(self.path, {n: s[keep] for n, s in self.signals.items()}, self.contact,
                   [*self.notes, note])


def parse_columns(text: str) -> dict:
    """``i_m=I_motor,omega_m=speed`` -> {"i_m": "I_motor", "omega_m": "speed"} (LogError
    naming the problem otherwise)."""
    mapping = {}
    for item in (part.strip() for part in text.split(",") if part.strip()):
        name, sep, header = (s.strip() for s in item.partition("="))
        if not sep or not name or not header:
            raise LogError(f"--columns: expected NAME=HEADER,..., got {item!r}")
        if name not in COLUMNS and name != CONTACT:
            raise LogError(f"--columns: {name} is not a log column; the columns are "
                           f"{', '.join([*COLUMNS, CONTACT])}")
        mapping[name] = header
    return mapping


def read_log(path: str | Path, columns: dict | None = None, contact: str = "keep") -> Log:
    """Reads one recorded closing (CSV, header row of column names with optional [unit]).

    Parameters
    ----------
    path : path
    columns : dict, optional
        Log column -> the header (without its unit) that holds it in this file, e.g.
        ``{"i_m": "I_motor"}`` (:func:`parse_columns`); the other columns by their own names,
        then by the names of :data:`ALIASES`.
    contact : {"keep", "refuse", "cut"}
        What to do with a contact (``F_contact > 0``): keep every sample (replay), refuse the
        file, or keep the samples before the first contact (a fit to impact-free motion).

    Raises
    ------
    LogError
        One line naming the file and the problem: missing file or column, wrong unit, a value
        that is not a finite number, too few samples, time not increasing or not counting from
        the start of the closing.
    """
    path = Path(path)
    try:
        # utf-8-sig: a byte-order mark, as Excel writes it, is not part of the first header
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise LogError(f"{path}: no such recording") from None
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise LogError(f"{path}: not a readable CSV file: {error}") from None
    if not rows:
        raise LogError(f"{path}: empty file; expected a header row "
                       f"{', '.join(f'{n} [{COLUMNS[n][0]}]' for n in REQUIRED)}")
    index, contact_j = _header_index(path, rows[0], columns or {})
    data = rows[1:]
    if len(data) < MIN_SAMPLES:
        raise LogError(f"{path}: {len(data)} samples; a recording needs at least {MIN_SAMPLES}")
    signals = {name: _column(path, data, name, j) for name, j in index.items()}
    t = signals["time"]
    if not np.all(np.diff(t) > 0):
        line = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 3
        raise LogError(f"{path}: line {line}: time does not increase")
    if not 0 <= t[0] <= MAX_START:
        raise LogError(f"{path}: time starts at {t[0]} s; it must count from the start of the "
                       f"closing (first sample within 0 to {MAX_START:g} s)")
    first_contact = None
    if contact_j is not None:
        force = np.array([float(row[contact_j]) if _is_number(row, contact_j) else 0.0
                          for row in data])
        hits = np.flatnonzero(force > 0)
        if hits.size:
            first_contact = float(t[hits[0]])
            if contact == "refuse":
                raise LogError(f"{path}: line {int(hits[0]) + 2}: {CONTACT} > 0; a recording "
                               "must be an impact-free closing (feekf simulate --impact none)")
    log = Log(path, signals, first_contact)
    if contact == "cut" and first_contact is not None:
        log = log.until(first_contact, f"{path.name}: the samples before its first contact "
                                       f"({CONTACT} > 0) at {first_contact:.6g} s")
        if len(log.time) < MIN_SAMPLES:
            raise LogError(f"{path}: {len(log.time)} samples before its first contact at "
                           f"{first_contact:.6g} s; a recording needs at least {MIN_SAMPLES}")
    return log


def _header_index(path: Path, header: list, columns: dict) -> tuple[dict, int | None]:
    """Log column -> its index in `header`, and the index of the contact force (or None)."""
    names = {}
    for j, text in enumerate(header):
        match = _HEADER.match(text)
        if match:
            names.setdefault(match.group(1), (j, match.group(2)))
    for name, wanted in columns.items():
        if wanted not in names:
            raise LogError(f"{path}: --columns {name}={wanted}: the header has no column {wanted} "
                           f"(it has {', '.join(names)})")
    index = {}
    for name, (unit, output) in COLUMNS.items():
        # a mapped header first, then the column's own name, then the plant's output name
        for source in (columns.get(name), name, output):
            if source in names:
                j, given = names[source]
                if given is not None and given != unit:
                    raise LogError(f"{path}: column {source} is in [{given}]; it must be in "
                                   f"[{unit}] (SI, see docs/replay.md)")
                index[name] = j
                break
    missing = [n for n in REQUIRED if n not in index]
    if missing:
        raise LogError(f"{path}: missing column(s) {', '.join(missing)}; the header must name "
                       f"{', '.join(REQUIRED)} (and optionally x), or map them with --columns")
    source = columns.get(CONTACT, CONTACT)
    return index, names[source][0] if source in names else None


def _column(path: Path, data: list, name: str, j: int) -> np.ndarray:
    try:
        column = np.array([float(row[j]) for row in data])
    except (ValueError, IndexError):
        line = next(k for k, row in enumerate(data, 2) if not _is_number(row, j))
        raise LogError(f"{path}: line {line}: column {name} is not a number") from None
    if not np.all(np.isfinite(column)):
        line = int(np.flatnonzero(~np.isfinite(column))[0]) + 2
        raise LogError(f"{path}: line {line}: column {name} is not finite")
    return column


def _is_number(row, j) -> bool:
    try:
        float(row[j])
        return True
    except (ValueError, IndexError):
        return False


# ------------------------------------------------------------------------- sample period

#: A log is on a detector's grid when every sample lies within this fraction of Ts of
#: t_0 + k*Ts: then sample k is the detector's sample k.
GRID_TOLERANCE = 0.01
RESAMPLE_METHODS = ("hold", "linear")


def on_grid(log: Log, Ts: float) -> bool:
    """Whether sample k of `log` is at t_0 + k*Ts, within GRID_TOLERANCE of `Ts` [s]."""
    t = log.time
    k = np.arange(len(t))
    return bool(np.all(np.abs(t - (t[0] + k * Ts)) <= GRID_TOLERANCE * Ts))


def resample(log: Log, Ts: float, method: str = "hold") -> Log:
    """`log` on the grid t_0 + k*Ts [s] over its span.

    ``hold`` gives each grid instant the last logged sample at or before it, as a detector
    sampling a drive's held reports sees them (GatePlant's ``sensor_period``); it invents no
    value, and a faster log is decimated. ``linear`` interpolates between the logged samples.
    """
    if method not in RESAMPLE_METHODS:
        raise LogError(f"--resample {method}: expected one of {', '.join(RESAMPLE_METHODS)}")
    t = log.time
    grid = t[0] + np.arange(int(math.floor((t[-1] - t[0]) / Ts + 1e-9)) + 1) * Ts
    if method == "hold":
        pick = np.clip(np.searchsorted(t, grid + GRID_TOLERANCE * Ts, side="right") - 1, 0,
                       len(t) - 1)
        signals = {n: (grid if n == "time" else s[pick]) for n, s in log.signals.items()}
    else:
        signals = {n: (grid if n == "time" else np.interp(grid, t, s))
                   for n, s in log.signals.items()}
    note = (f"{log.path.name}: resampled ({method}) from its {log.period * 1e3:.4g} ms steps "
            f"to the detector's Ts of {Ts * 1e3:.4g} ms")
    return Log(log.path, signals, log.contact, [*log.notes, note])


def period_problem(log: Log, Ts: float) -> str:
    """The one line refusing a log off the detector's grid, saying how to resample it."""
    return (f"{log.path}: sampled every {log.period * 1e3:.4g} ms (median step), off the "
            f"detector's grid of Ts = {Ts * 1e3:.4g} ms; resample it (--resample hold, or "
            f"--resample linear), or run the detector at the log's period ([detector] Ts in "
            "--preset, with a signature learned at it)")


# ------------------------------------------------------------------------ physical checks

def _smooth(signal: np.ndarray, n: int) -> np.ndarray:
    """Moving average over `n` samples, 'valid' part only."""
    kernel = np.ones(n) / n
    return np.convolve(signal, kernel, mode="valid")


def _unit_hint(ratio: float, hints: dict) -> str:
    """', is it in <unit>?' when `ratio` is within UNIT_MATCH of a unit mistake's factor."""
    for factor, hint in hints.items():
        if factor / UNIT_MATCH <= ratio <= factor * UNIT_MATCH:
            return f": {hint}"
    return ""


def check_log(log: Log, plant_values: dict | None = None) -> list[str]:
    """The physical checks of a log, against the plant's parameters (defaults, or `plant_values`).

    Each failing check gives one line naming the file, what disagrees with what by how much,
    the tolerance, and the likely mistake; an empty list is a log that passed. The checks, in
    the order they are made (a wrong time base upsets every later check, so it is first):

    1. the time step is plausible (:data:`TIME_STEP_RANGE`);
    2. the closing starts from rest (:data:`START_SPEED` of v_max over :data:`START_WINDOW`);
    3. the leaf's top speed tau*omega_m agrees with the reference's within :data:`SPEED_FACTOR`;
    4. a_l agrees with tau*d(omega_m)/dt in sign and scale (slope within
       :data:`ACCEL_SLOPE_RANGE`), both smoothed over :data:`SMOOTHING`;
    5. the drive force from the current agrees with the force the leaf needs within
       :data:`FORCE_FACTOR`.

    Only the first failure of checks 1 to 3 is given: they judge the time and speed that the
    later ones are built on.
    """
    p = {**plant.DEFAULTS, **(plant_values or {})}
    tau = plant.transmission_ratio(p)
    t, omega, a_l, i_m = (log.signals[n] for n in ("time", "omega_m", "a_l", "i_m"))
    name = log.path
    step = log.period
    low, high = TIME_STEP_RANGE
    if not low <= step <= high:
        hint = " (is time in ms?)" if step > high else ""
        return [f"{name}: time step {step:.4g} s{hint}; a drive's log is sampled every "
                f"{low * 1e3:g} to {high * 1e3:g} ms"]
    v = tau * omega
    start = v[t - t[0] <= START_WINDOW]
    if abs(float(np.mean(start))) > START_SPEED * p["v_max"]:
        return [f"{name}: the leaf moves at {float(np.mean(start)):.3g} m/s (tau*omega_m) in its "
                f"first {START_WINDOW * 1e3:g} ms; a closing must start from rest (below "
                f"{START_SPEED:g} of v_max = {p['v_max']:g} m/s): is the log cut from a longer one?"]
    reference = p["v_max"] * min(1.0, (t[-1] - t[0]) / p["t_ramp"])
    top = float(np.percentile(np.abs(v), 99))
    ratio = top / reference
    if not 1 / SPEED_FACTOR <= ratio <= SPEED_FACTOR:
        hint = _unit_hint(ratio, {60 / (2 * math.pi): "is omega_m in rpm? (1 rpm = 2*pi/60 rad/s)",
                                  2 * math.pi / 60: "is omega_m in rad/s of the pinion, or rpm/60?",
                                  1 / tau: "is omega_m the leaf speed in m/s?"})
        return [f"{name}: the leaf's top speed tau*omega_m = {top:.4g} m/s is {ratio:.3g} times "
                f"the reference's {reference:.3g} m/s (v_max, tau = {tau:g} m/rad; accepted "
                f"within a factor {SPEED_FACTOR:g}){hint}"]
    problems = []
    n = max(3, int(round(SMOOTHING / step)))
    dv = np.gradient(_smooth(v, n), _smooth(t, n))
    acc = _smooth(a_l, n)
    slope = float(np.dot(acc, dv) / max(float(np.dot(dv, dv)), 1e-30))
    lo, hi = ACCEL_SLOPE_RANGE
    if not lo <= slope <= hi:
        if slope < 0:
            hint = ": is the accelerometer mounted backwards? (a_l must be positive while closing)"
        else:
            hint = _unit_hint(slope, {1 / G: "is a_l in g? (1 g = 9.81 m/s2)",
                                      1e3: "is a_l in mm/s2?"})
        problems.append(f"{name}: a_l against tau*d(omega_m)/dt has a slope of {slope:.3g}; it "
                        f"must be about 1 (accepted {lo:g} to {hi:g}){hint}")
    m_eq = plant.equivalent_mass(p)
    moving = np.abs(v) >= START_SPEED * p["v_max"]
    if moving.sum() >= MIN_SAMPLES:
        a_mid = np.interp(t, _smooth(t, n), dv)  # the speed's derivative, on every sample
        friction = p["mu_roll"] * p["m_leaf"] * G * np.sign(v) + (p["b_leaf"] + p["b_motor"]) * v
        need = m_eq * a_mid + friction
        drive = p["K_t"] * p["efficiency"] * i_m / tau
        ratio = float(np.sqrt(np.mean(drive[moving] ** 2)) / np.sqrt(np.mean(need[moving] ** 2)))
        if not 1 / FORCE_FACTOR <= ratio <= FORCE_FACTOR:
            hint = _unit_hint(ratio, {1e3: "is i_m in mA?", 1e-3: "is i_m in kA?"})
            problems.append(f"{name}: the drive force K_t*efficiency*i_m/tau is {ratio:.3g} times "
                            f"the force the leaf needs (m_eq*a + friction, m_eq = {m_eq:.4g} kg, "
                            f"K_t = {p['K_t']:g} N.m/A; accepted within a factor "
                            f"{FORCE_FACTOR:g}){hint}")
    return problems
