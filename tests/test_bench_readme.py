"""bench/README.md names every script of bench/, and every script a generated block's command
runs exists: a newcomer finds what each script measures, and no block points at a script gone."""
from __future__ import annotations

import importlib.util
import re
import shlex
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BENCH = REPO / "bench"
_spec = importlib.util.spec_from_file_location("regenerate", BENCH / "regenerate.py")
regenerate = sys.modules.setdefault("regenerate", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(regenerate)


def _named_in_readme() -> set[str]:
    return set(re.findall(r"`([\w/]+\.py)`", (BENCH / "README.md").read_text()))


def test_every_bench_script_is_described_in_bench_readme():
    scripts = [*BENCH.glob("*.py"), *(BENCH / "experiments").glob("*.py")]
    missing = sorted(p.relative_to(BENCH).as_posix() for p in scripts
                     if p.relative_to(BENCH).as_posix() not in _named_in_readme())
    assert not missing, f"bench/README.md does not describe: {missing}"


def test_no_block_runs_an_experiment():
    """bench/experiments/ holds lab notebooks: no generated block of the docs depends on one."""
    commands = [c for block in regenerate.BLOCKS.values() for c in (block.command, block.check) if c]
    assert not [c for c in commands if "bench/experiments/" in c]


def test_bench_readme_names_only_scripts_that_exist():
    gone = sorted(name for name in _named_in_readme() if not (REPO / name).exists()
                  and not (BENCH / name).exists())
    assert not gone, f"bench/README.md names scripts that do not exist: {gone}"


def test_every_block_command_runs_a_script_that_exists():
    scripts = {}
    for name, block in regenerate.BLOCKS.items():
        for command in filter(None, (block.command, block.check)):
            words = shlex.split(command)
            if words[:1] == ["python"] and words[1].endswith(".py"):
                scripts.setdefault(words[1], []).append(name)
    missing = {script: blocks for script, blocks in scripts.items() if not (REPO / script).exists()}
    assert scripts and not missing, f"blocks whose command runs no script: {missing}"
