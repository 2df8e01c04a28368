"""The impact campaign: learn the signatures, validate on fresh closings, time 30 + 30 impacts.

It reproduces the paper's Tables 1 and 2 with the two FMUs co-simulated by fmpy, and measures the
EN 12453 force figures with the stop wired to one detector at a time. Every random choice comes
from one ``numpy.random.SeedSequence(seed)``, so a campaign is reproducible bit for bit whatever
the number of worker processes.

Steps
-----
1. learn: ``learn`` impact-free closings, one after the other, the detector in learn mode writing
   the signature file (it needs >= n_min = 15 closings before it arms);
2. validate: ``validate`` fresh impact-free closings in detect mode, counting false alarms;
3. impacts: ``impacts`` stiff and ``impacts`` soft impacts at random positions of the cruise,
   with the stop *not* wired, so every method sees the same impact;
4. the travel the cruise does not cover, stop not wired either (:data:`ZONES`): ``crush``,
   ``impacts`` stiff and soft contacts in the last 50 mm before the closed position; ``ramp``,
   ``zone_impacts`` of each in the ramp-down before them; ``start``, ``zone_impacts`` of each in
   the first 50 mm (the ramp-up, down to a leaf pinned at its first millimetre);
5. EN 12453: impacts at 1.5 m and at 500, 300, 50, 20 and 5 mm before the closed position, with
   the stop wired to each method in turn.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from feekf_fmu.params import Mode
from system.atomic import write_rows
from system.batch import DEFAULT_ENGINE
from system import en12453
from system.en12453 import T_END, force_figures
from system.plant import DEFAULTS, IMPACT_KINDS, closing_time
from feekf_fmu.methods import LABELS, NAMES
from system.paper import PAPER, PAPER_TOLERANCE, TABLE_ORDER
from system.scenario import Scenario
from system.simulation import FLAGS, GateSystem, first_contact_time, simulate, write_csv


#: Zones of the travel beyond the cruise, as (first, last) distance [m]: "from_closed" ones before
#: the closed position, "from_open" ones from the open position. The ramp zone runs from the crush
#: zone to the start of the ramp-down (v_max^2 / (2 a_decel) before closed, 0.4 m on defaults).
CRUSH_ZONE = (0.001, 0.05)   # m before closed: the gap between leaf and post a body is crushed in
START_ZONE = (0.001, 0.05)   # m from open: the ramp-up, down to a leaf pinned at its first mm
ZONES = ("crush", "ramp", "start")

#: The ideal stop: the plant's stop input raised at the first sample with a contact force.
IDEAL_STOP = "contact"
#: The stop methods a closed-loop run may wire, in a fixed order: their index keys its seed.
EN12453_STOPS = (*NAMES, IDEAL_STOP)

@dataclass(frozen=True)
class CampaignConfig:
    """What a campaign runs.

    Attributes
    ----------
    learn, validate, impacts : int
        Learning closings, validation closings, impacts of each kind.
    seed : int
        Root of every random choice of the campaign.
    workers : int, optional
        Worker processes for the validation and impact runs (default: CPU count).
    x_range : (float, float)
        Obstacle positions of the timed impacts [m]: the cruise at maximum speed.
    after_contact : float
        Simulated time after the first contact of a timed impact [s]; a detector silent for
        that long has missed.
    en12453_mid_travel : tuple of float
        Obstacle positions of the closed-loop runs along the travel [m] (impact zone).
    en12453_before_closed : tuple of float
        Obstacle positions of the closed-loop runs as distances before the closed position [m]:
        EN 12445's measuring points (500, 300 and 50 mm, system.en12453.MEASURING_POINTS), where
        the gate decelerates, and as extra points the closing edge itself (20 and 5 mm; not run
        with `zones` false).
    en12453_repetitions : int
        Closed-loop runs of each point, obstacle and stop method, on independent seeds: EN 12445
        measures each point three times and judges the mean (system.en12453).
    en12453_stops, en12453_impacts : tuple of str
        The stop methods the closed-loop runs wire the stop to (detectors of
        ``feekf_fmu.methods.NAMES``, or ``"contact"``, the ideal stop at the first sample of
        contact) and their obstacles (default: every method, every impact kind).
    zone_impacts : int
        Stiff and soft contacts each in the ramp and start zones (:data:`ZONES`); the crush zone
        gets ``impacts`` of each.
    zones : bool
        Whether to run the zones at all (a sweep of the speed loop runs the paper's phases only).
    figures : bool
        Whether :func:`run_campaign` draws Figs. 7-9 and writes the example CSVs they plot
        (about 2 s of CPU: matplotlib, PNG, CSV); runs.csv and summary.md are the same either way.
    plant : dict
        GatePlant parameters for every run (e.g. controller gains Kp, Ki).
    detector : dict
        FeekfDetector parameters for every run.
    crossover, phase_margin : float, optional
        A speed controller to design for the plant (python-control,
        :func:`system.controller.design_speed_controller`): gain crossover [rad/s] and phase
        margin [deg, default 60]. Its gains Kp, Ki go into every run's plant parameters
        (:attr:`plant_values`); None keeps the FMU's gains, or the plant's Kp, Ki.
    scheduler : str, optional
        Address of a Dask scheduler for the validation and impact runs (system.executor).
    engine : {"native", "fmpy"}
        Master loop of every closing (:mod:`system.batch`): by default native, the loop in C
        (:data:`system.batch.DEFAULT_ENGINE`: the same rows in a fraction of the time, and what
        ``feekf campaign`` runs); it needs the native detector build (FeekfDetectorNative.fmu),
        and :func:`system.batch.check_fmus` refuses another before the run. ``"fmpy"`` is the
        reference, fmpy's loop, for any build, the pythonfmu detector included; same rows.
    """

    learn: int = 15
    validate: int = 100
    impacts: int = 30
    seed: int = 2026
    workers: int | None = None
    x_range: tuple[float, float] = (0.6, 2.4)
    after_contact: float = 1.0
    en12453_mid_travel: tuple[float, ...] = (1.5,)
    en12453_before_closed: tuple[float, ...] = (*en12453.MEASURING_POINTS, 0.02, 0.005)
    en12453_repetitions: int = en12453.REPETITIONS
    en12453_stops: tuple[str, ...] = NAMES
    en12453_impacts: tuple[str, ...] = IMPACT_KINDS
    zone_impacts: int = 10
    zones: bool = True
    figures: bool = True
    plant: dict = field(default_factory=dict)
    detector: dict = field(default_factory=dict)
    crossover: float | None = None
    phase_margin: float | None = None
    scheduler: str | None = None
    engine: str = DEFAULT_ENGINE

    def __post_init__(self):
        from system.batch import check_engine

        check_engine(self.engine)
        if self.crossover is not None and ("Kp" in self.plant or "Ki" in self.plant):
            raise ValueError("give a crossover to design the speed controller, or plant Kp/Ki, not both")
        if self.phase_margin is not None and self.crossover is None:
            raise ValueError("a phase_margin needs a crossover to design the speed controller for")
        for stop in self.en12453_stops:
            if stop not in EN12453_STOPS:
                raise ValueError(f"en12453_stops: {stop!r} is not one of {', '.join(EN12453_STOPS)}")
        for kind in self.en12453_impacts:
            if kind not in IMPACT_KINDS:
                raise ValueError(f"en12453_impacts: {kind!r} is not one of {', '.join(IMPACT_KINDS)}")
        if not (isinstance(self.en12453_repetitions, int) and self.en12453_repetitions >= 1):
            raise ValueError(f"en12453_repetitions: {self.en12453_repetitions!r} must be a whole "
                             "number >= 1")

    @property
    def en12453_distances(self) -> tuple[float, ...]:
        """The closed-loop points' distances before closed [m] that run: without the zones, only
        those of the crush zone and beyond (the closing edge's extra points belong to the zones)."""
        if self.zones:
            return tuple(self.en12453_before_closed)
        return tuple(d for d in self.en12453_before_closed if en12453.zone(d) is not en12453.CLOSING_EDGE)

    @property
    def design(self):
        """The speed controller designed for `crossover` and `phase_margin`, or None."""
        if self.crossover is None:
            return None
        from system.controller import DESIGN_PHASE_MARGIN, design_speed_controller

        margin = DESIGN_PHASE_MARGIN if self.phase_margin is None else self.phase_margin
        return design_speed_controller(self.plant, crossover=self.crossover, phase_margin=margin)

    @property
    def plant_values(self) -> dict:
        """The GatePlant parameters of every run: `plant`, with the designed gains if any."""
        design = self.design
        return dict(self.plant) if design is None else {**self.plant, "Kp": design.Kp, "Ki": design.Ki}


def closing_metrics(scenario: Scenario, result: np.ndarray) -> dict:
    """Per-run figures: contact time, per-method detection, alarms before contact, EN 12453."""
    t = result["time"]
    contact = first_contact_time(result)
    row = {"impact": scenario.impact, "x_obstacle": scenario.x_obstacle, "seed": scenario.seed,
           "stop_on": scenario.stop_on, "t_end": float(t[-1]), "t_contact": contact,
           "v_contact": float(result["v_true"][np.argmax(result["F_contact"] > 0)])
           if contact == contact else float("nan")}
    for method, flag in FLAGS.items():
        hits = np.flatnonzero(result[flag] > 0.5)
        t_detect = float(t[hits[0]]) if hits.size else float("nan")
        row[f"t_detect_{method}"] = t_detect
        row[f"alarm_before_contact_{method}"] = bool(hits.size and not (t_detect >= contact))
        row[f"activation_ms_{method}"] = ((t_detect - contact) * 1e3
                                          if hits.size and t_detect >= contact else float("nan"))
    if contact == contact:
        row.update(force_figures(t, result["F_contact"], contact))
    return row


def record_closings(scenarios: list[Scenario], fmus: dict[str, bytes]) -> list[np.ndarray]:
    """The plants of open-loop closings, recorded in this worker (``GateSystem.record``, native
    engine): the learning closings' plants run on every core, their detector then in order in
    the campaign's process (system.simulation.TraceCache), with the same rows."""
    from system.executor import worker_system

    system = worker_system(fmus)
    return [system.record(scenario) for scenario in scenarios]


def run_closings(tasks: list[tuple[Scenario, dict]], fmus: dict[str, bytes], signature: bytes) -> list[dict]:
    """The metrics of detect-mode closings, in this worker (system.executor): the FMUs and the
    signature travel with the task, so a Dask worker needs no shared disk."""
    from system.executor import ship_file, worker_system

    system = worker_system(fmus)
    path = str(ship_file(signature, "signature.json"))
    rows = []
    for scenario, values in tasks:
        values = {**values, "signature_file": path}
        rows.append(closing_metrics(scenario, system.run(scenario, values)))
    return rows


# ----------------------------------------------------------------------------- campaign

#: A chain of learning (or updating) closings keeps the signature in the detector's memory and
#: writes the file every SIGNATURE_WRITE_EVERY closings and at the chain's last closing (the
#: detector's signature_write_every; docs/campaign.md): a crash loses at most that many merged
#: closings, never the file, and the results are those of a write after every closing.
SIGNATURE_WRITE_EVERY = 25


def write_behind(values: list[dict], every: int = SIGNATURE_WRITE_EVERY) -> list[dict]:
    """Detector start values of a chain of closings on one signature file, in order: each
    writes the file every `every` closings, the last one writes it."""
    return [{**v, "signature_write_every": 1 if n == len(values) - 1 else every}
            for n, v in enumerate(values)]


def _seeds(sequence: np.random.SeedSequence, n: int) -> list[int]:
    return [int(s.generate_state(1)[0] & 0x7FFFFFFF) for s in sequence.spawn(n)]


def plan(config: CampaignConfig, signature: Path) -> dict[str, list[tuple[Scenario, dict]]]:
    """Every run of the campaign, as (scenario, detector start values), from the seed alone.

    The contract on overlapping sources: every key of ``config.detector`` reaches every run,
    but each phase's own ``mode`` and ``signature_file`` (learn mode into `signature`, then
    detect mode on it) come last, so a table that sets them cannot make learning detect or write
    elsewhere; the plant is :attr:`CampaignConfig.plant_values` (designed gains and given ones
    are refused together)."""
    plant = config.plant_values
    root = np.random.SeedSequence(config.seed)
    # the cruise kinds' seeds: stiff and soft where they always were, a further kind's after the
    # others (spawned children depend on their index only, so theirs stay the same)
    learn_ss, validate_ss, stiff_ss, soft_ss, position_ss, en_ss, zone_ss, *kinds_ss = \
        root.spawn(5 + len(IMPACT_KINDS))
    det = dict(config.detector)
    learn_values = {**det, "mode": Mode.LEARN, "signature_file": str(signature)}
    detect_values = {**det, "mode": Mode.DETECT, "signature_file": str(signature)}
    positions = np.random.default_rng(position_ss).uniform(*config.x_range,
                                                           size=(len(IMPACT_KINDS), config.impacts))
    # long enough for a whole closing of a slower profile (20 s, the Scenario default, on defaults)
    duration = max(Scenario.duration, closing_time(plant))
    runs = {
        "learn": list(zip([Scenario(impact="none", seed=s, duration=duration, plant=plant)
                           for s in _seeds(learn_ss, config.learn)],
                          write_behind([learn_values] * config.learn))),
        "validate": [(Scenario(impact="none", seed=s, duration=duration, plant=plant),
                      detect_values)
                     for s in _seeds(validate_ss, config.validate)],
    }
    for kind, ss, xs in zip(IMPACT_KINDS, (stiff_ss, soft_ss, *kinds_ss), positions):
        runs[kind] = [(Scenario(impact=kind, x_obstacle=round(float(x), 4), seed=s, duration=duration,
                                after_contact=config.after_contact, plant=plant),
                       detect_values)
                      for s, x in zip(_seeds(ss, config.impacts), xs)]
    stroke = plant.get("stroke", DEFAULTS["stroke"])
    for zone, ss in zip(ZONES, zone_ss.spawn(len(ZONES))):
        n = 0 if not config.zones else config.impacts if zone == "crush" else config.zone_impacts
        low, high = zone_range(zone, plant)
        for kind, kind_ss in zip(IMPACT_KINDS, ss.spawn(len(IMPACT_KINDS))):
            seed_ss, x_ss = kind_ss.spawn(2)
            xs = np.random.default_rng(x_ss).uniform(low, high, size=n)
            runs[f"{zone}_{kind}"] = [
                (Scenario(impact=kind, x_obstacle=round(float(x), 4), seed=seed, duration=duration,
                          after_contact=config.after_contact, plant=plant), detect_values)
                for seed, x in zip(_seeds(seed_ss, n), xs)]
    positions = [*config.en12453_mid_travel, *(stroke - d for d in config.en12453_distances)]
    runs["en12453"] = [
        (Scenario(impact=kind, x_obstacle=round(x, 4), stop_on=method,
                  seed=_case_seed(en_ss, kind, round(x, 4), method, repetition),
                  duration=duration + T_END, after_contact=T_END + 0.05, plant=plant),
         detect_values)
        for kind in config.en12453_impacts for x in positions for method in config.en12453_stops
        for repetition in range(config.en12453_repetitions)]
    return runs




def _case_seed(root: np.random.SeedSequence, kind: str, x: float, method: str,
               repetition: int) -> int:
    """The seed of one closed-loop run, from what the run is (obstacle, position to 0.1 mm, stop
    method, repetition) rather than its place in the list: a campaign that runs a subset of the
    cases (one stop method, one obstacle: the envelope's check of a profile) runs each of them on
    the seed the whole campaign gives it."""
    key = (IMPACT_KINDS.index(kind), int(round(x * 1e4)), EN12453_STOPS.index(method), repetition)
    case = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, *key))
    return int(case.generate_state(1)[0] & 0x7FFFFFFF)


def zone_range(zone: str, plant: dict | None = None) -> tuple[float, float]:
    """The obstacle positions of a zone of the travel, (lowest, highest) [m] from the open position."""
    p = {**DEFAULTS, **(plant or {})}
    stroke = p["stroke"]
    if zone == "crush":
        return stroke - CRUSH_ZONE[1], stroke - CRUSH_ZONE[0]
    if zone == "start":
        return START_ZONE
    if zone == "ramp":
        # the ramp-down and the creep before the crush zone; none on a profile that is already
        # slow there (an empty zone: its upper end)
        ramp_down = min(p["v_max"] ** 2 / (2 * p["a_decel"]) + p["creep_distance"],
                        stroke - START_ZONE[1])
        return stroke - max(ramp_down, CRUSH_ZONE[1]), stroke - CRUSH_ZONE[1]
    raise ValueError(f"no zone {zone!r}; the zones are {', '.join(ZONES)}")


IMPACT_PHASES = (*IMPACT_KINDS, *(f"{zone}_{kind}" for zone in ZONES for kind in IMPACT_KINDS))
DETECT_PHASES = ("validate", *IMPACT_PHASES, "en12453")
CHUNK = 8  # closings per task of the parallel phase


class LearningRefused(RuntimeError):
    """Learning wrote no signature file: the detector refused every closing it could have
    written (each one flagged or faulty), or failed; `reason` is what it logged last."""

    def __init__(self, signature: Path, logged):
        self.reason = str(logged)
        super().__init__(f"learning wrote no signature file {signature}; the detector logged: {logged}")


def learn_signature(system: GateSystem, runs: dict, signature: Path, progress: bool = False,
                    traces=None) -> list[dict]:
    """Runs the learning closings one after the other; the detector writes `signature`.
    With `traces` (a system.simulation.TraceCache), open-loop closings are replayed."""
    from tqdm import tqdm

    rows = [{"phase": "learn", **closing_metrics(scenario, simulate(system, scenario, values, traces))}
            for scenario, values in tqdm(runs["learn"], desc="learn", disable=not progress)]
    if not signature.exists():
        raise LearningRefused(signature, system.detector.last_error() or system.detector.messages[-3:])
    return rows


def run_in_process(config: CampaignConfig, system: GateSystem, workdir: Path,
                   traces=None, learned=None) -> list[dict]:
    """The whole campaign of `config` in this process, one closing after the other.

    The unit of work of a sweep: a sweep point is a campaign, and its worker keeps `system`
    (one instance of each FMU) from point to point. The signature lives in `workdir`. With
    `traces` (a system.simulation.TraceCache) and the native engine, each open-loop closing's
    plant is recorded once and the detector replayed on it (the same rows); the closed-loop
    EN 12453 runs are co-simulated. With `learned` (a system.sweep.LearnedSignatures), a learning
    phase run before on the same learning inputs is not run again: its rows and signature are.
    """
    signature = (Path(workdir) / "signature.json").resolve()
    signature.unlink(missing_ok=True)
    runs = plan(config, signature)
    learn = learn_signature if learned is None else learned.learn
    rows = learn(system, runs, signature, traces=traces)
    for phase in DETECT_PHASES:
        rows += [{"phase": phase, **closing_metrics(scenario, simulate(system, scenario, values,
                                                                      traces))}
                 for scenario, values in runs[phase]]
    return rows


def run_campaign(config: CampaignConfig, output: Path, plant_fmu: Path, detector_fmu: Path,
                 progress: bool = True) -> str:
    """Runs the whole campaign and writes its results folder; returns the Markdown report.

    Writes ``output/``: ``signature.json``, ``runs.csv`` (one row per run), ``summary.md`` (the
    side-by-side table with the paper and the EN 12453 table), ``fig7_signature.png`` (c),
    ``fig7_force.png`` (F_r, the same impact), ``fig7_force_crush.png`` (F_r, a crush-zone contact),
    ``fig8_stiff.png``, ``fig9_soft.png`` and ``example_stiff.csv``, ``example_soft.csv`` (not
    with ``config.figures`` false).

    The two cores stay busy from start to end (docs/benchmarks.md, "Campaign"): on the native
    engine the workers record the learning closings' plants (:func:`record_closings`) and this
    process replays the detector on them in order, on the fmpy engine the workers load the FMUs
    while this process learns; matplotlib is imported beside the learning, and the figures and
    example CSVs are drawn beside the parallel phase, whose longest (closed-loop) closings go
    first.
    """
    from concurrent.futures import ThreadPoolExecutor

    from system.batch import check_fmus
    from system.executor import make_executor, run_in_order, ship_fmus, warm_up
    from system.simulation import TraceCache

    check_fmus(config.engine, plant_fmu, detector_fmu)
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    signature = (output / "signature.json").resolve()
    signature.unlink(missing_ok=True)
    runs = plan(config, signature)
    started = time.perf_counter()
    rows: list[dict] = []

    fmus = ship_fmus(plant_fmu, detector_fmu, config.engine)
    executor = make_executor(config.workers, config.scheduler)
    try:
        # the workers start (a fork, before any thread of ours exists) and load the FMUs now;
        # on the native engine they record the learning closings' plants, which do not depend
        # on the detector (open loop), and this process replays the detector on them in order
        workers = getattr(executor, "workers", 1)
        learning = [scenario for scenario, _ in runs["learn"]] if config.engine == "native" else []
        groups = [learning[i::workers] for i in range(workers)]
        warming = [executor.submit(record_closings, group, fmus) if group
                   else executor.submit(warm_up, fmus) for group in groups]
        traces = TraceCache() if learning else None
        with ThreadPoolExecutor(1) as beside, \
                GateSystem(plant_fmu, detector_fmu, engine=config.engine) as system:
            plots = beside.submit(__import__, "system.plots") if config.figures else None

            def wait(futures):
                for group, future in futures:
                    try:
                        for scenario, trace in zip(group, future.result() or ()):
                            traces.add(scenario, trace)
                    except BaseException as error:  # a dead worker: its closings run here,
                        if not executor.is_worker_death(error):  # the parallel phase retries
                            raise

            wait([(g, f) for g, f in zip(groups, warming) if g])  # the recordings, first
            rows += learn_signature(system, runs, signature, progress, traces)
            wait([(g, f) for g, f in zip(groups, warming) if not g])
            traces = None
            if plots:
                plots.result()
            # the example closings and their figures in a thread: the master loop and the
            # figures' numpy and PNG code leave the interpreter free for the parallel phase
            examples = beside.submit(write_examples, system, runs, output) if plots else None
            tasks = [(phase, task) for phase in DETECT_PHASES for task in runs[phase]]
            chunks = [tasks[i:i + CHUNK] for i in range(0, len(tasks), CHUNK)]
            order = sorted(range(len(chunks)), key=lambda i: chunks[i][0][0] != "en12453")
            signed = signature.read_bytes()
            results = run_in_order(executor, run_closings,
                                   [([task for _, task in chunks[i]], fmus, signed) for i in order],
                                   progress=progress, desc="campaign")
            by_chunk = dict(zip(order, results))
            rows += [{"phase": phase, **row} for i, chunk in enumerate(chunks)
                     for (phase, _), row in zip(chunk, by_chunk[i])]
            wall = time.perf_counter() - started
            write_rows(output / "runs.csv", rows)
            report = summarise(rows, config, wall)
            (output / "summary.md").write_text(report)
            if examples:
                examples.result()
    finally:
        executor.close()
    return report


def write_examples(system: GateSystem, runs: dict, output: Path) -> None:
    """Figs. 7-9 and ``example_stiff.csv``, ``example_soft.csv``: the first closing of the
    stiff, soft and crush-zone stiff phases of `runs`, run again on `system` (detect mode)."""
    from system.plots import plot_signature, plot_triggers

    examples = {kind: (runs[kind][0][0], system.run(*runs[kind][0]))
                for kind in ("stiff", "soft", "crush_stiff") if runs[kind]}
    if "stiff" in examples:
        plot_signature(examples["stiff"][1], output / "fig7_signature.png")
        plot_signature(examples["stiff"][1], output / "fig7_force.png", method="force")
    if "crush_stiff" in examples:
        plot_signature(examples["crush_stiff"][1], output / "fig7_force_crush.png", method="force",
                       before=3.0, after=0.3)
    for kind, figure in (("stiff", "fig8_stiff.png"), ("soft", "fig9_soft.png")):
        if kind not in examples:
            continue
        scenario, result = examples[kind]
        plot_triggers(result, output / figure, title=f"{kind} impact at x = {scenario.x_obstacle} m")
        write_csv(output / f"example_{kind}.csv", result)


# ------------------------------------------------------------------------------ report

def _mean_std(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if x == x], dtype=float)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _activation_rows(impacts: list[dict], label: str, method: str, paper=None) -> str:
    mean, std = _mean_std(r[f"activation_ms_{method}"] for r in impacts)
    misses = sum(1 for r in impacts if r[f"activation_ms_{method}"] != r[f"activation_ms_{method}"]
                 and not r[f"alarm_before_contact_{method}"])
    early = sum(1 for r in impacts if r[f"alarm_before_contact_{method}"])
    worst = max((r[f"activation_ms_{method}"] for r in impacts
                 if r[f"activation_ms_{method}"] == r[f"activation_ms_{method}"]), default=float("nan"))
    cells = [label, LABELS[method], f"{mean:.0f} ± {std:.0f}"]
    if paper is not None:
        cells.append(f"{paper[0]} ± {paper[1]}" if paper else "-")
    cells += [f"{worst:.0f}", f"{misses}/{len(impacts)}", str(early)]
    return "| " + " | ".join(cells) + " |"


def summarise(rows: list[dict], config: CampaignConfig, wall: float) -> str:
    """The Markdown report: activation times beside the paper's, the zones of the travel beyond
    the cruise, false alarms, EN 12453 figures; every method in every table."""
    simulated = sum(r["t_end"] for r in rows)
    plant = config.plant_values
    lines = [f"# Impact campaign (seed {config.seed})", "",
             f"{config.learn} learning closings, {config.validate} validation closings, "
             f"{config.impacts} stiff and {config.impacts} soft impacts at x in "
             f"[{config.x_range[0]}, {config.x_range[1]}] m (cruise at 0.2 m/s), stop not wired. "
             f"{len(rows)} closings, {simulated:.0f} s simulated in {wall:.1f} s of wall time "
             f"({simulated / wall:.0f} simulated seconds per second).", "",
             "## Activation time [ms]: first detection minus first contact (F > 0)", "",
             "A miss is a contact no flag followed within the run (1 s after contact); an alarm "
             "before contact is neither a detection nor a miss.", "",
             "| impact | algorithm | this model: mean ± std | paper: mean ± std | worst | misses | alarms before contact |",
             "|---|---|---|---|---|---|---|"]
    tolerance = f"±{PAPER_TOLERANCE * 100:.0f} %"
    against = ["", "## Against the paper: the mean's deviation from the paper's mean", "",
               f"Within {tolerance} is the target of a calibration to the paper "
               "(examples/paper_rig.toml, docs/calibration.md).", "",
               f"| impact | algorithm | this model [ms] | paper [ms] | deviation | within {tolerance} |",
               "|---|---|---|---|---|---|"]
    for kind in IMPACT_KINDS:
        impacts = [r for r in rows if r["phase"] == kind]
        for method in TABLE_ORDER:
            lines.append(_activation_rows(impacts, kind, method, PAPER[kind].get(method, ())))
            if method in PAPER[kind]:
                mean, _ = _mean_std(r[f"activation_ms_{method}"] for r in impacts)
                pm = PAPER[kind][method][0]
                deviation = mean / pm - 1
                against.append(f"| {kind} | {LABELS[method]} | {mean:.0f} | {pm} | {deviation:+.0%} | "
                               f"{'yes' if abs(deviation) <= PAPER_TOLERANCE else 'no'} |")
    lines += against
    if any(r["phase"].startswith(tuple(f"{zone}_" for zone in ZONES)) for r in rows):
        lines += _zone_table(rows, plant)
    validation = [r for r in rows if r["phase"] == "validate"]
    lines += ["", "## False alarms on impact-free validation closings", "",
              "| algorithm | closings with an alarm |", "|---|---|"]
    for method in TABLE_ORDER:
        alarms = sum(1 for r in validation if r[f"t_detect_{method}"] == r[f"t_detect_{method}"])
        lines.append(f"| {LABELS[method]} | {alarms}/{len(validation)} |")

    lines += en12453_table([r for r in rows if r["phase"] == "en12453"], plant)
    return "\n".join(lines) + "\n"


def _zone_table(rows: list[dict], plant: dict) -> list[str]:
    """Activation times in the zones of the travel beyond the cruise."""
    lines = ["", "## The rest of the travel: activation time [ms], stop not wired", ""]
    for zone in ZONES:
        low, high = zone_range(zone, plant)
        lines.append(f"- `{zone}`: obstacles at x in [{low:.3f}, {high:.3f}] m")
    lines += ["", "| zone | impact | algorithm | mean ± std | worst | misses | alarms before contact |",
              "|---|---|---|---|---|---|---|"]
    for zone in ZONES:
        for kind in IMPACT_KINDS:
            impacts = [r for r in rows if r["phase"] == f"{zone}_{kind}"]
            if not impacts:
                continue
            for method in TABLE_ORDER:
                lines.append(_activation_rows(impacts, f"{zone} | {kind}", method))
    return lines


@dataclass(frozen=True)
class ClosedLoopPoint:
    """The closed-loop runs of one point, obstacle and stop method.

    Attributes
    ----------
    impact, stop : str
        The obstacle and the stop method.
    x, gap : float
        The obstacle's position and the gap at contact, ``stroke - x`` [m].
    runs, contacts : list of dict
        Every run's row (:func:`closing_metrics`), and those that reached the body.
    result : system.en12453.PointResult or None
        EN 12445's verdict on the contacts; None if no run reached the body.
    """

    impact: str
    stop: str
    x: float
    gap: float
    runs: list
    contacts: list
    result: en12453.PointResult | None

    @property
    def false_stops(self) -> int:
        """Runs stopped before they reached the body."""
        return len(self.runs) - len(self.contacts)


def closed_loop_points(en: list[dict], stroke: float) -> list[ClosedLoopPoint]:
    """The closed-loop rows `en` grouped by point, obstacle and stop method and judged by
    system.en12453 (the contacts' mean and worst), in the rows' order of first appearance."""
    groups: dict[tuple, list[dict]] = {}
    for r in en:
        groups.setdefault((r["impact"], r["x_obstacle"], r["stop_on"]), []).append(r)
    points = []
    for (impact, x, stop), runs in groups.items():
        gap = max(stroke - x, 0.0)
        contacts = [r for r in runs if "F_peak" in r]
        result = en12453.assess_point(gap, contacts) if contacts else None
        points.append(ClosedLoopPoint(impact, stop, x, gap, runs, contacts, result))
    return points


def en12453_table(en: list[dict], plant: dict) -> list[str]:
    """The closed-loop runs judged by system.en12453: one row per point, obstacle and stop
    method, the mean of its repetitions (what EN 12445 judges) beside the worst of them."""
    lines = ["", "## Closed loop: EN 12453 force figures, stop wired to one detector", "",
             en12453.limits_markdown() + " A run whose method never flags is blind; a run "
             "stopped before the body is a false stop, left out of the means. The verdict is the "
             "mean's; it never passes a mean over its zone's limit, and the worst column says "
             "whether every single run would have passed too.", "",
             "| impact | point | x [m] | zone: F_d limit | stop on | runs | v at contact [m/s] "
             "| detected after [ms]: mean (worst) | F_d [N]: mean (worst) | t_d [s]: mean (worst) "
             "| F_e [N]: mean (worst) | verdict on the mean | worst run |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    points = closed_loop_points(en, plant.get("stroke", DEFAULTS["stroke"]))
    for point in sorted(points, key=lambda p: (p.impact != "stiff", p.x, TABLE_ORDER.index(p.stop))):
        kind, method, gap, contacts, false_stops = (point.impact, point.stop, point.gap,
                                                    point.contacts, point.false_stops)
        zone = en12453.zone(gap)
        head = (f"| {kind} | {en12453.point_label(gap)} | {point.x:.3f} | {zone.name}: "
                f"{zone.F_d_max:.0f} N | {LABELS[method]} | {len(point.runs)}")
        if point.result is None:
            lines.append(f"{head} | - | - | - | - | - | no contact: {false_stops} false "
                         f"stop{'s' if false_stops > 1 else ''} | - |")
            continue
        result = point.result
        acts = [r[f"activation_ms_{method}"] for r in contacts]
        blind = sum(1 for a in acts if a != a)
        seen = [a for a in acts if a == a]
        detected = ("blind" if not seen else f"{np.mean(seen):.0f} ({max(seen):.0f})"
                    + (f", blind in {blind}" if blind else ""))
        t_d = (f"{result.mean.t_d:.3f} ({result.worst.t_d:.3f})" if result.worst.t_d == result.worst.t_d
               else "never below 150 N" if result.mean.t_d != result.mean.t_d
               else f"{result.mean.t_d:.3f} (never below 150 N)")
        verdict = str(result.mean) + (f"; {false_stops} false stop{'s' if false_stops > 1 else ''}"
                                     if false_stops else "")
        lines.append(f"{head} | {min(r['v_contact'] for r in contacts):.3f} | {detected} | "
                     f"{result.mean.F_d:.0f} ({result.worst.F_d:.0f}) | {t_d} | "
                     f"{result.mean.F_e:.0f} ({result.worst.F_e:.0f}) | {verdict} | "
                     f"{'passes' if result.worst.passes else 'fails'} |")
    return lines
