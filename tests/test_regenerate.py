"""bench/regenerate.py knows which command writes which generated block, and says so when one fails.

These tests run no benchmark: the table, the comparison and the failure path on toy commands.
The blocks themselves are rerun by ``python bench/regenerate.py --check --quick`` in .ci/run.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from system import docs
from system.docs import GENERATED, split_provenance

REPO = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("regenerate", REPO / "bench" / "regenerate.py")
regenerate = sys.modules.setdefault("regenerate", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(regenerate)


def generated_files() -> list[str]:
    return sorted(p.relative_to(GENERATED).with_suffix("").as_posix() for p in GENERATED.rglob("*.md"))


def test_every_generated_file_has_a_command_in_the_table():
    missing = [name for name in generated_files() if name not in regenerate.BLOCKS]
    assert not missing, f"docs/generated/ files bench/regenerate.py cannot remake: {missing}"


def test_every_block_of_the_table_names_a_script_of_the_repository():
    for name, block in regenerate.BLOCKS.items():
        assert block.kind in (regenerate.DETERMINISTIC, regenerate.TIMING), name
        for command in filter(None, (block.command, block.check)):
            python, script, *_ = command.split()
            assert python == "python" and (REPO / script).is_file(), (name, command)


def test_every_block_the_pages_include_is_in_the_table_or_made_from_sources():
    included = {name for page in docs.DOCS.glob("*.md") for name, _ in docs.blocks(page.read_text())}
    unknown = included - set(regenerate.BLOCKS) - set(regenerate.FROM_SOURCES)
    assert not unknown, unknown


def test_a_generated_file_records_the_command_the_table_gives_for_it():
    """A block made by another command (a reduced run, a changed option) is caught here; the
    check command (the native engine's run of the same figures) is one of the table's."""
    for name in generated_files():
        made_by, _ = split_provenance((GENERATED / f"{name}.md").read_text())
        if made_by is not None:  # files older than the provenance line have none
            block = regenerate.BLOCKS[name]
            assert made_by["command"] in (block.command, block.check), (name, made_by)


def test_quick_subset_checks_the_campaign_the_paper_rig_an_envelope_and_a_reliability_chain():
    quick = regenerate.selected(None, quick=True, check=True)
    assert {"campaign_activation", "campaign_en12453", "paper_rig", "ci/envelope_quick",
            "ci/reliability_conditions_quick"} <= set(quick)
    assert all(regenerate.BLOCKS[n].kind == regenerate.DETERMINISTIC for n in quick)


def test_check_leaves_out_timings():
    checked = regenerate.selected(None, quick=False, check=True)
    assert "bench_campaign" not in checked and "engine" not in checked
    assert "campaign_activation" in checked


def test_comparison_ignores_provenance_date_load_and_masked_wall_times():
    one = ("<!-- made by: python bench/reliability_conditions.py --fresh; revision aaaa -->\n"
           "`feekf reliability` 643 s wall time with all local workers. Measured on 2026-12-15 on "
           "x86_64 (2 cores, Python 3.11.7), load average 3.82 at the start: compare the figures of "
           "one run as ratios, not across runs.\n\n| FEEKF | 0/100 |\n")
    two = one.replace("aaaa", "bbbb").replace("643", "12").replace("3.82", "0.10")
    name = "reliability_conditions"
    assert regenerate.normalised(name, one) == regenerate.normalised(name, two)
    assert regenerate.normalised(name, one) != regenerate.normalised(name, one.replace("0/100", "1/100"))


def test_a_failing_script_is_named_in_one_line_and_the_exit_status_is_not_zero(monkeypatch, tmp_path):
    monkeypatch.setattr(regenerate, "GENERATED", tmp_path)
    script = tmp_path / "toy_fails.py"
    script.write_text("print('some output')\nraise FileNotFoundError('no dist/GatePlant.fmu')\n")
    monkeypatch.setitem(regenerate.BLOCKS, "toy_fails", regenerate.Block(
        f"python {script}", regenerate.DETERMINISTIC))
    lines = []
    status = regenerate.regenerate(["toy_fails"], check=True, out=lambda *a, **k: lines.append(a[0]))
    assert status == 1
    errors = [line for line in lines if line.startswith("regenerate.py: error:")]
    assert len(errors) == 1 and "toy_fails.py" in errors[0], lines
    assert errors[0].endswith("FileNotFoundError: no dist/GatePlant.fmu") and "\n" not in errors[0]


def test_a_script_past_its_timeout_is_ended_with_its_workers_and_named(monkeypatch, tmp_path):
    script = tmp_path / "hangs.py"
    pid_file = tmp_path / "worker.pid"
    script.write_text("import subprocess, sys, time\n"
                      "worker = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
                      f"open({str(pid_file)!r}, 'w').write(str(worker.pid))\n"
                      "time.sleep(60)\n")
    with pytest.raises(regenerate.Failure, match="hangs.py` timed out after 3 s"):
        regenerate.run(f"python {script}", tmp_path, timeout=3)
    import os
    import time

    pid = int(pid_file.read_text())
    for _ in range(50):  # the killed worker is reaped by init shortly after
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the script's worker process outlived the timeout")


def test_check_names_a_stale_block_with_a_diff_and_passes_a_current_one(monkeypatch, tmp_path):
    committed = tmp_path / "committed"
    committed.mkdir()
    monkeypatch.setattr(regenerate, "GENERATED", committed)
    script = tmp_path / "toy.py"
    script.write_text("from system.docs import write_generated\n"
                      "write_generated('toy', '| FEEKF | 10 ms |\\n')\n")
    monkeypatch.setitem(regenerate.BLOCKS, "toy", regenerate.Block(
        f"python {script}", regenerate.DETERMINISTIC))
    (committed / "toy.md").write_text("<!-- made by: x; revision y -->\n| FEEKF | 10 ms |\n")
    lines = []
    assert regenerate.regenerate(["toy"], check=True, out=lambda *a, **k: lines.append(a[0])) == 0
    (committed / "toy.md").write_text("| FEEKF | 12 ms |\n")
    lines.clear()
    assert regenerate.regenerate(["toy"], check=True, out=lambda *a, **k: lines.append(a[0])) == 1
    report = "\n".join(lines)
    assert "STALE toy" in report and "-| FEEKF | 12 ms |" in report and "+| FEEKF | 10 ms |" in report


def test_write_generated_records_command_and_revision_and_can_write_elsewhere(monkeypatch, tmp_path):
    monkeypatch.setenv(docs.OUTPUT_ENV, str(tmp_path))
    monkeypatch.setattr(sys, "argv", [str(REPO / "bench" / "toy.py"), "--engine", "native"])
    path = docs.write_generated("toy", "| a | 1 |\n")
    assert path == tmp_path / "toy.md" and not (GENERATED / "toy.md").exists()
    made_by, rest = split_provenance(path.read_text())
    assert made_by["command"] == "python bench/toy.py --engine native" and rest == "| a | 1 |\n"
    assert made_by["revision"] != ""
    # rewriting a file keeps one provenance line
    docs.write_generated("toy", path.read_text())
    assert path.read_text().count("<!-- made by:") == 1


@pytest.mark.parametrize("text, figures", [
    ("stops within 0.75 s and 400 N", ["0.75 s", "400 N"]),
    ("a 3 099 s campaign, 17-20 % cheaper, 6.2 to 8.5 µs", ["3 099 s", "17-20 %", "6.2 to 8.5 µs"]),
    ("34 ± 3 ms, 30 stiff impacts, EN 12453, Figs. 7-9", ["34 ± 3 ms"]),
    ("`k_feekf = 4.5`, 5.6 mm and 2 MB", ["5.6 mm", "2 MB"]),
])
def test_prose_figures_are_numbers_with_a_unit(text, figures):
    assert [m.group(0) for _, m in regenerate.prose_figures(text)] == figures


def test_a_prose_figure_found_in_a_block_of_the_page_or_a_constant_is_no_offender(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("The campaign takes 6.8 s; FEEKF 10 ± 1 ms, the paper 34 ± 3 ms, EN 12453 "
                    "400 N and 500 mm; the gate at 0.2 m/s; typed: 7.7 s.\n\n"
                    "<!-- generated: toy -->\n| wall | 6.8 |\n| FEEKF | 10 ± 1 |\n"
                    "<!-- end generated -->\n```\nfeekf campaign  # 99 s\n```\n")
    assert [figure for _, figure in regenerate.offenders(page)] == ["7.7 s"]
