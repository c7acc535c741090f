"""JSON-lines files that another process may be appending to (the supervisor's restarts.jsonl)."""

from __future__ import annotations

import json
from typing import Any


def objects(text: str) -> list[dict[str, Any]]:
    """The JSON objects of a JSON-lines text; a line that is not one (a partial line, being
    written as it is read) is skipped, to be read next time."""
    out: list[dict[str, Any]] = []
    for line in text.splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict):
            out.append(entry)
    return out
