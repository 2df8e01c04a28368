"""The figures the docs quote come from the runs that measured them.

Every block between ``<!-- generated: NAME -->`` and ``<!-- end generated -->`` in docs/*.md must
equal its source: ``docs/generated/NAME.md``, written by the benchmark or campaign script that
measured it, or the plant's variable table. ``python -m system.docs`` refreshes the copies.
"""
from __future__ import annotations

import pytest

from system.docs import DOCS, GENERATED, block_source, blocks

DOC_FILES = sorted(DOCS.glob("*.md"))


@pytest.mark.parametrize("doc", DOC_FILES, ids=[p.name for p in DOC_FILES])
def test_every_generated_block_equals_its_source(doc):
    for name, content in blocks(doc.read_text()):
        assert content == block_source(name), f"{doc.name}: block '{name}' is stale: run python -m system.docs"


def test_every_generated_file_is_quoted_by_a_doc():
    quoted = {name for doc in DOC_FILES for name, _ in blocks(doc.read_text())}
    unused = sorted(p.stem for p in GENERATED.glob("*.md") if p.stem not in quoted)
    assert not unused, f"docs/generated/ files no doc includes: {unused}"


def test_generated_timings_say_where_and_under_which_load_they_were_measured():
    for path in sorted(GENERATED.glob("bench_*.md")):
        text = path.read_text()
        assert "Measured on" in text and "load average" in text, path.name


def test_every_fmutool_command_quoted_names_its_input():
    """fmutool takes the FMU after -input; `fmutool -check FILE` exits with a usage error."""
    import re

    for path in [DOCS.parent / "README.md", *DOC_FILES]:
        for command in re.findall(r"`(fmutool [^`]*)`", path.read_text()):
            assert re.search(r"-input \S+", command) and "-check" in command, (path.name, command)
