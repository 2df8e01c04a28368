"""Property-based FMI fuzzing: random call sequences never crash or hang a host.

Hypothesis draws batches of FMI call sequences (legal and illegal orders, unknown value
references, NaN/inf/huge values, zero/negative/huge step sizes, reset mid-run, get/set/free and
(de)serialise the FMU state); each batch runs in a subprocess (``tests/fmi_fuzz_driver.py``) so
that a segfault or a hang fails the test and prints the sequence that caused it.

An oracle follows the FMI 2.0 co-simulation state machine (the set of states the FMU may be in)
and classifies every call:

* ``legal``: allowed in every possible state, with valid arguments: must return OK or Warning;
* ``illegal``: not allowed in any possible state, or with arguments the standard rules out
  (unknown value reference, an output set, a step size <= 0 or not finite, a communication point
  that is not the FMU's time, a NULL or bogus FMU state): must return fmi2Error or fmi2Discard;
* ``either``: depends on the values (e.g. initialising after parameters were set to 1e300 or
  NaN, a step size the model may refuse): any status.

Every status of Discard or worse must come with a logged message. Every FMU is held to all of
this, and Fatal is a failure: GatePlant and the native detector, in their FMI 2.0 and FMI 3.0
builds, and the pythonfmu detector, whose binary (fmu_src/PythonShim) keeps the state machine and
the argument checks in front of pythonfmu 0.7 (which has none, and turned Python exceptions into
fmi2Fatal: the deviations that counted, docs/reliability.md). The FMI 3 builds run the same
sequences with the fmi3 functions; FMI 3 has no fmi2SetupExperiment, so there ``setup`` is the
host choosing the start time that the next ``enter`` (fmi3EnterInitializationMode) passes, and
the oracle judges ``enter`` by it. The lenient mode (``strict=False``: illegal calls answered OK
or Fatal, and a crash at exit after fmi2Fatal, are counted instead of failing) is kept for an FMU
built without the shim. Any other crash or hang fails the test, for every FMU.

CI budget: ``FEEKF_FUZZ_EXAMPLES`` batches per FMU (default 20, 8 sequences each; about 10 s per
FMU). Longer run::

    FEEKF_FUZZ_EXAMPLES=400 python -m pytest -q tests/test_fuzz.py -s
"""
from __future__ import annotations

import collections
import json
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from fmpy import read_model_description
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

DRIVER = Path(__file__).with_name("fmi_fuzz_driver.py")
EXAMPLES = int(os.environ.get("FEEKF_FUZZ_EXAMPLES", "20"))
SEQUENCES_PER_BATCH = 8
BATCH_TIMEOUT = 60.0  # s for one subprocess; far above a healthy batch (< 3 s)

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
INST, INIT, STEP, TERM, ERR = "instantiated", "initialization", "stepComplete", "terminated", "error"
ALL_STATES = frozenset({INST, INIT, STEP, TERM, ERR})

#: In which states the standard allows each call (FMI 2.0, section 4.2.4, co-simulation).
ALLOWED = {
    "debug": ALL_STATES, "reset": ALL_STATES,
    "setup": {INST}, "enter": {INST}, "exit": {INIT}, "terminate": {STEP},
    "get": {INIT, STEP, TERM, ERR}, "step": {STEP},
    "get_state": ALL_STATES, "set_state": ALL_STATES, "free_state": ALL_STATES,
    "serialize": ALL_STATES, "deserialize": ALL_STATES,
}
SET_ALLOWED = {"parameter": {INST, INIT}, "input": {INST, INIT, STEP}}
AFTER = {"setup": INST, "enter": INIT, "exit": STEP, "terminate": TERM, "reset": INST}
FMI2_TYPE_NAMES = {"Float64": "Real", "Int32": "Integer"}


# ----------------------------------------------------------------------------- the FMUs

@dataclass
class Target:
    """One FMU under test and how strictly it is judged."""

    name: str
    path: Path
    strict: bool                  # illegal calls must return Error/Discard; Fatal is a failure
    null_pointers: bool = True    # also call with NULL arrays and out-pointers
    variables: list = field(default_factory=list)
    step: float = 1e-3
    fmi3: bool = False

    def __post_init__(self):
        md = read_model_description(str(self.path))
        self.fmi3 = md.fmiVersion.startswith("3")
        self.variables = [v for v in md.modelVariables]
        if self.fmi3:  # the ops and the oracle name the types as FMI 2 does
            for v in self.variables:
                v.type = FMI2_TYPE_NAMES.get(v.type, v.type)
        if md.defaultExperiment and md.defaultExperiment.stepSize:
            self.step = float(md.defaultExperiment.stepSize)
        self.by_vr = {(v.valueReference, v.type): v for v in self.variables}
        self.unknown_vrs = [max(v.valueReference for v in self.variables) + 1, 4096,
                            2**32 - 1]


@pytest.fixture(params=["plant", "detector", "native", "plant-fmi3", "native-fmi3"])
def target(request) -> Target:
    if request.param == "plant":
        return Target("GatePlant", request.getfixturevalue("plant_fmu"), strict=True)
    if request.param == "plant-fmi3":
        return Target("GatePlant (FMI 3.0)", request.getfixturevalue("plant_fmu3"), strict=True)
    if request.param == "native-fmi3":
        return Target("FeekfDetectorNative (FMI 3.0)", request.getfixturevalue("native_fmu3"),
                      strict=True)
    if request.param == "detector":
        # Held to the native build's rules: its binary (fmu_src/PythonShim) enforces the state
        # machine and the argument checks, NULL arrays included, before pythonfmu's library.
        return Target("FeekfDetector (pythonfmu)", request.getfixturevalue("detector_fmu"),
                      strict=True)
    return Target("FeekfDetectorNative", request.getfixturevalue("native_fmu"), strict=True)


# ----------------------------------------------------------------------------- running

class BatchFailure(AssertionError):
    pass


def run_batch(target: Target, sequences: list, deviations=None) -> list[list[dict]]:
    """Runs sequences in driver subprocesses; returns per sequence the records of its ops.

    One subprocess runs the whole batch, except that after a sequence ended by fmi2Fatal the
    remaining sequences go to a new subprocess (the standard allows no further call to any
    instance of an FMU after fmi2Fatal). Raises BatchFailure naming the sequence if a child
    crashes, hangs or prints garbage. One exception, for the lenient (pythonfmu) target only: a
    process that got fmi2Fatal and then crashed at exit, after its last call, is counted in
    `deviations` (a known pythonfmu 0.7 defect, docs/reliability.md), not raised.
    """
    records: list[list[dict]] = [[] for _ in sequences]
    first = 0
    while first < len(sequences):
        first = _run_part(target, sequences, first, records, deviations)
    return records


def _run_part(target: Target, sequences: list, first: int, records: list, deviations) -> int:
    part = sequences[first:]
    with tempfile.TemporaryDirectory(prefix="fuzz-") as workdir:
        batch = {"fmu": str(target.path), "workdir": workdir, "sequences": part}
        try:
            proc = subprocess.run([sys.executable, str(DRIVER)], input=json.dumps(batch),
                                  capture_output=True, text=True, timeout=BATCH_TIMEOUT,
                                  cwd=workdir)
            stdout, rc, stderr, hung = proc.stdout, proc.returncode, proc.stderr, False
        except subprocess.TimeoutExpired as timeout:
            stdout = (timeout.stdout or b"").decode() if isinstance(timeout.stdout, bytes) \
                else (timeout.stdout or "")
            rc, stderr, hung = None, "", True
    current, done, next_first = None, False, len(sequences)
    for line in stdout.splitlines():
        d = json.loads(line)
        if "begin" in d:
            current = first + d["begin"]
        elif "fatal_stop" in d:
            next_first = first + d["fatal_stop"] + 1
        elif "done" in d:
            done = True
        else:
            records[first + d["s"]].append(d)
    fatal = any(r["status"] == FATAL for rs in records[first:next_first] for r in rs)
    if done and not hung and rc != 0 and fatal and not target.strict and deviations is not None:
        deviations[("process", f"crashed at exit (code {rc}) after fmi2Fatal")] += 1
        return next_first
    if hung or rc != 0 or not done:
        what = "hung (timeout)" if hung else f"crashed (exit code {rc})"
        if done:
            what += " at exit, after its last call"
        seq = sequences[current] if current is not None else None
        last = records[current][-1]["op"] if current is not None and records[current] else None
        raise BatchFailure(
            f"{target.name}: the host {what} in sequence {current}, after op "
            f"{len(records[current]) if current is not None else 0} ({last}).\n"
            f"Sequence: {json.dumps(seq)}\n"
            f"Sequences run by this process: {json.dumps(sequences[first:next_first])}\n"
            f"stderr: {stderr[-2000:]}")
    return next_first


# ----------------------------------------------------------------------------- the oracle

def _finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) and abs(v) < 1e200
               for v in values)


class Oracle:
    """The FMI 2.0 state machine as a set of possible states, and the verdict on each call."""

    def __init__(self, target: Target):
        self.t = target
        self.states = None  # before instantiation
        self.slots: dict = {}   # slot -> possible states of the saved FMU state, or None
        self.blobs: dict = {}
        self.dirty = False      # a parameter was set to another value in this sequence
        self.time_ok = True     # the host's time is finite
        self.logging_on = True  # the driver instantiates with loggingOn
        self.start_finite = True  # FMI 3: the start time the next enter passes is finite

    def classify(self, op) -> str:
        name, args = op[0], op[1:]
        P = self.states
        if name in ("instantiate", "free", "garbage"):
            return "legal"
        legal_everywhere = all(s in ALLOWED.get(name, ALL_STATES) for s in P)
        legal_somewhere = any(s in ALLOWED.get(name, ALL_STATES) for s in P)
        if name == "null":
            return "illegal"
        if self.t.fmi3 and name == "setup":
            return "legal"  # host-side only in FMI 3
        if self.t.fmi3 and name == "enter" and not self.start_finite:
            return "either" if legal_somewhere else "illegal"
        if name == "set":
            type_, vrs, values = args
            verdicts = []
            for vr, value in zip(vrs, values):
                v = self.t.by_vr.get((vr, type_))
                if v is None or v.causality not in SET_ALLOWED:
                    return "illegal"  # unknown reference, wrong type, or an output
                allowed = SET_ALLOWED[v.causality]
                if not any(s in allowed for s in P):
                    return "illegal"
                if not all(s in allowed for s in P):
                    verdicts.append("either")
                elif type_ == "Real" and not _finite([value]):
                    verdicts.append("either")
                elif type_ == "String":
                    verdicts.append("either")
                else:
                    verdicts.append("legal")
            return "either" if "either" in verdicts else "legal"
        if name == "get":
            type_, vrs = args
            if any((vr, type_) not in self.t.by_vr for vr in vrs):
                return "illegal"
        if name == "step":
            offset, h = args
            if not legal_somewhere or not (math.isfinite(h) and h > 0) or offset != 0:
                return "illegal" if self.time_ok else "either"
            if not legal_everywhere or h != self.t.step or self.dirty or not self.time_ok:
                return "either"
            return "legal"
        if name == "set_state":
            if self.slots.get(args[0]) is None:
                return "illegal"
        if name == "serialize":
            if self.slots.get(args[0]) is None:
                return "illegal"
        if name == "deserialize":
            if self.blobs.get(args[0]) is None:
                return "illegal"
        if name == "free_state" and self.slots.get(args[0]) is None:
            return "either"  # freeing a NULL state: the standard says nothing
        if name == "setup" and not _finite([args[0]]):
            return "either" if legal_somewhere else "illegal"
        if name == "exit" and self.dirty:
            return "either" if legal_somewhere else "illegal"
        if legal_everywhere:
            return "legal"
        return "either" if legal_somewhere else "illegal"

    def update(self, op, status: int, verdict: str) -> None:
        name, args = op[0], op[1:]
        if name == "instantiate":
            self.states = frozenset({INST}) if status == OK else None
            return
        if name == "garbage":
            self.blobs[args[1]] = None
            return
        if status == FATAL:
            return
        if self.t.fmi3 and name == "setup":
            self.start_finite = _finite([args[0]])
            return
        if self.t.fmi3 and name == "reset" and status in (OK, WARNING):
            self.start_finite = True  # the driver's start time is 0 again
        if status >= ERROR or status == DISCARD:
            if verdict == "either":  # the FMU may have entered its error state
                self.states = self.states | {ERR}
            if name in ("setup",):
                self.time_ok = False
            if name == "deserialize":
                self.slots[args[1]] = None
            return
        if verdict == "illegal":
            # An illegal call accepted (a lenient FMU): its state is unknown from here.
            self.states = ALL_STATES
            return
        P = self.states
        if name in AFTER:
            allowed = ALLOWED[name]
            self.states = frozenset({AFTER[name] for s in P if s in allowed}) or P
            if name == "reset":
                self.time_ok = True
        elif name == "set":
            type_, vrs, values = args
            for vr, value in zip(vrs, values):
                v = self.t.by_vr[(vr, type_)]
                if v.causality == "parameter" and not _same(v, value):
                    self.dirty = True  # sticky: files written by the FMU may depend on it
        elif name == "setup" and not _finite([args[0]]):
            self.time_ok = False
        elif name == "step":
            self.states = frozenset({STEP}) if STEP in P else P
        elif name == "get_state":
            self.slots[args[0]] = P
        elif name == "set_state":
            self.states = self.slots[args[0]]
        elif name == "free_state":
            self.slots[args[0]] = None
        elif name == "serialize":
            self.blobs[args[1]] = self.slots[args[0]]
        elif name == "deserialize":
            self.slots[args[1]] = self.blobs[args[0]]


def _same(v, value) -> bool:
    start = v.start
    if start is None:
        return False
    if v.type == "Real":
        try:
            return float(start) == value
        except (TypeError, ValueError):
            return False
    if v.type == "Boolean":
        return (str(start).lower() in ("true", "1")) == bool(value)
    if v.type == "Integer":
        return int(start) == value
    return str(start) == value


def check_sequence(target: Target, seq: list, records: list[dict], deviations: collections.Counter):
    """Asserts the oracle's rules on one executed sequence (AssertionError with the sequence)."""
    oracle = Oracle(target)

    def fail(j, message):
        raise AssertionError(f"{target.name}: op {j} {json.dumps(seq[j])}: {message}\n"
                             f"Sequence: {json.dumps(seq)}\n"
                             f"Statuses: {[r['status'] for r in records]}")

    for j, record in enumerate(records):
        op, status, log = seq[j], record["status"], record["log"]
        verdict = oracle.classify(op) if oracle.states is not None else "legal"
        if status not in (OK, WARNING, DISCARD, ERROR, FATAL, -1):
            fail(j, f"returned {status}, not an FMI status")
        if status >= DISCARD and not log:
            if target.strict or oracle.logging_on:
                fail(j, f"returned status {status} without logging a message")
            deviations[(op[0], "status >= Discard, no message with debug logging off")] += 1
        if status == FATAL and target.strict:
            fail(j, "returned fmi2Fatal")
        if op[0] == "instantiate" and status != OK:
            fail(j, "fmi2Instantiate returned NULL")
        if verdict == "legal" and status not in (OK, WARNING) and op[0] != "free":
            if target.strict or status != FATAL:
                fail(j, f"a legal call returned status {status}: {log}")
            deviations[(op[0], "legal call returned Fatal")] += 1
        if verdict == "illegal" and status not in (DISCARD, ERROR):
            if target.strict:
                fail(j, f"an illegal call returned status {status} (expected Error or Discard)")
            deviations[(op[0], {OK: "illegal call returned OK", WARNING: "illegal call "
                                "returned Warning", FATAL: "illegal call returned Fatal"}[status])] += 1
        if verdict == "illegal" and status in (DISCARD, ERROR):
            deviations[(op[0], "illegal call refused (Error/Discard)")] += 1
        oracle.update(op, status, verdict)
        if op[0] == "debug" and status == OK:
            oracle.logging_on = bool(op[1])


# ----------------------------------------------------------------------------- strategies

REALS = [0.0, 1.0, -1.0, 1e300, -1e300, 5e-324, float("nan"), float("inf"), float("-inf")]
INTEGERS = [0, 1, -1, 7, 2**31 - 1, -2**31]
BOOLEANS = [0, 1, 2, -1]
STRINGS = ["", "other.json", "x" * 300]
STEPS = [None, None, None, None, 1e-4, 1e-2, 0.05, 0.0, -1e-3, float("nan"), float("inf"),
         1e300, 3.3e-4, 1e-15]  # None: the FMU's default step
OFFSETS = [0.0] * 12 + [1e-3, -1e-3, float("nan")]
TYPES = ["Real", "Integer", "Boolean", "String"]
NULL_FUNCTIONS = ["GetReal", "SetReal", "GetInteger", "SetInteger", "GetBoolean", "SetBoolean",
                  "GetString", "SetString", "GetFMUstate", "SerializedFMUstateSize",
                  "DeSerializeFMUstate"]


def sequences(target: Target):
    """A strategy of one FMI call sequence (a list of ops, starting with instantiate)."""
    known = st.sampled_from(target.variables)

    @st.composite
    def set_op(draw):
        n = draw(st.integers(1, 3))
        if draw(st.integers(0, 9)) == 0:  # an unknown value reference
            type_ = draw(st.sampled_from(TYPES))
            vrs = [draw(st.sampled_from(target.unknown_vrs))]
        else:
            vs = [draw(known) for _ in range(n)]
            type_ = vs[0].type if draw(st.integers(0, 9)) else draw(st.sampled_from(TYPES))
            vs = [v for v in vs if v.type == vs[0].type] or vs[:1]
            vrs = [v.valueReference for v in vs]
        values = []
        for vr in vrs:
            v = target.by_vr.get((vr, type_))
            pool = {"Real": REALS, "Integer": INTEGERS, "Boolean": BOOLEANS,
                    "String": STRINGS}[type_]
            if v is not None and v.start is not None and draw(st.booleans()):
                value = {"Real": float, "Integer": int, "String": str}.get(
                    type_, lambda s: int(str(s).lower() in ("true", "1")))(v.start)
            else:
                value = draw(st.sampled_from(pool))
            values.append(value)
        return ["set", type_, vrs, values]

    @st.composite
    def get_op(draw):
        if draw(st.integers(0, 9)) == 0:
            return ["get", draw(st.sampled_from(TYPES)), [draw(st.sampled_from(target.unknown_vrs))]]
        v = draw(known)
        return ["get", v.type, [v.valueReference]]

    @st.composite
    def step_op(draw):
        h = draw(st.sampled_from(STEPS))
        return ["step", draw(st.sampled_from(OFFSETS)), target.step if h is None else h]

    slot = st.integers(0, 2)
    blob = st.integers(0, 1)
    op = st.one_of(
        st.just(["init"]),  # setup + enter + exit, expanded below
        st.builds(lambda t: ["setup", t], st.sampled_from([0.0, 0.0, 2.5, -1.0, float("nan")])),
        st.just(["enter"]), st.just(["exit"]), st.just(["terminate"]), st.just(["reset"]),
        st.builds(lambda on: ["debug", on], st.booleans()),
        set_op(), get_op(),
        step_op(), step_op(), step_op(),
        st.builds(lambda n: ["steps", n], st.integers(2, 40)),  # n default steps
        st.builds(lambda s: ["get_state", s], slot), st.builds(lambda s: ["set_state", s], slot),
        st.builds(lambda s: ["free_state", s], slot),
        st.builds(lambda s, b: ["serialize", s, b], slot, blob),
        st.builds(lambda b, s: ["deserialize", b, s], blob, slot),
        st.builds(lambda n, b: ["garbage", n, b], st.sampled_from([0, 1, 16, 808, 100000]), blob),
    )
    if target.null_pointers:
        nulls = NULL_FUNCTIONS + (["DoStep"] if target.fmi3 else [])
        op = st.one_of(op, st.builds(lambda f: ["null", f], st.sampled_from(nulls)))

    def expand(ops):
        out = [["instantiate"]]
        for o in ops:
            if o[0] == "init":
                out += [["setup", 0.0], ["enter"], ["exit"]]
            elif o[0] == "steps":
                out += [["step", 0.0, target.step]] * o[1]
            else:
                out.append(o)
        out.append(["free"])
        return out

    return st.lists(op, min_size=1, max_size=30).map(expand)


# ----------------------------------------------------------------------------- the tests

#: Hand-written sequences every FMU must survive, run before the random ones.
def regression_sequences(target: Target) -> list:
    out = next(v for v in target.variables if v.causality == "output")
    par = next(v for v in target.variables if v.causality == "parameter" and v.type == "Real")
    h = target.step
    init = [["instantiate"], ["setup", 0.0], ["enter"], ["exit"]]
    return [
        [["instantiate"], ["step", 0.0, h], ["exit"], ["terminate"], ["get", "Real", [0]],
         ["free"]],
        [["instantiate"], ["set", "Real", [target.unknown_vrs[0]], [1.0]], ["free"]],
        init + [["set", out.type, [out.valueReference], [0]], ["free"]],
        init + [["step", 0.0, 0.0], ["step", 0.0, -h], ["step", 0.0, float("nan")],
                ["step", 0.0, float("inf")], ["free"]],
        init + [["step", 0.0, h], ["step", 0.5, h], ["free"]],
        init + [["step", 0.0, 1e300], ["free"]],
        init + [["set", "Real", [par.valueReference], [2.0]], ["free"]],
        # a refused call with one bad entry must not apply the entries before it
        [["instantiate"], ["set", "Real", [par.valueReference, out.valueReference], [0.0, 0.0]],
         ["setup", 0.0], ["enter"], ["exit"], ["step", 0.0, h], ["free"]],
        init + [["step", 0.0, h], ["get_state", 0], ["step", 0.0, h], ["set_state", 0],
                ["serialize", 0, 0], ["deserialize", 0, 1], ["set_state", 1],
                ["free_state", 0], ["free_state", 1], ["set_state", 0], ["free"]],
        init + [["garbage", 10, 0], ["deserialize", 0, 0], ["set_state", 0], ["free"]],
        init + [["step", 0.0, h], ["reset"], ["step", 0.0, h], ["setup", 0.0], ["enter"],
                ["exit"], ["step", 0.0, h], ["terminate"], ["terminate"], ["step", 0.0, h],
                ["free"]],
        [["instantiate"], ["setup", 0.0], ["enter"],
         ["set", "Real", [par.valueReference], [float("nan")]], ["exit"], ["step", 0.0, h],
         ["free"]],
    ] + ([init + [["null", f] for f in NULL_FUNCTIONS + (["DoStep"] if target.fmi3 else [])] +
          [["step", 0.0, h], ["free"]]]
         if target.null_pointers else [])


DEVIATIONS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
COUNTS: collections.Counter = collections.Counter()


def test_hand_written_misuse_sequences_neither_crash_nor_hang(target):
    seqs = regression_sequences(target)
    for seq, records in zip(seqs, run_batch(target, seqs, DEVIATIONS[target.name])):
        check_sequence(target, seq, records, DEVIATIONS[target.name])


def test_random_fmi_call_sequences_neither_crash_nor_hang(target):
    deviations = DEVIATIONS[target.name]

    @settings(max_examples=EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.lists(sequences(target), min_size=SEQUENCES_PER_BATCH,
                    max_size=SEQUENCES_PER_BATCH))
    def batch(seqs):
        for seq, records in zip(seqs, run_batch(target, seqs, deviations)):
            check_sequence(target, seq, records, deviations)
        COUNTS[(target.name, "sequences")] += len(seqs)
        COUNTS[(target.name, "calls")] += sum(len(s) for s in seqs)

    batch()
    if target.strict:  # the generator did reach illegal calls, and they were all refused
        assert sum(n for (_, what), n in deviations.items() if "refused" in what) > 0
    print(f"\n{target.name}: {COUNTS[(target.name, 'sequences')]} sequences, "
          f"{COUNTS[(target.name, 'calls')]} calls (counting the shrinking phase), no crash, "
          f"no hang; classified outcomes of illegal calls:")
    for (name, what), n in sorted(deviations.items()):
        print(f"  {name:12s} {what}: {n}")
