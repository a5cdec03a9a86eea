"""Functions stay short enough to read: the pose and validity path, where most changes land, in 60
lines each, everything else in 100 (issue 21)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
LIMITS = ((REPO / "appliance" / "pose", 60), (REPO / "appliance", 100), (REPO / "plugins", 100))


def _too_long(root: Path, limit: int, base: Path = REPO) -> list[str]:
    out = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    out.append(f"{path.relative_to(base)}:{node.lineno} {node.name}: {lines} lines > {limit}")
    return out


def test_no_function_is_longer_than_its_part_of_the_code_allows():
    assert [line for root, limit in LIMITS for line in _too_long(root, limit)] == []


def test_the_scan_finds_a_long_function(tmp_path):
    (tmp_path / "long.py").write_text("def f():\n" + "    x = 1\n" * 60 + "\n\nasync def g():\n    pass\n")
    assert _too_long(tmp_path, 60, tmp_path) == ["long.py:1 f: 61 lines > 60"]
    assert _too_long(tmp_path, 61, tmp_path) == []
