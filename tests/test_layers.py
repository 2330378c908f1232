"""The lower layers of trajopt import only downward (the developer guide's layering).

The stack, bottom up: utilities (errors, jsonio, provenance, tables), the math core (lie, lift,
attitude: no notion of agents or formations), the model (formation, alignment, realisation,
scenario) and the plant (simulate). Each module may import only the modules listed before it.
Two oracles: the import statements parsed from the source (every one, including those inside
functions), and the modules a fresh interpreter has loaded after importing the math core.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "trajopt"

#: Bottom-up order; a module may import only modules before it (utilities may be used anywhere).
UTILITIES = ("trajopt.errors", "trajopt.jsonio", "trajopt.provenance", "trajopt.tables")
MATH = ("trajopt.lie", "trajopt.lift", "trajopt.attitude")
MODEL = ("trajopt.formation", "trajopt.alignment", "trajopt.realisation", "trajopt.scenario")
PLANT = ("trajopt.simulate",)
STACK = UTILITIES + MATH + MODEL + PLANT


def source_files(module: str) -> list[Path]:
    """The files of a module, or of every module of a package."""
    path = ROOT.parent / Path(*module.split("."))
    if path.is_dir():
        return sorted(path.rglob("*.py"))
    return [path.with_suffix(".py")]


def owner(name: str) -> str | None:
    """The module of :data:`STACK` that ``name`` (a dotted module path) belongs to."""
    for m in STACK:
        if name == m or name.startswith(m + "."):
            return m
    return None


def trajopt_imports(path: Path, top: Path = ROOT.parent) -> set[str]:
    """Every trajopt module a file under ``top`` imports, at any depth (``from trajopt import
    x`` counts as ``trajopt.x``; relative imports are resolved against the file's package)."""
    package = ".".join(path.relative_to(top).with_suffix("").parts[:-1])
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("trajopt"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            if base == "trajopt":
                found.update(f"trajopt.{a.name}" for a in node.names)
            elif base.startswith("trajopt."):
                found.add(base)
    return found


@pytest.mark.parametrize("module", STACK)
def test_module_imports_only_modules_below_it(module):
    allowed = set(STACK[: STACK.index(module)])
    for path in source_files(module):
        for name in trajopt_imports(path):
            target = owner(name)
            assert target is not None and (target == module or target in allowed), (
                f"{path.relative_to(ROOT.parent)} imports {name}, which is not below {module}"
            )


def test_import_parser_sees_imports_inside_functions(tmp_path):
    """The parser itself: nested, aliased, package and relative forms are all found."""
    pkg = tmp_path / "trajopt" / "scenario"
    pkg.mkdir(parents=True)
    f = pkg / "x.py"
    f.write_text(
        "import trajopt.lie as L\n"
        "from trajopt import formation, simulate as s\n"
        "def g():\n    from trajopt.controllers.convex import ConvexMPC\n"
        "from .core import Scenario\nfrom .. import attitude\n"
    )
    assert trajopt_imports(f, top=tmp_path) == {
        "trajopt.lie",
        "trajopt.formation",
        "trajopt.simulate",
        "trajopt.controllers.convex",
        "trajopt.scenario.core",
        "trajopt.attitude",
    }


def test_importing_the_math_core_loads_no_model_module():
    code = (
        "import sys, trajopt.lie, trajopt.lift, trajopt.attitude\n"
        "print(' '.join(sorted(m for m in sys.modules if m.startswith('trajopt'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(out.stdout.split())
    assert loaded <= {"trajopt", *UTILITIES, *MATH}, loaded
    assert {"trajopt.lie", "trajopt.lift", "trajopt.attitude"} <= loaded
