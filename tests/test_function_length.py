"""No function in services/ or schemas/ is longer than MAX_LINES (issue 24): a function that
does one thing fits on a screen."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
MAX_LINES = 60
"""Lines from a function's `def` (or its first decorator) to its last line, docstring included."""
CHECKED = ["services", "schemas"]
"""Every folder the rule covers."""


def long_functions(folder: Path, max_lines: int = MAX_LINES) -> list[str]:
    """`path:line name (N lines)` for each function or method in `folder` over `max_lines`."""
    found = []
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                length = (node.end_lineno or node.lineno) - first + 1
                if length > max_lines:
                    found.append(
                        f"{path.relative_to(folder.parent)}:{node.lineno} {node.name} "
                        f"({length} lines)"
                    )
    return found


def test_the_check_finds_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (tmp_path / "long.py").write_text(f"def long():\n{body}\n\ndef short():\n    return 1\n")
    found = long_functions(tmp_path)
    assert len(found) == 1 and "long (61 lines)" in found[0], found


@pytest.mark.parametrize("folder", CHECKED)
def test_no_function_is_longer_than_the_limit(folder: str) -> None:
    path = ROOT / folder
    assert path.is_dir(), f"{folder} is not a folder"
    assert not long_functions(path), long_functions(path)
