"""The figures the docs quote come from the runs that measured them.

Every block between ``<!-- generated: NAME -->`` and ``<!-- end generated -->`` in docs/*.md must
equal its source: ``docs/generated/NAME.md``, written by the benchmark or campaign script that
measured it, or the plant's variable table. ``python -m system.docs`` refreshes the copies;
``python bench/regenerate.py`` reruns the scripts (tests/test_regenerate.py checks its table).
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
    """docs/generated/ci/ holds the CI's reduced variants (bench/regenerate.py): no page includes
    them, and this glob does not descend into it."""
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


def _regenerate():
    """bench/regenerate.py as a module (bench/ is no package)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("regenerate", DOCS.parent / "bench" / "regenerate.py")
    module = sys.modules.setdefault("regenerate", importlib.util.module_from_spec(spec))
    spec.loader.exec_module(module)
    return module


def _prose_offenders() -> dict[str, list]:
    regenerate = _regenerate()
    return {page.name: regenerate.offenders(page) for page in regenerate.prose_pages()}


@pytest.mark.xfail(strict=False, reason=(
    "195 figures typed by hand when this test was written (README 6, benchmarks 56, calibration 7, "
    "campaign 37, detector 27, envelope 7, plant 2, reliability 19, sweep 4, toolchains 30), "
    "before the prose is rewritten to link to its blocks: python bench/regenerate.py --prose-report"))
def test_every_figure_of_the_prose_comes_from_a_generated_block_of_its_page():
    """A number with a unit (ms, s, N, mm, m/s, %, µs, MB, ...) in README.md or docs/*.md, outside
    the generated blocks, must be one a generated block of the same page holds, or a constant:
    the paper's figures, EN 12453's limits, a parameter default of the plant or the detector. A
    figure typed by hand goes stale at the next rerun; ``python bench/regenerate.py
    --prose-report`` lists them per file."""
    found = {page: figures for page, figures in _prose_offenders().items() if figures}
    assert not found, "; ".join(f"{page}: {len(figures)} (e.g. line {figures[0][0]}: "
                                f"{figures[0][1]!r})" for page, figures in found.items())
