"""feekf_fmu/signature.py without an FMU: fast enough to run once per planted mutant.

The corpus of bad signature files (tests/test_signature_corpus.py) through the Python loader
alone, and the statistics, the debouncer and the file's writing at their edges. bench/mutation.py
runs these (with the FMU-free tests of test_detector_signature.py and test_signature_store.py)
for every mutant of the module.
"""
from __future__ import annotations

import json
import math

import pytest

from feekf_fmu.signature import SignatureError, SignatureSet
from test_signature_corpus import CORPUS, N_INDICES, message_class, valid_record


def _load(path, expected=None):
    from feekf_fmu.detector import Detector

    return SignatureSet.load(str(path), expected or Detector().learned_with, 1.0)


def test_the_valid_corpus_file_loads_in_python_with_both_records(tmp_path):
    path = tmp_path / "valid.json"
    good = valid_record()
    path.write_text(json.dumps(good))
    sig = _load(path)
    assert sig.n_closings == good["n_closings"]
    assert sig.commissioned.n_closings == good["commissioned"]["n_closings"]
    for name, signal in good["signals"].items():
        assert sig.stats[name].to_dict() == signal
        assert sig.commissioned.stats[name].to_dict() == good["commissioned"]["signals"][name]
        assert len(sig.stats[name]) == N_INDICES


@pytest.mark.parametrize("case", list(CORPUS))
def test_the_python_loader_refuses_every_bad_file_of_the_corpus_with_its_class(tmp_path, case):
    text, expected, word = CORPUS[case]
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(SignatureError) as error:
        _load(path)
    message = str(error.value)
    assert str(path) in message
    assert message_class(message) == expected, message
    if word:
        assert word in message.split("other parameters")[-1], message


def test_a_missing_file_is_named_as_missing(tmp_path):
    path = tmp_path / "nothing.json"
    with pytest.raises(SignatureError, match="does not exist") as error:
        _load(path)
    assert repr(str(path)) in str(error.value)


def test_n_closings_is_truncated_and_bounded_at_two_billion(tmp_path):
    good = valid_record()
    for value, expected in ((2e9, 2_000_000_000), (17.9, 17), (0, 0)):
        good["n_closings"] = value
        path = tmp_path / "sig.json"
        path.write_text(json.dumps(good))
        assert _load(path).n_closings == expected
    good["n_closings"] = math.nextafter(2e9, math.inf)
    path.write_text(json.dumps(good))
    with pytest.raises(SignatureError, match="n_closings is not an integer"):
        _load(path)


# ------------------------------------------------------------------ the messages of a bad file

#: corpus case -> what its message says after "is corrupt: " (both records, every check)
CORRUPT_DETAILS = {
    "commissioned missing": "commissioned record missing or not an object",
    "n_closings None": "n_closings missing or not a number",
    "commissioned.n_closings None": "commissioned n_closings missing or not a number",
    "n_closings -1": "n_closings < 0",
    "commissioned.n_closings 3000000000.0": "commissioned n_closings is not an integer",
    "signals missing": "no signals object",
    "commissioned.signals missing": "no commissioned signals object",
    "feekf missing": "no signal feekf",
    "commissioned.force missing": "no commissioned signal force",
    "motor not an object": "a signal is not an object",
    "inertial.S missing": "a signal has no S",
    "feekf.W not a list": "W is not a list",
    "feekf.mean a string": "mean holds a value that is not a number",
    "force.within shorter": "arrays W, V2, mean, S, within have different lengths",
    "feekf.V2 NaN": "non-finite value in the statistics",
    "motor.W negative": "negative weight or variance in the statistics",
    "inertial.V2 negative": "negative weight or variance in the statistics",
    "feekf.within negative": "negative weight or variance in the statistics",
    "force shorter (every column)": "signals of different lengths",
    "commissioned.motor shorter (every column)": "commissioned signals of different lengths",
    "commissioned shorter than learned (every signal)":
        "commissioned and learned signals of different lengths",
}


@pytest.mark.parametrize("case", list(CORRUPT_DETAILS))
def test_a_corrupt_file_says_which_record_and_which_check(tmp_path, case):
    path = tmp_path / "bad.json"
    path.write_text(CORPUS[case][0])
    with pytest.raises(SignatureError) as error:
        _load(path)
    assert str(error.value) == f"signature file {str(path)!r} is corrupt: {CORRUPT_DETAILS[case]}"


def test_every_mismatched_parameter_is_named_in_order(tmp_path):
    from feekf_fmu.signature import mismatched_parameters

    expected = {"a": 1.0, "b": 2.0, "c": [1.0, 2.0], "d": True, "e": "x"}
    stored = {"b": 2.5, "c": [1.0, 2.0], "d": True, "e": "y"}
    assert mismatched_parameters(stored, expected) == [
        "a missing (expected 1.0)", "b=2.5 (expected 2.0)", "e='y' (expected 'x')"]
    assert mismatched_parameters({**stored, "a": 1.0, "b": 2.0, "e": "x"}, expected) == []
    # the default tolerance is relative 1e-9; a looser one is the caller's
    near = {**expected, "b": 2.0 * (1 + 1e-6)}
    assert mismatched_parameters(near, expected) == ["b=2.000002 (expected 2.0)"]
    assert mismatched_parameters(near, expected, rel_tol=1e-3) == []


def test_the_loader_applies_its_tolerance_and_names_every_mismatch(tmp_path):
    good = valid_record()
    path = tmp_path / "sig.json"
    K_t, tau = good["parameters"]["K_t"], good["parameters"]["tau"]
    good["parameters"].update(K_t=K_t * 1.01, tau=tau * 1.01)
    path.write_text(json.dumps(good))
    with pytest.raises(SignatureError) as error:
        _load(path)
    assert str(error.value).endswith(
        f"learned with other parameters: K_t={K_t * 1.01!r} (expected {K_t!r}); "
        f"tau={tau * 1.01!r} (expected {tau!r})")
    from feekf_fmu.detector import Detector

    sig = SignatureSet.load(str(path), Detector().learned_with, 0.9, rel_tol=0.05)
    assert sig.forgetting == 0.9 and sig.commissioned.forgetting == 0.9
    assert all(st.forgetting == 0.9 for st in sig.stats.values())


def test_a_weight_of_zero_loads_it_is_an_index_no_closing_visited(tmp_path):
    good = valid_record()
    for record in (good, good["commissioned"]):
        for signal in record["signals"].values():
            signal["W"][3] = signal["V2"][3] = 0.0
    path = tmp_path / "sig.json"
    path.write_text(json.dumps(good))
    sig = _load(path)
    assert math.isnan(sig.stats["feekf"].mean_curve()[3])
    assert sig.stats["feekf"].effective_count(3) == 0.0


# ------------------------------------------------------------------ the running statistics

NAN = float("nan")


def _same(a, b) -> bool:
    """Lists of equal floats, NaN where the other has NaN."""
    return len(a) == len(b) and all((x != x and y != y) or x == y for x, y in zip(a, b))


def test_forgetting_is_one_by_default_and_must_be_in_zero_one():
    from feekf_fmu.signature import RunningStats

    assert RunningStats().forgetting == 1.0
    assert RunningStats(1e-9).forgetting == 1e-9 and RunningStats(1.0).forgetting == 1.0
    for bad in (0.0, -0.5, 1.0 + 1e-12, 1.5, NAN):
        with pytest.raises(ValueError, match=r"^forgetting factor must be in \(0, 1\]$"):
            RunningStats(bad)


def test_an_index_first_skipped_starts_empty_and_a_skipped_one_keeps_its_statistics():
    from feekf_fmu.signature import RunningStats

    rs = RunningStats()
    rs.add_closing([1.0, NAN, 3.0], within=[0.5, 7.0, 0.25])
    assert rs.to_dict() == {"W": [1.0, 0.0, 1.0], "V2": [1.0, 0.0, 1.0], "mean": [1.0, 0.0, 3.0],
                            "S": [0.0, 0.0, 0.0], "within": [0.5, 0.0, 0.25]}
    assert rs.mean_curve()[0] == 1.0 and math.isnan(rs.mean_curve()[1])
    rs.add_closing([NAN, 2.0, 5.0], within=[9.0, 1.0, 0.75])  # NaN first: the rest still merges
    assert rs.to_dict() == {"W": [1.0, 1.0, 2.0], "V2": [1.0, 1.0, 2.0], "mean": [1.0, 2.0, 4.0],
                            "S": [0.0, 0.0, 2.0], "within": [0.5, 1.0, 0.5]}


def test_the_within_index_variance_is_the_weighted_mean_of_the_closings():
    from feekf_fmu.signature import RunningStats

    lam = 0.5
    rs = RunningStats(lam)
    for v in (1.0, 3.0, 2.0):
        rs.add_closing([0.0], within=[v])
    weights = [lam ** 2, lam, 1.0]
    assert rs.within[0] == pytest.approx(sum(w * v for w, v in zip(weights, (1.0, 3.0, 2.0)))
                                         / sum(weights), rel=1e-15)
    assert rs.var(0) == pytest.approx(rs.within[0], rel=1e-15)  # equal means: within alone


def test_var_and_std_add_the_closings_spread_to_the_within_variance():
    from feekf_fmu.signature import RunningStats

    rs = RunningStats()
    for x in (1.0, 3.0):
        rs.add_closing([x], within=[0.5])
    assert rs.var(0) == 2.0 + 0.5 and rs.std(0) == math.sqrt(2.5)
    one = RunningStats()
    one.add_closing([1.0, 2.0])
    assert all(math.isnan(one.var(k)) and math.isnan(one.std(k)) for k in (0, 1, 2, 5))


def test_statistics_read_from_a_file_with_a_weight_below_one_still_have_a_variance():
    """W in (0, 1) is not what merging gives (W >= 1 once visited), but a file may hold it."""
    from feekf_fmu.signature import RunningStats

    rs = RunningStats.from_dict({"W": [0.5, 0.0], "V2": [0.1, 0.0], "mean": [1.0, 0.0],
                                 "S": [0.3, 0.0], "within": [0.2, 0.0]}, 1.0)
    assert rs.var(0) == pytest.approx(0.3 / (0.5 - 0.1 / 0.5) + 0.2, rel=1e-15)
    assert math.isnan(rs.var(1)) and math.isnan(rs.std(1))
    assert rs.effective_count(0) == pytest.approx(0.25 / 0.1) and rs.effective_count(1) == 0.0


def test_the_effective_count_is_zero_outside_the_signature_and_n_inside():
    from feekf_fmu.signature import RunningStats

    rs = RunningStats()
    for _ in range(3):
        rs.add_closing([1.0, NAN])
    assert rs.effective_count(0) == 3.0
    assert rs.effective_count(1) == 0.0 and rs.effective_count(2) == 0.0
    assert rs.effective_count(99) == 0.0


def _pooled_reference(var, window, parts):
    """The pooled std by its definition: the mean of the defined variances of k-window..k+window
    within k's part."""
    n = len(var)
    starts = sorted(set(parts) | {n})
    out = []
    for k in range(n):
        lo_part = max(s for s in starts if s <= k)
        hi_part = min([s for s in starts if s > k] + [n])
        near = [v for j, v in enumerate(var) if max(lo_part, k - window) <= j
                < min(hi_part, k + window + 1) and v == v]
        out.append(math.sqrt(sum(near) / len(near)) if var[k] == var[k] else NAN)
    return out


@pytest.mark.parametrize("window", [1, 2, 4])
@pytest.mark.parametrize("parts", [(0,), (0, 3), (0, 3, 7), (0, 4, 5, 9), (0, 6, 20)])
def test_the_pooled_std_averages_within_its_part_only(window, parts):
    import random

    from feekf_fmu.signature import RunningStats

    rng = random.Random(window * 31 + len(parts))
    rs = RunningStats()
    for _ in range(4):
        rs.add_closing([NAN if k in (2, 8) else rng.gauss(0.0, 1.0 + k) for k in range(12)])
    var = [rs.var(k) for k in range(12)]
    got = rs.pooled_std(window, parts)
    want = _pooled_reference(var, window, parts)
    assert len(got) == 12
    for g, w in zip(got, want):
        assert (math.isnan(g) and math.isnan(w)) or g == pytest.approx(w, rel=1e-12)
    assert all(isinstance(g, float) for g in got)


def test_the_pooled_std_defaults_to_the_plain_std_and_keeps_tiny_variances():
    from feekf_fmu.signature import RunningStats

    rs = RunningStats()
    for x in (1e-12, 3e-12, 2e-12):  # variances of 1e-24: lost if summed onto an offset of 1
        rs.add_closing([x, 2 * x, x])
    plain = [rs.std(k) for k in range(3)]
    assert rs.pooled_std() == plain
    assert rs.pooled_std(1) == pytest.approx(
        [math.sqrt((rs.var(0) + rs.var(1)) / 2), math.sqrt(sum(map(rs.var, range(3))) / 3),
         math.sqrt((rs.var(1) + rs.var(2)) / 2)], rel=1e-12)


def test_the_threshold_curve_is_mean_plus_k_pooled_std_and_nan_without_one():
    from feekf_fmu.signature import RunningStats

    rs = RunningStats()
    for j in range(5):
        rs.add_closing([1.0 + j, 10.0 - j * j, 5.0 if j else NAN, 2.0, 3.0 * j])
    rs.add_closing([1.0, 2.0, NAN, NAN, NAN, 4.0])  # index 5: one closing, no std
    for window, parts in ((0, (0,)), (1, (0,)), (1, (0, 2)), (2, (0, 3))):
        std = rs.pooled_std(window, parts)
        want = [m + 2.5 * s for m, s in zip(rs.mean, std)]
        got = rs.threshold_curve(2.5, window, parts)
        assert len(got) == 6
        for g, w in zip(got, want):
            assert (math.isnan(g) and math.isnan(w)) or g == w
        assert math.isnan(got[5])
    assert _same(rs.threshold_curve(2.5),
                 [m + 2.5 * s for m, s in zip(rs.mean, rs.pooled_std())])


def test_debounce_one_flags_on_the_first_sample_and_below_one_is_refused():
    from feekf_fmu.signature import Debouncer

    d = Debouncer(1)
    assert d.flag is False and d.count == 0
    assert d.step(True) is True and d.flag is True
    for bad in (0, -3):
        with pytest.raises(ValueError, match="^debounce N must be >= 1$"):
            Debouncer(bad)


# ------------------------------------------------------------------ the set and its file

def _learned_with():
    from feekf_fmu.detector import Detector

    return Detector().learned_with


def _traces(value: float, n: int = 4) -> dict:
    from feekf_fmu.methods import METHODS

    return {m.name: [value + k for k in range(n)] for m in METHODS}


def test_the_commissioned_curves_share_the_forgetting_and_hold_no_third_record():
    sig = SignatureSet(_learned_with(), 0.5)
    assert sig.forgetting == 0.5 and sig.commissioned.forgetting == 0.5
    assert all(st.forgetting == 0.5 for st in sig.commissioned.stats.values())
    assert sig.commissioned.commissioned is None
    assert SignatureSet(_learned_with(), commissioned=False).commissioned is None


def test_a_learn_closing_enters_both_records_with_its_within_variances():
    sig = SignatureSet(_learned_with())
    within = {name: [0.5] * 4 for name in _traces(0.0)}
    sig.add_closing(_traces(1.0), within)  # commission is the default
    for record in (sig, sig.commissioned):
        assert record.n_closings == 1
        for st in record.stats.values():
            assert st.mean == [1.0, 2.0, 3.0, 4.0] and st.within == [0.5] * 4
    assert sig.commissioned_is_learned()


def test_an_update_closing_moves_only_the_learned_curves_and_grows_the_commissioned():
    sig = SignatureSet(_learned_with())
    sig.add_closing(_traces(1.0, 3))
    assert sig.commissioned_is_learned()
    sig.add_closing(_traces(3.0, 5), commission=False)
    assert not sig.commissioned_is_learned()
    assert sig.n_closings == 2 and sig.commissioned.n_closings == 1
    for name, st in sig.commissioned.stats.items():
        assert st.mean == [1.0, 2.0, 3.0, 0.0, 0.0] and st.W == [1.0, 1.0, 1.0, 0.0, 0.0]
        assert sig.stats[name].mean == [2.0, 3.0, 4.0, 6.0, 7.0]


def test_learned_curves_equal_to_the_commissioned_need_the_same_closings_count():
    sig = SignatureSet(_learned_with())
    sig.add_closing(_traces(1.0))
    sig.n_closings += 1  # the same curves, another count
    assert not sig.commissioned_is_learned()
    sig.n_closings -= 1
    sig.stats["force"].S[2] = 0.125  # one value of one column of one method
    assert not sig.commissioned_is_learned()
    assert SignatureSet(_learned_with(), commissioned=False).commissioned_is_learned()


def test_the_file_is_compact_json_of_every_key(tmp_path):
    from feekf_fmu import __version__

    sig = SignatureSet(_learned_with(), 0.75)
    sig.add_closing(_traces(1.0))
    path = tmp_path / "sig.json"
    sig.save(str(path))
    text = path.read_text()
    assert ", " not in text and ": " not in text  # separators (",", ":")
    d = json.loads(text)
    assert list(d) == ["format", "format_version", "created_by", "parameters", "forgetting",
                       "n_closings", "signals", "commissioned"]
    assert d["created_by"] == f"feekf_fmu {__version__}" and d["forgetting"] == 0.75


def test_statistics_that_are_not_finite_are_not_written_and_the_old_file_stays(tmp_path):
    path = tmp_path / "sig.json"
    good = SignatureSet(_learned_with())
    good.add_closing(_traces(1.0))
    good.save(str(path))
    before = path.read_bytes()
    bad = SignatureSet(_learned_with())
    bad.add_closing(_traces(1.0))
    bad.stats["motor"].mean[1] = math.inf
    with pytest.raises(ValueError):
        bad.save(str(path))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["sig.json"]  # the temporary file removed


def test_the_file_is_written_beside_itself_under_a_hidden_temporary_name(tmp_path, monkeypatch):
    import os

    replaced = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (replaced.append((a, b)), real(a, b)))
    sig = SignatureSet(_learned_with())
    sig.add_closing(_traces(1.0))
    (tmp_path / "f").mkdir()
    monkeypatch.chdir(tmp_path)
    sig.save(os.path.join("f", "sig.json"))
    (tmp, target), = replaced
    assert target == str(tmp_path / "f" / "sig.json")
    assert os.path.dirname(tmp) == str(tmp_path / "f")
    name = os.path.basename(tmp)
    assert name.startswith(".sig_") and name.endswith(".tmp") and len(name) == 5 + 12 + 4


def test_the_file_has_mode_0666_less_the_umask(tmp_path):
    import os

    sig = SignatureSet(_learned_with())
    sig.add_closing(_traces(1.0))
    for umask, mode in ((0o027, 0o640), (0, 0o666)):
        mask = os.umask(umask)
        try:
            sig.save(str(tmp_path / "sig.json"))
        finally:
            os.umask(mask)
        assert (tmp_path / "sig.json").stat().st_mode & 0o777 == mode
        (tmp_path / "sig.json").unlink()


def test_a_folder_that_cannot_be_made_is_named_with_the_reason(tmp_path):
    import errno

    (tmp_path / "a_file").write_text("")
    sig = SignatureSet(_learned_with())
    with pytest.raises(OSError) as error:
        sig.save(str(tmp_path / "a_file" / "new" / "sig.json"))
    assert str(error.value) == (f"cannot create folder {str(tmp_path / 'a_file' / 'new')!r}: "
                                "Not a directory")
    assert error.value.errno == errno.ENOTDIR


def test_a_temporary_name_taken_is_skipped_and_never_opened(tmp_path, monkeypatch):
    import os

    from feekf_fmu import signature

    draws = iter([b"\x00" * 6, b"\x00" * 6, b"\x01" * 6])
    monkeypatch.setattr(os, "urandom", lambda n: next(draws))
    taken = tmp_path / ".sig_000000000000.tmp"
    taken.write_text("another writer's")
    fd, name = signature._create_exclusive(str(tmp_path), ".sig_", ".tmp")
    os.close(fd)
    assert name == str(tmp_path / ".sig_010101010101.tmp")
    assert taken.read_text() == "another writer's"
    monkeypatch.setattr(os, "urandom", lambda n: b"\x00" * 6)
    with pytest.raises(FileExistsError, match=f"^no free temporary name in {tmp_path}$"):
        signature._create_exclusive(str(tmp_path), ".sig_", ".tmp")


# ------------------------------------------------------------------ the temporary file

@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    return tmp_path


def test_without_a_signature_file_the_path_is_in_a_private_folder_of_the_user(private_tmp):
    import os

    from feekf_fmu.signature import TEMPORARY_NAME, temporary_signature_path

    folder = private_tmp / f"feekf-{os.getuid()}"
    assert temporary_signature_path() == str(folder / TEMPORARY_NAME)
    assert folder.stat().st_mode & 0o777 == 0o700
    assert temporary_signature_path() == str(folder / TEMPORARY_NAME)  # made once, then reused


@pytest.mark.parametrize("what", ["open to others", "a file", "a link", "another user's"])
def test_a_temporary_folder_not_private_to_the_user_is_refused(private_tmp, what):
    import os

    from feekf_fmu.signature import temporary_signature_path

    folder = private_tmp / f"feekf-{os.getuid()}"
    if what == "open to others":
        folder.mkdir(0o700)
        folder.chmod(0o750)
    elif what == "a file":
        folder.write_text("")
        folder.chmod(0o600)
    elif what == "a link":
        (private_tmp / "elsewhere").mkdir(0o700)
        folder.symlink_to(private_tmp / "elsewhere")
    else:
        if os.getuid() != 0:
            pytest.skip("only root can give a folder to another user")
        folder.mkdir(0o700)
        os.chown(folder, 4321, -1)
    with pytest.raises(PermissionError, match=f"^{folder} is not a private folder of this user$"):
        temporary_signature_path()


def test_without_user_ids_the_temporary_folder_is_feekf(private_tmp, monkeypatch):
    import os

    from feekf_fmu.signature import TEMPORARY_NAME, temporary_signature_path

    monkeypatch.delattr(os, "getuid")
    assert temporary_signature_path() == str(private_tmp / "feekf" / TEMPORARY_NAME)


def test_a_json_record_is_checked_as_a_file_is_and_named_by_its_source():
    good = valid_record()
    expected = good["parameters"]
    sig = SignatureSet.from_json_dict(good, expected, 1.0)
    assert sig.n_closings == good["n_closings"]
    near = {**expected, "K_t": expected["K_t"] * (1 + 1e-6)}
    with pytest.raises(SignatureError, match=r"^signature was learned with other parameters: K_t="):
        SignatureSet.from_json_dict(good, near, 1.0)
    assert SignatureSet.from_json_dict(good, near, 1.0, rel_tol=1e-3).n_closings == sig.n_closings
    with pytest.raises(SignatureError, match="^signature is corrupt: no signals object$"):
        SignatureSet.from_json_dict({**good, "signals": None}, expected, 1.0)
    with pytest.raises(SignatureError, match="^a state is not a feekf-signature file$"):
        SignatureSet.from_json_dict({}, expected, 1.0, source="a state")


def test_a_window_of_zero_is_the_plain_std_to_the_last_bit():
    """Not a difference of running sums: a huge variance beside a small one keeps the small."""
    from feekf_fmu.signature import RunningStats

    rs = RunningStats()
    for x in (0.0, 2e10):
        rs.add_closing([x, x * 1e-10, x])
    plain = [rs.std(k) for k in range(3)]
    assert plain[1] == math.sqrt(2.0)
    assert rs.pooled_std(0) == plain and rs.pooled_std(0, (0, 1)) == plain


def test_weights_that_leave_no_spread_above_1e_12_give_no_variance():
    """W - V2 / W is the weights' degrees of freedom (0 for one closing): at most 1e-12, none."""
    from feekf_fmu.signature import RunningStats

    rs = RunningStats.from_dict({"W": [1e-12, 2e-12], "V2": [0.0, 0.0], "mean": [1.0, 1.0],
                                 "S": [1e-30, 1e-30], "within": [0.0, 0.0]}, 1.0)
    assert math.isnan(rs.var(0))
    assert rs.var(1) == pytest.approx(1e-30 / 2e-12)
