"""False stops and misses after step changes of the world: ``feekf reliability --conditions``.

Runs the step-change campaign of :mod:`system.reliability` (every condition of
``CONDITIONS``, every method wired to the stop in turn) on the native engine and writes its
report, with the command, the wall time and the machine's load, to
``docs/generated/reliability_conditions.md``, included in docs/reliability.md. Usage::

    nice -n 5 python bench/reliability_conditions.py                 # 1 replicate, 100 + 20 + 20
    python bench/reliability_conditions.py --free 10 --impacts 2 --no-docs   # a quick look
    python bench/reliability_conditions.py --fresh --free 10 --impacts 2 --block ci/reliability_conditions_quick
    python bench/reliability_conditions.py --fresh --conditions weather_mixed --chains 4 --free 300 --impacts 10 --block reliability_weather

``--fresh`` runs into a temporary folder instead of resuming the chains of ``--output`` (a chain
is keyed by its settings and the FMUs, not by the Python around them); ``--block`` names the
docs/generated/ file to write (the CI's reduced variant, bench/regenerate.py).

The same figures come from ``feekf reliability --conditions all`` (its ``summary.md``).
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from system.build.registry import ensure_fmus  # noqa: E402
from system.docs import measured_on, write_generated  # noqa: E402
from system.reliability import CONDITIONS, ReliabilityConfig, run_reliability  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("--chains", type=int, default=1, help="replicates per condition and method")
    a.add_argument("--free", type=int, default=100, help="impact-free closings after the change")
    a.add_argument("--impacts", type=int, default=20, help="stiff and soft impacts after them")
    a.add_argument("--seed", type=int, default=7)
    a.add_argument("--conditions", default="all",
                   help="'all' or NAME,... of system.reliability.CONDITIONS (default: %(default)s)")
    a.add_argument("--workers", type=int)
    a.add_argument("--output", type=pathlib.Path, default=REPO / "results" / "reliability_conditions")
    a.add_argument("--fresh", action="store_true",
                   help="run every chain into a temporary folder (no resume from --output)")
    a.add_argument("--no-docs", action="store_true", help="print only, leave docs/generated alone")
    a.add_argument("--block", default="reliability_conditions",
                   help="the docs/generated/ file to write (default: %(default)s)")
    args = a.parse_args(argv)
    config = ReliabilityConfig(chains=args.chains, free=args.free, impacts=args.impacts,
                               seed=args.seed, workers=args.workers,
                               engine="native",
                               conditions=tuple(c.name for c in CONDITIONS) if args.conditions == "all"
                               else tuple(args.conditions.split(",")))
    fmus = ensure_fmus(REPO / "dist")
    header = measured_on()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="reliability-conditions-") as tmp:
        output = pathlib.Path(tmp) if args.fresh else args.output
        report = run_reliability(config, output, fmus["plant"], fmus["detector-native"],
                                 progress=False)
    wall = time.perf_counter() - start
    command = (f"feekf reliability --conditions {args.conditions} --chains {args.chains} --free {args.free} "
               f"--impacts {args.impacts} --seed {args.seed}")
    text = (f"`{command}` (the native engine and detector; `python bench/reliability_conditions.py`"
            f" writes this block): {wall:.0f} s wall time with {config.workers or 'all'} local "
            f"workers. {header}\n\n" + report.split("\n", 2)[2].replace("\n## ", "\n### "))
    print(text)
    if not args.no_docs:
        write_generated(args.block, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
