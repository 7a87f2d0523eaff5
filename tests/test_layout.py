"""The package's layout floors: small modules, short functions, and neighbours that use only
each other's public names. A module or function may exceed its size only with a written reason
in its docstring, a line starting "Longer than the floor:"."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "hullcap"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 100
REASON = "Longer than the floor:"


def _modules():
    for p in sorted(SRC.rglob("*.py")):
        yield p, ast.parse(p.read_text(encoding="utf-8"))


def test_modules_and_functions_are_small():
    big = []
    for p, tree in _modules():
        n = p.read_text(encoding="utf-8").count("\n")
        if n > MAX_MODULE_LINES and REASON not in (ast.get_docstring(tree) or ""):
            big.append(f"{p.relative_to(SRC)}: {n} lines")
        for f in ast.walk(tree):
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = f.end_lineno - f.lineno + 1
                if length > MAX_FUNCTION_LINES and REASON not in (ast.get_docstring(f) or ""):
                    big.append(f"{p.relative_to(SRC)}:{f.lineno} {f.name}: {length} lines")
    assert not big, big


def test_no_module_imports_another_modules_private_names():
    found = []
    for p, tree in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                found += [f"{p.relative_to(SRC)}: {node.module}.{a.name}" for a in node.names
                          if a.name.startswith("_") and not a.name.startswith("__")]
    assert not found, found
