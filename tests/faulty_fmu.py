"""A faulty FMU for the FMI callers' error-path tests: a real FMU whose binary is wrapped.

:func:`make_faulty` compiles a forwarder from the function types of the repo's own headers
(fmu_src/include/fmi2FunctionTypes.h or fmi3FunctionTypes.h): every function of the standard,
each calling the real binary's (dlopen'd beside it), but the one named at compile time
(``-DFAIL_CALL``), which returns Error (NULL for an instantiation) on its ``-DFAIL_NTH``-th call.
Every call made after that one, but the freeing of the instance (the cleanup any caller may do),
is counted and reported on stderr, so a test can assert that the caller stopped. Nothing of the
real FMU is changed.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

from system.build.codegen import REPO, find_compiler

INCLUDE = REPO / "fmu_src" / "include"
#: calls a caller may make after a failure: the cleanup
CLEANUP = ("fmi2FreeInstance", "fmi3FreeInstance")
#: what a failed call returns, by return type
FAILURE = {"fmi2Status": "fmi2Error", "fmi2Component": "NULL", "fmi3Status": "fmi3Error",
           "fmi3Instance": "NULL"}


def fmi_functions(version: int = 2) -> list[tuple[str, str, list[tuple[str, str]]]]:
    """(return type, name, [(parameter declaration, argument name)]) of every FMI 2.0 or 3.0
    function, read from the typedefs of fmi2FunctionTypes.h or fmi3FunctionTypes.h."""
    header = INCLUDE / f"fmi{version}FunctionTypes.h"
    text = re.sub(r"/\*.*?\*/", "", header.read_text(), flags=re.S)
    out = []
    for m in re.finditer(rf"typedef\s+([\w\s\*]+?)\s*\b(fmi{version}\w+)TYPE\s*\(([^)]*)\)\s*;",
                         text):
        returns, name, params = m.group(1).strip(), m.group(2), " ".join(m.group(3).split())
        args = []
        if params != "void":
            for i, param in enumerate(p.strip() for p in params.split(",")):
                words = [w for w in re.findall(r"[A-Za-z_]\w*", param) if w != "const"]
                last = words[-1]
                if len(words) == 1:
                    # unnamed (fmi2Byte[]): give it a name before its brackets
                    param = re.sub(r"(\[\])?$", lambda b: f" a{i}{b.group(0)}", param, count=1)
                    last = f"a{i}"
                args.append((param, last))
        out.append((returns, name, args))
    return out


def forwarder_source(version: int = 2) -> str:
    not_cleanup = " && ".join('strcmp(name, "%s")' % c for c in CLEANUP)
    lines = ["#define _GNU_SOURCE", "#include <dlfcn.h>", "#include <stdio.h>",
             "#include <string.h>", f'#include "fmi{version}FunctionTypes.h"',
             '#define EXPORT __attribute__((visibility("default")))',
             "static void *real_library(void) {",
             "    static void *h;",
             "    if (!h) h = dlopen(REAL_LIBRARY, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND);",
             "    return h;", "}",
             "static int calls_of_target, failed, after;",
             "EXPORT int planted_fault_calls_after(void) { return after; }",
             "EXPORT int planted_fault_failed(void) { return failed; }",
             "static int fault(const char *name) {",
             "    if (failed) {",
             f"        if ({not_cleanup}) {{",
             "            after++;",
             '            fprintf(stderr, "planted fault: %s called after the failed %s\\n", name, FAIL_CALL);',
             "        }",
             "        return 0;", "    }",
             "    if (!strcmp(name, FAIL_CALL) && ++calls_of_target == FAIL_NTH) {",
             '        failed = 1;',
             '        fprintf(stderr, "planted fault: %s fails (call %d)\\n", name, FAIL_NTH);',
             "        return 1;", "    }", "    return 0;", "}"]
    for returns, name, args in fmi_functions(version):
        params = ", ".join(p for p, _ in args) or "void"
        call = ", ".join(a for _, a in args)
        failure = FAILURE.get(returns)
        lines += [f"EXPORT {returns} {name}({params}) {{",
                  f"    static {name}TYPE *real;",
                  f'    if (!real) *(void **)&real = dlsym(real_library(), "{name}");']
        if failure:
            lines += [f'    if (fault("{name}")) return {failure};',
                      f"    if (!real) return {failure};",
                      f"    return real({call});"]
        elif returns == "void":
            lines += [f'    fault("{name}");', f"    if (real) real({call});"]
        else:
            lines += [f'    fault("{name}");', f"    return real ? real({call}) : NULL;"]
        lines.append("}")
    return "\n".join(lines) + "\n"


def make_faulty(fmu: Path, folder: Path, call: str, nth: int = 1) -> Path:
    """A copy of `fmu` (FMI 2.0 or 3.0, as `call` names) in `folder` whose `call` fails on its
    `nth` call; its path."""
    version = int(call[3])
    folder.mkdir(parents=True, exist_ok=True)
    unzipped = folder / "unzipped"
    if unzipped.exists():
        shutil.rmtree(unzipped)
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unzipped)
    (binary,) = (unzipped / "binaries").glob("*/*.so")
    real = folder / f"real-{binary.name}"  # outside the FMU: the path is compiled in
    shutil.copy2(binary, real)
    source = folder / "forwarder.c"
    source.write_text(forwarder_source(version))
    subprocess.run([find_compiler(), "-std=c99", "-O1", "-fPIC", "-shared", "-w",
                    "-I", str(REPO / "fmu_src" / "include"),
                    f'-DREAL_LIBRARY="{real}"', f'-DFAIL_CALL="{call}"', f"-DFAIL_NTH={nth}",
                    "-o", str(binary), str(source), "-ldl"], check=True, capture_output=True,
                   text=True)
    target = folder / f"{call}-{nth}-{Path(fmu).name}"
    with zipfile.ZipFile(target, "w") as zf:
        for path in sorted(unzipped.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(unzipped).as_posix())
    return target
