"""Keeps the generated parts of docs/ equal to their sources: ``python -m system.docs``."""

from __future__ import annotations

import re
from pathlib import Path

from system.plant import variable_table_markdown

DOCS = Path(__file__).resolve().parent.parent / "docs"
BEGIN, END = "<!-- generated: variables -->", "<!-- end generated -->"


def plant_table() -> str:
    """The plant's variable table, with the controller gains the build writes into the FMU."""
    from system.build import gate_plant_model

    return variable_table_markdown(gate_plant_model().start_overrides)


def replace_block(text: str, block: str) -> str:
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError(f"markers {BEGIN} ... {END} not found")
    return pattern.sub(lambda _: f"{BEGIN}\n{block}{END}", text)


def update_docs() -> Path:
    path = DOCS / "plant.md"
    path.write_text(replace_block(path.read_text(), plant_table()))
    return path


if __name__ == "__main__":
    print(update_docs())
