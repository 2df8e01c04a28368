"""The import graph of the project's packages (feekf_fmu/, system/), read from the sources with
`ast`: every import, at module level or inside a function, is an edge from module to module.

The layers: feekf_fmu (the detector, what goes into the FMU) below system (the runner, the
studies, the builds in system/build/); the command line system/cli.py above every library
module. A circle of imports, an import of system from feekf_fmu or of system.cli from a library
module fails here, naming the modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("feekf_fmu", "system")
#: the console entry point ([project.scripts] feekf = "system.cli:main"): the only importer allowed
CLI = "system.cli"


def module_name(path: Path, root: Path = REPO) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path = REPO) -> dict[str, Path]:
    """Dotted name -> source file, for every .py of the project's packages."""
    return {module_name(path, root): path
            for package in PACKAGES for path in sorted((root / package).rglob("*.py"))}


def imported_modules(module: str, path: Path, modules: dict) -> set[str]:
    """The project modules `module` imports anywhere in its source (functions included).

    ``from a.b import c`` imports the module ``a.b.c`` if there is one, else ``a.b``."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from . import x, from ..a import b
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                       for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # import a.b.c -> the deepest project module
                target = target.rpartition(".")[0]
            if target and target != module:
                found.add(target)
    return found


def import_graph(root: Path = REPO) -> dict[str, set[str]]:
    modules = project_modules(root)
    return {name: imported_modules(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The circles of `graph`: its strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_module_and_function_level_imports():
    graph = import_graph()
    assert "system.atomic" in graph["system.build.codegen"]      # module level
    assert "system.build.python_fmu" in graph["system.build.registry"]  # inside build_detector
    assert "feekf_fmu.slave" in graph["system.build.models"]     # inside detector_python_model


def test_no_import_circle_between_project_modules():
    assert cycles(import_graph()) == []


def test_the_detector_package_never_imports_the_system():
    graph = import_graph()
    reaching_up = {m: sorted(t for t in targets if t.split(".")[0] == "system")
                   for m, targets in graph.items() if m.split(".")[0] == "feekf_fmu"}
    assert {m: t for m, t in reaching_up.items() if t} == {}


def test_no_library_module_imports_the_command_line():
    graph = import_graph()
    assert sorted(m for m, targets in graph.items() if CLI in targets) == []


def test_a_planted_circle_and_upward_imports_are_caught(tmp_path):
    """The checks above on a copy of the packages with three violations planted."""
    import shutil

    for package in PACKAGES:
        shutil.copytree(REPO / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "feekf_fmu" / "planted.py").write_text("def f():\n    from system import plots\n")
    with open(tmp_path / "system" / "atomic.py", "a") as f:  # atomic <- plots <- ... <- atomic
        f.write("\n\ndef planted():\n    from system.plots import save_figure\n")
    with open(tmp_path / "system" / "docs.py", "a") as f:
        f.write("\n\ndef planted():\n    from system.cli import main\n")
    graph = import_graph(tmp_path)
    assert any({"system.atomic", "system.plots"} <= set(c) for c in cycles(graph))
    assert "system.plots" in graph["feekf_fmu.planted"]
    assert CLI in graph["system.docs"]
