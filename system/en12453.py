"""The force rules: EN 12453's limits and EN 12445's measuring procedure, in one place.

Every study that gives a verdict (the campaign, the envelope, and any later one) takes its limits,
its zones and its measured figures from here, so that one contact is judged the same way
everywhere.

The rules, as trade bodies and instrument makers summarise them (the standards' text is not
public; these summaries are what this module follows):

* **Zones by the gap at contact.** The gap is the clear distance between the leaf's closing edge
  and the opposite edge (the post) when the body is touched, the body's own width: ``stroke -
  x_obstacle`` in the plant's frame (docs/plant.md). The peak dynamic force F_d may be at most
  400 N where the gap is 50 to 500 mm (a crush zone) and 1400 N where it is wider than 500 mm
  (the impact zone); the 400 N limit is the one installers test against at the measuring points
  [ABD Europe; Dimension Engineering]. Below 50 mm no summary we found gives a different limit,
  so the stricter one applies there too (the closing edge).
* **Release and end force.** From the first contact, the force must fall below 150 N within
  0.75 s (t_d), and the residual force 5 s after contact must be at most 25 N (F_e) [ABD Europe;
  GTE, Annex A of EN 12453:2001].
* **Measuring points.** On a sliding gate, the force is measured 500, 300 and 50 mm before the
  closed position (and at three heights, which a one-dimensional model has not); each point is
  measured three times and the *mean* of the three must meet the limits [GTE's extract of
  EN 12445 3.2; Dimension Engineering; Microtronics]. The campaign adds mid-travel (the impact
  zone) and, as extra points beyond the procedure, 20 and 5 mm before closed.
* **The instrument.** An 80 mm contact on a 500 N/mm spring, read at 200 Hz or faster, range
  25-2000 N [GTE, EN 12453:2001 5.1.1; Door Industry Journal on EN 12453:2017 annex C]. The
  plant's stiff obstacle is that spring (``k_stiff``, 500 N/mm on defaults) and its contact force
  is read every sample Ts (1 kHz on defaults).

Sources (trade bodies' and instrument makers' public summaries):

* ABD Europe, "Limitation of forces" (EN 13241-1): http://www.abdeurope.com/Norme/limitationdesforces-UK.htm
* Dimension Engineering, "Automatic sliding gate force safety testing": http://www.dimensioneng.ie/?p=1380
* GTE Industrieelektronik, "Regulations" and the KMG-2000 manual's extract of EN 12445 3.2:
  https://www.kmg-lite.com/regulations/
* Microtronics, "Overview of EN 12445 and EN 12453": http://www.microtronics.it/lang1/en_12445.html
* Door Industry Journal, spring 2018, "EN 12453:2017 - update": https://www.dijonline.co.uk/spring2018/96/

**This is a model, not a certification.** Its verdicts say whether a simulated gate meets the
limits as summarised above; only the gate's own EN 12445 test, on the installed gate with a
calibrated instrument, can show compliance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

F_RELEASE = 150.0   # N, the force to be undercut within T_RELEASE of the contact
T_RELEASE = 0.75    # s
F_END = 25.0        # N, the largest residual force T_END after contact
T_END = 5.0         # s

#: EN 12445's measuring points on a sliding gate: distances before the closed position [m].
MEASURING_POINTS = (0.5, 0.3, 0.05)
#: Measurements at each point; their mean must meet the limits.
REPETITIONS = 3
#: The force instrument: spring rate [N/m] and least sampling rate [Hz].
INSTRUMENT_STIFFNESS = 500.0e3
INSTRUMENT_RATE = 200.0

#: Rounding of the gap [m]: obstacle positions are rounded to 0.1 mm, so a gap of "500 mm"
#: computed as stroke - x may differ from 0.5 by a few ulps; a micrometre decides nothing.
_GAP_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Zone:
    """A zone of the travel by the gap at contact, with its peak dynamic force limit.

    Attributes
    ----------
    name : str
        ``"impact zone"``, ``"crush zone"`` or ``"closing edge"``.
    F_d_max : float
        The largest peak dynamic force allowed there [N].
    gaps : str
        The gaps the zone covers, as a reader says them.
    """

    name: str
    F_d_max: float
    gaps: str


IMPACT_ZONE = Zone("impact zone", 1400.0, "gap > 500 mm")
CRUSH_ZONE = Zone("crush zone", 400.0, "gap 50-500 mm")
CLOSING_EDGE = Zone("closing edge", 400.0, "gap < 50 mm, the stricter limit")
ZONES = (IMPACT_ZONE, CRUSH_ZONE, CLOSING_EDGE)

#: A gap in the impact zone [m], for a study's point "mid-travel" that has no gap of its own.
IMPACT_ZONE_GAP = math.inf

#: The limits of the crush zone and the impact zone [N], by their usual names.
F_DYNAMIC_CRUSH = CRUSH_ZONE.F_d_max
F_DYNAMIC_IMPACT = IMPACT_ZONE.F_d_max


def zone(gap: float) -> Zone:
    """The zone of a contact whose gap (closing edge to opposite edge) is `gap` [m].

    Examples
    --------
    >>> zone(0.5).name, zone(0.501).name, zone(0.02).name
    ('crush zone', 'impact zone', 'closing edge')
    """
    if not (isinstance(gap, (int, float)) and not math.isnan(gap) and gap >= 0):
        raise ValueError(f"gap {gap!r}: must be a distance >= 0 [m]")
    if gap > 0.5 + _GAP_TOLERANCE:
        return IMPACT_ZONE
    if gap >= 0.05 - _GAP_TOLERANCE:
        return CRUSH_ZONE
    return CLOSING_EDGE


def force_figures(t: np.ndarray, F: np.ndarray, contact: float) -> dict:
    """EN 12453's figures of one contact from its force record.

    Parameters
    ----------
    t : array
        Sample times [s], ascending, sampled at >= INSTRUMENT_RATE.
    F : array
        The force on the body (the instrument's reading) at `t` [N].
    contact : float
        The first contact time [s] (the first sample with F > 0).

    Returns
    -------
    dict
        ``F_peak`` (F_d, the peak dynamic force [N]), ``t_release`` (t_d: from contact until F is
        below F_RELEASE after its peak [s]; NaN if it never is), ``F_end`` (F_e: the force
        T_END after contact, or at the record's end if it is shorter [N]).
    """
    i_peak = int(np.argmax(F))
    below = np.flatnonzero(F[i_peak:] < F_RELEASE)
    at_end = np.flatnonzero(t >= contact + T_END)
    return {"F_peak": float(F[i_peak]),
            "t_release": float(t[i_peak + below[0]] - contact) if below.size else float("nan"),
            "F_end": float(F[at_end[0]]) if at_end.size else float(F[-1])}


@dataclass(frozen=True)
class Verdict:
    """EN 12453's verdict on a contact (or on the mean of a measuring point's contacts).

    Attributes
    ----------
    zone : Zone
        The zone of the gap at contact, and so the F_d limit applied.
    F_d, t_d, F_e : float
        The figures judged [N, s, N]; a t_d of NaN (never released) fails.
    """

    zone: Zone
    F_d: float
    t_d: float
    F_e: float

    @property
    def F_d_passes(self) -> bool:
        return self.F_d <= self.zone.F_d_max

    @property
    def t_d_passes(self) -> bool:
        return self.t_d == self.t_d and self.t_d <= T_RELEASE

    @property
    def F_e_passes(self) -> bool:
        return self.F_e <= F_END

    @property
    def passes(self) -> bool:
        return self.F_d_passes and self.t_d_passes and self.F_e_passes

    def failures(self) -> list[str]:
        """The figures over their limits, as ``"F_d 755 > 400 N"``; empty when it passes."""
        out = []
        if not self.F_d_passes:
            out.append(f"F_d {self.F_d:.0f} > {self.zone.F_d_max:.0f} N")
        if not self.t_d_passes:
            out.append("never below 150 N" if self.t_d != self.t_d
                       else f"t_d {self.t_d:.2f} > {T_RELEASE} s")
        if not self.F_e_passes:
            out.append(f"F_e {self.F_e:.0f} > {F_END:.0f} N")
        return out

    def __str__(self) -> str:
        return "passes" if self.passes else "FAILS: " + ", ".join(self.failures())


def judge(gap: float, F_d: float, t_d: float, F_e: float) -> Verdict:
    """The verdict on one contact at `gap` [m] with figures F_d [N], t_d [s], F_e [N]."""
    return Verdict(zone(gap), F_d, t_d, F_e)


def _mean(values) -> float:
    values = list(values)
    return math.nan if any(v != v for v in values) else float(np.mean(values))


def _worst(values) -> float:
    values = list(values)
    return math.nan if any(v != v for v in values) else float(max(values))


@dataclass(frozen=True)
class PointResult:
    """A measuring point measured REPETITIONS times: the mean (what the procedure judges) and
    the worst of the measurements.

    Attributes
    ----------
    mean, worst : Verdict
        On the mean of each figure, and on the largest of each (a NaN t_d, never released, makes
        both NaN: the mean of a set with a failed release fails).
    n : int
        Measurements.
    """

    mean: Verdict
    worst: Verdict
    n: int


def assess_point(gap: float, contacts: list[dict]) -> PointResult:
    """The procedure's verdict on the contacts measured at one point, each a dict with
    ``F_peak``, ``t_release`` and ``F_end`` (:func:`force_figures`)."""
    if not contacts:
        raise ValueError("a measuring point needs at least one contact")
    figures = [(c["F_peak"], c["t_release"], c["F_end"]) for c in contacts]
    F_d, t_d, F_e = zip(*figures)
    return PointResult(mean=judge(gap, _mean(F_d), _mean(t_d), _mean(F_e)),
                       worst=judge(gap, _worst(F_d), _worst(t_d), _worst(F_e)), n=len(contacts))


def point_label(gap: float) -> str:
    """A closed-loop point as a reader says it: "mid-travel" (the impact zone), "EN 12445 300 mm"
    (a measuring point) or "extra 20 mm" (a point beyond the procedure), from its gap [m]."""
    if zone(gap) is IMPACT_ZONE:
        return "mid-travel"
    procedure = any(abs(gap - d) < _GAP_TOLERANCE for d in MEASURING_POINTS)
    return f"{'EN 12445' if procedure else 'extra'} {gap * 1e3:.0f} mm"


def limits_markdown() -> str:
    """The limits as one paragraph of a report."""
    zones = "; ".join(f"{z.name} ({z.gaps}) F_d <= {z.F_d_max:.0f} N" for z in ZONES)
    return (f"Limits (trade bodies' summaries of EN 12453, not the standard's text; a model, not a "
            f"certification): peak dynamic force by the gap at contact: {zones}; below "
            f"{F_RELEASE:.0f} N within {T_RELEASE} s of contact (t_d); end force F_e <= {F_END:.0f} N "
            f"{T_END:.0f} s after contact. Each point is measured {REPETITIONS} times on independent "
            "seeds and, as in EN 12445, the mean of the three is judged; the worst of the three is "
            "shown beside it.")
