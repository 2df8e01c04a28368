"""What several benchmark scripts share, so that each is defined once (imported as ``common``:
a script run as ``python bench/NAME.py`` has bench/ on its path).

TIMED_OUTPUTS
    The detector's Real outputs a host reads at every step in the timing benchmarks
    (bench_detector.py, bench_native.py): the FEEKF's estimate, every method's threshold and
    detection time (feekf_fmu.methods).
OFFSET_VARIANTS
    The variants of the offset estimate that both tune_signature.py (on the campaign) and
    world_changes.py (after the world changes) measure, by their label in both tables.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from feekf_fmu.methods import NAMES  # noqa: E402

TIMED_OUTPUTS = ["c_hat", *(f"threshold_{m}" for m in NAMES), *(f"t_detect_{m}" for m in NAMES)]

OFFSET_VARIANTS = {
    "no offset estimate": {"offset_window": 0},
    "offset in travel at every speed (offset_speed_floor 0)": {"offset_speed_floor": 0.0},
}


def copy_repository(repo: Path, target: Path) -> None:
    """The files git knows of in `repo` (committed or not, but not ignored) into `target`: a
    scratch tree in which a script may plant a fault or mutate a module."""
    names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=repo,
                           capture_output=True, text=True, check=True).stdout.splitlines()
    for name in names:
        source = repo / name
        if source.is_file():
            destination = target / name
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, destination)
