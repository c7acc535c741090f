"""`python -m services.conductor.replay recording.rrd`: the game's moves from the recording alone.

The conductor logs each confirmed ply to `game/move` as text `<ply> <uci> <san>` on the `ply`
sequence timeline; this reads them back with Rerun's chunk reader and prints a PGN-style list,
so a recording can be checked against game.pgn without the game directory.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rerun.chunk import RrdReader

MOVE_ENTITY = "/game/move"


def moves_in_recording(path: Path) -> list[str]:
    """UCI moves of the game in a recording, in ply order."""
    by_ply: dict[int, str] = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != MOVE_ENTITY:
            continue
        batch = chunk.to_record_batch()
        if "TextLog:text" not in batch.schema.names:
            continue
        # Only the text column: converting the time columns needs pandas (nanoseconds).
        for texts in batch.column("TextLog:text").to_pylist():
            for text in texts or []:
                ply, uci = text.split()[:2]
                by_ply[int(ply)] = uci
    return [by_ply[p] for p in sorted(by_ply)]


def entity_roots(path: Path) -> set[str]:
    """The first path component of every entity in a recording (one per service)."""
    return {chunk.entity_path.strip("/").split("/")[0]
            for chunk in RrdReader(str(path)).stream() if not chunk.entity_path.startswith("/__")}


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m services.conductor.replay recording.rrd", file=sys.stderr)
        return 2
    moves = moves_in_recording(Path(argv[0]))
    print(" ".join(moves))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
