"""Scenarios: one closing of the gate, declared in TOML.

Defaults mirror the paper's benchmark, a closing at maximum speed::

    [scenario]
    impact = "stiff"        # none | stiff | soft
    x_obstacle = 1.5        # m, position of the obstacle's face along the travel
    seed = 1                # seeds the plant's noise and per-closing variation
    stop_on = "none"        # none | feekf | motor | inertial | force: detector flag wired to stop;
                            # contact: the ideal stop at the first sample of contact
    duration = 20.0         # s, simulated time at most
    after_contact = 0.0     # s; > 0 ends the run this long after the first contact

    [plant]                 # any GatePlant parameter (docs/plant.md)
    mass_variation = 0.01

    [detector]              # any FeekfDetector parameter (docs/detector.md)
    k_feekf = 4.5

A bad file fails with one :class:`ScenarioError` line naming the key and the problem.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from feekf_fmu.methods import NAMES
from system import plant

IMPACTS = plant.OBSTACLES  # impact kind -> the plant's obstacle parameter
#: The ideal stop: the plant's stop raised at the first sample with a contact force (a bound on
#: what any detector could achieve, system/envelope.py).
STOP_AT_CONTACT = "contact"


class ScenarioError(ValueError):
    """A scenario is invalid; the message names the key and the problem."""


@dataclass(frozen=True)
class Scenario:
    """One closing of the gate with an optional impact.

    Attributes
    ----------
    impact : {"none", "stiff", "soft"}
    x_obstacle : float
        Obstacle position along the travel [m].
    seed : int
        Seed of the plant's random sources.
    stop_on : {"none", "feekf", "motor", "inertial", "force", "contact"}
        Which detector flag drives the plant's stop input; ``"contact"``: the first sample with a
        contact force does (the ideal stop).
    duration : float
        Simulated time at most [s]; an impact-free run also ends shortly after the gate closes.
    after_contact : float
        If > 0, the run ends this long after the first contact [s].
    plant : dict
        GatePlant parameters (start values).
    detector : dict
        FeekfDetector parameters (start values).
    """

    impact: str = "stiff"
    x_obstacle: float = 1.5
    seed: int = 1
    stop_on: str = "none"
    duration: float = 20.0
    after_contact: float = 0.0
    plant: dict = field(default_factory=dict)
    detector: dict = field(default_factory=dict)

    def __post_init__(self):
        _check(self)

    def plant_start_values(self) -> dict:
        """The plant start values of this scenario (obstacle and seed included)."""
        return {**self.plant, "obstacle": IMPACTS[self.impact], "x_obstacle": self.x_obstacle,
                "seed": self.seed}

    def replace(self, **changes) -> "Scenario":
        return dataclasses.replace(self, **changes)


def _check(s: Scenario, where: str = "scenario") -> None:
    def fail(key, problem):
        raise ScenarioError(f"{where}: {key} {problem}")

    if s.impact not in IMPACTS:
        fail("impact", f"must be one of {', '.join(IMPACTS)}, got {s.impact!r}")
    methods = list(NAMES)
    if s.stop_on not in ("none", *methods, STOP_AT_CONTACT):
        fail("stop_on", f"must be one of none, {', '.join(methods)}, {STOP_AT_CONTACT}, "
                        f"got {s.stop_on!r}")
    for key in ("x_obstacle", "duration", "after_contact"):
        value = getattr(s, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            fail(key, f"must be a finite number, got {value!r}")
    if s.duration <= 0:
        fail("duration", f"must be > 0 s, got {s.duration}")
    if s.after_contact < 0:
        fail("after_contact", f"must be >= 0 s, got {s.after_contact}")
    stroke = s.plant.get("stroke", plant.DEFAULTS["stroke"])
    if s.impact != "none" and not (0 < s.x_obstacle <= stroke):
        fail("x_obstacle", f"must lie within the stroke (0, {stroke}] m, got {s.x_obstacle}")
    if isinstance(s.seed, bool) or not isinstance(s.seed, int) or not 0 <= s.seed < 2**31:
        fail("seed", f"must be an integer in [0, 2^31), got {s.seed!r}")
    names = {v.name: v for v in plant.PARAMETERS}
    for key, value in s.plant.items():
        if key not in names:
            fail(f"[plant] {key}", "is not a GatePlant parameter (see docs/plant.md)")
        if key in ("obstacle", "x_obstacle", "seed"):
            fail(f"[plant] {key}", "is set by the [scenario] table (impact, x_obstacle, seed)")
        _check_type(fail, f"[plant] {key}", names[key].type, value)
    from feekf_fmu.variables import PARAMETER, VARIABLES

    detector = {row[0]: row[1] for row in VARIABLES if row[2] == PARAMETER}
    for key, value in s.detector.items():
        if key not in detector:
            fail(f"[detector] {key}", "is not a FeekfDetector parameter (see docs/detector.md)")
        _check_type(fail, f"[detector] {key}", detector[key], value)


def _check_type(fail, key, type_, value):
    if type_ == "Boolean" and not isinstance(value, bool):
        fail(key, f"must be true or false, got {value!r}")
    if type_ == "Integer" and (isinstance(value, bool) or not isinstance(value, int)):
        fail(key, f"must be an integer, got {value!r}")
    if type_ == "Real" and (isinstance(value, bool) or not isinstance(value, (int, float))):
        fail(key, f"must be a number, got {value!r}")


_SCENARIO_KEYS = {f.name for f in dataclasses.fields(Scenario)} - {"plant", "detector"}


def read_toml(path: Path, kind: str, tables: tuple[str, ...], error: type[Exception]) -> dict:
    """The tables of the TOML file `path`, a `kind` file ("scenario", "sweep") that may hold the
    tables `tables`.

    Raises
    ------
    error
        With one line naming the file and the problem: missing, not TOML, or another table.
    """
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {kind} file") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not valid TOML: {e}") from None
    unknown = [name for name in data if name not in tables]
    if unknown:
        raise error(f"{path}: unknown table [{unknown[0]}]; expected "
                    + ", ".join(f"[{name}]" for name in tables))
    return data


def load_scenario(path: str | Path) -> Scenario:
    """Reads a scenario TOML file.

    Raises
    ------
    ScenarioError
        With one line naming the file, the key and the problem.
    """
    path = Path(path)
    data = read_toml(path, "scenario", ("scenario", "plant", "detector"), ScenarioError)
    table = data.get("scenario", {})
    unknown = sorted(set(table) - _SCENARIO_KEYS)
    if unknown:
        raise ScenarioError(f"{path}: [scenario] {unknown[0]} is not a scenario key; "
                            f"expected one of {', '.join(sorted(_SCENARIO_KEYS))}")
    try:
        return Scenario(**table, plant=dict(data.get("plant", {})),
                        detector=dict(data.get("detector", {})))
    except ScenarioError as error:
        raise ScenarioError(f"{path}: {str(error).removeprefix('scenario: ')}") from None
