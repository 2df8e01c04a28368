"""Figures of closings and campaigns (matplotlib, written as PNG files)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

from feekf_fmu.methods import METHODS  # noqa: E402
from system.atomic import atomic_path  # noqa: E402
from system.paper import TABLE_ORDER  # noqa: E402
from system.plant import IMPACT_KINDS  # noqa: E402


def save_figure(fig, path: str | Path) -> Path:
    """Saves `fig` as PNG atomically and closes it."""
    try:
        with atomic_path(path, ".png") as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
    return Path(path)


def armed_only(result: np.ndarray, method: str) -> np.ndarray:
    """threshold_<method> where armed_<method>, NaN elsewhere: a gap in the plot, not a drop
    to the FMU's finite placeholder (0)."""
    threshold = np.asarray(result[f"threshold_{method}"], dtype=float)
    armed = f"armed_{method}"
    if armed not in result.dtype.names:  # a result of an FMU built before the armed outputs
        return threshold
    return np.where(np.asarray(result[armed]) > 0.5, threshold, np.nan)


def plot_closing(result: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Speed, current, acceleration, contact force and (if present) the FEEKF estimate."""
    names = result.dtype.names
    has_detector = "c_hat" in names
    panels = 5 if has_detector else 4
    fig, ax = plt.subplots(panels, 1, sharex=True, figsize=(9, 2.0 * panels))
    t = result["time"]
    ax[0].plot(t, result["v_ref"], "k--", lw=1, label="v_ref")
    ax[0].plot(t, result["v_true"], lw=1, label="v (true)")
    ax[0].set_ylabel("speed [m/s]")
    ax[1].plot(t, result["i_meas"], lw=0.6, label="i_meas")
    ax[1].plot(t, result["i_cmd"], lw=1, label="i_cmd")
    ax[1].set_ylabel("current [A]")
    ax[2].plot(t, result["a_meas"], lw=0.4, label="a_meas")
    ax[2].plot(t, result["a_true"], lw=1, label="a (true)")
    ax[2].set_ylabel("accel. [m/s²]")
    ax[3].plot(t, result["F_contact"], "k", lw=1)
    ax[3].set_ylabel("load cell [N]")
    if has_detector:
        ax[4].plot(t, result["c_hat"], lw=1, label="c (FEEKF)")
        ax[4].plot(t, armed_only(result, "feekf"), "r--", lw=1, label="signature threshold")
        flag = result["impact_feekf"] > 0.5
        if flag.any():
            ax[4].axvline(t[np.argmax(flag)], color="g", lw=1, label="FEEKF trigger")
        ax[4].set_ylabel("c [N·s/m]")
        finite = result["c_hat"][np.isfinite(result["c_hat"])]
        if finite.size:
            ax[4].set_ylim(0, min(float(np.percentile(finite, 99.5)) * 1.5, 2e4))
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper right", fontsize=7)
    ax[-1].set_xlabel("time [s]")
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def _contact_window(result: np.ndarray, before: float = 0.2, after: float = 0.6):
    t = result["time"]
    hits = np.flatnonzero(result["F_contact"] > 0)
    t0 = t[hits[0]] if hits.size else t[-1] / 2
    return (t >= t0 - before) & (t <= t0 + after), t0


#: The estimate plotted against its signature in the Fig. 7-style plot, per method.
ESTIMATES = {"feekf": ("c_hat", "c estimated by the FEEKF", "c [N·s/m]"),
             "force": ("F_hat", "F_r estimated by the force filter", "F_r [N]")}


def plot_signature(result: np.ndarray, path: str | Path, method: str = "feekf",
                   before: float = 1.0, after: float = 0.2) -> Path:
    """Like the paper's Fig. 7: an estimate (c, or the force method's F_r), its signature
    threshold and the method's trigger, from `before` s before the first contact to `after` s
    after it."""
    column, label, unit = ESTIMATES[method]
    fig, ax = plt.subplots(figsize=(9, 4))
    window, t0 = _contact_window(result, before=before, after=after)
    t = result["time"][window]
    estimate = result[column][window]
    ax.plot(t, estimate, "b-.", lw=1, label=label)
    threshold = armed_only(result, method)[window]
    ax.plot(t, threshold, "r--", lw=1, label="signature (mean + k·std)")
    top = np.nanmax(threshold) * 2 if np.isfinite(threshold).any() else np.nanmax(estimate)
    bottom = min(0.0, float(np.nanmin(estimate)) * 1.1)
    ax.plot(t, result[f"impact_{method}"][window] * top * 0.9, "g-", lw=1.5, label="trigger")
    ax.set_ylim(bottom, top)
    ax.axvline(t0, color="k", lw=0.8, ls=":", label="first contact")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(unit)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_triggers(result: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Like the paper's Figs. 8-9: every method's trigger over the load-cell force."""
    fig, ax = plt.subplots(figsize=(9, 4))
    window, t0 = _contact_window(result)
    t = result["time"][window] - t0
    F = result["F_contact"][window]
    ax.plot(t * 1e3, F, "k-", lw=1.5, label="load cell force")
    top = max(F.max(), 1.0)
    styles = ("r--", "b:", "g-.", "m-")
    for n, method in enumerate(METHODS):
        ax.plot(t * 1e3, result[f"impact_{method.name}"][window] * top * (0.95 - 0.1 * n),
                styles[n % len(styles)], lw=1.5, label=method.label)
    ax.set_xlabel("time from first contact [ms]")
    ax.set_ylabel("force [N]")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_sweep(rows: list[dict], output: str | Path) -> list[Path]:
    """Sweep figures: activation time against controller bandwidth, false alarms against k.

    `rows` are the sweep's CSV rows (strings). Writes ``activation_vs_bandwidth.png`` and, when a
    factor k was swept, ``false_alarms_vs_k.png``; returns the paths written.
    """
    output = Path(output)
    written = []
    axis = "crossover" if rows and "crossover" in rows[0] else "Kp"
    label = "speed-loop crossover [rad/s]" if axis == "crossover" else "Kp [A·s/rad]"
    points = sorted({float(r[axis]) for r in rows if r.get(axis) not in (None, "", "nan")})
    if points:
        fig, axes = plt.subplots(1, len(IMPACT_KINDS), figsize=(5 * len(IMPACT_KINDS), 4), sharey=False)
        for ax, kind in zip(axes, IMPACT_KINDS):
            for i, method in enumerate(TABLE_ORDER):
                # the paper's styles, then the colour cycle: a new method gets a line too
                style = ("r-o", "g-s", "b-^", "m-v")[i] if i < 4 else f"C{i}-D"
                means, stds = [], []
                for x in points:
                    v = [float(r[f"activation_ms_{method}"]) for r in rows
                         if r["phase"] == kind and float(r[axis]) == x]
                    v = np.asarray([a for a in v if a == a])
                    means.append(v.mean() if v.size else np.nan)
                    stds.append(v.std(ddof=1) if v.size > 1 else 0.0)
                ax.errorbar(points, means, yerr=stds, fmt=style, capsize=3, label=method)
            ax.set_xscale("log")
            ax.set_xticks(points, [f"{x:g}" for x in points])
            ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            ax.set_title(f"{kind} impacts")
            ax.set_xlabel(label)
            ax.set_ylabel("activation time [ms] (mean ± std)")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
        fig.tight_layout()
        written.append(save_figure(fig, output / "activation_vs_bandwidth.png"))
    k_axes = [k for k in (rows[0] if rows else {}) if k.startswith("detector.k_")]
    if k_axes:
        fig, ax = plt.subplots(figsize=(6, 4))
        for k_axis in k_axes:
            method = k_axis.removeprefix("detector.k_")
            ks = sorted({float(r[k_axis]) for r in rows})
            alarms = [sum(1 for r in rows if r["phase"] == "validate" and float(r[k_axis]) == k
                          and r[f"t_detect_{method}"] != "nan") for k in ks]
            ax.plot(ks, alarms, "o-", label=method)
        ax.set_xlabel("threshold factor k")
        ax.set_ylabel("validation closings with an alarm")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        written.append(save_figure(fig, output / "false_alarms_vs_k.png"))
    return written
