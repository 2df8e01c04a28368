"""Keeps the generated parts of docs/ equal to their sources: ``python -m system.docs``.

Two kinds of generated block, each between ``<!-- generated: NAME -->`` and
``<!-- end generated -->`` in a Markdown file of docs/:

* ``variables``: the plant's parameter table, from the variable table of :mod:`system.plant`;
* ``detector_variables``: the detector's, from :mod:`feekf_fmu.variables`;
* any other NAME: the file ``docs/generated/NAME.md``, written by the script that measured it
  (a benchmark in bench/, the campaign). A figure that a doc quotes is copied from there, never
  typed by hand, and ``tests/test_docs.py`` checks every block against its source.

Every file of docs/generated/ starts with a provenance line, an HTML comment a reader of the
rendered page does not see::

    <!-- made by: python bench/bench_campaign.py --engine native; revision 485e937 -->

the command that wrote it (from ``sys.argv``) and the git revision of the tree it ran on
(``+dirty`` when sources outside docs/ differed from it; ``FEEKF_GENERATED_REVISION`` overrides
it, as regenerate.py does with the revision it started on). ``python bench/regenerate.py`` knows
which command writes which file and reruns them; with ``FEEKF_GENERATED_DIR`` set,
:func:`write_generated` writes into that folder instead and leaves docs/ alone (how
``regenerate.py --check`` reruns a script without touching the committed pages).
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

from system.atomic import atomic_path
from system.plant import variable_table_markdown

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
GENERATED = DOCS / "generated"
END = "<!-- end generated -->"
_BLOCK = re.compile(r"<!-- generated: ([\w.-]+) -->\n(.*?)" + re.escape(END), re.S)
#: The environment variable that sends :func:`write_generated` to another folder.
OUTPUT_ENV = "FEEKF_GENERATED_DIR"
#: The environment variable that gives the revision to record (bench/regenerate.py sets it once,
#: at its start, for every script it runs).
REVISION_ENV = "FEEKF_GENERATED_REVISION"
#: The first line of a generated file: the command that wrote it and the revision it ran on.
PROVENANCE = re.compile(r"<!-- made by: (?P<command>.*?); revision (?P<revision>\S+) -->\n")


def plant_table() -> str:
    """The plant's variable table, with the controller gains the build writes into the FMU."""
    from system.build.models import gate_plant_model

    return variable_table_markdown(gate_plant_model().start_overrides)


def block_source(name: str) -> str:
    """What the block NAME must hold."""
    if name == "variables":
        return plant_table()
    if name == "detector_variables":
        from feekf_fmu.variables import variable_table_markdown as detector_table

        return detector_table()
    path = GENERATED / f"{name}.md"
    if not path.exists():
        raise FileNotFoundError(f"docs block '{name}' has no source {path}: run the script that writes it")
    return path.read_text()


def blocks(text: str) -> list[tuple[str, str]]:
    """Every generated block of a Markdown text as (name, content)."""
    return [(m.group(1), m.group(2)) for m in _BLOCK.finditer(text)]


def replace_block(text: str, block: str, name: str = "variables") -> str:
    """`text` with the block NAME replaced by `block`."""
    pattern = re.compile(re.escape(f"<!-- generated: {name} -->") + r".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError(f"markers <!-- generated: {name} --> ... {END} not found")
    return pattern.sub(lambda _: f"<!-- generated: {name} -->\n{block}{END}", text)


def measured_on() -> str:
    """One sentence naming the machine, the day and the load a timing was measured under."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"Measured on {datetime.date.today().isoformat()} on {platform.machine()} "
            f"({os.cpu_count()} cores, Python {platform.python_version()}), load average "
            f"{load:.2f} at the start: compare the figures of one run as ratios, not across runs.")


def current_command(argv: list[str] | None = None) -> str:
    """The command line of this process as a reader would retype it from the repository's root:
    ``python bench/NAME.py ARGS`` (``sys.argv`` by default)."""
    argv = list(sys.argv if argv is None else argv)
    if not argv or not argv[0] or argv[0] == "-c":
        return "python -c ..."
    script = Path(argv[0])
    try:
        script = script.resolve().relative_to(REPO)
    except ValueError:
        pass
    return " ".join(["python", script.as_posix(), *argv[1:]])


def revision() -> str:
    """The short git revision of the repository, ``+dirty`` if a file outside docs/ differs from
    it (a figure measured on uncommitted code); ``unknown`` outside a git checkout."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True,
                              check=True).stdout.strip()

    try:
        rev = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)docs")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def provenance(command: str | None = None, rev: str | None = None) -> str:
    """The provenance line of a generated file (see the module's docstring)."""
    command = current_command() if command is None else command
    rev = rev or os.environ.get(REVISION_ENV) or revision()
    return f"<!-- made by: {command}; revision {rev} -->\n"


def split_provenance(text: str) -> tuple[dict | None, str]:
    """({"command", "revision"} or None, the rest) of a generated file's text."""
    m = PROVENANCE.match(text)
    return (m.groupdict(), text[m.end():]) if m else (None, text)


def output_dir() -> Path:
    """Where :func:`write_generated` writes: ``$FEEKF_GENERATED_DIR`` or docs/generated/."""
    return Path(os.environ[OUTPUT_ENV]) if os.environ.get(OUTPUT_ENV) else GENERATED


def write_generated(name: str, text: str, command: str | None = None) -> Path:
    """Writes ``docs/generated/NAME.md`` atomically, after its provenance line (`command`, by
    default this process's command line, and the git revision), and refreshes every doc that
    includes it. With ``$FEEKF_GENERATED_DIR`` set, writes ``NAME.md`` there and leaves docs/
    alone."""
    folder = output_dir()
    path = folder / f"{name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".md") as tmp:
        Path(tmp).write_text(provenance(command) + split_provenance(text)[1])
    if folder == GENERATED:
        update_docs()
    return path


def update_docs() -> list[Path]:
    """Rewrites every generated block of docs/*.md whose source exists; returns the files changed.

    A block whose source has not been written yet is left as it is (``tests/test_docs.py`` fails
    on it)."""
    changed = []
    for path in sorted(DOCS.glob("*.md")):
        text = path.read_text()
        new = text
        for name, _ in blocks(text):
            if name in ("variables", "detector_variables") or (GENERATED / f"{name}.md").exists():
                new = replace_block(new, block_source(name), name)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed


if __name__ == "__main__":
    for changed in update_docs():
        print(changed)
