"""False alarms and misses at scale: many gate installations, each learning, drifting and updating.

A *chain* is one installation: a leaf mass drawn within ±10 % of 620 kg, a friction level within
±30 % of the nominal, a cruise speed below the maximum, and a slow friction drift per closing
(aging, weather). Each chain

1. learns its signature on ``learn`` closings (learn mode, forgetting factor ``forgetting``);
2. runs ``free`` impact-free closings in detect-and-update mode: the signature follows the drift;
   every closing with an alarm is a false alarm;
3. runs ``impacts`` impacts of each obstacle kind of :data:`system.plant.IMPACT_KINDS` (stiff,
   soft; detect mode, stop not wired) at random positions along the travel, at the drifted
   friction of the end of step 2.

Chains are independent, so they run as tasks of the sweep executor (local pool or Dask), streamed,
resumable and retried like sweep points; every random choice derives from
``numpy.random.SeedSequence(seed)``.

With ``conditions`` (``feekf reliability --conditions all|NAME,...``) the campaign is the other
one: **step changes of the world**. Each installation is the default plant; it learns there, then
the plant changes at once by one entry of :data:`CONDITIONS` (friction, wind, gusts, speed, mass,
a drag zone) and runs ``free`` closings in detect-and-update mode with the stop wired to one
method, then ``impacts`` impacts of each kind on the changed plant. One chain per condition, method and
replicate; every condition and method sees the same closings' seeds (common random numbers).
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from feekf_fmu.params import Mode
from system.atomic import atomic_path
from system.batch import DEFAULT_ENGINE
from feekf_fmu.methods import NAMES
from system.campaign import closing_metrics, write_behind
from system.plant import DEFAULTS, IMPACT_KINDS, closing_time, wind_load
from system.scenario import Scenario
from system.simulation import ARMED
from system.executor import collect, fmus_digest, make_executor, run_tasks, ship_fmus, worker_system

CLOSING_LIMIT = 40.0  # s: a closing at the slowest cruise speed takes about 30 s


#: installations of the drifting campaign when none is given (ReliabilityConfig.chains)
CHAINS = 10


@dataclass(frozen=True)
class ReliabilityConfig:
    """The scale campaign.

    Attributes
    ----------
    chains : int, optional
        Installations (independent tasks); with ``conditions``, replicates of every condition
        and method. None (the default): :data:`CHAINS` installations, or one replicate.
    learn, free : int
        Closings per chain: learning, impact-free with updating.
    impacts : int
        Impact closings per chain of each obstacle kind of :data:`system.plant.IMPACT_KINDS`.
    mass_spread, friction_spread : float
        Relative half-widths of the uniform draws of leaf mass and friction level per chain [-].
    drift : float
        Largest friction drift per closing, relative; each chain draws its own in [-drift, drift].
    v_range : (float, float)
        Cruise speed of a chain, uniform in this range [m/s].
    forgetting : float
        Forgetting factor of the signature statistics, so that the signature follows the drift.
    after_contact : float
        Simulated time after a contact; a detector silent for that long missed [s].
    engine : {"native", "fmpy"}
        Master loop of every closing (:mod:`system.batch`): by default native, the loop in C
        (:data:`system.batch.DEFAULT_ENGINE`, what ``feekf reliability`` runs); it needs the
        native detector build, and :func:`system.batch.check_fmus` refuses another before the
        run. ``"fmpy"`` runs any build, the pythonfmu detector included. Same rows either way.
    conditions : tuple of str
        Names of :data:`CONDITIONS`: the step-change campaign on them (``chains`` replicates of
        each condition and method); empty: the drifting installations.
    methods : tuple of str
        With ``conditions``: the methods wired to the stop, one chain each; empty: all.
    """

    chains: int | None = None
    learn: int = 15
    free: int = 100
    impacts: int = 20
    seed: int = 7
    mass_spread: float = 0.10
    friction_spread: float = 0.30
    drift: float = 0.002
    v_range: tuple[float, float] = (0.12, 0.20)
    forgetting: float = 0.95
    after_contact: float = 1.0
    workers: int | None = None
    scheduler: str | None = None
    engine: str = DEFAULT_ENGINE
    conditions: tuple[str, ...] = ()
    methods: tuple[str, ...] = ()

    def __post_init__(self):
        from system.batch import check_engine

        if self.chains is None:  # frozen: the default is resolved once, here
            object.__setattr__(self, "chains", 1 if self.conditions else CHAINS)
        check_engine(self.engine)
        for name in self.conditions:
            condition(name)
        for name in self.methods:
            if name not in NAMES:
                raise ValueError(f"no detection method {name!r}; the methods are {', '.join(NAMES)}")


@dataclass(frozen=True)
class Condition:
    """A step change of the world, applied after the signature was learned on the default plant.

    Attributes
    ----------
    name : str
        Its name on the command line (``--conditions NAME,...``) and in the report.
    description : str
    plant : dict
        The GatePlant parameters it changes, with their new values (SI units, docs/plant.md).
    """

    name: str
    description: str
    plant: dict
    weather: "Weather | None" = None


@dataclass(frozen=True)
class Weather:
    """Weather that changes from closing to closing, slowly: the mixed weather of a year's
    closings compressed into a few hundred, each closing's plant drawn from the replicate's seed.

    Attributes
    ----------
    friction : (float, float)
        Range of the factor on every friction term (rolling, leaf and motor viscous) [-]: a
        sinusoidal cycle over ``period`` closings from a random phase (cold nights, warm days).
    period : int
        Closings per friction cycle; the factor changes by at most
        ``pi * (friction[1] - friction[0]) / period`` per closing.
    wind_sd, wind_memory, wind_max : float
        The mean wind of a closing [m/s, + pushing the leaf closed]: a first-order
        autoregression from closing to closing with this stationary standard deviation and
        coefficient, clipped to +-wind_max (the steady-wind conditions' 20 m/s).
    gust_rms_max : float
        Each closing's gust level is uniform in [0, gust_rms_max] [N rms], at ``gust_bandwidth``
        [Hz] through the leaf's admittance at ``gust_admittance`` [Hz] (the gusts_100N condition's
        spectrum, EN 1991-1-4's scale).
    """

    friction: tuple[float, float] = (0.8, 1.4)
    period: int = 100
    wind_sd: float = 10.0
    wind_memory: float = 0.8
    wind_max: float = 20.0
    gust_rms_max: float = 50.0
    gust_bandwidth: float = 0.1
    gust_admittance: float = 1.0

    def plants(self, rng: np.random.Generator, n: int) -> list[dict]:
        """The GatePlant parameters of `n` consecutive closings."""
        low, high = self.friction
        phase = rng.uniform(0.0, 2.0 * np.pi)
        innovation = self.wind_sd * np.sqrt(1.0 - self.wind_memory ** 2)
        wind = float(rng.normal(0.0, self.wind_sd))
        plants = []
        for k in range(n):
            f = 0.5 * (low + high) + 0.5 * (high - low) * np.sin(2.0 * np.pi * k / self.period + phase)
            wind = self.wind_memory * wind + float(rng.normal(0.0, innovation)) if k else wind
            wind = min(max(wind, -self.wind_max), self.wind_max)
            plants.append({**_friction(round(float(f), 6)), "wind_speed": round(wind, 4),
                           "gust_rms": round(float(rng.uniform(0.0, self.gust_rms_max)), 4),
                           "gust_bandwidth": self.gust_bandwidth,
                           "gust_admittance": self.gust_admittance})
        return plants


def _friction(factor: float) -> dict:
    """Every friction term of the plant (rolling, leaf and motor viscous) times `factor`."""
    return {k: DEFAULTS[k] * factor for k in ("mu_roll", "b_leaf", "b_motor")}


#: Mean wind speeds of the weather conditions [m/s], + pushing the leaf closed (tailwind).
WIND_SPEEDS = (10.0, 20.0, -20.0)


def _wind(speed: float) -> Condition:
    """A steady wind of `speed` [m/s] on the leaf (plant.wind_load), named by its speed."""
    along, normal = wind_load(speed)
    guides = DEFAULTS["mu_roll"] * normal
    name = f"{'tailwind' if speed > 0 else 'headwind'}_{abs(speed):g}mps"
    push = "pushing the leaf closed" if speed > 0 else "against the closing"
    return Condition(name, f"a steady {abs(speed):g} m/s wind {push}: {abs(along):.0f} N directly "
                     f"along the travel, and {guides:.0f} N of friction in the guides from its "
                     f"{normal:.0f} N normal load", {"wind_speed": speed})


#: The step changes of ``feekf reliability --conditions``: the one place where a condition is
#: defined. Gusts of 50 N rms stay within +-100 N 95 % of the time; their bandwidth of
#: 0.1 Hz is twice EN 1991-1-4's near the ground, and the leaf's aerodynamic admittance of 1 Hz
#: that of a 6 m2 leaf at 10 m/s (docs/plant.md); 0.5 Hz is a 3 m turbulence scale.
CONDITIONS: tuple[Condition, ...] = (
    Condition("baseline", "no change: the plant the signature was learned on", {}),
    Condition("friction_x0.8", "every friction term x0.8 (warm weather, fresh grease)", _friction(0.8)),
    Condition("friction_x1.2", "every friction term x1.2", _friction(1.2)),
    Condition("friction_x1.4", "every friction term x1.4 (cold grease, ice)", _friction(1.4)),
    *(_wind(speed) for speed in WIND_SPEEDS),
    Condition("stress_push_200N", "stress case, not weather: a constant 200 N pushing the leaf "
              "closed (a person pushing it along; a 26 m/s storm's load along the travel)",
              {"F_external": 200.0}),
    Condition("stress_headwind_200N", "stress case, not weather: a constant 200 N against the "
              "closing", {"F_external": -200.0}),
    Condition("gusts_100N", "gusts of +-100 N on the leaf (50 N rms, 0.1 Hz bandwidth, the leaf's "
              "1 Hz admittance), no mean wind",
              {"gust_rms": 50.0, "gust_bandwidth": 0.1, "gust_admittance": 1.0}),
    Condition("gusts_100N_free", "the same gusts without the admittance: the free stream's fast "
              "changes load the whole leaf at once",
              {"gust_rms": 50.0, "gust_bandwidth": 0.1, "gust_admittance": 0.0}),
    Condition("gusts_100N_0.5Hz", "the gusts five times faster (0.5 Hz): a 3 m turbulence "
              "scale, beyond EN 1991-1-4's", {"gust_rms": 50.0, "gust_bandwidth": 0.5,
                                              "gust_admittance": 1.0}),
    Condition("speed_-30%", "cruise speed -30 % (0.14 m/s)", {"v_max": DEFAULTS["v_max"] * 0.7}),
    Condition("speed_+30%", "cruise speed +30 % (0.26 m/s)", {"v_max": DEFAULTS["v_max"] * 1.3}),
    Condition("mass_+10%", "leaf mass +10 % (682 kg)", {"m_leaf": DEFAULTS["m_leaf"] * 1.1}),
    Condition("drag_zone", "100 N of extra drag over 1.0-1.5 m of travel (debris on the rail)",
              {"drag_force": 100.0, "drag_start": 1.0, "drag_end": 1.5}),
    Condition("weather_mixed", "weather changing closing by closing: friction cycling x0.8 to "
              "x1.4 over 100 closings, a mean wind of 10 m/s standard deviation (within +-20 m/s) "
              "correlated from closing to closing, gusts of 0 to 50 N rms at 0.1 Hz",
              {}, Weather()),
)


def condition(name: str) -> Condition:
    """The condition called `name` (ValueError naming the known ones otherwise)."""
    for c in CONDITIONS:
        if c.name == name:
            return c
    raise ValueError(f"no reliability condition {name!r}; the conditions are "
                     f"{', '.join(c.name for c in CONDITIONS)}")


def _closing_draws(rng: np.random.Generator, config: ReliabilityConfig) -> dict:
    """The seeds of every closing of a chain and the positions of its obstacles."""
    n_impacts = config.impacts * len(IMPACT_KINDS)
    n = config.learn + config.free + n_impacts
    return {"seeds": [int(s) for s in rng.integers(0, 2**31, size=n)],
            "x_obstacle": [round(float(x), 4) for x in rng.uniform(0.05, DEFAULTS["stroke"] - 0.01,
                                                                      size=n_impacts)]}


def chain_phases(config: ReliabilityConfig) -> list[str]:
    """The phase of each closing of a chain: learning, impact-free, then the impacts, kind by
    kind in the order of IMPACT_KINDS (a phase of an impact is its obstacle kind)."""
    return (["learn"] * config.learn + ["free"] * config.free
            + [kind for kind in IMPACT_KINDS for _ in range(config.impacts)])


def chain_plan(config: ReliabilityConfig) -> list[dict]:
    """Every chain's installation and closings, from the seed alone."""
    chains = []
    for c, ss in enumerate(np.random.SeedSequence(config.seed).spawn(config.chains)):
        rng = np.random.default_rng(ss)
        chains.append({
            "chain": c,
            "m_leaf": round(float(DEFAULTS["m_leaf"] * rng.uniform(1 - config.mass_spread, 1 + config.mass_spread)), 3),
            "friction_level": round(float(rng.uniform(1 - config.friction_spread, 1 + config.friction_spread)), 4),
            "drift_per_closing": round(float(rng.uniform(-config.drift, config.drift)), 6),
            "v_max": round(float(rng.uniform(*config.v_range)), 4),
            **_closing_draws(rng, config),
        })
    return chains


def condition_plan(config: ReliabilityConfig) -> list[dict]:
    """Every chain of the step-change campaign, from the seed alone: one per condition, method
    (the one wired to the stop) and replicate; a replicate's closings have the same seeds in
    every condition and method."""
    draws = [_closing_draws(np.random.default_rng(ss), config)
             for ss in np.random.SeedSequence(config.seed).spawn(config.chains)]
    after = config.free + config.impacts * len(IMPACT_KINDS)
    plants = {(name, r): condition(name).weather.plants(
                  np.random.default_rng([config.seed, r, 12453]), after)
              for name in config.conditions if condition(name).weather for r in range(config.chains)}
    return [{"chain": f"{name}/{method}/{r}", "condition": name, "plant": condition(name).plant,
             "stop_on": method, "replicate": r, **draws[r],
             **({"plants": plants[name, r]} if (name, r) in plants else {})}
            for name in config.conditions for method in (config.methods or NAMES)
            for r in range(config.chains)]


def chain_writes(n: int) -> list[dict]:
    """Detector start values of a chain's `n` learning and updating closings: the signature file
    is written at the last of them only.

    A chain's signature file lives in its task's temporary folder, and a chain that fails is run
    again from its first closing, so a file written before the end would never be read: the
    closings merged in between stay in the detector's memory (both builds; a closing that merges
    nothing still writes them), and the rows are those of a write after every closing."""
    return write_behind([{}] * n, every=n)


def _plant(chain: dict, closing: int) -> dict:
    """The GatePlant parameters of closing `closing` of a drifting installation: its own leaf
    mass and cruise speed, and the friction terms (rolling, leaf and motor viscous) of the
    defaults scaled by its level times ``1 + drift_per_closing * closing``."""
    f = chain["friction_level"] * (1 + chain["drift_per_closing"] * closing)
    return {"m_leaf": chain["m_leaf"], "v_max": chain["v_max"], "mu_roll": DEFAULTS["mu_roll"] * f,
            "b_leaf": DEFAULTS["b_leaf"] * f, "b_motor": DEFAULTS["b_motor"] * f}


def run_chain(config: ReliabilityConfig, chain: dict, fmus: dict[str, bytes]) -> list[dict]:
    """One installation, start to end, in this worker; one row per closing."""
    system = worker_system(fmus)
    rows = []
    with tempfile.TemporaryDirectory(prefix=f"feekf-chain-{chain['chain']}-") as workdir:
        signature = str(Path(workdir) / "signature.json")
        phases = chain_phases(config)
        writers = chain_writes(config.learn + config.free)
        for n, (phase, seed) in enumerate(zip(phases, chain["seeds"])):
            drift_index = min(n, config.learn + config.free - 1)  # impacts at the drifted friction
            if phase in ("learn", "free"):
                scenario = Scenario(impact="none", seed=seed, duration=CLOSING_LIMIT,
                                    plant=_plant(chain, drift_index))
            else:
                x = chain["x_obstacle"][n - config.learn - config.free]
                scenario = Scenario(impact=phase, x_obstacle=x, seed=seed, duration=CLOSING_LIMIT,
                                    after_contact=config.after_contact, plant=_plant(chain, drift_index))
            mode = {"learn": Mode.LEARN, "free": Mode.DETECT_AND_UPDATE}.get(phase, Mode.DETECT)
            values = {"mode": mode, "signature_file": signature, "forgetting": config.forgetting}
            if n < len(writers):  # learning and updating: the chain's write-behind
                values.update(writers[n])
            result = system.run(scenario, values)
            rows.append({"chain": chain["chain"], "phase": phase, "closing": n,
                         "m_leaf": chain["m_leaf"], "friction": round(_plant(chain, drift_index)["b_leaf"]
                                                                      / DEFAULTS["b_leaf"], 6),
                         "v_max": chain["v_max"], **closing_metrics(scenario, result)})
    return rows


def cruise(result: np.ndarray) -> tuple[float, float]:
    """Mean drive current [A] and leaf speed [m/s] at cruise: from 1.5 s (the ramp settled) while
    the speed reference is within 5 % of its largest value, so before any stop, and before the
    first contact; NaN without such samples (a stop or a contact within the ramp)."""
    v_ref = result["v_ref"]
    before_contact = np.cumsum(result["F_contact"] > 0) == 0
    at = (result["time"] >= 1.5) & (v_ref >= 0.95 * v_ref.max()) & before_contact
    if not at.any():
        return float("nan"), float("nan")
    return float(result["i_meas"][at].mean()), float(result["v_true"][at].mean())


def run_condition_chain(config: ReliabilityConfig, chain: dict, fmus: dict[str, bytes]) -> list[dict]:
    """One installation of the step-change campaign in this worker; one row per closing.

    It learns on ``learn`` closings of the default plant, then the plant takes the condition's
    parameters (a weather condition: each closing its own, ``chain["plants"]``): ``free`` closings
    in detect-and-update mode with the stop wired to the chain's
    method (a false alarm is a false stop: the gate reverses), then the impacts in detect mode,
    the stop not wired, with the signature as the updates left it."""
    system = worker_system(fmus)
    changed = chain["plant"]
    rows = []
    with tempfile.TemporaryDirectory(prefix="feekf-condition-") as workdir:
        signature = str(Path(workdir) / "signature.json")
        phases = chain_phases(config)
        writers = chain_writes(config.learn + config.free)
        for n, (phase, seed) in enumerate(zip(phases, chain["seeds"])):
            plant = ({} if phase == "learn" else changed if "plants" not in chain
                     else chain["plants"][n - config.learn])
            duration = closing_time(plant)
            if phase == "learn":
                scenario = Scenario(impact="none", seed=seed, duration=duration)
            elif phase == "free":
                scenario = Scenario(impact="none", seed=seed, duration=duration,
                                    stop_on=chain["stop_on"], plant=plant)
            else:
                x = chain["x_obstacle"][n - config.learn - config.free]
                scenario = Scenario(impact=phase, x_obstacle=x, seed=seed, duration=duration,
                                    after_contact=config.after_contact, plant=plant)
            mode = {"learn": Mode.LEARN, "free": Mode.DETECT_AND_UPDATE}.get(phase, Mode.DETECT)
            # Commissioning learns with equal weights, so that `learn` closings arm the detector
            # (with forgetting 0.95, 15 closings weigh as 12.8); the updates then forget.
            values = {"mode": mode, "signature_file": signature,
                      "forgetting": 1.0 if phase == "learn" else config.forgetting}
            if n < len(writers):
                values.update(writers[n])
            result = system.run(scenario, values)
            i_cruise, v_cruise = cruise(result)
            rows.append({"condition": chain["condition"], "wired": chain["stop_on"],
                         "replicate": chain["replicate"], "phase": phase, "closing": n,
                         "i_cruise": i_cruise, "v_cruise": v_cruise,
                         **{f"armed_{m}": bool(np.any(result[ARMED[m]] > 0.5)) for m in NAMES},
                         **closing_metrics(scenario, result)})
    return rows


def _chain_id(config: ReliabilityConfig, chain: dict, fmus: str) -> str:
    settings = {k: v for k, v in asdict(config).items()
                if k not in ("workers", "scheduler", "chains", "engine", "conditions", "methods")}
    text = json.dumps({"config": settings, "chain": chain, "fmus": fmus}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_reliability(config: ReliabilityConfig, output: Path, plant_fmu: Path, detector_fmu: Path,
                    progress: bool = True, log=None) -> str:
    """Runs (or resumes) the scale campaign; writes ``runs.csv`` and ``summary.md``, returns it."""
    from system.batch import check_fmus

    check_fmus(config.engine, plant_fmu, detector_fmu)
    output = Path(output)
    steps = bool(config.conditions)
    chains = condition_plan(config) if steps else chain_plan(config)
    fmus = ship_fmus(plant_fmu, detector_fmu, config.engine)
    ids = [_chain_id(config, c, fmus_digest(fmus)) for c in chains]
    executor = make_executor(config.workers, config.scheduler)
    try:
        failed = run_tasks(run_condition_chain if steps else run_chain, [(config, c) for c in chains],
                           ids, output / "chains", executor, fmus, progress, log, desc="chains")
    finally:
        executor.close()
    rows = collect(ids, output / "chains", output / "runs.csv")
    report = summarise_conditions(rows, config) if steps else summarise(rows, config)
    with atomic_path(output / "summary.md", ".md") as tmp:
        tmp.write_text(report)
    if failed:
        raise RuntimeError(f"{len(failed)} chain(s) failed twice: {', '.join(failed)}")
    return report


# ------------------------------------------------------------------------------ statistics

def upper_bound(failures: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper confidence bound of a rate (exact binomial)."""
    from scipy.stats import beta

    if trials == 0:
        return float("nan")
    if failures >= trials:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, trials - failures))


def summarise(rows: list[dict], config: ReliabilityConfig) -> str:
    """Markdown: false-alarm rate with its 95 % upper bound, miss rate, latency distribution."""
    f = lambda r, k: float(r[k])  # noqa: E731  (rows come back from CSV as strings)
    free = [r for r in rows if r["phase"] == "free"]
    lines = [f"# Reliability campaign (seed {config.seed})", "",
             f"{config.chains} installations: mass within ±{config.mass_spread:.0%} of 620 kg, friction "
             f"within ±{config.friction_spread:.0%}, drift up to ±{config.drift:.1%} per closing, cruise "
             f"{config.v_range[0]}-{config.v_range[1]} m/s; signature learned on {config.learn} closings and "
             f"updated after every impact-free closing (forgetting {config.forgetting}).", "",
             f"## False alarms on {len(free)} impact-free closings", "",
             "| algorithm | closings with an alarm | rate | 95 % upper bound |", "|---|---|---|---|"]
    for m in NAMES:
        x = sum(1 for r in free if f(r, f"t_detect_{m}") == f(r, f"t_detect_{m}"))
        lines.append(f"| {m} | {x} | {x / max(len(free), 1):.4f} | {upper_bound(x, len(free)):.4f} |")
    lines += ["", "## Impacts at random positions along the travel", "", MASKED_ZONE, "",
              "| impact | algorithm | contacts | masked zone | misses (outside the mask) | miss rate, 95 % upper bound | alarms before contact | latency median / p95 / max [ms] |",
              "|---|---|---|---|---|---|---|---|"]
    for kind in IMPACT_KINDS:
        for m in NAMES:
            st = impact_stats([r for r in rows if r["phase"] == kind], m)
            dist = (f"{np.median(st.latency):.0f} / {np.percentile(st.latency, 95):.0f} / "
                    f"{st.latency.max():.0f}" if st.latency.size else "-")
            lines.append(f"| {kind} | {m} | {st.contacts} | {st.masked} | {st.misses}/{st.live} | "
                         f"{upper_bound(st.misses, st.live):.4f} | {st.early} | {dist} |")
    return "\n".join(lines) + "\n"


MASKED_ZONE = ("A contact where the leaf moves below the detector's v_min (0.05 m/s), near the ends of "
               "the travel, is in the masked zone: reported apart, as blind by design.")
V_MASK = 0.05  # m/s: the detector's default v_min, below which a contact counts as masked


@dataclass(frozen=True)
class ImpactStats:
    """One method's record on a set of impact closings (rows as read back from CSV)."""

    contacts: int        # closings with a contact
    masked: int          # of them, contacts below V_MASK
    live: int            # contacts at or above V_MASK
    misses: int          # live contacts neither detected after the contact nor alarmed before
    early: int           # live contacts with an alarm before the contact
    latency: np.ndarray  # activation delays of the detected live contacts [ms]


def impact_stats(rows: list[dict], method: str) -> ImpactStats:
    """Contacts, masked ones, misses, early alarms and latencies of `method` on impact `rows`."""
    f = lambda r, k: float(r[k])  # noqa: E731
    impacts = [r for r in rows if f(r, "t_contact") == f(r, "t_contact")]
    live = [r for r in impacts if f(r, "v_contact") >= V_MASK]
    early = sum(1 for r in live if r[f"alarm_before_contact_{method}"] == "True")
    delays = [f(r, f"activation_ms_{method}") for r in live]
    misses = sum(1 for r, d in zip(live, delays)
                 if d != d and r[f"alarm_before_contact_{method}"] != "True")
    return ImpactStats(len(impacts), len(impacts) - len(live), len(live), misses, early,
                       np.array([d for d in delays if d == d]))


def _change_text(plant: dict) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in plant.items()) or "-"


def summarise_conditions(rows: list[dict], config: ReliabilityConfig) -> str:
    """Markdown of the step-change campaign: the conditions with their measured effect, then
    false alarms (false stops) and misses per condition and method with 95 % upper bounds."""
    f = lambda r, k: float(r[k])  # noqa: E731
    methods = config.methods or NAMES
    n_free = config.chains * config.free
    lines = [f"# Reliability after step changes (seed {config.seed})", "",
             f"Default plant; the signature learned on {config.learn} closings, then the plant "
             f"changes at once (a weather condition's: closing by closing) and runs {config.free} closings in detect-and-update mode with the "
             f"stop wired to the method of the row (forgetting {config.forgetting}), then "
             f"{' and '.join(f'{config.impacts} {kind}' for kind in IMPACT_KINDS)} impacts at random positions (detect mode, "
             f"stop not wired); {config.chains} replicate(s) per condition and method.", "",
             "## Conditions", "",
             "Cruise current and speed: means over the cruise (from 1.5 s, before any stop or "
             "contact) of every closing after the change that reached one, impacts included, in "
             "every method's chains: the change as the runs measured it.", "",
             "| condition | change | plant parameters | cruise current [A] | cruise speed [m/s] |",
             "|---|---|---|---|---|"]
    for name in config.conditions:
        after = [r for r in rows if r["condition"] == name and r["phase"] != "learn"]
        i = [f(r, "i_cruise") for r in after if f(r, "i_cruise") == f(r, "i_cruise")]
        v = [f(r, "v_cruise") for r in after if f(r, "v_cruise") == f(r, "v_cruise")]
        mean = lambda x: f"{np.mean(x):.3f}" if x else "-"  # noqa: E731
        c = condition(name)
        lines.append(f"| {name} | {c.description} | {_change_text(c.plant)} | {mean(i)} | {mean(v)} |")
    lines += ["", "## False stops and misses per condition and method", "",
              f"False alarms: impact-free closings after the change with an alarm of the method "
              f"wired to the stop (each a false stop: the gate reversed), of {n_free}; last: the "
              f"number of the last such closing after the change (1 to {config.free}). "
              "Misses: live contacts (leaf at >= 0.05 m/s) not detected; "
              "upper bounds are one-sided 95 % Clopper-Pearson. Armed: impact-free closings after the "
              "change in which the method's threshold was armed somewhere (a method never armed "
              "neither alarms nor detects). " + MASKED_ZONE, "",
              "| condition | method | armed | false alarms | 95 % upper bound | last | "
              + "".join(f"{kind} misses | 95 % upper bound | " for kind in IMPACT_KINDS)
              + f"alarms before contact {' / '.join(IMPACT_KINDS)} | latency median "
              f"{' / '.join(IMPACT_KINDS)} [ms] |",
              "|---|---|---|---|---|---|" + "---|---|" * len(IMPACT_KINDS) + "---|---|"]
    for name in config.conditions:
        for m in methods:
            chain = [r for r in rows if r["condition"] == name and r["wired"] == m]
            alarms = [int(r["closing"]) - config.learn + 1 for r in chain if r["phase"] == "free"
                      and f(r, f"t_detect_{m}") == f(r, f"t_detect_{m}")]
            stats = [impact_stats([r for r in chain if r["phase"] == kind], m)
                     for kind in IMPACT_KINDS]
            armed = sum(1 for r in chain if r["phase"] == "free" and r[f"armed_{m}"] == "True")
            cells = [f"{armed}/{n_free}", f"{len(alarms)}/{n_free}",
                     f"{upper_bound(len(alarms), n_free):.4f}",
                     str(max(alarms)) if alarms else "-"]
            for st in stats:
                cells += [f"{st.misses}/{st.live}", f"{upper_bound(st.misses, st.live):.4f}"]
            cells.append(" / ".join(str(st.early) for st in stats))
            cells.append(" / ".join(f"{np.median(st.latency):.0f}" if st.latency.size else "-"
                                    for st in stats))
            lines.append(f"| {name} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
