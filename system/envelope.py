"""The EN 12453 design envelope: the fastest closing each detector keeps within the force limits.

For each stop method (each detector with the plant's stop wired to it, and the ideal stop at the
first sample of contact, which bounds what any detector could achieve) and each obstacle (stiff
500 N/mm, soft bumper), it finds the largest contact speed that meets, on every seed:

* the limits of system.en12453 by the gap at contact: F_d <= 1400 N in the impact zone
  (mid-travel, the cruise speed), <= 400 N at EN 12445's measuring points 500, 300 and 50 mm
  before the closed position (crush zone) and at the extra points 20 and 5 mm (closing edge);
* t_d <= 0.75 s (below 150 N) and F_e <= 25 N (5 s after contact).

Each stop method's suggested closing profile (cruise at the slowest compliant cruise speed,
creep at the slowest compliant crush-zone speed from just before the first measuring point,
``creep_distance``) is checked before it is written: its geometry (the ramps fit within the
stroke, it reaches the cruise speed it states, :func:`check_profile_geometry`), then the
campaign's closed-loop set on fresh seeds (every point, 20 and 5 mm included, three runs each,
:func:`verify_profile`). An obstacle the profile fails there is dropped from what it covers, and
the profile is planned again for the rest; only what passes is written.

How the contact speed is set, in the plant's own profile ``min(v_max, v_up, max(sqrt(2 a_decel
remaining), v_creep))``: at the cruise point the obstacle is at mid-travel and ``v_max`` is the
speed; at a measuring point d before closed the gate decelerates to the speed v there, with
``a_decel = v**2 / (2 d)`` (and ``v_max`` raised to v if needed). To keep slow closings cheap,
each run's travel is shortened to ``approach`` (default 0.4 m) before the obstacle plus, at the
cruise point, as much after it (at a crush point, d after it): the leaf reaches the obstacle at
the same speed and deceleration as on the full travel, after its ramp-up. The signatures are
learned again for every profile (they depend on it), on impact-free closings of that profile.

Search: a geometric grid of speeds, then bisection between the largest compliant grid speed and
the next one (the compliant speeds are not always an interval from 0: below the detectors' mask
v_min nothing is detected, and the drive pushes at its current limit). Seeds are fixed.

The limits are those of trade bodies' summaries of EN 12453 (system.en12453); the model is not a
certification, and a gate's own test on its own obstacles is what counts.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from feekf_fmu.methods import LABELS
from feekf_fmu.params import Mode
from system.atomic import atomic_path, write_rows
from system.batch import EngineError
from system import en12453
from system.campaign import (EN12453_STOPS, IDEAL_STOP, CampaignConfig, LearningRefused,
                             closed_loop_points, closing_metrics, run_in_process)
from system.en12453 import F_DYNAMIC_CRUSH, F_DYNAMIC_IMPACT, F_END, T_END, T_RELEASE
from system.plant import DEFAULTS, IMPACT_KINDS
from system.scenario import Scenario
from system.executor import make_executor, run_in_order, ship_fmus, worker_system
from system.simulation import GateSystem

IDEAL = IDEAL_STOP  # system.campaign's: the stop at the first sample of contact
STOPS = EN12453_STOPS
OBSTACLES = IMPACT_KINDS
CRUISE = "cruise"
SIGNATURE_AFTER_CONTACT = 3.0  # s of signature learned past the obstacle's position


@dataclass(frozen=True)
class EnvelopeConfig:
    """What the envelope searches.

    Attributes
    ----------
    stops : tuple of str
        Stop methods: those of ``feekf_fmu.methods.METHODS`` and ``"contact"`` (ideal).
    obstacles : tuple of str
        ``"stiff"`` and/or ``"soft"``.
    points : tuple
        ``"cruise"`` (mid-travel, impact zone) and distances before the closed position [m]:
        EN 12445's measuring points and the closing edge's extra points by default.
    speeds : tuple of float
        The grid of contact speeds [m/s], ascending.
    refine : int
        Bisection steps after the grid.
    seeds : int
        Closed-loop runs per speed; a speed is compliant only if every run is.
    learn : int
        Learning closings per speed profile (at least the detector's n_min).
    approach : float
        Travel before the obstacle [m].
    seed : int
        Root of every seed.
    verify : bool
        Whether each suggested profile is run through the campaign's closed-loop set
        (:func:`verify_profile`) before it is written; False writes the plan unchecked, marked so.
    workers : int, optional
        Worker processes (default: CPU count).
    plant, detector : dict
        GatePlant and FeekfDetector parameters of the gate (docs/plant.md, docs/detector.md).
    """

    stops: tuple[str, ...] = STOPS
    obstacles: tuple[str, ...] = OBSTACLES
    points: tuple = (CRUISE, *en12453.MEASURING_POINTS, 0.02, 0.005)
    speeds: tuple[float, ...] = (0.02, 0.03, 0.045, 0.065, 0.1, 0.15, 0.22)
    refine: int = 2
    seeds: int = 2
    learn: int = 15
    approach: float = 0.4
    seed: int = 2026
    verify: bool = True
    workers: int | None = None
    plant: dict = field(default_factory=dict)
    detector: dict = field(default_factory=dict)

    def __post_init__(self):
        for stop in self.stops:
            if stop not in STOPS:
                raise ValueError(f"stops: {stop!r} is not one of {', '.join(STOPS)}")
        for obstacle in self.obstacles:
            if obstacle not in OBSTACLES:
                raise ValueError(f"obstacles: {obstacle!r} is not one of {', '.join(OBSTACLES)}")
        for point in self.points:
            if point != CRUISE and not (isinstance(point, (int, float)) and 0 < point < 5.0):
                raise ValueError(f"points: {point!r} must be 'cruise' or a distance in (0, 5) m")
        if not 0.1 <= self.approach <= 5.0:
            raise ValueError(f"approach: {self.approach!r} must be in [0.1, 5] m")
        if not self.speeds or list(self.speeds) != sorted(self.speeds) or self.speeds[0] <= 0:
            raise ValueError("speeds: give positive speeds in ascending order [m/s]")
        Scenario(impact="none", plant=dict(self.plant))  # names every bad [plant] key


def time_to_reach(x: float, plant: dict) -> float:
    """When the speed reference of the profile reaches position x [s]: the ramp-up, then
    dx / v_ref(x) integrated (the leaf lags the reference by a few ms)."""
    p = {**DEFAULTS, **plant}
    xs = np.linspace(0.0, x, 2001)
    ramp_to_go = np.maximum(p["stroke"] - xs - p["creep_distance"], 0)
    v = np.minimum(p["v_max"], np.maximum(np.sqrt(2 * p["a_decel"] * ramp_to_go), p["v_creep"]))
    ramp = 0.5 * p["t_ramp"]  # the ramp-up covers v_max * t_ramp / 2 in t_ramp
    dt = 0.5 * (1.0 / v[1:] + 1.0 / v[:-1]) * np.diff(xs)  # the trapezoidal rule
    return ramp + float(dt.sum())


def profile(config: EnvelopeConfig, point, speed: float) -> tuple[dict, float, float]:
    """GatePlant parameters that bring the leaf to `point` at `speed` [m/s], the obstacle's
    position x [m] there, and how long the learning closings run [s]: until the leaf is
    SIGNATURE_AFTER_CONTACT past the obstacle's position. The signature need not cover the rest
    of a slow closing (at 0.02 m/s, 500 mm before closed take 50 s more): beyond its end no
    method is armed, and the runs end 5 s after contact."""
    plant = {**config.plant, "creep_distance": 0.0}  # the profile of the point, ramp-down to closed
    x = config.approach
    if point == CRUISE:
        plant.update(v_max=speed, stroke=2 * x)
        # the ramp-down starts after the obstacle: contact at cruise speed
        plant["a_decel"] = max(plant.get("a_decel", DEFAULTS["a_decel"]), speed ** 2 / (2 * 0.5 * x))
    else:
        plant.update(a_decel=speed ** 2 / (2 * point), stroke=x + point)
        plant["v_max"] = max(plant.get("v_max", DEFAULTS["v_max"]), speed)
        plant["v_creep"] = min(plant.get("v_creep", DEFAULTS["v_creep"]), speed / 2)
    return plant, x, time_to_reach(x, plant) + SIGNATURE_AFTER_CONTACT


def _seeds(key: str, root: int, n: int) -> list[int]:
    ss = np.random.SeedSequence([root, int(hashlib.sha256(key.encode()).hexdigest()[:8], 16)])
    return [int(s.generate_state(1)[0] & 0x7FFFFFFF) for s in ss.spawn(n)]


# --------------------------------------------------------------------------- worker side

def _signature(system: GateSystem, folder: Path, config: EnvelopeConfig, plant: dict,
               duration: float) -> Path:
    """The signature of a speed profile, learned once per worker and profile into `folder`."""
    key = json.dumps({"plant": plant, "detector": config.detector, "learn": config.learn,
                      "seed": config.seed}, sort_keys=True)
    path = folder / f"{os.getpid()}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"
    if not path.exists():
        values = {**config.detector, "mode": Mode.LEARN, "signature_file": str(path)}
        for seed in _seeds("learn", config.seed, config.learn):
            system.run(Scenario(impact="none", seed=seed, duration=duration, plant=plant), values)
    return path


def evaluate(system: GateSystem, folder: Path, config: EnvelopeConfig, point, obstacle: str,
             stop: str, speed: float) -> dict:
    """The closed-loop runs of one speed: the worst F_d, t_d and F_e over the seeds. A profile
    whose learning closings are all flagged (the detector refuses them: nothing is learned) has no
    threshold to stop on: the speed does not comply, its figures NaN."""
    plant, x, duration = profile(config, point, speed)
    if stop == IDEAL:  # no detector in the loop: nothing to learn, nothing learned (an impact)
        values = {**config.detector, "mode": Mode.LEARN,
                  "signature_file": str(folder / f"{os.getpid()}-ideal.json")}
    else:
        signature = _signature(system, folder, config, plant, duration)
        if not signature.exists():  # every learning closing was flagged: no threshold to stop on
            nan = float("nan")
            return {"point": point, "obstacle": obstacle, "stop": stop, "speed": speed,
                    "v_contact": nan, "F_peak": nan, "t_release": nan, "F_end": nan,
                    "compliant": False}
        values = {**config.detector, "mode": Mode.DETECT, "signature_file": str(signature)}
    rows = []
    for seed in _seeds(f"{point}/{obstacle}", config.seed, config.seeds):
        scenario = Scenario(impact=obstacle, x_obstacle=round(x, 6), seed=seed, stop_on=stop,
                            duration=duration + T_END + 1.0, after_contact=T_END + 0.05, plant=plant)
        rows.append(closing_metrics(scenario, system.run(scenario, values)))
    if any("F_peak" not in r for r in rows):
        raise RuntimeError(f"{point}, {obstacle}, {speed:g} m/s: the leaf never reached the obstacle")
    return {"point": point, "obstacle": obstacle, "stop": stop, "speed": speed,
            **worst_over_seeds(point, rows)}


def _largest(values) -> float:
    """The largest of `values`, NaN if any is NaN (Python's max keeps or drops a NaN by its place
    in the sequence)."""
    values = [float(v) for v in values]
    return math.nan if any(v != v for v in values) else max(values)


def worst_over_seeds(point, rows: list[dict]) -> dict:
    """The worst figures of one speed's closed-loop runs and whether they comply at `point`.

    The contract: the speed complies only if every run does. A run never released (t_release
    NaN), or with any other figure NaN, makes that worst figure NaN, which never complies,
    whichever seed it is and however many seeds there are.

    Parameters
    ----------
    point : str or float
        ``CRUISE`` or the gap before the closed position [m].
    rows : list of dict
        One per seed: v_contact [m/s], F_peak [N], t_release [s], F_end [N].
    """
    worst = {"v_contact": min(r["v_contact"] for r in rows),
             "F_peak": _largest(r["F_peak"] for r in rows),
             "t_release": _largest(r["t_release"] for r in rows),
             "F_end": _largest(r["F_end"] for r in rows)}
    gap = en12453.IMPACT_ZONE_GAP if point == CRUISE else point
    worst["compliant"] = en12453.judge(gap, worst["F_peak"], worst["t_release"], worst["F_end"]).passes
    return worst


def bracket(compliant, speeds, refine: int) -> tuple[float, float]:
    """The largest compliant speed and the next speed that is not, by a grid then bisection.

    Parameters
    ----------
    compliant : callable
        speed [m/s] -> bool.
    speeds : sequence of float
        The grid, ascending [m/s].
    refine : int
        Bisection steps (geometric midpoints) between the largest compliant grid speed and the
        grid speed above it.

    Returns
    -------
    (float, float)
        NaN for the first if no grid speed complies, NaN for the second if the fastest does.
    """
    ok = [compliant(v) for v in speeds]
    passing = [i for i, good in enumerate(ok) if good]
    if not passing:
        return math.nan, math.nan
    if passing[-1] == len(speeds) - 1:
        return speeds[-1], math.nan
    lo, hi = speeds[passing[-1]], speeds[passing[-1] + 1]
    for _ in range(refine):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if compliant(mid) else (lo, mid)
    return lo, hi


def search(config: EnvelopeConfig, point, fmus: dict[str, bytes], folder: str) -> list[dict]:
    """:func:`bracket` for one point, every obstacle and stop method (they share the signatures
    learned for each speed, in `folder`); returns every speed tried. A task of system.executor."""
    system = worker_system(fmus)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = []

    def compliant(obstacle, stop, speed):
        rows.append(evaluate(system, folder, config, point, obstacle, stop, speed))
        return rows[-1]["compliant"]

    for obstacle in config.obstacles:
        for stop in config.stops:
            bracket(lambda v: compliant(obstacle, stop, v), config.speeds, config.refine)
    return rows


# ----------------------------------------------------------------------------- results

def largest_compliant(rows: list[dict], point, obstacle: str, stop: str) -> tuple[float, float]:
    """(largest compliant speed, smallest speed above it that is not) [m/s]; NaN where none."""
    mine = sorted((r for r in rows if r["point"] == point and r["obstacle"] == obstacle
                   and r["stop"] == stop), key=lambda r: r["speed"])
    ok = [r["speed"] for r in mine if r["compliant"]]
    if not ok:
        return math.nan, math.nan
    above = [r["speed"] for r in mine if r["speed"] > ok[-1] and not r["compliant"]]
    return ok[-1], (above[0] if above else math.nan)


#: How far before the first crush-zone point the suggested profile starts to creep [m]: the leaf
#: lags its speed reference by a few ms, a few tenths of a millimetre at the creep speeds.
CREEP_MARGIN = 0.02


def suggested_profile(config: EnvelopeConfig, rows: list[dict], stop: str,
                      obstacles: tuple | None = None) -> tuple[dict | None, list]:
    """A closing profile for `stop`: cruise at the slowest cruise speed that complies, then creep
    at the slowest crush-zone speed that complies, from CREEP_MARGIN before the first crush-zone
    point to the closed position, meeting the limits at every point for the obstacles (of
    `obstacles`, default every one of the config) that allow one. Returns (GatePlant
    parameters, those obstacles); (None, []) if no obstacle does."""
    crush_points = [p for p in config.points if p != CRUISE]
    covered, cruise, crush = [], [], []
    for obstacle in (config.obstacles if obstacles is None else obstacles):
        speeds = {p: largest_compliant(rows, p, obstacle, stop)[0] for p in config.points}
        if all(v == v for v in speeds.values()):
            covered.append(obstacle)
            cruise.append(speeds.get(CRUISE, math.inf))
            crush += [speeds[p] for p in crush_points]
    if not covered:
        return None, []
    limits = envelope_limits(config, rows, stop, covered)
    plant = dict(config.plant)
    v_max = min(cruise) if math.isfinite(min(cruise)) else plant.get("v_max", DEFAULTS["v_max"])
    plant["v_max"] = v_max
    if crush:
        v_crush = min(min(crush), v_max)
        plant.update(v_creep=v_crush, creep_distance=max(crush_points) + CREEP_MARGIN)
    problems = check_profile_speeds(plant, limits)
    if problems:  # a planning error, not the gate's: nothing past this point would notice it
        raise RuntimeError(f"the profile planned for {stop} is too fast: " + "; ".join(problems))
    return plant, covered


def envelope_limits(config: EnvelopeConfig, rows: list[dict], stop: str, obstacles) -> dict:
    """Per point of the config, the slowest over `obstacles` of their largest compliant speeds
    [m/s] (:func:`largest_compliant`): what a profile for all of them may not exceed there."""
    return {p: min(largest_compliant(rows, p, o, stop)[0] for o in obstacles)
            for p in config.points}


def reference_speed(plant: dict, point) -> float:
    """The speed of the plant's profile, past its ramp-up, at `point` [m/s]: ``min(v_max,
    max(sqrt(2 a_decel (d - creep_distance)), v_creep))`` at d [m] before the closed position,
    v_max at ``CRUISE`` (mid-travel)."""
    p = {**DEFAULTS, **plant}
    if point == CRUISE:
        return float(p["v_max"])
    ramp_to_go = max(point - p["creep_distance"], 0.0)
    return float(min(p["v_max"], max(math.sqrt(2 * p["a_decel"] * ramp_to_go), p["v_creep"])))


def check_profile_speeds(plant: dict, limits: dict) -> list[str]:
    """What makes a closing profile faster than its envelope: at every point of `limits` (point
    -> the largest compliant contact speed there [m/s]) the profile's :func:`reference_speed`
    must not exceed it. Returns the problems, each one sentence; empty if there are none."""
    problems = []
    for point, v_limit in limits.items():
        v = reference_speed(plant, point)
        if v > v_limit * (1 + 1e-9):
            where = "at cruise" if point == CRUISE else f"{point * 1e3:.0f} mm before closed"
            problems.append(f"{where} it runs at {v:.3f} m/s, above the {v_limit:.3f} m/s that "
                            "complies there")
    return problems


def check_profile_geometry(plant: dict) -> list[str]:
    """What keeps a closing profile from being what it states: its ramp-up (``v_max t_ramp / 2``),
    its ramp-down from v_max to v_creep (``(v_max^2 - v_creep^2) / (2 a_decel)``) and its creep
    (``creep_distance``) must fit within the stroke, or the leaf never reaches the cruise speed
    v_max it states. Returns the problems, each one sentence; empty if there are none."""
    p = {**DEFAULTS, **plant}
    ramp_up = p["v_max"] * p["t_ramp"] / 2
    ramp_down = (p["v_max"] ** 2 - p["v_creep"] ** 2) / (2 * p["a_decel"])
    needed = ramp_up + ramp_down + p["creep_distance"]
    problems = []
    if needed > p["stroke"]:
        reached = math.sqrt(max(2 * p["a_decel"] * (p["stroke"] - p["creep_distance"] - ramp_up), 0)
                            + p["v_creep"] ** 2)
        problems.append(f"its ramps need {needed:.2f} m of a {p['stroke']:.2f} m stroke (ramp-up "
                        f"{ramp_up:.2f} m, ramp-down {ramp_down:.2f} m, creep "
                        f"{p['creep_distance']:.2f} m): it would reach about {reached:.3f} m/s, "
                        f"not the {p['v_max']:.3f} m/s it states")
    if p["v_creep"] > p["v_max"]:
        problems.append(f"its creep speed {p['v_creep']:.3f} m/s exceeds its cruise speed "
                        f"{p['v_max']:.3f} m/s")
    return problems


def verification_config(config: EnvelopeConfig, plant: dict, stop: str,
                        obstacles: list) -> CampaignConfig:
    """The campaign that checks a suggested profile: its closed-loop set (mid-travel, EN 12445's
    points and the closing edge's, three runs each) with the stop on `stop`, for `obstacles`,
    after learning the profile's signatures; on seeds fresh to the envelope's search, and the
    very runs that ``feekf campaign --plant PROFILE`` makes for that stop and those obstacles
    (the campaign's default seed: its closed-loop seeds follow each run, not its place)."""

    stroke = {**DEFAULTS, **plant}["stroke"]
    return CampaignConfig(learn=config.learn, validate=0, impacts=0, zone_impacts=0, zones=True,
                          en12453_mid_travel=(round(stroke / 2, 4),),
                          workers=1, figures=False, plant=plant,
                          detector=dict(config.detector), en12453_stops=(stop,),
                          en12453_impacts=tuple(obstacles))


def verify_profile(config: EnvelopeConfig, plant: dict, stop: str, obstacles: list,
                   fmus: dict[str, bytes], folder: str) -> dict:
    """Runs :func:`verification_config` for one profile; returns, per obstacle, the points that
    fail (``{obstacle: [(point label, verdict), ...]}``, empty lists where all pass). A point
    fails if the mean of its runs or any single run breaks a limit, or a run never reaches the
    body (a false stop). A task of system.executor."""
    system = worker_system(fmus)
    workdir = Path(folder) / f"verify-{stop}-{os.getpid()}"
    workdir.mkdir(parents=True, exist_ok=True)
    campaign = verification_config(config, plant, stop, obstacles)
    try:
        rows = [r for r in run_in_process(campaign, system, workdir) if r["phase"] == "en12453"]
    except LearningRefused as error:  # every learning closing flagged: nothing to run on
        v_land = {**DEFAULTS, **plant}["v_creep"]
        reason = (f"its impact-free closings are flagged ({error.reason}): the leaf meets its end "
                  f"stop at the creep speed, {v_land:.3f} m/s")
        return {obstacle: [("learning", reason)] for obstacle in obstacles}
    failures = {obstacle: [] for obstacle in obstacles}
    for point in sorted(closed_loop_points(rows, {**DEFAULTS, **plant}["stroke"]),
                        key=lambda p: (p.impact, p.x)):
        label = en12453.point_label(point.gap)
        if point.false_stops:
            failures[point.impact].append((label, f"{point.false_stops} false stops"))
            continue
        result = point.result
        if not (result.mean.passes and result.worst.passes):
            verdict = result.mean if not result.mean.passes else result.worst
            failures[point.impact].append((label, ", ".join(verdict.failures())
                                           + ("" if verdict is result.mean else " (worst run)")))
    return failures


def markdown(config: EnvelopeConfig, rows: list[dict]) -> str:
    names = {**LABELS, IDEAL: "ideal: stop at contact"}
    heads = ["cruise (impact zone)" if p == CRUISE else f"{p * 1e3:.0f} mm before closed"
             for p in config.points]
    lines = ["| stop on | obstacle | " + " | ".join(f"{h} [m/s]" for h in heads) + " |",
             "|---|---|" + "---|" * len(heads)]
    for stop in config.stops:
        for obstacle in config.obstacles:
            cells = []
            for point in config.points:
                ok, bad = largest_compliant(rows, point, obstacle, stop)
                cells.append("none" if ok != ok else f"{ok:.3f}" + (f" (< {bad:.3f})" if bad == bad else ""))
            lines.append(f"| {names[stop]} | {obstacle} | " + " | ".join(cells) + " |")
    lines += ["", "Largest contact speed meeting the F_d limit of the point's zone (system.en12453: "
              "1400 N in the impact zone, 400 N in the crush zone and at the closing edge), "
              f"t_d <= {T_RELEASE} s and F_e <= {F_END:.0f} N on all {config.seeds} seeds; in "
              "brackets the next speed tried, which fails. \"none\": no speed of the grid "
              f"({', '.join(f'{v:g}' for v in config.speeds)} m/s) complies."]
    return "\n".join(lines) + "\n"


@dataclass
class Profile:
    """A stop method's suggested closing profile and what was found of it.

    Attributes
    ----------
    stop : str
        The stop method.
    plant : dict or None
        Its GatePlant parameters; None if no obstacle is covered.
    covered : list of str
        The obstacles it meets the limits for, at every point of the envelope and of the
        campaign's closed-loop set.
    rejected : dict
        Per obstacle it does not cover, why: the points where it failed.
    verified : bool
        Whether the campaign's closed-loop set was run on it.
    """

    stop: str
    plant: dict | None
    covered: list
    rejected: dict
    verified: bool


def profile_toml(profile: Profile, config: EnvelopeConfig) -> str:
    """The profile file of `profile`: what it covers and why not the rest, then its [plant]."""
    stop = profile.stop
    why = [f"#   {obstacle}: {reason}" for obstacle, reason in profile.rejected.items()]
    if profile.plant is None:
        return "\n".join([f"# No closing profile meets the limits with the stop on {stop}, for any obstacle:",
                          *why, "[plant]"]) + "\n"
    check = ("# Checked before it was written: its geometry, and the campaign's closed-loop set "
             "(mid-travel, EN 12445's 500/300/50 mm and 20/5 mm before closed, three runs each, "
             "fresh seeds) with the stop on this method: every run within the limits."
             if profile.verified else
             "# NOT checked by the campaign's closed-loop set (EnvelopeConfig.verify false).")
    lines = [f"# Suggested closing profile, stop on {stop}: within the limits for "
             f"{' and '.join(profile.covered)} obstacles"
             + ("; NOT for the others:" if why else "."), *why,
             "# Cruise at v_max, ramp down at a_decel, creep at v_creep from creep_distance before "
             "closed.", check,
             "# Check it yourself:  feekf campaign --plant THIS_FILE", "[plant]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in profile.plant.items()]
    return "\n".join(lines) + "\n"


def _reasons(failures: list) -> str:
    return "fails " + "; ".join(f"at {label}: {verdict}" for label, verdict in failures)


def plan_profiles(config: EnvelopeConfig, rows: list[dict], verify) -> list[Profile]:
    """Every stop method's profile: planned from `rows`, its geometry checked, then verified by
    ``verify(list of (stop, plant, obstacles)) -> list of {obstacle: failures}``; an obstacle
    that fails is dropped and the profile planned again for the others, until what is left
    passes (at most one round per obstacle)."""
    profiles = {}
    pending = {}
    for stop in config.stops:
        rejected = {o: "no speed of the grid complies at some point (envelope.md)"
                    for o in config.obstacles}
        plant, covered = suggested_profile(config, rows, stop)
        for o in covered:
            rejected.pop(o)
        profiles[stop] = Profile(stop, plant, covered, rejected, verified=config.verify)
        if plant is not None:
            pending[stop] = covered
    for _ in config.obstacles:
        for stop in list(pending):
            profile = profiles[stop]
            problems = check_profile_geometry(profile.plant)
            if problems:
                raise RuntimeError(f"the profile planned for {stop} is not what it states: "
                                   + "; ".join(problems))
        if not config.verify or not pending:
            break
        results = verify([(stop, profiles[stop].plant, pending[stop]) for stop in pending])
        for stop, failures in zip(list(pending), results):
            bad = {o: _reasons(f) for o, f in failures.items() if f}
            if not bad:
                del pending[stop]
                continue
            profile = profiles[stop]
            profile.rejected.update(bad)
            left = tuple(o for o in profile.covered if o not in bad)
            plant, covered = suggested_profile(config, rows, stop, left) if left else (None, [])
            profile.plant, profile.covered = plant, covered
            if plant is None:
                del pending[stop]
            else:
                pending[stop] = covered
    return [profiles[stop] for stop in config.stops]


def run_envelope(config: EnvelopeConfig, output: Path, plant_fmu: Path, detector_fmu: Path,
                 progress: bool = True) -> str:
    """Runs the envelope and writes ``output/``: envelope.csv (every speed tried), envelope.md,
    peak_force.png and one suggested profile per stop method (``profile_<stop>.toml``), each
    checked by :func:`plan_profiles` before it is written. Returns the Markdown table."""
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    fmus = ship_fmus(plant_fmu, detector_fmu)
    try:  # the profiles' checks are whole campaigns' learning and closed-loop runs: in C if it can
        verify_fmus = ship_fmus(plant_fmu, detector_fmu, "native")
    except EngineError:  # not built: the same rows on the fmpy engine (tests/test_engine.py)
        verify_fmus = fmus
    workers = config.workers or os.cpu_count() or 1
    # the workers' detectors keep their signature files open until they are closed: the executor
    # closes before the folder is removed
    with tempfile.TemporaryDirectory(prefix="feekf-envelope-") as folder:
        executor = make_executor(min(workers, len(config.points)), None)
        try:
            results = run_in_order(executor, search,
                                   [(config, point, fmus, folder) for point in config.points],
                                   progress=progress, desc="envelope")
            rows = [row for result in results for row in result]

            def verify(profiles):
                return run_in_order(executor, verify_profile,
                                    [(config, plant, stop, obstacles, verify_fmus, folder)
                                     for stop, plant, obstacles in profiles],
                                    progress=progress, desc="profiles")

            profiles = plan_profiles(config, rows, verify)
        finally:
            executor.close()
    write_rows(output / "envelope.csv", rows)
    table = markdown(config, rows)
    with atomic_path(output / "envelope.md", ".md") as tmp:
        tmp.write_text(table)
    for profile in profiles:
        with atomic_path(output / f"profile_{profile.stop}.toml", ".toml") as tmp:
            tmp.write_text(profile_toml(profile, config))
    plot_peak_force(rows, config, output / "peak_force.png")
    return table


def plot_peak_force(rows: list[dict], config: EnvelopeConfig, path: Path) -> None:
    """Peak force against contact speed, one panel per obstacle, one line per stop and point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(config.obstacles), figsize=(6 * len(config.obstacles), 4.5),
                             squeeze=False)
    for ax, obstacle in zip(axes[0], config.obstacles):
        for stop in config.stops:
            for point in config.points:
                mine = sorted((r for r in rows if r["obstacle"] == obstacle and r["stop"] == stop
                               and r["point"] == point), key=lambda r: r["speed"])
                if mine:
                    label = f"{stop}, {'cruise' if point == CRUISE else f'{point * 1e3:.0f} mm'}"
                    ax.plot([r["v_contact"] for r in mine], [r["F_peak"] for r in mine], ".-",
                            label=label, linewidth=0.8)
        for value, name in ((F_DYNAMIC_IMPACT, "impact zone"), (F_DYNAMIC_CRUSH, "crush zone and closing edge")):
            ax.axhline(value, color="k", linestyle="--", linewidth=0.8)
            ax.text(0.0, value, f" {name} {value:.0f} N", va="bottom", fontsize=8)
        ax.set(title=f"{obstacle} obstacle", xlabel="contact speed [m/s]", ylabel="peak force F_d [N]",
               yscale="log")
        ax.grid(True, which="both", linewidth=0.3)
    axes[0][-1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
