"""The detector FMU run over recorded closings: ``feekf replay learn | detect``.

A gate maker with logs of the real drive (:mod:`system.logs`: current, motor speed, leaf
acceleration) and no FMU of the gate learns a signature from impact-free closings and sees what
the detector flags on the others, through the same FMU that goes into the co-simulation, native
or Python build, hosted by fmpy (:class:`system.detector_host.DetectorHost`). Sample k of a log is
the detector's sample k: it is set on the inputs ``i_m``, ``omega_m``, ``a_l`` and the FMU steps
from ``t_0 + k*Ts`` over ``Ts``, as the co-simulation master steps it
(:meth:`system.simulation.GateSystem.run`). A log written by ``feekf simulate`` therefore gives
the flags of the co-simulation that wrote it, bit for bit (tests/test_replay.py).

Example::

    from system.replay import learn, detect, read_logs
    logs = read_logs(["free1.csv", "free2.csv"], Ts=1e-3)
    report = learn(detector_fmu, logs, "sig.json")
    result = detect(detector_fmu, read_logs(["hit.csv"], Ts=1e-3), "sig.json",
                    labels={"hit.csv": 7.752})
    print(result.summary())
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from feekf_fmu.methods import LABELS, METHODS, method as method_of
from feekf_fmu.params import TS, Mode
from system.logs import Log, LogError, on_grid, period_problem, read_log, resample
from system.simulation import ARMED, DETECTOR_RECORDED, FLAGS

INPUTS = ("i_m", "omega_m", "a_l")  # the detector's inputs, in the log's column names
#: What a label says of a log without a contact.
NO_CONTACT = ("none", "")


class ReplayError(LogError):
    """Logs, labels or a detector that cannot be replayed; one line naming the problem."""


@dataclass
class Replay:
    """One log through the detector.

    Attributes
    ----------
    log : Log
    rows : numpy.recarray
        One row per sample: ``time`` [s], the inputs, the detector's recorded outputs
        (:data:`system.simulation.DETECTOR_RECORDED`), flags and armed outputs (0 or 1).
    flags : dict
        Method -> time of its first flag [s], NaN if it did not flag.
    headroom : dict
        Method -> threshold - signal at each sample [unit of the method], NaN where the method
        does not compare them (:func:`watched`).
    merged : bool or None
        Learning: whether the closing entered the signature (the detector refuses a closing
        that a method flags, or with a sensor fault); None in detection.
    """

    log: Log
    rows: np.ndarray = field(repr=False)
    flags: dict
    headroom: dict = field(repr=False)
    merged: bool | None = None

    @property
    def name(self) -> str:
        return self.log.path.name

    def margin(self, method: str, before: float | None = None) -> float:
        """The smallest headroom of `method` [its unit], over the samples before `before` [s]
        (all without it); NaN where it compared none. Negative: the signal crossed its
        threshold; a flag needs ``debounce`` such samples in a row."""
        headroom = self.headroom[method]
        if before is not None:
            headroom = headroom[self.rows["time"] < before]
        headroom = headroom[np.isfinite(headroom)]
        return float(np.min(headroom)) if headroom.size else math.nan

    @property
    def margins(self) -> dict:
        """Method -> :meth:`margin` over the whole log."""
        return {m: self.margin(m) for m in self.headroom}


def read_logs(paths, Ts: float = TS, columns: dict | None = None, resampling: str | None = None,
              contact: str = "keep") -> list[Log]:
    """The logs of `paths` (:func:`system.logs.read_log`) on the detector's grid of `Ts` [s].

    A log off that grid is refused with a line saying how to resample it, or resampled with
    `resampling` (``"hold"`` or ``"linear"``, :func:`system.logs.resample`), noted in its
    :attr:`Log.notes`.
    """
    logs = []
    for path in paths:
        log = read_log(path, columns, contact)
        if not on_grid(log, Ts):
            if resampling is None:
                raise ReplayError(period_problem(log, Ts))
            log = resample(log, Ts, resampling)
        logs.append(log)
    return logs


def read_labels(path: str | Path) -> dict:
    """Labels: a CSV of ``log,t_contact`` rows, the log's file name and its first contact [s],
    or ``none`` (an impact-free closing). Returns {file name: time or None}."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [row for row in csv.reader(f) if row and any(cell.strip() for cell in row)]
    except OSError as error:
        raise ReplayError(f"--labels {path}: {error.strerror or error}") from None
    if rows and rows[0][0].strip().lower() == "log":
        rows = rows[1:]  # the header row
    labels = {}
    for line, row in enumerate(rows, 2):
        if len(row) != 2:
            raise ReplayError(f"--labels {path}: line {line}: expected log,t_contact (a time in s "
                              "or none)")
        name, value = row[0].strip(), row[1].strip()
        if value.lower() in NO_CONTACT:
            labels[Path(name).name] = None
            continue
        try:
            labels[Path(name).name] = float(value)
        except ValueError:
            raise ReplayError(f"--labels {path}: line {line}: t_contact {value!r} is not a time "
                              "in s or none") from None
    return labels


# ------------------------------------------------------------------------------- replay

class _Detector:
    """One detector FMU instance fed from logs (one closing per log, reset in between)."""

    def __init__(self, fmu):
        from system.detector_host import DetectorHost

        self.host = DetectorHost(fmu, "replay")
        h = self.host
        self.columns = ["time", *INPUTS, *DETECTOR_RECORDED, *FLAGS.values(), *ARMED.values()]
        self._write = h.real_writer(list(INPUTS))
        self._read = h.real_reader(DETECTOR_RECORDED)
        self._flags = h.boolean_reader([*FLAGS.values(), *ARMED.values()])
        self._step = h.stepper()

    def run(self, log: Log, values: dict) -> tuple[np.ndarray, int]:
        """The rows of `log` through the detector started with `values`, and the detector's
        n_closings after its fmi2Terminate (the closings its signature holds)."""
        h = self.host
        h.start(values, start_time=float(log.time[0]))
        Ts = float(h.get("Ts"))
        if not on_grid(log, Ts):  # a log read for another Ts than these parameters give
            raise ReplayError(period_problem(log, Ts))
        t0 = float(log.time[0])
        inputs = np.stack([log.signals[n] for n in INPUTS], axis=1).tolist()
        rows = np.empty((len(inputs), len(self.columns)))
        n_real = len(DETECTOR_RECORDED)
        for k, sample in enumerate(inputs):
            t = t0 + k * Ts
            self._write(sample)
            self._step(t, Ts)
            row = rows[k]
            row[0] = t
            row[1:4] = sample
            row[4:4 + n_real] = self._read()
            row[4 + n_real:] = self._flags()
        h.time = t0 + len(inputs) * Ts
        h.terminate()
        dtype = np.dtype([(name, np.float64) for name in self.columns])
        records = np.ascontiguousarray(rows).view(dtype)[:, 0].view(np.recarray)
        return records, int(h.get("n_closings"))

    def parameter(self, name: str) -> float:
        return float(self.host.get(name))

    def close(self):
        self.host.close()


def signals(rows: np.ndarray, K_t: float, tau: float, v_min: float) -> dict:
    """Each method's signal as the detector compares it with its threshold, net of the
    closing's offset F_offset (feekf_fmu.detector): c - F_offset/v (v = tau*omega_m, while
    moving at v_min or more), K_t*i_m - F_offset*tau, -a_l, F_hat - F_offset."""
    v = tau * rows["omega_m"]
    dF = rows["F_offset"]
    moving = (v >= v_min) & (v > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        feekf = np.where(moving, rows["c_hat"] - dF / np.where(moving, v, 1.0), rows["c_hat"])
    return {"feekf": feekf, "motor": K_t * rows["i_m"] - dF * tau, "inertial": -rows["a_l"],
            "force": rows["F_hat"] - dF}


def watched(rows: np.ndarray, name: str, tau: float, v_min: float) -> np.ndarray:
    """The samples where method `name` compares its signal with a threshold: armed there, and
    moving at v_min or more if the method is speed-masked."""
    armed = rows[ARMED[name]] > 0.5
    if method_of(name).speed_masked:
        armed &= tau * rows["omega_m"] >= v_min
    return armed


def _result(detector: _Detector, log: Log, rows: np.ndarray) -> tuple[dict, dict]:
    K_t, tau, v_min = (detector.parameter(n) for n in ("K_t", "tau", "v_min"))
    compared = signals(rows, K_t, tau, v_min)
    flags, headroom = {}, {}
    for name, flag in FLAGS.items():
        hits = np.flatnonzero(rows[flag] > 0.5)
        flags[name] = float(rows["time"][hits[0]]) if hits.size else math.nan
        headroom[name] = np.where(watched(rows, name, tau, v_min),
                                  rows[f"threshold_{name}"] - compared[name], math.nan)
    return flags, headroom


def _values(detector: dict | None, mode: Mode, signature: Path) -> dict:
    return {**(detector or {}), "mode": int(mode), "signature_file": str(signature)}


@dataclass
class LearnReport:
    """What :func:`learn` did: each log's replay (``merged`` says whether it entered)."""

    replays: list
    signature: Path
    n_closings: int
    n_min: int

    def table(self) -> str:
        lines = [f"# feekf replay learn: {sum(r.merged for r in self.replays)} of "
                 f"{len(self.replays)} closing(s) learned into {self.signature} "
                 f"({self.n_closings} closings in it)", ""]
        if self.n_closings < self.n_min:
            lines += [f"The signature holds fewer than n_min = {self.n_min} closings: detection "
                      "is not armed with it (absolute limits only).", ""]
        lines += ["| log | learned | why not |", "|---|---|---|"]
        for r in self.replays:
            flagged = [f"{LABELS[m]} at {t:.4g} s" for m, t in r.flags.items() if t == t]
            why = ("flagged by " + ", ".join(flagged)) if flagged else (
                "" if r.merged else "a sensor fault (the detector's log says which)")
            lines.append(f"| {r.name} | {'yes' if r.merged else 'no'} | {why} |")
        lines += _notes(self.replays)
        return "\n".join(lines) + "\n"


def learn(detector_fmu, logs: list[Log], signature: str | Path,
          detector: dict | None = None) -> LearnReport:
    """Learns a new signature from impact-free logs, one closing each, in order.

    The detector runs in learn mode (``mode = 0``) on each log as the campaign's learning
    closings run (:func:`system.campaign.learn_signature`); it merges a closing into the
    signature unless one of its methods flags it or a sensor fault excludes it. The signature is
    learned into a new file beside `signature` and moved onto it at the end: an existing file
    is replaced, never half written.

    Parameters
    ----------
    detector_fmu : path
        FeekfDetector.fmu or FeekfDetectorNative.fmu.
    logs : list of Log
        On the detector's grid (:func:`read_logs`).
    signature : path
        The signature file to write.
    detector : dict, optional
        Detector parameters (a scenario's [detector] table), e.g. ``debounce`` or ``Ts``.

    Raises
    ------
    ReplayError
        No log, or no closing learned (each flagged or faulty).
    """
    from system.atomic import atomic_path
    from system.campaign import write_behind

    if not logs:
        raise ReplayError("no log given")
    signature = Path(signature)
    signature.parent.mkdir(parents=True, exist_ok=True)
    replays = []
    machine = _Detector(detector_fmu)
    try:
        with atomic_path(signature, ".json") as tmp:
            Path(tmp).unlink(missing_ok=True)  # a new signature: learn mode starts without a file
            chain = write_behind([_values(detector, Mode.LEARN, Path(tmp).resolve())] * len(logs))
            before = 0
            for log, values in zip(logs, chain):
                rows, n_closings = machine.run(log, values)
                flags, headroom = _result(machine, log, rows)
                replays.append(Replay(log, rows, flags, headroom, merged=n_closings > before))
                before = n_closings
            if not Path(tmp).exists():
                why = machine.host.last_error() or "every closing was flagged or faulty"
                raise ReplayError(f"no closing was learned, no signature written: {why}")
        n_min = int(machine.host.get("n_min"))
    finally:
        machine.close()
    return LearnReport(replays, signature, before, n_min)


@dataclass
class DetectReport:
    """What :func:`detect` found: each log's replay, and its label (contact time [s], None for
    an impact-free closing, or missing: unlabelled)."""

    replays: list
    labels: dict
    parameters: dict = field(default_factory=dict)  # the detector's K_t, tau, v_min (figures)

    def outcome(self, replay: Replay, name: str) -> str:
        """``detected``, ``missed``, ``alarm before contact``, ``false alarm``, ``quiet`` (an
        impact-free closing without a flag) or ``flagged``/``silent`` (unlabelled)."""
        t = replay.flags[name]
        if replay.name not in self.labels:
            return "flagged" if t == t else "silent"
        contact = self.labels[replay.name]
        if contact is None:
            return "false alarm" if t == t else "quiet"
        if t != t:
            return "missed"
        return "detected" if t >= contact else "alarm before contact"

    def latency(self, replay: Replay, name: str) -> float:
        """First flag minus labelled contact [s], NaN unless detected."""
        if self.outcome(replay, name) != "detected":
            return math.nan
        return replay.flags[name] - self.labels[replay.name]

    def margin(self, replay: Replay, name: str) -> float:
        """`name`'s margin to its threshold on `replay` (:meth:`Replay.margin`): before the
        labelled contact, how near the closing came to an alarm; over the whole log without one."""
        return replay.margin(name, self.labels.get(replay.name))

    def rows(self) -> list[dict]:
        """One row per log and method: contact, flag time, margin, outcome, latency."""
        out = []
        for r in self.replays:
            contact = self.labels.get(r.name)
            for m in FLAGS:
                out.append({"log": r.name, "method": m,
                            "t_contact": math.nan if contact is None else contact,
                            "t_flag": r.flags[m], "margin": self.margin(r, m),
                            "unit": method_of(m).unit, "outcome": self.outcome(r, m),
                            "latency_ms": self.latency(r, m) * 1e3})
        return out

    def per_log(self) -> str:
        """Per log: every method's flag, its time and its margin to the threshold."""
        lines = ["| log | label: contact [s] | method | flag [s] | margin to threshold "
                 "(before the contact) | "
                 "outcome | latency [ms] |", "|---|---|---|---|---|---|---|"]
        for r in self.replays:
            label = self.labels.get(r.name, "-") if r.name in self.labels else "-"
            label = "none" if label is None else (label if label == "-" else f"{label:.4g}")
            for m in FLAGS:
                unit = method_of(m).unit
                t, margin, lat = r.flags[m], self.margin(r, m), self.latency(r, m)
                lines.append(f"| {r.name} | {label} | {LABELS[m]} | "
                             f"{'-' if t != t else f'{t:.4f}'} | "
                             f"{'-' if margin != margin else f'{margin:.4g} {unit}'} | "
                             f"{self.outcome(r, m)} | {'-' if lat != lat else f'{lat * 1e3:.0f}'} |")
        return "\n".join(lines) + "\n"

    def summary(self) -> str:
        """The campaign's table over the labelled logs: latencies, misses, false alarms."""
        impacts = [r for r in self.replays if self.labels.get(r.name) is not None]
        free = [r for r in self.replays if r.name in self.labels and self.labels[r.name] is None]
        lines = ["| method | latency [ms]: mean ± std | worst | misses | alarms before contact "
                 "| false alarms on impact-free logs |", "|---|---|---|---|---|---|"]
        for m in FLAGS:
            latencies = [self.latency(r, m) * 1e3 for r in impacts]
            found = [x for x in latencies if x == x]
            mean = (f"{np.mean(found):.0f} ± {np.std(found):.0f}" if found else "-")
            worst = f"{max(found):.0f}" if found else "-"
            misses = sum(self.outcome(r, m) == "missed" for r in impacts)
            early = sum(self.outcome(r, m) == "alarm before contact" for r in impacts)
            alarms = sum(self.outcome(r, m) == "false alarm" for r in free)
            lines.append(f"| {LABELS[m]} | {mean} | {worst} | {misses}/{len(impacts)} | {early} | "
                         f"{alarms}/{len(free)} |")
        return "\n".join(lines) + "\n"

    def report(self) -> str:
        labelled = sum(r.name in self.labels for r in self.replays)
        lines = [f"# feekf replay detect: {len(self.replays)} log(s), {labelled} labelled", ""]
        if labelled:
            lines += [
                "A latency is the first flag minus the labelled contact; a miss is a labelled "
                "contact no flag followed within its log; an alarm before the contact is neither "
                "a detection nor a miss.", "", self.summary()]
        lines += [self.per_log()]
        lines += _notes(self.replays)
        return "\n".join(lines) + "\n"


def _notes(replays) -> list[str]:
    notes = [note for r in replays for note in r.log.notes]
    return ["", "Logs as replayed:", "", *(f"- {n}" for n in notes)] if notes else []


def detect(detector_fmu, logs: list[Log], signature: str | Path, detector: dict | None = None,
           labels: dict | None = None) -> DetectReport:
    """Runs the detector in detect mode (``mode = 1``, a fixed signature) over each log.

    Parameters
    ----------
    detector_fmu : path
    logs : list of Log
        On the detector's grid (:func:`read_logs`).
    signature : path
        A signature learned at the same ``Ts`` (:func:`learn`, or the campaign's).
    detector : dict, optional
        Detector parameters (a scenario's [detector] table).
    labels : dict, optional
        Log file name -> its first contact [s], or None for an impact-free closing
        (:func:`read_labels`); logs without a label are reported by their flags only.

    Raises
    ------
    ReplayError
        No log, no signature file, or a label naming no log given.
    """
    if not logs:
        raise ReplayError("no log given")
    signature = Path(signature)
    if not signature.exists():
        raise ReplayError(f"--signature {signature}: no such file (feekf replay learn writes one)")
    labels = dict(labels or {})
    unknown = sorted(set(labels) - {log.path.name for log in logs})
    if unknown:
        raise ReplayError(f"--labels: no log given for {', '.join(unknown)}")
    machine = _Detector(detector_fmu)
    replays = []
    try:
        values = _values(detector, Mode.DETECT, signature.resolve())
        for log in logs:
            rows, _ = machine.run(log, values)
            replays.append(Replay(log, rows, *_result(machine, log, rows)))
        tau, v_min = machine.parameter("tau"), machine.parameter("v_min")
        K_t = machine.parameter("K_t")
    finally:
        machine.close()
    return DetectReport(replays, labels, {"K_t": K_t, "tau": tau, "v_min": v_min})


# ------------------------------------------------------------------------------ outputs

def plot_replay(replay: Replay, path: str | Path, parameters: dict, contact: float | None = None
                ) -> Path:
    """One panel per method: its signal as compared, its threshold where armed, its flag, and
    the labelled contact."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from system.plots import armed_only, save_figure

    rows = replay.rows
    t = rows["time"]
    compared = signals(rows, parameters["K_t"], parameters["tau"], parameters["v_min"])
    fig, axes = plt.subplots(len(METHODS), 1, sharex=True, figsize=(9, 2.0 * len(METHODS)))
    for ax, m in zip(axes, METHODS):
        ax.plot(t, compared[m.name], lw=0.6, label=f"{m.label}: signal")
        ax.plot(t, armed_only(rows, m.name), "r--", lw=1, label="threshold (mean + k·std)")
        if replay.flags[m.name] == replay.flags[m.name]:
            ax.axvline(replay.flags[m.name], color="g", lw=1.2,
                       label=f"flag at {replay.flags[m.name]:.3f} s")
        if contact is not None:
            ax.axvline(contact, color="k", lw=0.8, ls=":", label="labelled contact")
        finite = compared[m.name][np.isfinite(compared[m.name])]
        if finite.size:
            low, high = np.percentile(finite, [0.5, 99.5])
            span = max(high - low, 1e-9)
            ax.set_ylim(low - 0.5 * span, high + 0.5 * span)
        ax.set_ylabel(f"[{m.unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"feekf replay: {replay.name}")
    fig.tight_layout()
    return save_figure(fig, path)


def write_detect_outputs(report: DetectReport, output: str | Path,
                         figures: bool = True) -> dict[str, Path]:
    """``report.md``, ``detections.csv`` (one row per log and method) and a figure per log
    (``<log>.png``) in `output`, each written atomically."""
    from system.atomic import atomic_path, write_rows

    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    paths = {"report": output / "report.md", "csv": output / "detections.csv"}
    with atomic_path(paths["report"], ".md") as tmp:
        Path(tmp).write_text(report.report())
    write_rows(paths["csv"], report.rows())
    if figures:
        for r in report.replays:
            paths[r.name] = plot_replay(r, output / f"{Path(r.name).stem}.png", report.parameters,
                                        report.labels.get(r.name))
    return paths


__all__ = ["DetectReport", "LearnReport", "Replay", "ReplayError", "detect", "learn",
           "plot_replay", "read_labels", "read_logs", "write_detect_outputs", "signals"]
