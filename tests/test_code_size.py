"""The package stays readable: no function over 80 lines, no module over 400 lines.

A longer function does several things and gets split into named steps; a longer module
holds several subjects and gets split by subject (docs/development.md).
"""
from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "vertebraflow"
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 400


def long_functions(path: Path, limit=MAX_FUNCTION_LINES) -> list:
    """``(name, lines)`` of every function or method in ``path`` longer than ``limit`` lines
    (from its ``def`` to its last line, decorators and docstring included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > limit]


def modules():
    return sorted(SRC.rglob("*.py"))


def test_no_function_over_80_lines():
    found = [f"{p.relative_to(SRC)}: {name} ({n} lines)" for p in modules() for name, n in long_functions(p)]
    assert not found, "split these into named steps:\n" + "\n".join(found)


def test_no_module_over_400_lines():
    found = [f"{p.relative_to(SRC)} ({n} lines)" for p in modules()
             if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    assert not found, "split these modules by subject:\n" + "\n".join(found)


def test_the_check_sees_a_long_function(tmp_path):
    body = "\n".join(f"        x{i} = {i}" for i in range(80))
    path = tmp_path / "m.py"
    path.write_text(f"def short():\n    return 1\n\n\nclass C:\n    def long(self):\n{body}\n")
    assert long_functions(path) == [("long", 81)]
