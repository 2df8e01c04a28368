"""False alarms and misses at scale: many gate installations, each learning, drifting and updating.

A *chain* is one installation: a leaf mass drawn within ±10 % of 620 kg, a friction level within
±30 % of the nominal, a cruise speed below the maximum, and a slow friction drift per closing
(aging, weather). Each chain

1. learns its signature on ``learn`` closings (learn mode, forgetting factor ``forgetting``);
2. runs ``free`` impact-free closings in detect-and-update mode: the signature follows the drift;
   every closing with an alarm is a false alarm;
3. runs ``stiff`` + ``soft`` impacts (detect mode, stop not wired) at random positions along the
   travel, at the drifted friction of the end of step 2.

Chains are independent, so they run as tasks of the sweep executor (local pool or Dask), streamed,
resumable and retried like sweep points; every random choice derives from
``numpy.random.SeedSequence(seed)``.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from feekf_fmu.params import Mode
from system.campaign import closing_metrics, write_behind
from system.plant import DEFAULTS
from system.scenario import DETECTORS, Scenario
from system.executor import collect, fmus_digest, make_executor, run_tasks, ship_fmus, worker_system

METHODS = DETECTORS
CLOSING_LIMIT = 40.0  # s: a closing at the slowest cruise speed takes about 30 s


@dataclass(frozen=True)
class ReliabilityConfig:
    """The scale campaign.

    Attributes
    ----------
    chains : int
        Installations (independent tasks).
    learn, free, stiff, soft : int
        Closings per chain: learning, impact-free with updating, stiff and soft impacts.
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
    engine : {"fmpy", "native"}
        Master loop of every closing (:mod:`system.batch`); the native one needs the native
        detector build. Same rows either way.
    """

    chains: int = 10
    learn: int = 15
    free: int = 100
    stiff: int = 20
    soft: int = 20
    seed: int = 7
    mass_spread: float = 0.10
    friction_spread: float = 0.30
    drift: float = 0.002
    v_range: tuple[float, float] = (0.12, 0.20)
    forgetting: float = 0.95
    after_contact: float = 1.0
    workers: int | None = None
    scheduler: str | None = None
    engine: str = "fmpy"

    def __post_init__(self):
        from system.batch import check_engine

        check_engine(self.engine)


def chain_plan(config: ReliabilityConfig) -> list[dict]:
    """Every chain's installation and closings, from the seed alone."""
    chains = []
    for c, ss in enumerate(np.random.SeedSequence(config.seed).spawn(config.chains)):
        rng = np.random.default_rng(ss)
        n = config.learn + config.free + config.stiff + config.soft
        chains.append({
            "chain": c,
            "m_leaf": round(float(DEFAULTS["m_leaf"] * rng.uniform(1 - config.mass_spread, 1 + config.mass_spread)), 3),
            "friction_level": round(float(rng.uniform(1 - config.friction_spread, 1 + config.friction_spread)), 4),
            "drift_per_closing": round(float(rng.uniform(-config.drift, config.drift)), 6),
            "v_max": round(float(rng.uniform(*config.v_range)), 4),
            "seeds": [int(s) for s in rng.integers(0, 2**31, size=n)],
            "x_obstacle": [round(float(x), 4) for x in rng.uniform(0.05, DEFAULTS["stroke"] - 0.01,
                                                                      size=config.stiff + config.soft)],
        })
    return chains


def _plant(chain: dict, closing: int) -> dict:
    f = chain["friction_level"] * (1 + chain["drift_per_closing"] * closing)
    return {"m_leaf": chain["m_leaf"], "v_max": chain["v_max"], "mu_roll": DEFAULTS["mu_roll"] * f,
            "b_leaf": DEFAULTS["b_leaf"] * f, "b_motor": DEFAULTS["b_motor"] * f}


def run_chain(config: ReliabilityConfig, chain: dict, fmus: dict[str, bytes]) -> list[dict]:
    """One installation, start to end, in this worker; one row per closing."""
    system = worker_system(fmus)
    rows = []
    with tempfile.TemporaryDirectory(prefix=f"feekf-chain-{chain['chain']}-") as workdir:
        signature = str(Path(workdir) / "signature.json")
        phases = (["learn"] * config.learn + ["free"] * config.free + ["stiff"] * config.stiff
                  + ["soft"] * config.soft)
        writers = write_behind([{}] * (config.learn + config.free))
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


def _chain_id(config: ReliabilityConfig, chain: dict, fmus: str) -> str:
    settings = {k: v for k, v in asdict(config).items()
                if k not in ("workers", "scheduler", "chains", "engine")}
    text = json.dumps({"config": settings, "chain": chain, "fmus": fmus}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_reliability(config: ReliabilityConfig, output: Path, plant_fmu: Path, detector_fmu: Path,
                    progress: bool = True, log=None) -> str:
    """Runs (or resumes) the scale campaign; writes ``runs.csv`` and ``summary.md``, returns it."""
    from system.batch import check_fmus

    check_fmus(config.engine, plant_fmu, detector_fmu)
    output = Path(output)
    chains = chain_plan(config)
    fmus = ship_fmus(plant_fmu, detector_fmu, config.engine)
    ids = [_chain_id(config, c, fmus_digest(fmus)) for c in chains]
    executor = make_executor(config.workers, config.scheduler)
    try:
        failed = run_tasks(run_chain, [(config, c) for c in chains], ids, output / "chains", executor,
                           fmus, progress, log, desc="chains")
    finally:
        executor.close()
    rows = collect(ids, output / "chains", output / "runs.csv")
    report = summarise(rows, config)
    (output / "summary.md").write_text(report)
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
    for m in METHODS:
        x = sum(1 for r in free if f(r, f"t_detect_{m}") == f(r, f"t_detect_{m}"))
        lines.append(f"| {m} | {x} | {x / max(len(free), 1):.4f} | {upper_bound(x, len(free)):.4f} |")
    lines += ["", "## Impacts at random positions along the travel", "",
              "A contact where the leaf moves below the detector's v_min (0.05 m/s), near the ends of "
              "the travel, is in the masked zone: reported apart, as blind by design.", "",
              "| impact | algorithm | contacts | masked zone | misses (outside the mask) | miss rate, 95 % upper bound | alarms before contact | latency median / p95 / max [ms] |",
              "|---|---|---|---|---|---|---|---|"]
    for kind in ("stiff", "soft"):
        impacts = [r for r in rows if r["phase"] == kind and f(r, "t_contact") == f(r, "t_contact")]
        masked = [r for r in impacts if f(r, "v_contact") < 0.05]
        live = [r for r in impacts if f(r, "v_contact") >= 0.05]
        for m in METHODS:
            early = sum(1 for r in live if r[f"alarm_before_contact_{m}"] == "True")
            misses = sum(1 for r in live if f(r, f"activation_ms_{m}") != f(r, f"activation_ms_{m}")
                         and r[f"alarm_before_contact_{m}"] != "True")
            lat = np.array([f(r, f"activation_ms_{m}") for r in live
                            if f(r, f"activation_ms_{m}") == f(r, f"activation_ms_{m}")])
            dist = (f"{np.median(lat):.0f} / {np.percentile(lat, 95):.0f} / {lat.max():.0f}"
                    if lat.size else "-")
            lines.append(f"| {kind} | {m} | {len(impacts)} | {len(masked)} | {misses}/{len(live)} | "
                         f"{upper_bound(misses, len(live)):.4f} | {early} | {dist} |")
    return "\n".join(lines) + "\n"
