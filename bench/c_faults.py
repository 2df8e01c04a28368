"""Planted faults in the C code, one per safety-relevant branch, each of which the tests must kill.

    python bench/c_faults.py                 # every fault of FAULTS, about 5 minutes
    python bench/c_faults.py --only shim_terminate_state
    python bench/c_faults.py --no-record     # print the table, leave docs/ alone

mutmut and cosmic-ray mutate Python only; the C sources (the native engine, the FMUs' plumbing,
the plant, the native detector, the C host) get this short list instead. Each fault is one
textual change of one branch, applied alone to a copy of the repository (``git ls-files``), whose
targeted tests then run there: the test session builds the FMUs and libraries from the copy's
sources, so the fault is in what the tests run. A fault is *killed* when those tests fail
(pytest's exit status 1); the unchanged copy must pass the same tests first. It writes
``docs/generated/c_faults.md`` (included by docs/testing.md).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from common import copy_repository  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402


@dataclass(frozen=True)
class Fault:
    """One planted fault: in `path`, the text `before` (found exactly once) becomes `after`;
    `tests` are the pytest arguments that must fail on it."""

    name: str
    what: str
    path: str
    before: str
    after: str
    tests: tuple


ENGINE_TESTS = ("tests/test_engine_errors.py",)
FAULTS = [
    Fault("engine_discard_is_success", "the native engine takes a detector step's fmi2Discard as "
          "success", "tools/fmi_batch.c",
          "    if (detector->doStep(detector->component, t, p->step, fmi2True) > fmi2Warning)",
          "    if (detector->doStep(detector->component, t, p->step, fmi2True) > fmi2Discard)",
          ENGINE_TESTS),
    Fault("engine_names_the_wrong_call", "a failed detector step is reported as a failed "
          "fmi2GetReal", "tools/fmi_batch.c",
          "        return BATCH_DETECTOR_DO_STEP;", "        return BATCH_DETECTOR_GET_REAL;",
          ENGINE_TESTS),
    Fault("engine_counts_the_failed_row", "the row of the failed detector call is counted as "
          "recorded", "tools/fmi_batch.c",
          "            if (status) {\n                *time = t, *n_rows = k;",
          "            if (status) {\n                *time = t, *n_rows = k + 1;", ENGINE_TESTS),
    Fault("shim_terminate_state", "the shim stays in step mode after a failed fmi2Terminate",
          "fmu_src/PythonShim/pyshim.c",
          "    if (status <= fmi2Error) s->state = status == fmi2Error ? ST_ERROR : ST_TERMINATED;",
          "    if (status <= fmi2Warning) s->state = ST_TERMINATED;",
          ("tests/test_fmi_front_ends.py", "-k", "failed_terminate and python")),
    Fault("core_terminate_state", "the native FMUs stay in step mode after a failed "
          "fmi2Terminate", "fmu_src/common/fmu_core.c",
          "                      model_terminate, FMU_STATE_TERMINATED);",
          "                      model_terminate, FMU_STATE_STEP_COMPLETE);",
          ("tests/test_fmi_front_ends.py", "-k", "no_step_is_accepted and native")),
    Fault("fmi3_one_intermediate_variable", "FMI 3 instantiation accepts one requested "
          "intermediate variable", "fmu_src/common/fmi3_cosim.c",
          "    if (nRequiredIntermediateVariables > 0) {",
          "    if (nRequiredIntermediateVariables > 1) {",
          ("tests/test_fmi_front_ends.py", "-k", "fmi3")),
    Fault("plant_drag_direction", "the drag zone pushes a reversing leaf open",
          "fmu_src/GatePlant/model.c",
          "    return m->drag_force * tanh(v / m->v_coulomb);",
          "    return m->drag_force * tanh(fabs(v) / m->v_coulomb);",
          ("tests/test_config_paths.py", "-k", "drag")),
    Fault("native_ignores_no_accelerometer", "the native detector uses the accelerometer when "
          "use_accelerometer is false", "fmu_src/FeekfDetectorNative/model.c",
          "    if (!m->use_accelerometer) return update_speed_only(m, f, z_omega);\n",
          "\n", ("tests/test_config_paths.py", "-k", "without_accelerometer_both")),
    Fault("native_held_still_index", "the native detector indexes a leaf held still after the "
          "start one sample early", "fmu_src/FeekfDetectorNative/model.c",
          "        idx = k < m->start_samples ? k : m->start_samples - 1;",
          "        idx = k < m->start_samples ? k : m->start_samples - 2;",
          ("tests/test_config_paths.py", "-k", "without_accelerometer_both")),
    Fault("host_continues_after_a_failed_step", "the C host goes on after an fmi2Error from "
          "fmi2DoStep", "tools/fmi_host.c",
          '        if (status > fmi2Warning) die("%sDoStep at t=%.17g failed',
          '        if (status > fmi2Error) die("%sDoStep at t=%.17g failed',
          ("tests/test_fmi_caller_faults.py", "-k", "c_host")),
    Fault("host_names_the_variable_only", "the C host names a failed --set by its variable only",
          "tools/fmi_host.c", "    check_on(status, f->prefix, call, v->name);",
          '    (void)call;\n    check(status, "", v->name);',
          ("tests/test_fmi_caller_faults.py", "-k", "c_host")),
]


def _pytest(folder: Path, tests) -> int:
    env = {**os.environ, "PYTHONPATH": str(folder)}
    return subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                           *tests], cwd=folder, env=env, capture_output=True, text=True).returncode


def run_fault(fault: Fault | None, tests) -> tuple[int, float]:
    """pytest's exit status on a copy with `fault` applied (None: unchanged), and its wall [s]."""
    with tempfile.TemporaryDirectory(prefix="feekf-c-fault-") as folder:
        folder = Path(folder)
        copy_repository(REPO, folder)
        if fault is not None:
            path = folder / fault.path
            text = path.read_text()
            if text.count(fault.before) != 1:
                sys.exit(f"{fault.name}: its text is not found exactly once in {fault.path}: "
                         "update bench/c_faults.py")
            path.write_text(text.replace(fault.before, fault.after))
        started = time.perf_counter()
        status = _pytest(folder, tests)
        return status, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", help="names of FAULTS to plant (default: all)")
    parser.add_argument("--no-record", action="store_true",
                        help="print the table only, do not write docs/generated/")
    args = parser.parse_args()
    faults = [f for f in FAULTS if not args.only or f.name in args.only]
    if args.only and len(faults) != len(args.only):
        sys.exit(f"no such fault; the faults are {', '.join(f.name for f in FAULTS)}")
    baseline = {}
    for tests in dict.fromkeys(f.tests for f in faults):
        status, _ = run_fault(None, tests)
        if status != 0:
            sys.exit(f"the unchanged sources fail {' '.join(tests)} (pytest status {status})")
        baseline[tests] = status
    lines = ["| fault | where | what it breaks | tests | killed |", "|---|---|---|---|---|"]
    killed, started = 0, time.perf_counter()
    for fault in faults:
        status, wall = run_fault(fault, fault.tests)
        verdict = "yes" if status == 1 else f"**no** (pytest status {status})"
        killed += status == 1
        print(f"{fault.name}: {verdict} ({wall:.0f} s)", flush=True)
        lines.append(f"| `{fault.name}` | `{fault.path}` | {fault.what} | "
                     f"`{' '.join(fault.tests)}` | {verdict} |")
    lines += ["", f"{killed} of {len(faults)} planted faults killed, in "
              f"{time.perf_counter() - started:.0f} s (the unchanged sources pass the same "
              f"tests). {measured_on()}"]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_record:
        write_generated("c_faults", text)


if __name__ == "__main__":
    main()
