"""Benchmark of the FeekfDetector FMU's doStep in fmpy against one filterpy EKF step.

Measured in the same run, on the same synthetic closing (detect mode, armed signature):

* FMU loop step: setReal of the 3 inputs + doStep + getReal of the Real outputs of
  bench/common.TIMED_OUTPUTS
  (fmpy FMU2Slave, in-process, pythonfmu 0.7 runtime);
* doStep alone;
* the detector core in Python (``Detector.step``) and the closed-form EKF step;
* one filterpy ``ExtendedKalmanFilter`` update + predict (the reference).

Prints the figures and a Markdown snippet.  ``python bench/bench_detector.py [--steps N]``.
"""
from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feekf_fmu import params                                  # noqa: E402
from system.build.python_fmu import build_detector_fmu               # noqa: E402
from feekf_fmu.detector import Detector                      # noqa: E402
from feekf_fmu.ekf import FeekfEKF, make_filterpy_ekf        # noqa: E402
from system.detector_host import DetectorHost                  # noqa: E402
from feekf_fmu.synthetic import simulate_closings           # noqa: E402
from system.docs import measured_on, write_generated        # noqa: E402
from common import TIMED_OUTPUTS                             # noqa: E402

REAL_OUTPUTS = TIMED_OUTPUTS


def best_of(fn, repeats=5):
    return min(fn() for _ in range(repeats))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000, help="samples per repeat")
    args = ap.parse_args(argv)
    n = args.steps
    Ts = params.TS
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fmu_path = build_detector_fmu(tmp / "dist")
        learn = simulate_closings(params.N_MIN, seed=1, duration=n * Ts)
        cl = simulate_closings(1, seed=2, duration=n * Ts)
        i, w, a = cl.closing(0)
        sig_file = str(tmp / "sig.json")
        host = DetectorHost(fmu_path, "bench")
        for j in range(params.N_MIN):
            host.run_closing(*learn.closing(j), mode=params.MODE_LEARN,
                             signature_file=sig_file)
        fmu = host.slave
        vr_in = [host.vr[k] for k in ("i_m", "omega_m", "a_l")]
        vr_out = [host.vr[k] for k in REAL_OUTPUTS]

        def fmu_loop(with_io=True):
            host.start(mode=params.MODE_DETECT, signature_file=sig_file)
            setReal, getReal, doStep = fmu.setReal, fmu.getReal, fmu.doStep
            t0 = time.perf_counter()
            if with_io:
                for k in range(n):
                    setReal(vr_in, [i[k], w[k], a[k]])
                    doStep(k * Ts, Ts)
                    getReal(vr_out)
            else:
                for k in range(n):
                    doStep(k * Ts, Ts)
            dt = (time.perf_counter() - t0) / n
            fmu.terminate()
            return dt

        t_fmu = best_of(lambda: fmu_loop(True))
        t_dostep = best_of(lambda: fmu_loop(False))
        host.close()

        def core():
            det = Detector(signature=None)
            t0 = time.perf_counter()
            for k in range(n):
                det.step(i[k], w[k], a[k], k * Ts)
            return (time.perf_counter() - t0) / n

        def ekf_loop(make):
            """Time per sample [s] of a filter made by `make` over the closing."""
            ekf = make()
            t0 = time.perf_counter()
            for k in range(n):
                ekf.step(i[k], w[k], a[k])
            return (time.perf_counter() - t0) / n

        t_core = best_of(core)
        t_fast = best_of(lambda: ekf_loop(FeekfEKF))
        t_fp = best_of(lambda: ekf_loop(make_filterpy_ekf))

    us = 1e6
    rows = [
        (f"FMU loop step (setReal 3 + doStep + getReal {len(REAL_OUTPUTS)}), fmpy", t_fmu),
        ("FMU doStep alone, fmpy", t_dostep),
        ("Detector.step in Python (FEEKF, force filter, 2 baselines)", t_core),
        ("FeekfEKF.step, closed form, pure Python", t_fast),
        ("filterpy ExtendedKalmanFilter update + predict", t_fp),
    ]
    print(f"# FeekfDetector benchmark ({n} samples, best of 5; Python "
          f"{platform.python_version()}, {platform.machine()})")
    for name, t in rows:
        print(f"{name:58s} {t * us:8.2f} us")
    print(f"ratio FMU loop step / filterpy EKF step: {t_fmu / t_fp:.2f}")
    print(f"ratio closed-form EKF / filterpy EKF:    {t_fast / t_fp:.3f}")
    print(f"target <= 15 us per FMU step: {'met' if t_fmu * us <= 15 else 'NOT met'}")
    lines = [f"`python bench/bench_detector.py` (best of 5, {n} samples). {measured_on()}", "",
             "| Detector (FeekfDetector.fmu, fmpy) | time per sample [µs] |", "|---|---:|"]
    lines += [f"| {name} | {t * us:.1f} |" for name, t in rows]
    lines += [f"| ratio FMU loop step / filterpy EKF step | {t_fmu / t_fp:.2f} |",
              f"| ratio closed-form EKF step / filterpy EKF step | {t_fast / t_fp:.3f} |"]
    text = "\n".join(lines) + "\n"
    write_generated("bench_detector", text)
    print()
    print(text)


if __name__ == "__main__":
    main()
