"""One corpus of bad signature files, refused alike by both detector builds' loaders.

The corpus is generated from the tables that define the format, not picked by hand: every
learned-with parameter (:func:`feekf_fmu.detector.learned_with`), every record (the learned one at
the top level and the commissioned one beside it), every method of :mod:`feekf_fmu.methods`,
every statistics column (:attr:`feekf_fmu.signature.RunningStats.COLUMNS`) and every signal's
length. Each file has one fault; each build, through its real FMU (fmpy), must refuse it at
initialisation with fmi2Error and a message naming the file, of the same class as the other
build's (the phrase after the file's name), and naming the parameter where a learned-with
parameter is at fault. A valid file of the same construction must load in both.

The native build also refuses files longer than the 30 000 indices it holds, which the Python
build reads (tests/test_native_detector.py); that limit is not part of the format.
"""
from __future__ import annotations

import copy
import json
import math

import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector
from feekf_fmu.signature import FORMAT_NAME, FORMAT_VERSION, RunningStats, SignatureSet
from system.detector_host import DetectorHost
from system.fmu_host import FmuError
from feekf_fmu.methods import NAMES


N_INDICES = 40  # a short signature: the loaders' checks do not depend on its length

#: the message classes: the phrase that follows the file's name in both builds' messages
CLASSES = ("is not readable JSON", "is not a " + FORMAT_NAME + " file", "has format_version",
           "has no parameters record", "was learned with other parameters", "is corrupt")


def valid_record() -> dict:
    """A valid file's JSON: n_min closings of synthetic statistics, learned with the FMU's
    default parameters, then a few closings that move the learned curves only (so that the
    learned and the commissioned records differ)."""
    sig = SignatureSet(Detector().learned_with)
    for j in range(params.N_MIN + 3):
        traces = {name: [1.0 + 0.01 * j * (i % 5) + i for i in range(N_INDICES)]
                  for name in NAMES}
        within = {name: [0.1 + 0.001 * i for i in range(N_INDICES)] for name in NAMES}
        sig.add_closing(traces, within, commission=j < params.N_MIN)
    return json.loads(json.dumps(sig.to_json_dict()))


def _records(d):
    """(path prefix, record) of the learned and the commissioned records."""
    return (("", d), ("commissioned.", d["commissioned"]))


def corpus() -> dict:
    """Every bad file: name -> (JSON text, expected class, a word the messages must hold)."""
    good = valid_record()
    cases = {}

    def case(name, change, cls, word=None):
        """A file of `good` changed in place by `change` (its return value is ignored)."""
        d = copy.deepcopy(good)
        change(d)
        cases[name] = (json.dumps(d), cls, word)

    def text_case(name, text, cls):
        cases[name] = (text, cls, None)

    corrupt, other = "is corrupt", "was learned with other parameters"
    # --- the file and its header
    text_case("empty", "", "is not readable JSON")
    text_case("truncated", json.dumps(good)[:-1], "is not readable JSON")
    text_case("a list", "[1, 2]", CLASSES[1])
    case("format missing", lambda d: d.pop("format"), CLASSES[1])
    case("format other", lambda d: d.update(format="x"), CLASSES[1])
    for version in (None, FORMAT_VERSION - 1, FORMAT_VERSION + 1, str(FORMAT_VERSION)):
        case(f"format_version {version!r}", lambda d, v=version: d.update(format_version=v)
             if v is not None else d.pop("format_version"), "has format_version")
    case("parameters missing", lambda d: d.pop("parameters"), "has no parameters record")
    case("parameters not an object", lambda d: d.update(parameters=[1]),
         "has no parameters record")
    # --- every learned-with parameter: missing, another value, not a number, not finite
    for key, value in Detector().learned_with.items():
        case(f"{key} missing", lambda d, k=key: d["parameters"].pop(k), other, key)
        if isinstance(value, bool):
            case(f"{key} flipped", lambda d, k=key: d["parameters"].update({k: not d["parameters"][k]}),
                 other, key)
            case(f"{key} a number", lambda d, k=key: d["parameters"].update({k: 1}), other, key)
        elif isinstance(value, list):
            case(f"{key} other", lambda d, k=key: d["parameters"][k].__setitem__(0, 1.5 * d["parameters"][k][0]),
                 other, key)
            case(f"{key} shorter", lambda d, k=key: d["parameters"][k].pop(), other, key)
            case(f"{key} a string inside", lambda d, k=key: d["parameters"][k].__setitem__(
                0, str(d["parameters"][k][0])), other, key)
            case(f"{key} a number", lambda d, k=key: d["parameters"].update({k: d["parameters"][k][0]}),
                 other, key)
        else:
            case(f"{key} other", lambda d, k=key: d["parameters"].update({k: 1.5 * d["parameters"][k]}),
                 other, key)
            case(f"{key} a string", lambda d, k=key: d["parameters"].update({k: str(d["parameters"][k])}),
                 other, key)
            case(f"{key} Infinity", lambda d, k=key: d["parameters"].update({k: math.inf}),
                 other, key)
            case(f"{key} a Boolean", lambda d, k=key: d["parameters"].update({k: True}), other, key)
    # --- each record: its closings count, its signals, every column of every method
    case("commissioned missing", lambda d: d.pop("commissioned"), corrupt)
    case("commissioned not an object", lambda d: d.update(commissioned=[]), corrupt)
    for where, _ in _records(good):
        def record(d, w=where):
            return d if not w else d["commissioned"]
        for bad in (None, -1, "15", True, math.nan, 3e9):
            case(f"{where}n_closings {bad!r}", lambda d, b=bad, r=record: r(d).update(n_closings=b)
                 if b is not None else r(d).pop("n_closings"), corrupt)
        case(f"{where}signals missing", lambda d, r=record: r(d).pop("signals"), corrupt)
        case(f"{where}signals not an object", lambda d, r=record: r(d).update(signals=[]), corrupt)
        for name in NAMES:
            sig = lambda d, r=record, n=name: r(d)["signals"][n]  # noqa: E731
            case(f"{where}{name} missing", lambda d, r=record, n=name: r(d)["signals"].pop(n),
                 corrupt)
            case(f"{where}{name} not an object",
                 lambda d, r=record, n=name: r(d)["signals"].update({n: [1.0]}), corrupt)
            case(f"{where}{name} shorter (every column)",  # the signal's length against the others
                 lambda d, s=sig: [s(d)[c].pop() for c in RunningStats.COLUMNS], corrupt)
            for column in RunningStats.COLUMNS:
                col = lambda d, s=sig, c=column: s(d)[c]  # noqa: E731
                case(f"{where}{name}.{column} missing", lambda d, s=sig, c=column: s(d).pop(c),
                     corrupt)
                case(f"{where}{name}.{column} not a list",
                     lambda d, s=sig, c=column: s(d).update({c: 1.0}), corrupt)
                case(f"{where}{name}.{column} shorter", lambda d, c=col: c(d).pop(), corrupt)
                for label, bad in (("NaN", math.nan), ("Infinity", math.inf), ("a string", "1.0"),
                                   ("a Boolean", True), ("null", None)):
                    case(f"{where}{name}.{column} {label}",
                         lambda d, c=col, b=bad: c(d).__setitem__(3, b), corrupt)
                if column in ("W", "V2", "within"):
                    case(f"{where}{name}.{column} negative",
                         lambda d, c=col: c(d).__setitem__(3, -1.0), corrupt)
    case("commissioned shorter than learned (every signal)",
         lambda d: [d["commissioned"]["signals"][n][c].pop() for n in NAMES
                    for c in RunningStats.COLUMNS], corrupt)
    return cases


CORPUS = corpus()


def message_class(message: str) -> str:
    """The class of a loader's message: the first of CLASSES it holds."""
    return next((c for c in CLASSES if c in message), f"(no class: {message})")


@pytest.fixture(scope="module")
def hosts(detector_fmu, native_fmu):
    """One instance of each build, reused: a refused initialisation leaves it usable."""
    with DetectorHost(detector_fmu, "corpus-python") as python, \
            DetectorHost(native_fmu, "corpus-native") as native:
        yield {"python": python, "native": native}


def _refusal(host, path) -> str:
    """The Error message of `host` initialising in detect mode on `path` (the test fails if the
    file loads)."""
    with pytest.raises(FmuError) as error:
        host.start(mode=params.MODE_DETECT, signature_file=str(path))
    assert host.messages[-1][0] == "Error"  # fmi2Error, not fmi2Fatal
    return str(error.value)


def test_the_valid_file_of_the_corpus_loads_in_both_builds(hosts, tmp_path):
    path = tmp_path / "valid.json"
    path.write_text(json.dumps(valid_record()))
    for build, host in hosts.items():
        host.start(mode=params.MODE_DETECT, signature_file=str(path))
        assert host.get("n_closings") == params.N_MIN + 3, build


def test_the_corpus_covers_every_parameter_column_and_signal():
    names = " ".join(CORPUS)
    for key in Detector().learned_with:
        assert f"{key} missing" in names
    for where in ("", "commissioned."):
        for name in NAMES:
            assert f"{where}{name} shorter (every column)" in CORPUS
            for column in RunningStats.COLUMNS:
                assert f"{where}{name}.{column} NaN" in CORPUS


@pytest.mark.parametrize("case", list(CORPUS))
def test_both_builds_refuse_the_bad_file_with_the_same_class(hosts, tmp_path, case):
    text, expected, word = CORPUS[case]
    path = tmp_path / "bad.json"
    path.write_text(text)
    messages = {build: _refusal(host, path) for build, host in hosts.items()}
    for build, message in messages.items():
        assert str(path) in message, (build, message)
        assert message_class(message) == expected, (build, message)
        if word:
            assert word in message.split("other parameters")[-1], (build, message)
