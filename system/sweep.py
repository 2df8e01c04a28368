"""Controller-gain and detector-setting sweeps against detection time.

A sweep is the cartesian product of lists of settings; every point is a whole campaign
(:func:`system.campaign.run_in_process`): the signatures are learned again, because they depend on
the controller, then the validation closings and the impacts run. Declared in TOML::

    [sweep]
    seed = 2026          # every point uses the same seeds: common random numbers
    learn = 15
    validate = 20
    impacts = 10         # stiff and soft each
    en12453 = [1.5]      # closed-loop positions [m] (stop wired to each detector); [] for none

    [controller]         # either a design for python-control ...
    crossover = [5.0, 10.0, 20.0, 30.0, 60.0]   # rad/s
    phase_margin = [60.0]                       # deg
    # ... or raw gains:  Kp = [...]  Ki = [...]

    [detector]           # any FeekfDetector parameter, each a list
    k_feekf = [6.0]

    [plant]              # any GatePlant parameter (docs/plant.md), each a list
    v_max = [0.1, 0.2]   # m/s

Execution: a local process pool by default, or an existing Dask cluster (``scheduler``), with
identical results bit for bit. Each point's rows are written to ``points/<id>.csv`` as soon as it
finishes; a rerun of the same sweep skips the points already on disk. A point whose worker dies
is reported and retried once. ``sweep.csv`` has one row per closing with every parameter.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tempfile
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path

from feekf_fmu.methods import METHODS
from system.batch import DEFAULT_ENGINE
from system.campaign import CampaignConfig, run_in_process
from system.paper import TABLE_ORDER
from system.executor import (collect, fmus_digest, make_executor, maybe_crash, read_rows,
                             run_tasks, ship_fmus, worker_system, worker_traces)
from system.plant import DESIGN_PHASE_MARGIN, IMPACT_KINDS
from system.scenario import read_toml


class SweepError(ValueError):
    """A sweep declaration is invalid; the message names the key and the problem."""


@dataclass(frozen=True)
class SweepConfig:
    """What a sweep runs. List-valued fields are swept (cartesian product).

    Every closing runs on the native engine by default (:attr:`engine`, as every study's
    configuration: :data:`system.batch.DEFAULT_ENGINE`), which needs the native detector build;
    ``engine="fmpy"`` runs the pythonfmu one."""

    seed: int = 2026
    learn: int = 15
    validate: int = 20
    impacts: int = 10
    en12453: tuple[float, ...] = (1.5,)
    crossover: tuple[float, ...] = ()
    phase_margin: tuple[float, ...] = (DESIGN_PHASE_MARGIN,)
    Kp: tuple[float, ...] = ()
    Ki: tuple[float, ...] = ()
    detector: dict = field(default_factory=dict)  # name -> tuple of values
    plant: dict = field(default_factory=dict)     # GatePlant parameter name -> tuple of values
    workers: int | None = None
    scheduler: str | None = None
    #: master loop of every closing (system.batch): native by default (system.batch.DEFAULT_ENGINE,
    #: what ``feekf sweep`` runs; needs the native detector build, check_fmus says so), or fmpy
    #: for any build, the pythonfmu detector included; the same rows either way
    engine: str = DEFAULT_ENGINE
    #: points on the same learning inputs learn once per worker (LearnedSignatures); same rows
    learn_once: bool = True

    def __post_init__(self):
        from system.batch import EngineError, check_engine

        try:
            check_engine(self.engine)
        except EngineError as error:
            raise SweepError(f"engine: {error}") from None

    def points(self) -> list[dict]:
        """Every sweep point as a flat dict of settings, in a fixed order."""
        if self.crossover and (self.Kp or self.Ki):
            raise SweepError("[controller]: give crossover/phase_margin or Kp/Ki, not both")
        if bool(self.Kp) != bool(self.Ki):
            raise SweepError("[controller]: Kp and Ki go together")
        axes: dict[str, tuple] = {}
        if self.crossover:
            axes["crossover"] = self.crossover
            axes["phase_margin"] = self.phase_margin
        elif self.Kp:
            axes["Kp"], axes["Ki"] = self.Kp, self.Ki
        for name, values in sorted(self.detector.items()):
            axes[f"detector.{name}"] = values
        for name, values in sorted(self.plant.items()):
            if name in ("Kp", "Ki") and (self.crossover or self.Kp):
                raise SweepError(f"[plant] {name}: the controller gains are swept in [controller]")
            axes[f"plant.{name}"] = values
        names = list(axes)
        return [dict(zip(names, combo)) for combo in itertools.product(*axes.values())]

    def campaign(self, point: dict) -> CampaignConfig:
        """The campaign of one point (controller designed here, with python-control).

        The contract on overlapping sources: a point's settings reach its campaign unchanged,
        every list an axis of the product; a setting that two sections would give (the gains by
        [controller] and by [plant]) is refused by :meth:`points`, never resolved by an order.

        The signatures are learned again at every point, so a plant parameter that changes what
        they learn (the speed profile, the mass, the friction) is always matched by its signature.
        """
        plant = {k.removeprefix("plant."): v for k, v in point.items() if k.startswith("plant.")}
        if "Kp" in point:
            plant.update(Kp=point["Kp"], Ki=point["Ki"])
        detector = {k.removeprefix("detector."): v for k, v in point.items() if k.startswith("detector.")}
        return CampaignConfig(learn=self.learn, validate=self.validate, impacts=self.impacts,
                              seed=self.seed, plant=plant, detector=detector,
                              crossover=point.get("crossover"), phase_margin=point.get("phase_margin"),
                              en12453_mid_travel=tuple(self.en12453), en12453_before_closed=(),
                              en12453_repetitions=1, zones=False, engine=self.engine)


def preset_axes(sweep: SweepConfig, preset, designs: bool = False) -> dict:
    """The sweep changes that run every point on a preset's [plant] and [detector] tables (a
    :class:`system.scenario.Scenario`, e.g. examples/paper_rig.toml): single-value axes under
    the sweep's own, for ``dataclasses.replace(sweep, **changes)`` (``feekf sweep --preset``).
    The preset's gains Kp, Ki are the controller unless the sweep designs or sweeps one
    (`designs`: a crossover is given)."""
    plant = {k: (v,) for k, v in preset.plant.items() if k not in ("Kp", "Ki")}
    changes = {"plant": {**plant, **sweep.plant},
               "detector": {**{k: (v,) for k, v in preset.detector.items()}, **sweep.detector}}
    if "Kp" in preset.plant and not (designs or sweep.crossover or sweep.Kp):
        changes.update(Kp=(preset.plant["Kp"],), Ki=(preset.plant.get("Ki", 0.0),))
    return changes


def point_id(sweep: SweepConfig, point: dict, fmus: str = "") -> str:
    """A name for a point that changes whenever anything that affects its results changes:
    the sweep's settings, the point's, and the FMUs (`fmus`: their :func:`fmus_digest`)."""
    settings = {k: v for k, v in asdict(sweep).items()
                if k not in ("workers", "scheduler", "engine", "learn_once")}
    for axis in ("crossover", "phase_margin", "Kp", "Ki", "detector", "plant"):
        settings.pop(axis)
    text = json.dumps({"sweep": settings, "point": point, "fmus": fmus}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- TOML

_SWEEP_KEYS = {"seed", "learn", "validate", "impacts", "en12453", "workers", "scheduler"}
_CONTROLLER_KEYS = {"crossover", "phase_margin", "Kp", "Ki"}


def _numbers(where: str, value) -> tuple[float, ...]:
    values = value if isinstance(value, list) else [value]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SweepError(f"{where} must be a number or a list of numbers, got {v!r}")
    return tuple(float(v) for v in values)


def load_sweep(path: str | Path) -> SweepConfig:
    """Reads a sweep TOML file; SweepError with one line naming the key on a bad file."""
    path = Path(path)
    data = read_toml(path, "sweep", ("sweep", "controller", "detector", "plant"), SweepError)
    kwargs: dict = {}
    for key, value in data.get("sweep", {}).items():
        if key not in _SWEEP_KEYS:
            raise SweepError(f"{path}: [sweep] {key} is not a sweep key; expected one of "
                             f"{', '.join(sorted(_SWEEP_KEYS))}")
        if key == "en12453":
            kwargs[key] = _numbers(f"{path}: [sweep] en12453", value) if value != [] else ()
        elif key == "scheduler":
            if not isinstance(value, str):
                raise SweepError(f"{path}: [sweep] scheduler must be an address string")
            kwargs[key] = value
        else:
            if isinstance(value, bool) or not isinstance(value, int) or value < (0 if key == "seed" else 1):
                raise SweepError(f"{path}: [sweep] {key} must be a positive integer, got {value!r}")
            kwargs[key] = value
    for key, value in data.get("controller", {}).items():
        if key not in _CONTROLLER_KEYS:
            raise SweepError(f"{path}: [controller] {key} is not a controller key; expected one of "
                             f"{', '.join(sorted(_CONTROLLER_KEYS))}")
        kwargs[key] = _numbers(f"{path}: [controller] {key}", value)
    detector = {}
    for key, value in data.get("detector", {}).items():
        values = value if isinstance(value, list) else [value]
        detector[key] = tuple(values)
    kwargs["detector"] = detector
    try:
        kwargs["plant"] = plant_axes(data.get("plant", {}))
    except SweepError as error:
        raise SweepError(f"{path}: {error}") from None
    config = SweepConfig(**kwargs)
    try:
        config.points()
    except SweepError as error:
        raise SweepError(f"{path}: {error}") from None
    return config


def plant_axes(table: dict) -> dict[str, tuple]:
    """GatePlant parameters to sweep, name -> tuple of values, each checked as a scenario's
    [plant] entry is (a known parameter of the right type); SweepError naming a bad one."""
    from system.scenario import Scenario, ScenarioError

    axes = {}
    for key, value in table.items():
        values = tuple(value if isinstance(value, list) else [value])
        if not values:
            raise SweepError(f"[plant] {key}: give at least one value")
        for v in values:
            try:
                Scenario(impact="none", plant={key: v})
            except ScenarioError as error:
                raise SweepError(str(error).removeprefix("scenario: ")) from None
        axes[key] = values
    return axes


# --------------------------------------------------------------------------- worker side

#: Detector parameters that only the thresholds read: mean + k * std, the std pooled over
#: std_window, computed from the signature when a closing starts, and only once the signature
#: holds n_min closings (feekf_fmu.detector.threshold_curves, compute_thresholds in the native
#: build). A learning phase of at most n_min closings from an empty signature never reads them.
DETECTION_ONLY = (*(f"k_{m.name}" for m in METHODS), "std_window")  # k_<method>: feekf_fmu.methods


class LearnedSignatures:
    """The learning phases of sweep points, kept by their learning inputs in a worker: the
    points of a sweep of detection-only parameters (:data:`DETECTION_ONLY`) learn once.

    A learning phase is reused when its key is the same: the FMUs, every learning closing's
    scenario (plant parameters, seed, duration) and detector start values but the signature
    file's path and the detection-only parameters. It is reusable only when no learning closing
    can read the detection-only parameters: every closing in learn mode, and at most n_min of
    them, so each starts on a signature of fewer than n_min closings, not armed (its flags come
    from the absolute limits c_max and F_max alone). The rows are those of a learning run again,
    bit for bit (tests/test_engine.py).

    Parameters
    ----------
    max_bytes : int
        Signature files held at most [bytes]; the least recently used go first.
    """

    def __init__(self, max_bytes: int = 64 * 2**20):
        from collections import OrderedDict

        self.max_bytes = max_bytes
        self._phases: OrderedDict = OrderedDict()
        self.learned = 0  # learning phases run, for tests and benchmarks

    @staticmethod
    def key(system, learn_runs: list) -> str | None:
        """The learning inputs of `learn_runs` [(scenario, detector values)] on `system`, as
        text; None if a detection-only parameter may reach the learning."""
        from feekf_fmu.params import N_MIN, Mode

        closings = []
        for scenario, values in learn_runs:
            merged = {**scenario.detector, **values}  # as GateSystem.run merges them
            if merged.get("mode") != Mode.LEARN or \
                    len(learn_runs) > int(merged.get("n_min", N_MIN)):
                return None
            inputs = {k: v for k, v in merged.items()
                      if k not in DETECTION_ONLY and k != "signature_file"}
            closings.append({**asdict(scenario), "detector": inputs})
        fmus = [(str(h.path), h.path.stat().st_mtime_ns, h.path.stat().st_size)
                for h in (system.plant, system.detector)]
        return json.dumps({"fmus": fmus, "closings": closings}, sort_keys=True, default=str)

    def learn(self, system, runs: dict, signature: Path, traces=None) -> list[dict]:
        """:func:`system.campaign.learn_signature`, or the rows and the signature file of the
        same learning phase run before (the file written to `signature`). A learning phase
        that starts on an existing file merges into it: it is run, never kept."""
        from system.atomic import atomic_path
        from system.campaign import learn_signature

        key = None if signature.exists() else self.key(system, runs["learn"])
        kept = self._phases.pop(key, None) if key else None
        if kept is None:
            rows = learn_signature(system, runs, signature, traces=traces)
            self.learned += 1
            if key is None:
                return rows
            kept = ([dict(row) for row in rows], signature.read_bytes())
        else:
            with atomic_path(signature, signature.suffix) as tmp:
                tmp.write_bytes(kept[1])
        self._phases[key] = kept
        while (sum(len(blob) for _, blob in self._phases.values()) > self.max_bytes
               and len(self._phases) > 1):
            self._phases.popitem(last=False)
        return [dict(row) for row in kept[0]]


_LOCAL = threading.local()  # one LearnedSignatures per worker thread, beside its GateSystem


def worker_signatures() -> LearnedSignatures:
    """This worker thread's :class:`LearnedSignatures`, kept from point to point."""
    if getattr(_LOCAL, "signatures", None) is None:
        _LOCAL.signatures = LearnedSignatures()
    return _LOCAL.signatures


def run_point(sweep: SweepConfig, point: dict, fmus: dict[str, bytes]) -> list[dict]:
    """Runs one sweep point in this worker; returns its rows (one per closing)."""
    pid = point_id(sweep, point, fmus_digest(fmus))
    maybe_crash(pid)
    system = worker_system(fmus)
    campaign = sweep.campaign(point)
    with tempfile.TemporaryDirectory(prefix=f"feekf-point-{pid}-") as workdir:
        rows = run_in_process(campaign, system, Path(workdir), worker_traces(),
                              worker_signatures() if sweep.learn_once else None)
    plant = campaign.plant_values
    settings = {"point": pid, **point, "Kp": plant.get("Kp", float("nan")),
                "Ki": plant.get("Ki", float("nan"))}
    return [{**settings, **row} for row in rows]


# ---------------------------------------------------------------------------------- sweep

def run_sweep(sweep: SweepConfig, output: Path, plant_fmu: Path, detector_fmu: Path,
              progress: bool = True, log=None) -> Path:
    """Runs (or resumes) a sweep; returns the tidy CSV ``output/sweep.csv``.

    Parameters
    ----------
    sweep : SweepConfig
    output : Path
        Results folder: ``points/<id>.csv`` per finished point, ``sweep.csv``, figures.
    plant_fmu, detector_fmu : Path
        The FMUs; their bytes are shipped with every task, so a cluster needs no shared disk.
    progress : bool
        Show a tqdm bar (points done, rate, ETA).
    log : callable, optional
        Receives one line per notable event (skipped points, worker deaths, retries).
    """
    from system.batch import check_fmus

    check_fmus(sweep.engine, plant_fmu, detector_fmu)
    output = Path(output)
    points = sweep.points()
    fmus = ship_fmus(plant_fmu, detector_fmu, sweep.engine)
    digest = fmus_digest(fmus)
    ids = [point_id(sweep, p, digest) for p in points]
    executor = make_executor(sweep.workers, sweep.scheduler)
    try:
        failed = run_tasks(run_point, [(sweep, p) for p in points], ids, output / "points", executor,
                           fmus, progress, log, desc="sweep points")
    finally:
        executor.close()
    rows = collect(ids, output / "points", output / "sweep.csv")
    from system.plots import plot_sweep

    plot_sweep(rows, output)
    if failed:
        raise RuntimeError(f"{len(failed)} sweep point(s) failed twice: {', '.join(failed)}; "
                           "rerun the same command to retry them")
    return output / "sweep.csv"


def summarise_sweep(csv_path: Path) -> str:
    """Markdown: per point, activation time per algorithm and impact type, and false alarms."""
    rows = read_rows(csv_path)
    axes = [k for k in rows[0] if k in ("crossover", "phase_margin", "Kp", "Ki")
            or k.startswith(("detector.", "plant."))]
    by_point: dict[str, list[dict]] = {}
    for row in rows:
        by_point.setdefault(row["point"], []).append(row)
    header = ["Kp [A.s/rad]", *[a for a in axes if a not in ("Kp", "Ki")]]
    cols = [f"{kind} {m} [ms]" for kind in IMPACT_KINDS for m in TABLE_ORDER]
    # the methods by name, as in the columns: initials are ambiguous (FEEKF and Force)
    lines = ["| " + " | ".join(header + cols + [f"false alarms {'/'.join(TABLE_ORDER)}"]) + " |",
             "|" + "---|" * (len(header) + len(cols) + 1)]
    for group in by_point.values():
        first = group[0]
        cells = [f"{float(first['Kp']):.4g}", *[first[a] for a in axes if a not in ("Kp", "Ki")]]
        for kind in IMPACT_KINDS:
            for m in TABLE_ORDER:
                values = [float(r[f"activation_ms_{m}"]) for r in group if r["phase"] == kind]
                values = [v for v in values if v == v]
                if values:
                    mean = sum(values) / len(values)
                    std = (sum((v - mean) ** 2 for v in values) / max(len(values) - 1, 1)) ** 0.5
                    cells.append(f"{mean:.0f} ± {std:.0f}")
                else:
                    cells.append("-")
        validation = [r for r in group if r["phase"] == "validate"]
        alarms = [sum(r[f"t_detect_{m}"] != "nan" for r in validation) for m in TABLE_ORDER]
        cells.append("/".join(map(str, alarms)) + f" of {len(validation)}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
