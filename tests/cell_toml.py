"""Cell-file text from plain data, for tests that write cell files for real processes."""

from __future__ import annotations

import json
from typing import Any


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value) if value != float("inf") else "inf"


def toml_lines(data: dict[str, Any], prefix: str = "") -> list[str]:
    """Plain values and nested tables as TOML lines; a list of tables is an array of tables."""
    lines: list[str] = []
    if prefix:
        lines.append(f"[{prefix}]")
    lines += [
        f"{k} = {toml_value(v)}"
        for k, v in data.items()
        if not isinstance(v, dict) and not _table_list(v)
    ]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += toml_lines(v, f"{prefix}.{k}" if prefix else k)
        elif _table_list(v):
            for item in v:
                lines.append(f"[[{prefix}.{k}]]" if prefix else f"[[{k}]]")
                lines += [f"{ik} = {toml_value(iv)}" for ik, iv in item.items()]
    return lines


def _table_list(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)
