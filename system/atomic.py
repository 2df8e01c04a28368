"""Atomic file writes: write a temporary file beside the target, then ``os.replace`` it.

A reader never sees a half-written file, and an interrupted write leaves the previous one intact.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def _create(folder: Path, prefix: str, suffix: str) -> Path:
    """A new empty file in `folder` (O_EXCL, as mkstemp), with mode 0666 less the umask, which
    the system applies (0644 under the usual 022): mkstemp's 0600 would leave every FMU and
    CSV readable by its owner only, and reading the umask to chmod afterwards races threads."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    for _ in range(100):
        path = folder / f"{prefix}{os.urandom(6).hex()}{suffix}"
        try:
            os.close(os.open(path, flags, 0o666))
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name in {folder}")


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str = ".tmp"):
    """Yields a temporary path to write; on success it replaces `target` (mode 0666 & ~umask).

    Examples
    --------
    >>> with atomic_path("/tmp/example.txt") as tmp:
    ...     _ = tmp.write_text("done")
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create(target.parent, f".{target.name}.", suffix)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_rows(path: Path, rows: list[dict]) -> None:
    """One CSV row per run, with the union of the rows' keys as columns, atomically."""
    import csv

    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with atomic_path(path, ".csv") as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
