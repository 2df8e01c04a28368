"""Signature of the gate (section 4.3): per-index statistics over impact-free closings.

For every index ``k`` of a closing the signature holds exponentially weighted running
statistics of one signal over the impact-free closings seen so far (Welford/West update; with
forgetting factor ``lam`` = 1 it is the exact Welford mean and sample variance).  The index is
where the leaf is (:meth:`feekf_fmu.detector.Detector.step`): the sample count in the start of
a closing, the samples since a standstill began in a dwell, else the measured travel in bins of
``signature_resolution`` (:func:`feekf_fmu.detector.index_parts`).  A closing contributes to
each index it visits the mean ``x`` of its samples there and their variance ``v`` (0 for one
sample), and nothing to the indices it skips (NaN).  The variance of a sample at an index is the
variance of the closings' means there plus the mean of their variances within it, so a bin of
many samples (a slow leaf) has the threshold a single sample would have.  The threshold curve is
``mean + k * std``; an impact is declared after ``N`` consecutive samples over it
(:class:`Debouncer`).

Weighted running statistics, one closing at a time, with weight 1 for the newest closing
and ``lam**j`` for the closing ``j`` closings ago::

    W   <- lam * W + 1                 (sum of weights)
    V2  <- lam**2 * V2 + 1             (sum of squared weights)
    d    = x - mean
    mean <- mean + d / W
    S   <- lam * S + d * (x - mean)    (weighted sum of squared deviations)
    U   <- U + (v - U) / W             (weighted mean of the within-index variances)
    var  = S / (W - V2 / W) + U        (the first term unbiased for reliability weights;
                                        = S / (n - 1) when lam = 1)

A :class:`SignatureSet` holds these statistics twice, in the same layout: the learned curves,
which the detector compares with, and the commissioned ones, the closings of the learn modes only,
against which detect and update's drift is bounded (docs/learning.md). The file keeps both.

Pure Python (lists of float): the FMU runs it without numpy.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from typing import Dict, List, Optional, Sequence

from . import methods as _methods

FORMAT_NAME = "feekf-signature"
FORMAT_VERSION = 4  # 2: the force method and Q_F; 3: indexed by travel, values net of offsets;
#                    4: the commissioned curves beside the learned ones
#: The file name learn mode writes without a signature_file, in a new temporary folder
#: (:func:`temporary_signature_path`; FEEKF_SIGNATURE_NAME of the native build).
TEMPORARY_NAME = "feekf_signature.json"


def temporary_signature_path() -> str:
    """The path of :data:`TEMPORARY_NAME` in the private folder ``$TMPDIR/feekf-<uid>``
    (:func:`tempfile.gettempdir`; made 0700, refused unless it is this user's and closed to
    others): where learn mode writes without a signature_file, as the native build
    (``signature_temporary_path`` in fmu_src/FeekfDetectorNative/signature_file.h).

    Raises
    ------
    OSError
        The folder cannot be made, or is a link, another user's or open to others.
    """
    import stat

    uid = getattr(os, "getuid", None)
    folder = os.path.join(tempfile.gettempdir(), f"feekf-{uid()}" if uid else "feekf")
    try:
        os.mkdir(folder, 0o700)
    except FileExistsError:
        pass
    if uid:
        st = os.lstat(folder)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != uid() or st.st_mode & 0o077:
            raise PermissionError(f"{folder} is not a private folder of this user")
    return os.path.join(folder, TEMPORARY_NAME)


def _create_exclusive(folder: str, prefix: str, suffix: str) -> tuple[int, str]:
    """A new file in `folder` opened for writing (O_EXCL, as mkstemp) with mode 0666 less the
    umask, applied by the system (0644 under the usual 022), not mkstemp's 0600."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        name = os.path.join(folder, f"{prefix}{os.urandom(6).hex()}{suffix}")
        try:
            return os.open(name, flags, 0o666), name
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name in {folder}")


_NAMES = _methods.NAMES  # one signature per method, in the table's order

__all__ = ["RunningStats", "Debouncer", "SignatureSet", "SignatureError",
           "FORMAT_NAME", "FORMAT_VERSION"]

_NAN = float("nan")


class SignatureError(Exception):
    """A signature file is missing, corrupt, or was learned with other parameters."""


class RunningStats:
    """Per-sample weighted running mean and variance of one signal over closings.

    Parameters
    ----------
    forgetting : float
        Forgetting factor ``lam`` in (0, 1]; 1 gives equal weights (Welford).

    Attributes
    ----------
    W, V2, mean, S, within : list of float
        Per-index sum of weights, sum of squared weights, mean, weighted sum of squared
        deviations and weighted mean of the closings' variances within the index.
    """

    __slots__ = ("forgetting", "W", "V2", "mean", "S", "within")
    COLUMNS = ("W", "V2", "mean", "S", "within")

    def __init__(self, forgetting: float = 1.0):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError("forgetting factor must be in (0, 1]")
        self.forgetting = float(forgetting)
        self.W: List[float] = []
        self.V2: List[float] = []
        self.mean: List[float] = []
        self.S: List[float] = []
        self.within: List[float] = []

    def __len__(self) -> int:
        return len(self.mean)

    def add_closing(self, values: Sequence[float],
                    within: Optional[Sequence[float]] = None) -> None:
        """Merge one impact-free closing: its mean and (optional, else 0) variance at each
        index; NaN: the closing did not visit the index, which keeps its statistics, and a new
        index starts with weight 0."""
        lam = self.forgetting
        lam2 = lam * lam
        W, V2, mean, S, U = self.W, self.V2, self.mean, self.S, self.within
        n_old = len(mean)
        for k, x in enumerate(values):
            x = float(x)
            v = float(within[k]) if within is not None else 0.0
            if k >= n_old:
                ok = x == x
                W.append(1.0 if ok else 0.0)
                V2.append(1.0 if ok else 0.0)
                mean.append(x if ok else 0.0)
                S.append(0.0)
                U.append(v if ok else 0.0)
                continue
            if x != x:
                continue
            w = lam * W[k] + 1.0
            W[k] = w
            V2[k] = lam2 * V2[k] + 1.0
            m = mean[k]
            d = x - m
            m += d / w
            mean[k] = m
            S[k] = lam * S[k] + d * (x - m)
            U[k] += (v - U[k]) / w

    def effective_count(self, k: int) -> float:
        """Kish effective number of closings at sample ``k`` (= n when lam = 1)."""
        if k >= len(self.W) or self.V2[k] <= 0.0:
            return 0.0
        return self.W[k] * self.W[k] / self.V2[k]

    def var(self, k: int) -> float:
        """Variance of a sample at index ``k``: the unbiased weighted variance of the closings'
        means plus the mean variance within the index (NaN with fewer than 2 closings)."""
        if k >= len(self.W) or self.W[k] <= 0.0:
            return _NAN
        w = self.W[k]
        denom = w - self.V2[k] / w
        if denom <= 1e-12:
            return _NAN
        return max(self.S[k], 0.0) / denom + self.within[k]

    def std(self, k: int) -> float:
        v = self.var(k)
        return math.sqrt(v) if v == v else _NAN

    def pooled_std(self, window: int = 0, parts: Sequence[int] = (0,)) -> List[float]:
        """Per-index std, the variance averaged over indices ``k-window..k+window``.

        With 15 closings the per-index std is itself uncertain (a chi distribution
        with 14 degrees of freedom); averaging the variance over neighbouring indices
        steadies it without shifting the mean curve.  The average stays within the part of
        the index that holds ``k`` (``parts``: where each part begins, ascending, the first
        0).  ``window = 0`` is the plain per-index std.  NaN where no variance is defined.
        """
        n = len(self.mean)
        var = [self.var(k) for k in range(n)]
        if window <= 0:
            return [math.sqrt(v) if v == v else _NAN for v in var]
        # prefix sums over the defined variances
        acc = [0.0]
        cnt = [0]
        for v in var:
            ok = v == v
            acc.append(acc[-1] + (v if ok else 0.0))
            cnt.append(cnt[-1] + (1 if ok else 0))
        bounds = list(parts[1:]) + [n]
        out = []
        part, part_lo = 0, 0
        for k in range(n):
            while part < len(bounds) - 1 and k >= bounds[part]:
                part_lo = bounds[part]
                part += 1
            if var[k] != var[k]:
                out.append(_NAN)
                continue
            lo = max(part_lo, k - window)
            hi = min(bounds[part], n, k + window + 1)
            out.append(math.sqrt((acc[hi] - acc[lo]) / (cnt[hi] - cnt[lo])))
        return out

    def mean_curve(self) -> List[float]:
        """The mean at every index, NaN where no closing has visited it."""
        return [m if w > 0.0 else _NAN for m, w in zip(self.mean, self.W)]

    def threshold_curve(self, k_factor: float, window: int = 0,
                        parts: Sequence[int] = (0,)) -> List[float]:
        """``mean + k_factor * std`` for every index (NaN where undefined).

        ``std`` is :meth:`pooled_std` with the given ``window`` [indices] and ``parts``.
        """
        return [m + k_factor * s if s == s else _NAN
                for m, s in zip(self.mean, self.pooled_std(window, parts))]

    def to_dict(self) -> Dict[str, list]:
        return {key: list(getattr(self, key)) for key in self.COLUMNS}

    @classmethod
    def from_dict(cls, d: dict, forgetting: float) -> "RunningStats":
        rs = cls(forgetting)
        if not isinstance(d, dict):
            raise ValueError("a signal is not an object")
        for key in cls.COLUMNS:
            if key not in d:
                raise ValueError(f"a signal has no {key}")
            if not isinstance(d[key], list):
                raise ValueError(f"{key} is not a list")
            if not all(_is_number(v) for v in d[key]):
                raise ValueError(f"{key} holds a value that is not a number")
        cols = [d[key] for key in cls.COLUMNS]
        n = len(cols[0])
        if any(len(col) != n for col in cols):
            raise ValueError(f"arrays {', '.join(cls.COLUMNS)} have different lengths")
        for key, col in zip(cls.COLUMNS, cols):
            setattr(rs, key, [float(v) for v in col])
        if any(not math.isfinite(v) for key in cls.COLUMNS for v in getattr(rs, key)):
            raise ValueError("non-finite value in the statistics")
        if any(w < 0.0 for w in rs.W) or any(v < 0.0 for v in rs.V2) or \
                any(u < 0.0 for u in rs.within):
            raise ValueError("negative weight or variance in the statistics")
        return rs


class Debouncer:
    """Raise a latched flag after ``N`` consecutive samples over the threshold.

    A masked sample (speed below the minimum, or no threshold yet) resets the count.
    """

    __slots__ = ("N", "count", "flag")

    def __init__(self, N: int):
        if N < 1:
            raise ValueError("debounce N must be >= 1")
        self.N = int(N)
        self.count = 0
        self.flag = False

    def step(self, over: bool) -> bool:
        """Feed one sample; returns True on the sample where the flag is raised."""
        if self.flag:
            return False
        if over:
            self.count += 1
            if self.count >= self.N:
                self.flag = True
                return True
        else:
            self.count = 0
        return False


class SignatureSet:
    """The signatures of every detection method (:data:`feekf_fmu.methods.METHODS`) and their file.

    Parameters
    ----------
    learned_with : dict
        Parameters the statistics are learned with (K_t, tau, J, Ts, Q, R,
        use_accelerometer); saved in the file and checked on load.
    forgetting : float
        Forgetting factor of the running statistics.
    """

    def __init__(self, learned_with: dict, forgetting: float = 1.0, commissioned: bool = True):
        self.learned_with = dict(learned_with)
        self.forgetting = float(forgetting)
        self.n_closings = 0
        self.stats = {name: RunningStats(forgetting) for name in _NAMES}
        #: the commissioned signature: the closings learned in learn modes (0 and 3) only, against
        #: which detect-and-update's drift is bounded (docs/learning.md); None inside it
        self.commissioned: Optional[SignatureSet] = (
            SignatureSet(learned_with, forgetting, commissioned=False) if commissioned else None)

    def add_closing(self, traces: Dict[str, Sequence[float]],
                    within: Optional[Dict[str, Sequence[float]]] = None,
                    commission: bool = True) -> None:
        """Merge one impact-free closing: ``traces[name]`` (and optionally ``within[name]``,
        the variance within each index) per signal; NaN where a signal's curve is not to move.
        `commission`: a learn mode's closing, merged into the commissioned curves too; else
        (detect and update) the commissioned curves only grow to the same length, unchanged."""
        for name in _NAMES:
            self.stats[name].add_closing(traces[name], None if within is None else within[name])
        self.n_closings += 1
        com = self.commissioned
        if com is not None:
            if commission:
                com.add_closing(traces, within)
            else:  # the same length as the learned curves, nothing merged (NaN: not visited)
                n = len(self.stats[_NAMES[0]])
                for name in _NAMES:
                    st = com.stats[name]
                    if len(st) < n:
                        st.add_closing([_NAN] * n)

    def commissioned_is_learned(self) -> bool:
        """Whether the learned curves are the commissioned ones (no adaptation since)."""
        com = self.commissioned
        return com is None or (com.n_closings == self.n_closings and all(
            getattr(com.stats[n], key) == getattr(self.stats[n], key)
            for n in _NAMES for key in RunningStats.COLUMNS))

    # -- file I/O ----------------------------------------------------------------
    def to_json_dict(self) -> dict:
        from . import __version__
        return {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                "created_by": f"feekf_fmu {__version__}",
                "parameters": self.learned_with, "forgetting": self.forgetting,
                "n_closings": self.n_closings,
                "signals": {name: self.stats[name].to_dict() for name in _NAMES},
                "commissioned": {"n_closings": self.commissioned.n_closings,
                                 "signals": {name: self.commissioned.stats[name].to_dict()
                                             for name in _NAMES}}}

    def save(self, path: str) -> None:
        """Write atomically (temporary file in the same folder, then os.replace), with mode
        0666 less the umask, making the file's missing folders first.

        Raises
        ------
        OSError
            The file cannot be written; a folder that cannot be made is named as
            ``cannot create folder 'FOLDER': REASON``, as in the native build.
        """
        path = os.path.abspath(path)
        folder = os.path.dirname(path)
        try:  # the missing folders, 0777 less the umask, as the native build's make_folders
            os.makedirs(folder, exist_ok=True)
        except OSError as e:
            error = OSError(f"cannot create folder {folder!r}: {e.strerror}")
            error.errno = e.errno
            raise error from None
        fd, tmp = _create_exclusive(folder, ".sig_", ".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(self.to_json_dict(), f, separators=(",", ":"),
                          allow_nan=False)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    @classmethod
    def load(cls, path: str, expected: dict, forgetting: float,
             rel_tol: float = 1e-9) -> "SignatureSet":
        """Read a signature file and check it was learned with ``expected`` parameters.

        Raises
        ------
        SignatureError
            With a message naming the file and what is wrong.
        """
        try:
            with open(path, "r") as f:
                d = json.load(f)
        except FileNotFoundError:
            raise SignatureError(f"signature file {path!r} does not exist") from None
        except (OSError, ValueError) as e:
            raise SignatureError(f"signature file {path!r} is not readable JSON: {e}") \
                from None
        return cls.from_json_dict(d, expected, forgetting, rel_tol, f"signature file {path!r}")

    @classmethod
    def from_json_dict(cls, d, expected: dict, forgetting: float, rel_tol: float = 1e-9,
                       source: str = "signature") -> "SignatureSet":
        """The signature of a file's JSON (:meth:`to_json_dict`), checked as :meth:`load` checks
        a file: a SignatureError's message begins with `source`."""
        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise SignatureError(f"{source} is not a {FORMAT_NAME} file")
        if d.get("format_version") != FORMAT_VERSION:
            raise SignatureError(
                f"{source} has format_version "
                f"{d.get('format_version')!r}, expected {FORMAT_VERSION}")
        stored = d.get("parameters")
        if not isinstance(stored, dict):
            raise SignatureError(f"{source} has no parameters record")
        bad = mismatched_parameters(stored, expected, rel_tol)
        if bad:
            raise SignatureError(
                f"{source} was learned with other parameters: "
                + "; ".join(bad))
        sig = cls(expected, forgetting)
        com = sig.commissioned
        try:  # the learned curves, then the commissioned ones, each checked in full
            for into, record, where in ((sig, d, ""), (com, d.get("commissioned"),
                                                       "commissioned ")):
                if not isinstance(record, dict):
                    raise ValueError(f"{where}record missing or not an object")
                into.n_closings = _closings_count(record.get("n_closings"), where)
                signals = record.get("signals")
                if not isinstance(signals, dict):
                    raise ValueError(f"no {where}signals object")
                for name in _NAMES:
                    if name not in signals:
                        raise ValueError(f"no {where}signal {name}")
                    into.stats[name] = RunningStats.from_dict(signals[name], forgetting)
                lengths = {len(into.stats[n]) for n in _NAMES}
                if len(lengths) != 1:
                    raise ValueError(f"{where}signals of different lengths")
        except (KeyError, TypeError, ValueError) as e:
            raise SignatureError(f"{source} is corrupt: {e}") from None
        if len(sig.stats[_NAMES[0]]) != len(com.stats[_NAMES[0]]):
            raise SignatureError(f"{source} is corrupt: commissioned and learned "
                                 "signals of different lengths")
        return sig


def mismatched_parameters(stored: dict, expected: dict, rel_tol: float = 1e-9) -> List[str]:
    """Names and values of parameters that differ between two records."""
    bad = []
    for key, want in expected.items():
        if key not in stored:
            bad.append(f"{key} missing (expected {want!r})")
            continue
        have = stored[key]
        if not _close(have, want, rel_tol):
            bad.append(f"{key}={have!r} (expected {want!r})")
    return bad


def _close(a, b, rel_tol) -> bool:
    if isinstance(b, bool) or isinstance(a, bool):
        return bool(a) == bool(b) and type(a) is type(b)
    if isinstance(b, (list, tuple)):
        return (isinstance(a, (list, tuple)) and len(a) == len(b)
                and all(_close(x, y, rel_tol) for x, y in zip(a, b)))
    if isinstance(b, (int, float)):  # a number is expected: only a number matches
        return _is_number(a) and math.isclose(float(a), float(b), rel_tol=rel_tol, abs_tol=0.0)
    return a == b


def _is_number(v) -> bool:
    """A JSON number (NaN and the infinities included: the statistics' check names them), not a
    Boolean, a string or a list: what the native reader takes as a number."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _closings_count(value, where: str = "") -> int:
    """A record's n_closings: a finite number from 0 to 2e9, truncated (both builds)."""
    if not _is_number(value):
        raise ValueError(f"{where}n_closings missing or not a number")
    if not (math.isfinite(value) and value <= 2e9):
        raise ValueError(f"{where}n_closings is not an integer")
    n = int(value)
    if n < 0:
        raise ValueError(f"{where}n_closings < 0")
    return n
