"""The ``feekf`` command line: ``feekf build | simulate | campaign | sweep | envelope | calibrate | replay | reliability``.

Each verb mirrors a Python function: :func:`system.build.registry.build_all`,
:meth:`system.simulation.GateSystem.run`, :func:`system.campaign.run_campaign`,
:func:`system.sweep.run_sweep`, :func:`system.envelope.run_envelope`,
:func:`system.calibrate.calibrate`, :func:`system.replay.learn` / :func:`system.replay.detect`
and :func:`system.reliability.run_reliability`.
Errors print one line and exit with status 1 (bad options: status 2, from argparse).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from feekf_fmu.params import Mode
from system.batch import ENGINES
from system.build.registry import DIST, BuildError, build_all, ensure_fmus
from system.calibrate import CalibrationError
from system.logs import LogError, check_log
from system.plant import DESIGN_CROSSOVER, DESIGN_PHASE_MARGIN
from system.fmu_host import FmuError
from feekf_fmu.methods import NAMES
from system.scenario import IMPACTS, Scenario, ScenarioError, load_scenario
from system.sweep import SweepError


class CliError(RuntimeError):
    pass


def cmd_build(args) -> int:
    for path in build_all(args.dist, only=args.fmu or None):
        print(path)
    return 0


def _given(args, *keys: str) -> dict:
    """The options among `keys` given on the command line (argparse's None: not given)."""
    return {key: getattr(args, key) for key in keys if getattr(args, key) is not None}


def _scenario_from_args(args) -> Scenario:
    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    changes = _given(args, "impact", "x_obstacle", "seed", "stop_on", "duration")
    try:
        return scenario.replace(**changes)
    except ScenarioError as error:
        raise CliError(str(error).replace("scenario: ", "option --").replace("_", "-", 1)) from None


def cmd_simulate(args) -> int:
    from system.plots import plot_closing
    from system.simulation import GateSystem, first_contact_time, write_csv

    scenario = _scenario_from_args(args)
    fmus = ensure_fmus(args.dist)
    detector_values = {}
    if args.signature:
        if not Path(args.signature).exists():
            raise CliError(f"--signature {args.signature}: no such file")
        detector_values = {"mode": Mode.DETECT, "signature_file": str(Path(args.signature).resolve())}
    else:
        # Without a signature the detector only estimates c (learn mode writing nowhere useful).
        detector_values = {"mode": Mode.LEARN, "signature_file": str((args.output / "signature.json").resolve())}
    detector = fmus["detector-native" if args.engine == "native" else "detector"]
    # --seeds: one closing per seed, NAME<seed>.csv each, the FMUs loaded once (a set of logs)
    seeds = args.seeds or [scenario.seed]
    with GateSystem(fmus["plant"], detector, engine=args.engine) as system:
        for seed in seeds:
            closing = scenario.replace(seed=seed)
            result = system.run(closing, detector_values)
            stem = args.output / (f"{args.name}{seed}" if args.seeds else args.name)
            csv = write_csv(stem.with_suffix(".csv"), result)
            contact = first_contact_time(result)
            print(f"simulated {result['time'][-1]:.3f} s; final position "
                  f"{result['x_leaf'][-1]:.4f} m; peak contact force "
                  f"{result['F_contact'].max():.0f} N"
                  + (f" from t = {contact:.3f} s" if contact == contact else ""))
            print(csv)
            if args.figure:
                print(plot_closing(result, stem.with_suffix(".png"),
                                   title=f"{closing.impact} closing, seed {closing.seed}"))
    return 0


def _seed_range(text: str) -> list[int]:
    """FIRST-LAST -> [FIRST, ..., LAST]."""
    first, sep, last = text.partition("-")
    try:
        seeds = list(range(int(first), int(last) + 1)) if sep else [int(first)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST-LAST (whole numbers), got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"{text!r}: LAST is before FIRST")
    return seeds


def campaign_config(args):
    """The :class:`system.campaign.CampaignConfig` of ``feekf campaign``'s options: a field not
    given keeps the configuration's default."""
    from system.campaign import CampaignConfig

    changes = _given(args, "learn", "validate", "impacts", "zone_impacts", "seed", "workers",
                     "scheduler", "engine", "crossover", "phase_margin")
    changes.update(zones=args.zones, figures=args.figures)
    preset = load_scenario(args.scenario) if args.scenario else None
    plant = {**(preset.plant if preset else {}), **(read_plant_table(args.plant) if args.plant else {})}
    if plant:
        changes["plant"] = plant
    if preset and preset.detector:
        changes["detector"] = dict(preset.detector)
    try:
        config = CampaignConfig(**changes)
        _ = config.design  # a crossover the controller design refuses: refused before any run
    except ValueError as error:
        raise CliError(f"--crossover/--phase-margin: {error}") from None
    return config


def cmd_campaign(args) -> int:
    from system.campaign import run_campaign

    config = campaign_config(args)
    design = config.design
    if design is not None:
        print(f"speed controller for {design.crossover:.4g} rad/s, {design.phase_margin:.4g} deg: "
              f"Kp = {design.Kp:.4g} A.s/rad, Ki = {design.Ki:.4g} A/rad, "
              f"gain margin {design.gain_margin:.1f}")
    fmus = ensure_fmus(args.dist)
    report = run_campaign(config, args.output, fmus["plant"], _detector(args, fmus),
                          progress=not args.quiet)
    print(report)
    return 0


def read_plant_table(path: Path) -> dict:
    """The [plant] table of a scenario file (e.g. a profile of `feekf envelope`), checked."""
    from system.scenario import ScenarioError, load_scenario

    try:
        return dict(load_scenario(path).plant)
    except ScenarioError as error:
        raise CliError(str(error)) from None


def envelope_config(args):
    """The :class:`system.envelope.EnvelopeConfig` of ``feekf envelope``'s options."""
    from system.envelope import EnvelopeConfig

    changes = _given(args, "seeds", "refine", "workers")
    if args.plant:
        changes["plant"] = read_plant_table(args.plant)
    try:
        return EnvelopeConfig(**changes)
    except ValueError as error:
        raise CliError(str(error)) from None


def cmd_envelope(args) -> int:
    from system.envelope import run_envelope

    config = envelope_config(args)
    fmus = ensure_fmus(args.dist)
    table = run_envelope(config, args.output, fmus["plant"], fmus["detector-native"],
                         progress=not args.quiet)
    print(table)
    print(f"profiles and figure: {args.output}/")
    return 0


def sweep_config(args):
    """The :class:`system.sweep.SweepConfig` of ``feekf sweep``'s options: the sweep file's (or
    the default configuration), with the options given over it."""
    import dataclasses

    from system.sweep import SweepConfig, SweepError, load_sweep, plant_axes, preset_axes

    sweep = load_sweep(args.sweep) if args.sweep else SweepConfig()
    changes = {}
    if args.preset:
        changes.update(preset_axes(sweep, load_scenario(args.preset),
                                   designs=bool(args.crossover)))
    if args.crossover:
        changes.update(crossover=tuple(args.crossover), Kp=(), Ki=())
    if args.k_feekf:
        changes["detector"] = {**sweep.detector, "k_feekf": tuple(args.k_feekf)}
    if args.plant:
        try:
            changes["plant"] = {**sweep.plant, **plant_axes(dict(args.plant))}
        except SweepError as error:
            raise CliError(f"--plant: {error}") from None
    changes.update(_given(args, "validate", "impacts", "workers", "scheduler", "seed", "engine"))
    return dataclasses.replace(sweep, **changes)


def cmd_sweep(args) -> int:
    from system.sweep import run_sweep, summarise_sweep

    sweep = sweep_config(args)
    if not sweep.points() or sweep.points() == [{}]:
        raise CliError("nothing to sweep: give a sweep file or --crossover/--k-feekf/--plant")
    fmus = ensure_fmus(args.dist)
    target = run_sweep(sweep, args.output, fmus["plant"], _detector(args, fmus),
                       progress=not args.quiet)
    table = summarise_sweep(target)
    (args.output / "summary.md").write_text(table)
    print(table)
    print(target)
    return 0


def cmd_calibrate(args) -> int:
    from system.calibrate import (calibrate, check_recordings, read_recording,
                                  refuse_failed_checks, write_outputs)

    base = read_plant_table(args.plant) if args.plant else {}
    # bad files and data before a build; a closing with a contact is fitted up to the contact
    recordings = [read_recording(path, args.columns, contact="cut") for path in args.recordings]
    refuse_failed_checks(check_recordings(recordings, base), args.accept_poor_fit)
    fmus = ensure_fmus(args.dist)
    result = calibrate(recordings, args.fit, base=base, plant_fmu=fmus["plant"],
                       accept_poor_fit=args.accept_poor_fit)
    paths = write_outputs(result, args.output)
    print(result.report())
    for path in paths.values():
        print(path)
    return 0


def cmd_replay(args) -> int:
    from feekf_fmu.params import TS
    from system.replay import (ReplayError, detect, learn, read_labels, read_logs,
                               write_detect_outputs)

    preset = load_scenario(args.preset) if args.preset else Scenario()
    detector = dict(preset.detector)
    plant_values = {**preset.plant, **(read_plant_table(args.plant) if args.plant else {})}
    labels = read_labels(args.labels) if getattr(args, "labels", None) else {}
    # bad files, labels and data before a build
    logs = read_logs(args.logs, detector.get("Ts", TS), args.columns, args.resample)
    problems = []
    for log in logs:
        contact = labels.get(log.path.name, log.contact)
        part = log if contact is None else log.until(contact, "")
        problems += check_log(part, plant_values)
    if problems and not args.accept_poor_data:
        more = len(problems) - 1
        raise ReplayError(problems[0] + (f" (and {more} more failed check(s))" if more else ""))
    fmus = ensure_fmus(args.dist)
    fmu = fmus["detector" if args.detector == "python" else "detector-native"]
    for line in problems:
        print(f"accepted by --accept-poor-data: {line}")
    if args.action == "learn":
        report = learn(fmu, logs, args.signature, detector)
        print(report.table())
        print(report.signature)
        return 0
    report = detect(fmu, logs, args.signature, detector, labels)
    paths = write_detect_outputs(report, args.output, figures=args.figures)
    print(report.report())
    for path in paths.values():
        print(path)
    return 0


def _columns(text: str) -> dict:
    from system.logs import LogError, parse_columns

    try:
        return parse_columns(text)
    except LogError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("--columns: ")) from None


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected NAME,NAME,..., got {text!r}")
    return names


def reliability_config(args):
    """The :class:`system.reliability.ReliabilityConfig` of ``feekf reliability``'s options."""
    from system.reliability import CONDITIONS, ReliabilityConfig

    changes = _given(args, "chains", "free", "impacts", "seed", "workers", "scheduler", "engine")
    if args.conditions is not None:
        changes["conditions"] = tuple(_choice_list(args.conditions, [c.name for c in CONDITIONS],
                                                   "condition", none=True))
    if args.methods is not None:
        changes["methods"] = tuple(_choice_list(args.methods, list(NAMES), "method"))
    try:
        return ReliabilityConfig(**changes)
    except ValueError as error:
        raise CliError(str(error)) from None


def cmd_reliability(args) -> int:
    from system.reliability import run_reliability

    config = reliability_config(args)
    fmus = ensure_fmus(args.dist)
    print(run_reliability(config, args.output, fmus["plant"], _detector(args, fmus),
                          progress=not args.quiet))
    return 0


def _choice_list(text: str, known: list[str], what: str, none: bool = False) -> list[str]:
    """`all` (every known name), `none` (no name, if allowed) or a comma list of known names."""
    if text == "all":
        return known
    if none and text == "none":
        return []
    names = [n.strip() for n in text.split(",") if n.strip()]
    for name in names or [text]:
        if name not in known:
            raise CliError(f"no {what} {name!r}; expected all{', none' if none else ''} or any of "
                           f"{', '.join(known)}")
    return names


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} must be >= {low}")
        return value
    return parse


_positive_int = _int_at_least(1)
_non_negative_int = _int_at_least(0)


def _plant_axis(text: str) -> tuple[str, list]:
    """NAME=V1,V2,... -> (NAME, [values]); numbers, or true/false for Boolean parameters."""
    name, sep, values = text.partition("=")
    if not sep or not name or not values:
        raise argparse.ArgumentTypeError(f"expected NAME=V1,V2,..., got {text!r}")

    def value(item: str):
        if item.lower() in ("true", "false"):
            return item.lower() == "true"
        try:
            return int(item)
        except ValueError:
            try:
                return float(item)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{name}: {item!r} is not a number") from None

    return name.strip(), [value(v.strip()) for v in values.split(",")]


def _detector(args, fmus: dict[str, Path]) -> Path:
    """The detector FMU of --detector; by default the build the engine runs (system.batch:
    the native engine steps the native build only)."""
    build = args.detector or ("native" if args.engine == "native" else "python")
    return fmus["detector-native" if build == "native" else "detector"]


def _executor_options(verb: argparse.ArgumentParser, output: Path, config) -> None:
    """The options of the verbs that run on system.executor: campaign, sweep, reliability;
    `config` is the verb's configuration class, whose defaults the options take (the engine
    included: native, system.batch.DEFAULT_ENGINE)."""
    engine = _default(config, "engine")
    verb.add_argument("--engine", choices=ENGINES, default=engine,
                      help="master loop of every closing: fmpy (the reference) or native (the "
                           f"same loop in C, same results; needs the native detector) "
                           f"(default: {engine})")
    verb.add_argument("--detector", choices=("python", "native"),
                      help="detector build: the pythonfmu one or the native C one (default: "
                           "native with --engine native, else python)")
    verb.add_argument("--workers", type=_positive_int, help="local worker processes (default: CPU count)")
    verb.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    verb.add_argument("--output", type=Path, default=output, help=f"results folder (default {output})")
    verb.add_argument("--quiet", action="store_true", help="no progress bar")


def _columns_option(verb: argparse.ArgumentParser) -> None:
    """--columns, the one mapping of logged columns of calibrate and replay (system.logs)."""
    verb.add_argument("--columns", type=_columns, default={}, metavar="NAME=HEADER,...",
                      help="the header of each log column that is not named as such, e.g. "
                           "i_m=I_motor,omega_m=speed (names: time, i_m, omega_m, a_l, x, "
                           "F_contact; feekf simulate's i_meas, omega_meas, a_meas, x_leaf are "
                           "read without it)")


def _default(config, name: str):
    """The default of field `name` of the dataclass `config` (e.g. EnvelopeConfig.refine): the
    help texts and the option defaults come from the configuration, not a copy of it."""
    import dataclasses

    return next(f.default for f in dataclasses.fields(config) if f.name == name)


def _default_argument(function, name: str):
    """The default of the keyword `name` of `function` (e.g. GateSystem's engine)."""
    import inspect

    return inspect.signature(function).parameters[name].default


def parser() -> argparse.ArgumentParser:
    from system.campaign import CampaignConfig
    from system.envelope import EnvelopeConfig
    from system.reliability import CHAINS, ReliabilityConfig
    from system.simulation import GateSystem
    from system.sweep import SweepConfig

    top = argparse.ArgumentParser(prog="feekf", description=__doc__.splitlines()[0])
    top.add_argument("--dist", type=Path, default=DIST, help="folder of the FMUs (default: dist/)")
    verbs = top.add_subparsers(dest="verb", required=True, metavar="{build,simulate,campaign,sweep,envelope,calibrate,replay,reliability}")

    b = verbs.add_parser("build", help="build the FMUs into dist/")
    b.add_argument("fmu", nargs="*", help="any of plant, detector, detector-native, ssp, "
                   "plant-fmi3, detector-native-fmi3, engine (default: all)")
    b.set_defaults(run=cmd_build)

    s = verbs.add_parser("simulate", help="simulate one closing; write a CSV and a PNG")
    s.add_argument("scenario", nargs="?", type=Path, help="scenario TOML file (default: built-in)")
    s.add_argument("--impact", choices=list(IMPACTS), help="override the scenario's impact")
    s.add_argument("--x-obstacle", dest="x_obstacle", type=float, help="obstacle position [m]")
    s.add_argument("--seed", type=int, help="seed of the plant's random sources")
    s.add_argument("--stop-on", dest="stop_on", choices=["none", *NAMES],
                   help="detector flag wired to the plant's stop input")
    s.add_argument("--duration", type=float, help="simulated time at most [s]")
    s.add_argument("--signature", help="signature file for the detector (detect mode)")
    s.add_argument("--output", type=Path, default=Path("results/simulate"), help="output folder")
    s.add_argument("--name", default="closing", help="file name stem of the CSV and PNG")
    s.add_argument("--seeds", type=_seed_range, metavar="FIRST-LAST",
                   help="one closing per seed instead of --seed, written as NAME<seed>.csv: a set "
                        "of logs (docs/replay.md)")
    engine = _default_argument(GateSystem, "engine")
    s.add_argument("--engine", choices=ENGINES, default=engine,
                   help="master loop: fmpy with the pythonfmu detector or native, the same loop in "
                        f"C with the native detector (the same rows, faster) (default: {engine})")
    s.add_argument("--no-figure", dest="figure", action="store_false",
                   help="leave out the PNG of each closing")
    s.set_defaults(run=cmd_simulate)

    c = verbs.add_parser("campaign", help="learn, validate and run the impact campaign")
    c.add_argument("scenario", nargs="?", type=Path,
                   help="scenario TOML file whose [plant] and [detector] tables every run uses, "
                        "e.g. examples/paper_rig.toml (its [scenario] table is not used)")
    campaign = {name: _default(CampaignConfig, name)
                for name in ("learn", "validate", "impacts", "zone_impacts", "seed")}
    c.add_argument("--learn", type=_positive_int, default=campaign["learn"],
                   help=f"learning closings (default {campaign['learn']})")
    c.add_argument("--validate", type=_positive_int, default=campaign["validate"],
                   help=f"impact-free validation closings (default {campaign['validate']})")
    c.add_argument("--impacts", type=_positive_int, default=campaign["impacts"],
                   help="impacts of each kind, stiff and soft, in the cruise and in the crush zone "
                        f"(default {campaign['impacts']})")
    c.add_argument("--zone-impacts", dest="zone_impacts", type=_non_negative_int,
                   default=campaign["zone_impacts"],
                   help=f"impacts of each kind in the ramp and start zones "
                        f"(default {campaign['zone_impacts']})")
    c.add_argument("--no-zones", dest="zones", action="store_false",
                   help="leave out the crush, ramp and start zones (the paper's campaign only)")
    c.add_argument("--no-figures", dest="figures", action="store_false",
                   help="leave out Figs. 7-9 and the example CSVs (runs.csv and summary.md only)")
    c.add_argument("--seed", type=int, default=campaign["seed"],
                   help=f"campaign seed (default {campaign['seed']})")
    c.add_argument("--crossover", type=float, default=None,
                   help="redesign the speed controller for this crossover [rad/s] "
                        f"(default: the FMU's gains, {DESIGN_CROSSOVER:g} rad/s)")
    c.add_argument("--phase-margin", dest="phase_margin", type=float,
                   help=f"phase margin of that design [deg] (default {DESIGN_PHASE_MARGIN:g})")
    c.add_argument("--plant", type=Path, metavar="FILE",
                   help="GatePlant parameters from the [plant] table of a TOML file, e.g. a profile "
                        "written by feekf envelope")
    _executor_options(c, Path("results/campaign"), CampaignConfig)
    c.set_defaults(run=cmd_campaign)

    w = verbs.add_parser("sweep", help="sweep controller gains / detector settings against detection time")
    w.add_argument("sweep", nargs="?", type=Path, help="sweep TOML file (see system/sweep.py)")
    w.add_argument("--crossover", type=float, nargs="+", help="speed-loop crossovers to sweep [rad/s]")
    w.add_argument("--k-feekf", dest="k_feekf", type=float, nargs="+", help="FEEKF factors k to sweep")
    w.add_argument("--plant", action="append", type=_plant_axis, metavar="NAME=V1,V2,...",
                   help="a GatePlant parameter to sweep (docs/plant.md), e.g. v_max=0.1,0.15,0.2; "
                        "may be repeated")
    w.add_argument("--preset", type=Path, metavar="FILE",
                   help="run every point on the [plant] and [detector] tables of a scenario file, "
                        "e.g. examples/paper_rig.toml (the sweep's own axes take precedence)")
    w.add_argument("--validate", type=_positive_int, help="validation closings per point")
    w.add_argument("--impacts", type=_positive_int, help="stiff and soft impacts per point")
    w.add_argument("--seed", type=int, help="seed of every point (common random numbers)")
    _executor_options(w, Path("results/sweep"), SweepConfig)
    w.set_defaults(run=cmd_sweep)

    e = verbs.add_parser("envelope", help="EN 12453: the fastest closing each detector keeps within "
                                          "the force limits, and a suggested closing profile")
    e.add_argument("--plant", type=Path, metavar="FILE",
                   help="the gate: GatePlant parameters from the [plant] table of a TOML file")
    e.add_argument("--seeds", type=_positive_int, help="closed-loop runs per speed (default "
                   f"{_default(EnvelopeConfig, 'seeds')})")
    e.add_argument("--refine", type=_non_negative_int, help="bisection steps after the speed grid "
                   f"(default {_default(EnvelopeConfig, 'refine')})")
    e.add_argument("--workers", type=_positive_int, help="worker processes (default: CPU count)")
    e.add_argument("--output", type=Path, default=Path("results/envelope"), help="results folder")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(run=cmd_envelope)

    k = verbs.add_parser("calibrate", help="fit GatePlant parameters to recorded closings of a "
                                           "real gate (docs/calibration.md)")
    k.add_argument("recordings", nargs="+", type=Path,
                   help="CSV files, one impact-free closing from rest each: time [s], i_m [A], "
                        "omega_m [rad/s], a_l [m/s2], optionally x [m]; or the CSV of feekf "
                        "simulate as it is (fitted up to its first contact, if any)")
    k.add_argument("--fit", type=_names, required=True, metavar="NAME,NAME,...",
                   help="GatePlant parameters to fit, e.g. m_leaf,mu_roll,Kp,sigma_current")
    k.add_argument("--plant", type=Path, metavar="FILE",
                   help="the fixed parameters: the [plant] table of a TOML file (default: the "
                        "FMU's defaults)")
    k.add_argument("--output", type=Path, default=Path("results/calibrate"),
                   help="folder of fitted.toml, report.md and fit.png (default results/calibrate)")
    _columns_option(k)
    k.add_argument("--accept-poor-fit", dest="accept_poor_fit", action="store_true",
                   help="write the fit even if a check fails (the recordings' physics, the "
                        "residuals against the noise, a value on its bound), marked as such in "
                        "report.md and fitted.toml (docs/replay.md, \"The checks\")")
    k.set_defaults(run=cmd_calibrate)

    q = verbs.add_parser("replay", help="run the detector FMU over recorded closings: learn a "
                                        "signature, or detect (docs/replay.md)")
    q.add_argument("action", choices=("learn", "detect"),
                   help="learn: a new signature from impact-free closings; detect: every "
                        "method's flags on each log, with --labels latencies, misses and false "
                        "alarms")
    q.add_argument("logs", nargs="+", type=Path,
                   help="CSV logs, one closing each: time [s], i_m [A], omega_m [rad/s], "
                        "a_l [m/s2]; or the CSV of feekf simulate as it is")
    q.add_argument("--signature", type=Path, required=True,
                   help="the signature file: written by learn (replaced), read by detect")
    q.add_argument("--labels", type=Path, metavar="FILE",
                   help="detect: a CSV of log,t_contact rows, the first contact of each log [s] "
                        "or none (an impact-free closing)")
    q.add_argument("--detector", choices=("native", "python"), default="native",
                   help="detector build: the native C one (default) or the pythonfmu one; both "
                        "give the same flags")
    q.add_argument("--preset", type=Path, metavar="FILE",
                   help="the detector's parameters from the [detector] table of a scenario file "
                        "(e.g. examples/paper_rig.toml; its Ts is the period the logs must have), "
                        "and the plant parameters the checks use from its [plant] table")
    q.add_argument("--plant", type=Path, metavar="FILE",
                   help="the plant parameters the checks use, from a [plant] table (e.g. "
                        "fitted.toml of feekf calibrate), over --preset's")
    q.add_argument("--resample", nargs="?", const="hold", choices=("hold", "linear"),
                   help="put a log off the detector's grid of Ts onto it: hold (default: the "
                        "last logged sample at each instant, as a drive's held reports) or "
                        "linear; without it such a log is refused")
    _columns_option(q)
    q.add_argument("--accept-poor-data", dest="accept_poor_data", action="store_true",
                   help="replay a log whose physical checks fail (docs/replay.md, \"The "
                        "checks\"), each failure printed")
    q.add_argument("--output", type=Path, default=Path("results/replay"),
                   help="detect: folder of report.md, detections.csv and a figure per log "
                        "(default results/replay)")
    q.add_argument("--no-figures", dest="figures", action="store_false",
                   help="detect: leave out the figures")
    q.set_defaults(run=cmd_replay)

    r = verbs.add_parser("reliability", help="false alarms and misses over many drifting installations")
    reliability = {name: _default(ReliabilityConfig, name) for name in ("free", "impacts", "seed")}
    r.add_argument("--chains", type=_positive_int,
                   help=f"installations (default {CHAINS}); with --conditions, "
                        "replicates of every condition and method (default 1)")
    r.add_argument("--free", type=_positive_int, default=reliability["free"],
                   help="impact-free closings per installation, signature updating "
                        f"(default {reliability['free']})")
    r.add_argument("--impacts", type=_positive_int, default=reliability["impacts"],
                   help=f"stiff and soft impacts per installation (default {reliability['impacts']})")
    r.add_argument("--seed", type=int, default=reliability["seed"],
                   help=f"campaign seed (default {reliability['seed']})")
    r.add_argument("--conditions", metavar="none|all|NAME,...",
                   help="step changes of the world after learning on the default plant "
                        "(system.reliability.CONDITIONS, docs/reliability.md); none (default): "
                        "the drifting installations")
    r.add_argument("--methods", metavar="all|NAME,...",
                   help="with --conditions: the methods wired to the stop, one chain each "
                        "(default all)")
    _executor_options(r, Path("results/reliability"), ReliabilityConfig)
    r.set_defaults(run=cmd_reliability)
    return top


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except (CliError, ScenarioError, SweepError, CalibrationError, LogError, BuildError, FmuError,
            RuntimeError) as error:
        print(f"feekf {args.verb}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"feekf {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
