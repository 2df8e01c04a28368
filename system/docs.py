"""Keeps the generated parts of docs/ equal to their sources: ``python -m system.docs``.

Two kinds of generated block, each between ``<!-- generated: NAME -->`` and
``<!-- end generated -->`` in a Markdown file of docs/:

* ``variables``: the plant's parameter table, from the variable table of :mod:`system.plant`;
* ``detector_variables``: the detector's, from :mod:`feekf_fmu.variables`;
* any other NAME: the file ``docs/generated/NAME.md``, written by the script that measured it
  (a benchmark in bench/, the campaign). A figure that a doc quotes is copied from there, never
  typed by hand, and ``tests/test_docs.py`` checks every block against its source.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
from pathlib import Path

from system.atomic import atomic_path
from system.plant import variable_table_markdown

DOCS = Path(__file__).resolve().parent.parent / "docs"
GENERATED = DOCS / "generated"
END = "<!-- end generated -->"
_BLOCK = re.compile(r"<!-- generated: ([\w.-]+) -->\n(.*?)" + re.escape(END), re.S)


def plant_table() -> str:
    """The plant's variable table, with the controller gains the build writes into the FMU."""
    from system.build import gate_plant_model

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


def write_generated(name: str, text: str) -> Path:
    """Writes ``docs/generated/NAME.md`` atomically and refreshes every doc that includes it."""
    GENERATED.mkdir(exist_ok=True)
    path = GENERATED / f"{name}.md"
    with atomic_path(path, ".md") as tmp:
        Path(tmp).write_text(text)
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
