"""FeekfDetector: the FEEKF impact detector as an FMI 2.0 co-simulation slave (pythonfmu).

One simulation is one closing, starting at rest.  At initialisation the signature file is
read (learn mode: if present); every doStep processes the inputs sampled at the step's
start; at fmi2Terminate an impact-free, fault-free closing is merged into the signature
and the file is written atomically (learn and detect-and-update modes).

The FMU bundles the ``feekf_fmu`` package in its resources; its slave script
``resources/FeekfDetector.py`` imports this class from there (``SLAVE_SCRIPT`` in
``system/build/python_fmu.py``).
"""
from __future__ import annotations

import atexit
import functools
import inspect
import math
import os

from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from feekf_fmu import params as _p
from feekf_fmu.detector import Detector, learned_with, signature_curves
from feekf_fmu.methods import METHODS
from feekf_fmu.signature import SignatureError, SignatureSet, temporary_signature_path
from feekf_fmu.variables import (COVARIANCES, DETECTOR_KEYWORDS, DETECTOR_OUTPUTS,
                                 METHOD_OUTPUTS, PARAMETER, SLAVE_PARAMETERS, VARIABLES)

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
#: The Detector keywords of the model and the signature's layout (what a signature is learned
#: with), which the slave checks before it reads the signature file.
_LEARNED_WITH = tuple(inspect.signature(learned_with).parameters)


#: Signatures read in detect mode, with their threshold curves, by file identity and settings.
#: A host that runs hundreds of closings on one signature file (a campaign) would otherwise
#: spend about 0.1 s per closing parsing it and deriving the curves. Detect mode never
#: modifies a signature, and a rewritten file has a new inode, mtime or size, so it is reread.
_DETECT_CACHE: dict = {}
_DETECT_CACHE_SIZE = 4


class _SignatureCache:
    """The signature of the last file this process read or wrote, as the native build's cache
    (fmu_src/FeekfDetectorNative/signature_file.h): the file's identity as this process last
    saw it, and the closings merged since it was last written (``signature_write_every``).
    The next closing on the same, unchanged file reads it from here; pending closings of
    another file or other parameters are written first; a file changed on disk wins."""

    def __init__(self):
        self.path = self.id = self.learned_with = self.sig = None
        self.pending = 0
        self.thresholds: dict = {}  # detect mode's curves of this signature, by settings

    @staticmethod
    def identity(path: str):
        try:
            st = os.stat(path)
        except OSError:
            return None
        return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns

    def write(self) -> None:
        self.sig.save(self.path)
        self.id, self.pending = self.identity(self.path), 0

    @staticmethod
    def copy(sig: SignatureSet, forgetting: float) -> SignatureSet:
        """A copy of `sig` with the forgetting factor `forgetting`, as read from its file."""
        out = SignatureSet(sig.learned_with, forgetting)
        for into, source in ((out, sig), (out.commissioned, sig.commissioned)):
            into.n_closings = source.n_closings
            for name, stats in source.stats.items():
                mine = into.stats[name]
                for key in stats.COLUMNS:
                    setattr(mine, key, list(getattr(stats, key)))
        return out

    def read(self, path: str, must_exist: bool, learned_with: dict, forgetting: float,
             mutable: bool):
        """The signature of `path` (None: no file, learn mode); SignatureError as a file read.
        `mutable`: the caller merges into it, so it gets its own copy (two instances on one
        file each merge into their own, as two readers of the file)."""
        now = self.identity(path)
        hit = self.sig is not None and self.path == path and self.id == now
        if hit and self.learned_with == learned_with:
            if mutable or self.sig.forgetting != forgetting:
                return self.copy(self.sig, forgetting)
            return self.sig
        if self.sig is not None and self.pending and not (self.path == path and self.id != now):
            self.write()
            now = self.identity(path)
        self.sig = None
        if now is None and not must_exist:
            return None
        sig = SignatureSet.load(path, learned_with, forgetting)
        if self.identity(path) == now:  # not rewritten while it was read
            self.path, self.id, self.learned_with = path, now, dict(learned_with)
            self.sig = self.copy(sig, forgetting) if mutable else sig
            self.pending, self.thresholds = 0, {}
        return sig

    def store(self, path: str, sig: SignatureSet, write_every: int) -> bool:
        """After a merge: keeps `sig`, writes the file if `write_every` closings are pending."""
        if self.sig is not None and self.pending and (
                self.path != path or self.learned_with != sig.learned_with):
            self.write()
        same = self.sig is not None and self.path == path
        pending = self.pending if same else 0
        if not same:
            self.id = self.identity(path)
        self.path, self.learned_with = path, dict(sig.learned_with)
        self.sig = self.copy(sig, sig.forgetting)  # the instance's stays its own
        self.pending, self.thresholds = pending + 1, {}
        if self.pending >= write_every:
            try:
                self.write()
            except OSError:
                self.sig = None
                raise
            return True
        return False

    def flush(self, path: str, write_every: int) -> bool:
        """Writes the pending closings of `path` if `write_every` of them are pending."""
        if self.sig is not None and self.pending and self.path == path \
                and self.pending >= write_every:
            self.write()
            return True
        return False

    def flush_at_exit(self) -> None:
        if self.sig is not None and self.pending:
            try:
                self.write()
            except OSError:
                pass  # the file of the last write stays


_SIGNATURES = _SignatureCache()
atexit.register(_SIGNATURES.flush_at_exit)


class _Refused(Exception):
    """A call refused after its Error message was logged (see _guarded)."""


def _guarded(default):
    """Decorates a method pythonfmu calls: no exception escapes it.

    pythonfmu 0.7 turns an exception escaping a slave method into fmi2Fatal and releases the
    instance's Python objects, once then and once more in fmi2FreeInstance. The FMU's binary
    (fmu_src/PythonShim) returns fmi2Error for a call during which the slave logged an Error, so
    a refused or failed call logs its message and returns ``default(*args)`` instead: the host
    gets fmi2Error and the instance stays usable (fmi2Reset, get, free), as in the native build.
    """
    def wrap(method):
        @functools.wraps(method)
        def guarded(self, *args):
            try:
                return method(self, *args)
            except _Refused:
                return default(*args)
            except Exception as e:  # a bug or a bad value: Error with the exception named
                self.log(f"{method.__name__} failed: {e!r}", Fmi2Status.error)
                return default(*args)
        return guarded
    return wrap


def _none(*args):
    return None


def _false(*args):
    return False


class FeekfDetector(Fmi2Slave):
    """FEEKF impact detector with motor-side and pure-inertial baselines."""

    author = "feekf-gate"
    description = ("Friction Estimation EKF impact detector: per-sample signature "
                   "learning and update, impact flags, motor-side and pure-inertial "
                   "baselines")
    version = "0.1.0"
    license = "BSD-2-Clause"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._det = None
        self._warned_step = False
        self._t0 = 0.0          # start time of fmi2SetupExperiment [s]
        self._terminated = False
        self._sig_shared = False  # whether a saved FMU state holds self._det.signature
        for name, typ, causality, unit, desc, default in VARIABLES:
            setattr(self, name, default)
            var = _TYPES[typ]
            if causality == "input":
                v = var(name, causality=Fmi2Causality.input, description=desc,
                        variability=(Fmi2Variability.continuous if typ == "Real"
                                     else Fmi2Variability.discrete))
            elif causality == "parameter":
                v = var(name, causality=Fmi2Causality.parameter, description=desc,
                        variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact)
            else:
                v = var(name, causality=Fmi2Causality.output, description=desc,
                        variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact)
            self.register_variable(v)

    # -- life cycle ---------------------------------------------------------------
    def _fail(self, message: str):
        """Log an Error and abandon the call: the host gets fmi2Error (see _guarded)."""
        self.log(message, Fmi2Status.error)
        raise _Refused(message)

    # pythonfmu's accessors raise on a wrong type or an unknown reference (the binary checks
    # those first); guarded all the same, returning placeholders of the right length.
    get_real = _guarded(lambda vrs: [0.0] * len(vrs))(Fmi2Slave.get_real)
    get_integer = _guarded(lambda vrs: [0] * len(vrs))(Fmi2Slave.get_integer)
    get_boolean = _guarded(lambda vrs: [False] * len(vrs))(Fmi2Slave.get_boolean)
    get_string = _guarded(lambda vrs: [""] * len(vrs))(Fmi2Slave.get_string)
    set_real = _guarded(_none)(Fmi2Slave.set_real)
    set_integer = _guarded(_none)(Fmi2Slave.set_integer)
    set_boolean = _guarded(_none)(Fmi2Slave.set_boolean)
    set_string = _guarded(_none)(Fmi2Slave.set_string)
    enter_initialization_mode = _guarded(_none)(Fmi2Slave.enter_initialization_mode)

    def _signature_path(self) -> str:
        """The signature file's absolute path. Without one (signature_file "", the default),
        learn and relearn modes write a temporary file, logged, as the native build
        (:func:`feekf_fmu.signature.temporary_signature_path`): a host running the FMU with its
        defaults (``fmpy simulate``) writes nothing into its working directory."""
        path = str(self.signature_file)
        if path:
            return os.path.abspath(path)
        self._sig_fresh = True  # a new signature every run: the file may be another run's
        if self.mode not in (_p.MODE_LEARN, _p.MODE_RELEARN):
            self._fail(f"parameter signature_file is empty: mode={self.mode} reads a learned "
                       "signature; give its path")
        try:
            path = temporary_signature_path()
        except OSError as e:
            self._fail(f"cannot create a temporary folder for the signature file: {e}")
        self.log(f"learn mode without signature_file: the signature goes to {path!r}",
                 Fmi2Status.ok)
        return path

    @_guarded(_none)
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t0 = float(start_time)    # detection times are start_time + k * Ts

    @_guarded(_none)
    def exit_initialization_mode(self):
        if self.mode not in tuple(_p.Mode):
            self._fail(f"parameter mode={self.mode} is not {_p.mode_choices()}")
        for name in ("K_t", "tau", "J", "Ts", "R_omega_dot", "R_omega"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                self._fail(f"parameter {name}={value!r} must be positive and finite")
        if not 0.0 < self.forgetting <= 1.0:
            self._fail(f"parameter forgetting={self.forgetting!r} must be in (0, 1]")
        if self.debounce < 1 or self.n_min < 1:
            self._fail("parameters debounce and n_min must be >= 1")
        kw = self._detector_keywords()
        try:  # the model and the signature's layout first (also validates Q and R)
            probe = Detector(**{name: kw[name] for name in _LEARNED_WITH})
        except ValueError as e:
            self._fail(f"invalid parameters: {e}")
        self._sig_fresh = False
        path = self._signature_path()
        sig = thresholds = None
        k_factors = {m.name: kw[f"k_{m.name}"] for m in METHODS}
        if self.signature_write_every < 1:
            self._fail(f"parameter signature_write_every={self.signature_write_every} must be "
                       ">= 1")
        key = None
        for name in ("merge_residual_max", "drift_step_max", "drift_total_max"):
            if not getattr(self, name) >= 0.0:
                self._fail(f"parameter {name}={getattr(self, name)!r} must be >= 0")
        settings = (self.forgetting, tuple(k_factors.values()), self.std_window, self.n_min,
                    self.drift_total_max)
        cached = _SIGNATURES.sig is not None and _SIGNATURES.path == path and \
            _SIGNATURES.id == _SIGNATURES.identity(path)
        if self.mode == _p.MODE_DETECT and not cached:
            try:
                st = os.stat(path)
                key = (path, st.st_ino, st.st_mtime_ns, st.st_size, repr(probe.learned_with),
                       *settings)
            except OSError:
                key = None  # SignatureSet.load reports the missing file below
            sig, thresholds = _DETECT_CACHE.get(key, (None, None))
        if sig is None and self.mode != _p.MODE_RELEARN and not self._sig_fresh:
            try:
                sig = _SIGNATURES.read(path, self.mode != _p.MODE_LEARN, probe.learned_with,
                                       self.forgetting, self.mode != _p.MODE_DETECT)
            except SignatureError as e:
                self._fail(f"{e} (mode={self.mode})")
            if sig is not None and self.mode == _p.MODE_DETECT:
                if _SIGNATURES.sig is sig:  # the curves of the cached signature, kept with it
                    thresholds = _SIGNATURES.thresholds.get(settings)
                if thresholds is None:
                    thresholds = signature_curves(sig, k_factors, self.std_window, self.n_min,
                                                  self.drift_total_max)
                if _SIGNATURES.sig is sig:
                    _SIGNATURES.thresholds[settings] = thresholds
                elif key is not None:
                    while len(_DETECT_CACHE) >= _DETECT_CACHE_SIZE:
                        _DETECT_CACHE.pop(next(iter(_DETECT_CACHE)))
                    _DETECT_CACHE[key] = (sig, thresholds)
        if sig is not None and self.mode != _p.MODE_LEARN and sig.n_closings < self.n_min:
            self.log(f"signature file {path!r} holds {sig.n_closings} closings, fewer "
                     f"than n_min={self.n_min}: detection not armed (absolute limits "
                     f"c_max and F_max only)", Fmi2Status.warning)
        try:  # every parameter now, with the signature and its curves
            self._det = Detector(**kw, signature=sig, curves=thresholds,
                                 adapt=self.mode == _p.MODE_DETECT_AND_UPDATE)
        except ValueError as e:
            self._fail(f"invalid parameters: {e}")
        self._sig_path = path
        if self._det.service:
            pinned = self._det._curves["pinned"]
            where = ", ".join(f"{m.name} at {sum(pinned[m.name])}" for m in METHODS
                              if any(pinned[m.name]))
            self.log(f"signature {path!r} has drifted more than drift_total_max="
                     f"{self.drift_total_max:g} bands from its commissioned curves ({where} "
                     f"indices): service; the commissioned threshold applies there and is not "
                     f"adapted; relearn (mode 3)", Fmi2Status.warning)
        self._copy_outputs()

    def _detector_keywords(self) -> dict:
        """The Detector's keywords from this instance's parameters: every parameter of the
        variable table but the slave's own (feekf_fmu.variables.SLAVE_PARAMETERS), the
        covariances gathered into Q and R."""
        kw = {DETECTOR_KEYWORDS.get(name, name): getattr(self, name)
              for name, _, causality, *_ in VARIABLES
              if causality == PARAMETER and name not in SLAVE_PARAMETERS}
        for key, names in COVARIANCES.items():
            kw[key] = tuple(kw.pop(name) for name in names)
        kw["use_accelerometer"] = bool(kw["use_accelerometer"])
        return kw

    def _samples_in_step(self, current_time, step_size):
        """The step rule of fmu_src/common/fmu.h: the samples to process so that the step ends
        on the sample nearest the host's time (0 for a sub-tolerance step), or None (logged)."""
        det = self._det
        if not (math.isfinite(step_size) and step_size > 0.0):
            self.log(f"fmi2DoStep: step size {step_size!r} s must be positive and finite",
                     Fmi2Status.error)
            return None
        t_end = current_time + step_size - self._t0
        periods = t_end / det.Ts
        if not periods <= det.k + _p.MAX_SAMPLES_PER_STEP + 0.5:
            self.log(f"fmi2DoStep: step size {step_size:g} s exceeds the limit of "
                     f"{_p.MAX_SAMPLES_PER_STEP * det.Ts:g} s per call", Fmi2Status.error)
            return None
        target = math.floor(periods + 0.5)  # llround for the t_end >= 0 that reach here
        off, tolerance = abs(target * det.Ts - t_end), _p.grid_tolerance(t_end, det.Ts)
        if not (target >= det.k and off <= tolerance):
            self.log(f"fmi2DoStep: step size {step_size!r} s from t = {current_time!r} s is not a "
                     f"multiple of the sample period Ts of {det.Ts:g} s: it ends {off:.3g} s off "
                     f"that grid (tolerance {tolerance:.3g} s)", Fmi2Status.error)
            return None
        return target - det.k

    @_guarded(_false)
    def do_step(self, current_time, step_size):
        det = self._det
        if det is None:
            self.log("doStep before initialisation", Fmi2Status.error)
            return False
        # As fmu_src/common: the step must start at the FMU's time (a host that adds up its
        # time drifts by far less than the tolerance)
        t_now = self._t0 + det.k * det.Ts
        if not abs(current_time - t_now) <= _p.TIME_RTOL * max(1.0, abs(t_now)):
            self.log(f"fmi2DoStep: communication point {current_time:.12g} differs from the "
                     f"FMU's time {t_now:.12g}", Fmi2Status.error)
            return False
        n = self._samples_in_step(current_time, step_size)
        if n is None:
            return False
        if n != 1 and n > 0 and not self._warned_step:
            self._warned_step = True
            self.log(f"communication step {step_size!r} s is {n} samples of Ts={det.Ts!r} s; "
                     f"they are processed on the inputs held over the step", Fmi2Status.warning)
        for _ in range(n):
            # the time is the integer sample count: start_time + k * Ts, as the native build
            t = self._t0 + det.k * det.Ts
            try:
                msg = det.step(float(self.i_m), float(self.omega_m), float(self.a_l), t)
            except Exception as e:                  # never let an exception escape
                self.log(f"detector step failed at t={t!r}: {e!r}", Fmi2Status.warning)
                det.sensor_fault = True
                break
            if msg is not None:
                self.log(msg, Fmi2Status.warning)
        self._copy_outputs()
        return True

    def _copy_outputs(self):
        """The detector's outputs; its thresholds as finite outputs: NaN (none at this sample)
        becomes THRESHOLD_UNARMED with armed_<method> false, as the native build."""
        det = self._det
        for attr in DETECTOR_OUTPUTS:
            setattr(self, attr, getattr(det, attr))
        for (threshold, armed, impact, t_detect), value, flag, t in zip(
                METHOD_OUTPUTS, det.threshold, det.impact, det.t_detect):
            ok = math.isfinite(value)
            setattr(self, threshold, value if ok else _p.THRESHOLD_UNARMED)
            setattr(self, armed, ok)
            setattr(self, impact, flag)
            setattr(self, t_detect, t)

    @_guarded(_none)
    def terminate(self):
        det = self._det
        if det is None or self._terminated or self.mode == _p.MODE_DETECT:
            return
        self._terminated = True     # a closing enters the signature at most once
        if self._sig_shared:  # a saved FMU state holds this signature: merge into a copy
            det.signature = _SignatureCache.copy(det.signature, det.signature.forgetting)
            self._sig_shared = False
        try:
            if det.k == 0 or not det.merge_into_signature():
                if det.k == 0:
                    self.log("no sample processed: signature not updated", Fmi2Status.ok)
                else:
                    adapting = det.adapt and det.signature.commissioned is not None
                    why = ("a sensor fault" if det.sensor_fault else
                           "no method that may learn it (each flagged it or came within "
                           "merge_residual_max of its threshold)" if adapting else "an impact")
                    self.log(f"closing with {why}: signature {self._sig_path!r} not updated",
                             Fmi2Status.warning)
                # it still ends a chain: closings merged before it are written as due
                if _SIGNATURES.flush(self._sig_path, self.signature_write_every):
                    self.log(f"signature {self._sig_path!r} written", Fmi2Status.ok)
                return
            # a relearn is written at once: the old signature is gone from the file
            written = _SIGNATURES.store(self._sig_path, det.signature,
                                        1 if self.mode == _p.MODE_RELEARN
                                        else self.signature_write_every)
        except OSError as e:
            self._fail(f"cannot write signature file {self._sig_path!r}: {e}")
        self.n_closings = det.n_closings
        self.log(f"signature {self._sig_path!r} updated: {det.n_closings} closings"
                 + ("" if written else " (in memory; the file is written every "
                    "signature_write_every)"), Fmi2Status.ok)

    # -- FMU state: every variable plus the detector's whole internal state --------
    @_guarded(_none)
    def _get_fmu_state(self):
        state = {"vars": {name: getattr(self, name) for name, *_ in VARIABLES},
                 "warned_step": self._warned_step, "t0": self._t0}
        if self._det is not None:
            # the signature by reference (terminate merges into a copy once a state holds it):
            # the state restores the detector whole, after fmi2Reset too, as the native build's
            state.update(det=self._det.get_state(), signature=self._det.signature,
                         sig_path=self._sig_path, terminated=self._terminated)
            self._sig_shared = True
        return state

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        if "signature" in state:
            state = {**state, "signature": state["signature"].to_json_dict()}
        return Fmi2Slave._fmu_state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(state: bytes):
        # Called on the class, which cannot log: bytes that do not decode become a state that
        # _set_fmu_state refuses with a message.
        try:
            state = Fmi2Slave._fmu_state_from_bytes(state)
            if isinstance(state, dict) and "signature" in state:
                d = state["signature"]
                state["signature"] = SignatureSet.from_json_dict(
                    d, d["parameters"], d["forgetting"], source="serialised FMU state's signature")
            return state
        except Exception as e:
            return {"invalid": repr(e)}

    @_guarded(_none)
    def _set_fmu_state(self, state):
        if not isinstance(state, dict) or "invalid" in state or "vars" not in state:
            self._fail(f"fmi2SetFMUstate: not a state of this FMU "
                       f"({state.get('invalid', '') if isinstance(state, dict) else type(state)})")
        for name, value in state["vars"].items():
            setattr(self, name, value)
        self._warned_step = state["warned_step"]
        self._t0 = state["t0"]
        if "det" in state:
            sig = state["signature"]
            if self._det is None or self._det.signature is not sig:  # after fmi2Reset, say
                self._det = Detector(**self._detector_keywords(), signature=sig,
                                     adapt=self.mode == _p.MODE_DETECT_AND_UPDATE)
            self._det.set_state(state["det"])
            self._sig_path, self._terminated = state["sig_path"], state["terminated"]
            self._sig_shared = True
        else:
            self._det = None  # a state taken before initialisation
