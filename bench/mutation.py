"""Mutation testing of the Python safety path with mutmut: how many planted bugs the tests kill.

    python bench/mutation.py                          # the modules of MODULES, ~1-10 min each
    python bench/mutation.py --modules system/en12453.py   # one; the others' rows are kept
    python bench/mutation.py --no-record              # print the table, leave docs/ alone
    python bench/mutation.py --render                 # the kept runs' table again, no run

mutmut (``pip install '.[mutation]'``) mutates one function at a time (a comparison flipped, a
constant changed, a string emptied, ...) and runs the tests that reach it; a mutant the tests
pass is a *survivor*. For each module of :data:`MODULES` this script copies the repository's
files (``git ls-files``) to a temporary folder, writes a ``[tool.mutmut]`` section that mutates
that module only and runs its targeted tests (the table's, chosen to need no FMU where the
module allows: a whole-suite run per mutant is hours), runs ``mutmut run`` there on one worker
and reads ``mutmut results``. The score is the killed mutants over all mutants less those
:data:`EQUIVALENT` lists (a mutant no test can tell from the original, with the reason); every
other survivor is listed. Each module's last run (its mutants' statuses, the diffs of those not
killed, its wall time, revision and day) is kept in ``docs/generated/mutation_runs.json``; the
table of every module run so far is written to ``docs/generated/mutation_score.md`` (included by
docs/testing.md), each row dated: the score moves with the tests and with mutmut's operators.

The project's own ``[tool.mutmut]`` (pyproject.toml) is the full configuration, for a run of
``mutmut run`` from the repository's root over every module of the safety path with their whole
tests (hours on two cores; not in CI).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from common import copy_repository  # noqa: E402
from system.docs import measured_on, revision, write_generated  # noqa: E402

#: module -> (the pytest arguments of its targeted tests, FMU-free; whether only the lines those
#: tests cover are mutated: a module whose rest runs FMUs, reached by the whole suite only)
MODULES = {
    "system/en12453.py": (["tests/test_en12453.py", "tests/test_en12453_edges.py",
                           "tests/test_study_contracts.py", "-k", "not ssp"], False),
    "system/envelope.py": (["tests/test_envelope.py", "tests/test_envelope_edges.py",
                            "tests/test_study_contracts.py", "-k",
                            "not ssp and not written_profile and not ideal_stop and not bad_plant "
                            "and not very_closed_loop"], True),
    "feekf_fmu/signature.py": (["tests/test_mutation_signature.py"] + [
        f"tests/test_detector_signature.py::test_{name}" for name in (
            "per_sample_mean_and_std_equal_numpy_over_closings",
            "closings_of_different_lengths_extend_the_signature",
            "forgetting_gives_exponentially_weighted_mean_and_variance",
            "forgetting_follows_a_drift_that_equal_weights_lag_behind",
            "pooled_std_averages_the_variance_over_neighbouring_samples",
            "debounce_needs_N_consecutive_samples_over_the_threshold",
            "signature_file_round_trip_is_exact",
            "bad_signature_file_names_the_file_and_the_problem")] + [
        f"tests/test_signature_store.py::test_{name}" for name in (
            "corrupt_or_truncated_file_is_refused_naming_file_and_problem",
            "file_learned_with_other_parameters_is_refused_naming_the_parameter")], False),
    # the writer; its runners run FMUs in three hosts (tests/test_ssp.py, the whole suite)
    "system/ssp.py": (["tests/test_mutation_ssp.py"], True),
    # on a synthetic gate; record_closings runs the plant FMU (tests/test_calibrate.py)
    "system/calibrate.py": (["tests/test_mutation_calibrate.py"], True),
}

#: Surviving mutants no test can tell from the original: mutmut's name -> why.
EQUIVALENT = {
    "system.en12453.x_force_figures__mutmut_25":
        'float("NAN") is NaN as float("nan") is: the same value.',
    "system.en12453.x__mean__mutmut_3":
        "without the NaN guard np.mean of figures with a NaN is NaN all the same; the guard only "
        "says so.",
    "system.en12453.x_point_label__mutmut_9":
        "< or <= the tolerance: no double gap is exactly 1e-6 from a measuring point (their "
        "differences are multiples of the points' ulps, and 1e-6 is none).",
    "system.envelope.x_largest_compliant__mutmut_32":
        "> or >= the largest passing speed: a speed is tried once per point, obstacle and stop, "
        "so no failing row has the passing speed.",
    "system.envelope.x_suggested_profile__mutmut_31":
        "the guard against a too fast plan, given no limits: the planner's plan is within them "
        "at every point (tested point by point), so the guard never fires; "
        "check_profile_speeds itself is tested directly.",
    "system.envelope.x_suggested_profile__mutmut_68":
        "the same guard removed: unreachable while the plan is right, as above.",
    "system.envelope.x_check_profile_speeds__mutmut_7":
        "> or >= the limit times 1 + 1e-9: no profile speed is that product to the last bit.",
    "system.envelope.x_plan_profiles__mutmut_34":
        "the separator of two geometry problems: the second (a creep faster than the cruise) "
        "is one the planner never makes (its creep is at most its cruise speed).",
    "system.envelope.x_plan_profiles__mutmut_57":
        "suggested_profile of no obstacles is (None, []), what the short cut gives.",
    "system.envelope.x_run_envelope__mutmut_1":
        "the progress bar's default: what is shown while it runs, no figure or file.",
    **{f"feekf_fmu.signature.x__create_exclusive__mutmut_{n}":
       "on POSIX os has no O_BINARY: getattr gives the default 0 however it is asked, and "
       "a default of 1 is O_WRONLY, already in the flags." for n in (5, 11, 12, 13)},
    "feekf_fmu.signature.x__create_exclusive__mutmut_15":
        "100 or 101 tries of 2^48 random names before giving up: no writer meets even one "
        "taken name by chance (a taken name is skipped: tested).",
    "feekf_fmu.signature.xǁRunningStatsǁstd__mutmut_4":
        "sqrt of NaN is NaN: the guard only says so.",
    "feekf_fmu.signature.xǁRunningStatsǁpooled_std__mutmut_9":
        "sqrt of NaN is NaN: the guard only says so.",
    "feekf_fmu.signature.xǁRunningStatsǁthreshold_curve__mutmut_3":
        "m + k * NaN is NaN: the guard only says so.",
    "feekf_fmu.signature.xǁRunningStatsǁpooled_std__mutmut_15":
        "the count's prefix sums from 1 instead of 0: only their differences are used, exact "
        "in integers.",
    **{f"feekf_fmu.signature.xǁRunningStatsǁpooled_std__mutmut_{n}":
       "the part's loop bound: at the last part its end is n, and no k reaches n, so the loop "
       "stops there under either bound." for n in (43, 44)},
    "feekf_fmu.signature.xǁSignatureSetǁ__init____mutmut_16":
        "commissioned=None or False inside the commissioned set: both falsy, no third record.",
    "feekf_fmu.signature.xǁSignatureSetǁadd_closing__mutmut_20":
        "< or <= the learned length: a commissioned curve of that length given NaN at every "
        "index keeps every statistic (a NaN index is skipped).",
    "feekf_fmu.signature.xǁSignatureSetǁsave__mutmut_33":
        "allow_nan=None or False: both falsy, json refuses NaN all the same (tested).",
    "feekf_fmu.signature.xǁSignatureSetǁload__mutmut_5":
        'open(path) or open(path, "r"): "r" is the default.',
    "feekf_fmu.signature.x__close__mutmut_32":
        "abs_tol=0.0 is math.isclose's default.",
    "feekf_fmu.signature.x__closings_count__mutmut_1":
        "the default of `where`: its one caller always passes it.",
    **{f"system.ssp.x_generate_ssd__mutmut_{n}":
       "ET.tostring in us-ascii (its default) or utf-8: a non-ASCII value becomes a character "
       "reference, the same document under the UTF-8 declaration for every SSP reader; "
       '"UTF-8" is "utf-8".' for n in (246, 248, 250)},
    **{f"system.ssp.x_build_ssp__mutmut_{n}":
       "the suffix of the temporary file the archive is written to before it replaces the "
       "target: not in the archive or its name." for n in (62, 64, 65, 66)},
    "system.ssp.x_build_ssp__mutmut_72":
        "the archive's default compression: every entry is written from a ZipInfo, whose own "
        "compress_type (stored) zipfile uses instead.",
    **{f"system.ssp.x_build_ssp__mutmut_{n}":
       "ZipInfo's default date is 1980-01-01 00:00:00, the date given." for n in (82, 96)},
    **{f"system.ssp.x_build_ssp__mutmut_{n}":
       "00:00:01 or 00:00:00: zip stores seconds in 2 s steps, both are written as 0 "
       "(the same bytes, tested)." for n in (91, 102)},
    **{f"system.calibrate.xǁCalibrationResultǁplant_toml__mutmut_{n}":
       "the slice the [scenario] table is inserted at: lines[-1:1] and lines[-1:-2] are empty "
       "at the last line, as lines[-1:-1]." for n in (31, 32)},
    "system.calibrate.xǁCalibrationResultǁplant_toml__mutmut_49":
        "str(value).lower() or repr(value) of a number: the same text (the plant's parameters "
        "are numbers and Booleans).",
    **{f"system.calibrate.xǁCalibrationResultǁreport__mutmut_{n}":
       'float("NAN") is NaN as float("nan") is.' for n in (17, 20)},
    "system.calibrate.xǁCalibrationResultǁreport__mutmut_24":
        "the placeholder of a fitted parameter without a unit: every Real plant parameter, the "
        "only ones calibrate fits, has one.",
    **{f"system.calibrate.x_calibrate__mutmut_{n}":
       "the start values' dtype: they are floats, so is the array numpy makes of them."
       for n in (129, 131)},
    **{f"system.calibrate.x_calibrate__mutmut_{n}":
       "|x0| or half the range as the scale of a start (in (0, 1], or of every start with "
       "np.where(None, ...)): the least squares is scale-free (x_scale='jac', a relative "
       "diff_step), the same fit to rounding." for n in (134, 142)},
    **{f"system.calibrate.x_calibrate__mutmut_{n}":
       "another positive scale of a start at 0 ((high - low) * 2, / 3, (high + low) / 2 with "
       "low = 0): the first trial is low plus 1e-9 of the span in the parameter's unit under "
       "any scale (tested), and the least squares is scale-free." for n in (144, 145, 146)},
    "system.calibrate.x_calibrate__mutmut_216":
        "max(n - p, 1) or max(n - p, 2): a recording has at least 100 samples.",
    "system.calibrate.x_calibrate__mutmut_228":
        "the clip of the covariance's diagonal at 0: the diagonal of the inverse of J^T J is "
        "positive for a Jacobian of full rank (one of lower rank raises LinAlgError first).",
    **{f"system.calibrate.x_calibrate__mutmut_{n}":
       "< or <= at the bound's margin: a fitted double exactly at the bound plus 1e-3 of the "
       "span." for n in (251, 252, 259)},
    "system.calibrate.x_calibrate__mutmut_355":
        "< or <= the upper bound: an estimate (a square root of a difference of means) exactly "
        "at it; the lower one is tested at 0, the estimate of a noise-free recording.",
    "system.calibrate.x_calibrate__mutmut_393":
        "<= or < the noise factor times the noise: a residual rms exactly at it.",
    **{f"system.calibrate.x_write_outputs__mutmut_{n}":
       "the suffix of the temporary file each output is written to before it replaces the "
       "target." for n in (30, 32)},
    "system.calibrate.x_plot_fit__mutmut_16":
        "plt.subplots(n, 1, ...) or plt.subplots(n, ...): one column is the default.",
    **{f"system.calibrate.x_plot_fit__mutmut_{n}":
       "the figure's styling (line width, colour, legend place and font size, the backend's "
       "name in another case, the temporary file's suffix): the figure's data, labels, axes "
       "and size are tested." for n in (3, 4, 31, 32, 36, 37, 39, 45, 46, 50, 51, 56, 63, 64,
                                        65, 66, 71, 84)},
}

#: Surviving mutants the fast tests cannot kill but the whole suite reaches: counted as survived,
#: listed with the test that holds them.
NOT_KILLED_HERE = {
    **{f"system.calibrate.x_calibrate__mutmut_{n}":
       "the least squares' tuning (finite-difference step, scaling, tolerances): on the smooth "
       "synthetic gate every setting converges to the same fit; tests/test_calibrate.py's round "
       "trip through GatePlant holds them" for n in (183, 184, 185, 186, 190, 191, 192, 193, 194)},
    "system.calibrate.x_calibrate__mutmut_215":
        "n - p or n + p degrees of freedom: 2 p / n of the variance, 2e-4 of a 1-sigma here, "
        "below what a finite-difference Jacobian resolves",
}

ALSO_COPY = ["fmu_src", "tools", "build_fmu.py", "examples", "docs", "bench"]


def _configure(folder: Path, module: str, tests: list[str], covered_only: bool) -> None:
    """Replaces the copy's [tool.mutmut] by one that mutates `module` (only the lines `tests`
    cover if `covered_only`) and runs `tests`."""
    def toml_list(values):
        return "[" + ", ".join(f'"{v}"' for v in values) + "]"

    pyproject = folder / "pyproject.toml"
    # the section runs to the next table header, a line that starts with "["
    text = re.sub(r"\n\[tool\.mutmut\]\n(?:(?!\[)[^\n]*\n)*", "\n", pyproject.read_text())
    pyproject.write_text(text + "\n[tool.mutmut]\n"
                         f"source_paths = {toml_list(['system', 'feekf_fmu'])}\n"
                         f"only_mutate = {toml_list([module])}\n"
                         f"also_copy = {toml_list(ALSO_COPY)}\n"
                         f"pytest_add_cli_args_test_selection = {toml_list(tests)}\n"
                         'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]\n'
                         f"mutate_only_covered_lines = {'true' if covered_only else 'false'}\n")


def run_module(module: str, tests: list[str], covered_only: bool) -> dict:
    """mutmut on `module` with `tests`: {status: [mutant names]}, and the wall time [s]."""
    with tempfile.TemporaryDirectory(prefix="feekf-mutation-") as folder:
        folder = Path(folder)
        copy_repository(REPO, folder)
        _configure(folder, module, tests, covered_only)
        # the copy's modules, never the repository's: mutmut puts its mutants first on sys.path
        # and removes the working folder, not a PYTHONPATH entry naming the repository
        kept = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                if p and Path(p).resolve() != REPO]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(kept)}
        started = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", "1"],
                             cwd=folder, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - started
        listing = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                                 cwd=folder, env=env, capture_output=True, text=True)
        if listing.returncode != 0 or run.returncode not in (0, 1):
            sys.exit(f"mutmut failed on {module}: {(run.stderr or listing.stderr).strip()[-400:]}")
        results: dict[str, list[str]] = {}
        for line in listing.stdout.splitlines():
            name, _, status = line.strip().rpartition(": ")
            if name:
                results.setdefault(status, []).append(name)
        diffs = {}
        for name in (n for s, names in results.items() if s != "killed" for n in names):
            shown = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=folder,
                                   env=env, capture_output=True, text=True).stdout
            diffs[name] = [l for l in shown.splitlines() if re.match(r"^[-+][^-+]", l)]
    return {"results": results, "wall": round(wall, 1), "diffs": diffs,
            "covered_only": covered_only}


RUNS = REPO / "docs" / "generated" / "mutation_runs.json"
#: the command of the table's provenance line, whatever modules this run took: the table holds
#: every module's kept run (each row names its revision and day), and this command makes them all
COMMAND = "python bench/mutation.py"


def table(runs: dict) -> str:
    """The score table of `runs` (module -> run_module's result, with its "measured" sentence,
    "revision" and "date"), each module with the revision and the day it was run."""
    lines = ["| module | revision, day | mutants | killed | equivalent | survived | no test reached "
             "| score | wall |",
             "|---|---|---|---|---|---|---|---|---|"]
    survivors = []
    for module, run in runs.items():
        r = run["results"]
        total = sum(len(v) for v in r.values())
        killed = len(r.get("killed", [])) + len(r.get("timeout", []))
        alive = [n for s, names in r.items() if s not in ("killed", "timeout") for n in names]
        equivalent = [n for n in alive if n in EQUIVALENT]
        untested = [n for n in r.get("no tests", []) if n not in EQUIVALENT]
        survived = [n for n in alive if n not in EQUIVALENT and n not in untested]
        score = killed / max(total - len(equivalent), 1)
        reach = " (lines its tests cover)" if run["covered_only"] else ""
        lines.append(f"| `{module}`{reach} | {run.get('revision', '?')}, {run.get('date', '?')} | "
                     f"{total} | {killed} | {len(equivalent)} | {len(survived)} | "
                     f"{len(untested)} | {score:.1%} | {run['wall']:.0f} s |")
        for name in alive:
            why = EQUIVALENT.get(name) or (f"**not killed** here: {NOT_KILLED_HERE[name]}."
                                           if name in NOT_KILLED_HERE else
                                           "**not killed**: add a test")
            change = " / ".join(f"`{d.strip()}`" for d in run["diffs"].get(name, [])[:2])
            survivors.append(f"* `{name.removeprefix('system.')}` ({change}): {why}")
    lines += ["", "mutmut on one worker, one module at a time; the wall time is that module's run."]
    lines += [f"`{module}`: {run['measured']}" for module, run in runs.items() if "measured" in run]
    lines += [""]
    lines += (["Surviving mutants, triaged:", ""] + survivors) if survivors else \
        ["No mutant survives."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modules", nargs="+", default=list(MODULES),
                        help="modules of MODULES to mutate (default: all of them)")
    parser.add_argument("--no-record", action="store_true",
                        help="print the table only, do not write docs/generated/")
    parser.add_argument("--render", action="store_true",
                        help="run nothing: write the table of the kept runs again, with the "
                             "reasons of EQUIVALENT and NOT_KILLED_HERE as they are now")
    args = parser.parse_args()
    if args.render:
        recorded = json.loads(RUNS.read_text())
        text = table({m: recorded[m] for m in MODULES if m in recorded})
        print(text)
        write_generated("mutation_score", text, COMMAND)
        return
    unknown = [m for m in args.modules if m not in MODULES]
    if unknown:
        sys.exit(f"no targeted tests for {', '.join(unknown)}: add them to MODULES in "
                 "bench/mutation.py")
    runs = {}
    for module in args.modules:
        measured, rev = measured_on(), revision()  # before the run: its load at the start
        runs[module] = {**run_module(module, *MODULES[module]), "measured": measured,
                        "revision": rev, "date": datetime.date.today().isoformat()}
    if args.no_record:
        print(table(runs))
        return
    # the modules not run now keep their last recorded run, in MODULES' order
    recorded = json.loads(RUNS.read_text()) if RUNS.exists() else {}
    recorded.update(runs)
    recorded = {m: recorded[m] for m in MODULES if m in recorded}
    RUNS.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    text = table(recorded)
    print(text)
    write_generated("mutation_score", text, COMMAND)


if __name__ == "__main__":
    main()
