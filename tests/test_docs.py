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


def test_every_figure_of_the_prose_comes_from_a_generated_block_of_its_page():
    """A number with a unit (ms, s, N, mm, m/s, %, µs, MB, ...) in README.md or docs/*.md, outside
    the generated blocks, must be one a generated block of the same page holds, or a constant:
    the paper's figures, EN 12453's limits, a parameter default of the plant or the detector, a
    force or current that follows from the plant's defaults alone, an input of the reliability
    conditions (system.reliability.CONDITIONS). A
    figure typed by hand goes stale at the next rerun; ``python bench/regenerate.py
    --prose-report`` lists them per file."""
    found = {page: figures for page, figures in _prose_offenders().items() if figures}
    assert not found, "; ".join(f"{page}: {len(figures)} (e.g. line {figures[0][0]}: "
                                f"{figures[0][1]!r})" for page, figures in found.items())


def _offenders_of(tmp_path, text: str, allowed=None) -> list[str]:
    page = tmp_path / "page.md"
    page.write_text(text)
    return [figure for _, figure in _regenerate().offenders(page, allowed)]


def test_the_prose_check_flags_a_figure_no_block_of_the_page_holds(tmp_path):
    block = "<!-- generated: x -->\n| stiff | 12 ± 1 | 37 |\n<!-- end generated -->\n"
    assert _offenders_of(tmp_path, "The worst is 38 ms.\n" + block) == ["38 ms"]
    assert _offenders_of(tmp_path, "The worst is 37 ms.\n" + block) == []
    assert _offenders_of(tmp_path, "FEEKF: 12 ± 2 ms.\n" + block) == ["12 ± 2 ms"]
    assert _offenders_of(tmp_path, "FEEKF: 12 ± 1 ms.\n" + block) == []
    # figures inside a block, a code fence or an HTML comment are no prose
    assert _offenders_of(tmp_path, "```\n41 ms\n```\n<!-- 41 ms -->\n" + block) == []


def test_the_prose_check_allows_the_standard_the_paper_and_the_defaults_only(tmp_path):
    assert _offenders_of(tmp_path, "F_d within 1400 N, F_e 25 N; the paper's 34 ± 3 ms.\n") == []
    assert _offenders_of(tmp_path, "v_max is 0.2 m/s, x_obstacle 1.5 m, 1500 mm.\n") == []
    assert _offenders_of(tmp_path, "v_max is 0.21 m/s.\n") == ["0.21 m/s"]
    # an exponent is no figure: 9.84e-13 s is not "13 s"
    assert _offenders_of(tmp_path, "a last step of 9.84e-13 s\n") == []


def test_the_rig_constants_follow_from_the_plant_defaults():
    """The Coulomb level mu_roll m g and the breakaway the docs quote on defaults (91 and 119 N)."""
    from system.plant import PARAMETERS

    p = {v.name: v.start for v in PARAMETERS}
    coulomb = p["mu_roll"] * p["m_leaf"] * 9.80665
    constants = _regenerate().rig_constants()
    assert (float(round(coulomb)), "N") in constants
    assert (float(round(p["breakaway_ratio"] * coulomb)), "N") in constants


def test_the_fmi3_time_references_quoted_in_toolchains_are_the_tables_counts():
    """FMI 3's `time` takes the value reference after the table's last (system.build.codegen), so the
    figures docs/toolchains.md quotes are the numbers of variables of the two tables."""
    import re

    from feekf_fmu.variables import VARIABLES as DETECTOR
    from system.plant import VARIABLES as PLANT

    text = " ".join((DOCS / "toolchains.md").read_text().split())
    m = re.search(r"number of table variables \((\d+) for the plant, (\d+) for the detector", text)
    assert m, "docs/toolchains.md no longer quotes the FMI 3 time value references"
    assert (int(m[1]), int(m[2])) == (len(PLANT), len(DETECTOR))


def test_the_readme_opens_in_twelve_lines_and_cites_the_paper_by_its_title():
    """The opening a safety engineer reads first: what it is, the two commands and the
    recommendation with its limits, before the first section; the paper by title and authors,
    no path outside the repository."""
    readme = (DOCS.parent / "README.md").read_text()
    opening = readme.split("\n## ", 1)[0].rstrip("\n").splitlines()
    assert len(opening) <= 12, len(opening)
    text = " ".join(" ".join(opening).split())
    assert "A friction estimation approach to fault detection in electromechanical systems" in text
    assert "Ermidoro" in text and "Wire the stop to `force`" in text
    assert "/work/" not in readme
