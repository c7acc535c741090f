"""`python -m schemas.export [DIR]`: write the JSON Schema of every message to schemas/json/.

A non-Python robot speaks the bus from these files; tests/test_schemas.py fails when they drift
from schemas/messages.py.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from schemas.codec import json_schema
from schemas.messages import ALL_MESSAGES

JSON_DIR = Path(__file__).resolve().parent / "json"


def rendered() -> dict[str, str]:
    """File name -> schema text for every message type."""
    return {
        f"{cls.KIND}.schema.json": json.dumps(json_schema(cls), indent=2) + "\n"
        for cls in ALL_MESSAGES
    }


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else JSON_DIR
    out.mkdir(parents=True, exist_ok=True)
    files = rendered()
    for stale in set(p.name for p in out.glob("*.schema.json")) - set(files):
        (out / stale).unlink()
    for name, text in files.items():
        (out / name).write_text(text)
    print(f"wrote {len(files)} schemas to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
