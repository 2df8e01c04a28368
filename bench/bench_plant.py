"""Benchmark: one impact-free closing of GatePlant through a hand-written fmpy master loop.

    python bench/bench_plant.py [--repeat 5]

Prints the wall time of the closing and the cost per 1 ms communication step, including reading
the sensor outputs, next to the cost of the bare fmpy ctypes calls measured in the same run, and
the plant's step alone in the native engine's C loop (no Python per step).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from system.build.registry import DIST, build_plant  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.fmu_host import FmuHost  # noqa: E402
from system.plant import DEFAULTS  # noqa: E402

SENSORS = ["i_meas", "omega_meas", "a_meas", "F_contact"]
H = DEFAULTS["Ts"]  # s, one sample per communication step
STEPS = round(18.0 / H)  # 18 s: a whole closing on defaults


def closing_loop(host: FmuHost) -> float:
    """Seconds of wall time for one closing: doStep + getReal of the sensors at every step."""
    slave, vrs = host.slave, [host.vr[n] for n in SENSORS]
    host.start({})
    t0 = time.perf_counter()
    t = 0.0
    for k in range(STEPS):
        slave.doStep(t, H)
        t = (k + 1) * H
        slave.getReal(vrs)
    return time.perf_counter() - t0


def ctypes_floor(host: FmuHost) -> float:
    """Seconds for the same number of getReal calls alone: fmpy's per-call overhead."""
    slave, vrs = host.slave, [host.vr[n] for n in SENSORS]
    t0 = time.perf_counter()
    for _ in range(STEPS):
        slave.getReal(vrs)
    return time.perf_counter() - t0


def native_closing(fmu: Path, repeat: int) -> tuple[float, int]:
    """Best wall time [s] of one impact-free closing of the plant alone in the native engine's C
    loop (system.batch: doStep and getReal of the recorded outputs, no Python per step), and its
    communication steps."""
    from system.batch import LIBRARY, build_batch_engine
    from system.scenario import Scenario
    from system.simulation import GateSystem

    if not (fmu.parent / LIBRARY).exists():
        build_batch_engine(fmu.parent)
    best, steps = float("inf"), 0
    with GateSystem(fmu, engine="native") as system:
        for _ in range(repeat):
            t0 = time.perf_counter()
            steps = len(system.run(Scenario(impact="none", seed=1))) - 1
            best = min(best, time.perf_counter() - t0)
    return best, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    fmu = DIST / "GatePlant.fmu"
    if not fmu.exists():
        build_plant()
    with FmuHost(fmu) as host:
        closings = sorted(closing_loop(host) for _ in range(args.repeat))
        floors = sorted(ctypes_floor(host) for _ in range(args.repeat))
    best, floor = closings[0], floors[0]
    native, native_steps = native_closing(fmu, 4 * args.repeat)
    print(f"closing of {STEPS} steps at 1 ms: best {best:.3f} s, median {closings[len(closings)//2]:.3f} s "
          f"of {args.repeat}")
    print(f"per step (doStep + getReal of {len(SENSORS)} outputs): {best / STEPS * 1e6:.2f} us")
    print(f"getReal alone (fmpy ctypes floor):          {floor / STEPS * 1e6:.2f} us")
    print(f"model share of a step: {(best - floor) / STEPS * 1e6:.2f} us; "
          f"step / floor ratio {best / floor:.2f}")
    print(f"the plant alone in the native engine's C loop: {native / native_steps * 1e6:.2f} us "
          "per step")
    us = 1e6 / STEPS
    text = "\n".join([
        f"`python bench/bench_plant.py` (best of {args.repeat}; {STEPS} steps at 1 ms, doStep plus "
        f"getReal of {len(SENSORS)} sensor outputs per step). {measured_on()}", "",
        "| figure | value |", "|---|---:|",
        f"| one closing, {STEPS * H:g} s simulated | {best:.3f} s |",
        f"| per communication step (doStep + getReal of {len(SENSORS)} outputs) | {best * us:.2f} µs |",
        f"| getReal alone, fmpy's ctypes floor, same run | {floor * us:.2f} µs |",
        f"| model share of a step (RK4 at Ts/10, 10 substeps) | {(best - floor) * us:.2f} µs |",
        f"| step / floor ratio | {best / floor:.2f} |",
        f"| per step of the plant alone in the native engine's C loop (system.batch; doStep and "
        f"getReal, best of {4 * args.repeat} closings of {native_steps} steps) | "
        f"{native / native_steps * 1e6:.2f} µs |"]) + "\n"
    write_generated("bench_plant", text)


if __name__ == "__main__":
    main()
