"""Builds the project's FMUs into dist/: ``python build_fmu.py [plant|detector ...]``.

Names: plant, detector, detector-native, ssp (FMI 2.0 and SSP in dist/), engine (the native
engine's loop, dist/libfmi_batch.so, system/batch.py), plant-fmi3,
detector-native-fmi3 (FMI 3.0 in dist/fmi3/); without a name, all of them.

Idempotent: each FMU is rebuilt from its sources and replaced atomically. Exits with status 1
and one readable line if a build fails (for example when no C compiler is installed).
"""

import sys

from system.build.registry import BuildError, build_all


def main(argv: list[str] | None = None) -> int:
    names = list(sys.argv[1:] if argv is None else argv)
    try:
        for path in build_all(only=names or None):
            print(path)
    except BuildError as error:
        print(f"build_fmu.py: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
