"""Benchmark of the native detector's doStep (FeekfDetectorNative.fmu) in the C host and in fmpy,
against the pythonfmu build (FeekfDetector.fmu), in the same run.

One full GatePlant closing (about 17 000 samples), detect mode on a signature learned from 15
closings (armed), best of 5:

* C host (tools/fmi_host.c, compiled here): time inside fmi2DoStep, and the whole loop per step
  (setReal of the 3 inputs + doStep), outputs not printed;
* fmpy, each build: doStep alone, and the loop step (setReal 3 + doStep + getReal of
  bench/common.TIMED_OUTPUTS) through the FMI functions called on reused buffers (system.fmu_host.FmuHost's fast accessors).

``python bench/bench_native.py`` prints the figures and a Markdown table.
"""
from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmpy import extract  # noqa: E402

from feekf_fmu import params  # noqa: E402
from system.build.registry import build_detector, build_detector_native, build_plant  # noqa: E402
from system.detector_host import DetectorHost  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.scenario import Scenario  # noqa: E402
from system.simulation import GateSystem  # noqa: E402
from common import TIMED_OUTPUTS  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL_OUTPUTS = TIMED_OUTPUTS
REPEATS = 5


def compile_host(folder: Path) -> Path:
    from system.build.codegen import find_compiler

    exe = folder / "fmi_host"
    subprocess.run([find_compiler(), "-std=c99", "-O2", "-I", str(REPO / "fmu_src" / "include"),
                    "-o", str(exe), str(REPO / "tools" / "fmi_host.c"), "-ldl"], check=True)
    return exe


def fmpy_loop(host: DetectorHost, trace, sig: Path, with_io: bool) -> float:
    """Seconds per step of one detect-mode closing through fmpy."""
    host.start(mode=params.MODE_DETECT, signature_file=str(sig))
    write = host.real_writer(["i_m", "omega_m", "a_l"])
    read = host.real_reader(REAL_OUTPUTS)
    step = host.stepper()
    i_m, omega_m, a_l = trace
    n, Ts = len(i_m), params.TS
    if with_io:
        t0 = time.perf_counter()
        for k in range(n):
            write((i_m[k], omega_m[k], a_l[k]))
            step(k * Ts, Ts)
            read()
    else:
        write((i_m[0], omega_m[0], a_l[0]))
        t0 = time.perf_counter()
        for k in range(n):
            step(k * Ts, Ts)
    dt = (time.perf_counter() - t0) / n
    host.terminate()
    return dt


def main() -> int:
    header = measured_on()
    with tempfile.TemporaryDirectory(prefix="bench-native-") as tmp:
        tmp = Path(tmp)
        dist = tmp / "dist"
        plant, native, python = build_plant(dist), build_detector_native(dist), build_detector(dist)
        sig = tmp / "sig.json"
        with GateSystem(plant, native) as system:
            for seed in range(700, 700 + params.N_MIN):
                system.run(Scenario(impact="none", seed=seed),
                           {"mode": params.MODE_LEARN, "signature_file": str(sig)})
            r = system.run(Scenario(impact="none", seed=800),
                           {"mode": params.MODE_DETECT, "signature_file": str(sig)})
        trace = (r["i_meas"].tolist(), r["omega_meas"].tolist(), r["a_meas"].tolist())
        n = len(trace[0])
        csv = tmp / "in.csv"
        with open(csv, "w") as f:
            f.write("time,i_m,omega_m,a_l\n")
            for k in range(n):
                f.write(f"{k * params.TS!r},{trace[0][k]!r},{trace[1][k]!r},{trace[2][k]!r}\n")

        exe = compile_host(tmp)
        folder = extract(str(native), unzipdir=str(tmp / "native"))
        c_step, c_loop = [], []
        for _ in range(REPEATS):
            res = subprocess.run(["env", "-i", str(exe), folder, str(csv), "--quiet", "--bench",
                                  "--set", f"mode={int(params.MODE_DETECT)}", "--set", f"signature_file={sig}"],
                                 capture_output=True, text=True, check=True)
            m = re.search(r"dostep_ns_per_step=([\d.]+) loop_ns_per_step=([\d.]+)", res.stderr)
            c_step.append(float(m.group(1)) * 1e-9)
            c_loop.append(float(m.group(2)) * 1e-9)

        figures = {}
        for name, fmu in (("native", native), ("python", python)):
            with DetectorHost(fmu, name) as host:
                figures[name] = (min(fmpy_loop(host, trace, sig, False) for _ in range(REPEATS)),
                                 min(fmpy_loop(host, trace, sig, True) for _ in range(REPEATS)))

    us = 1e6
    rows = [
        ("FeekfDetectorNative, C host: fmi2DoStep", min(c_step)),
        ("FeekfDetectorNative, C host: loop step (setReal 3 + doStep)", min(c_loop)),
        ("FeekfDetectorNative, fmpy: doStep alone", figures["native"][0]),
        (f"FeekfDetectorNative, fmpy: loop step (setReal 3 + doStep + getReal {len(REAL_OUTPUTS)})",
         figures["native"][1]),
        ("FeekfDetector (pythonfmu), fmpy: doStep alone", figures["python"][0]),
        (f"FeekfDetector (pythonfmu), fmpy: loop step (setReal 3 + doStep + getReal {len(REAL_OUTPUTS)})",
         figures["python"][1]),
    ]
    lines = [f"`python bench/bench_native.py` (one closing of {n} samples, detect mode with an "
             f"armed signature, best of {REPEATS}, every row in the same run). {header}", "",
             "| Detector doStep | time per sample [µs] |", "|---|---:|"]
    lines += [f"| {name} | {t * us:.3f} |" for name, t in rows]
    lines += ["", f"The pythonfmu doStep in fmpy costs {figures['python'][0] / min(c_step):.0f} times "
              f"the native doStep in the C host and {figures['python'][0] / figures['native'][0]:.0f} "
              f"times the native doStep in fmpy."]
    text = "\n".join(lines) + "\n"
    write_generated("bench_native", text)
    print(text)
    print(f"ratio pythonfmu / native doStep, both in fmpy: {figures['python'][0] / figures['native'][0]:.0f}")
    print(f"ratio pythonfmu doStep in fmpy / native doStep in the C host: "
          f"{figures['python'][0] / min(c_step):.0f}")
    print(f"target <= 1 us per step in the C host: {'met' if min(c_step) * us <= 1 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
