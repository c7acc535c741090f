"""`chessbot replay recording.rrd`: a recorded game, played back into the services of today.

Like a bag player: the recording holds every confirmed ply (`game/ply_record`: number, UCI,
SAN, FEN after) and every image the conductor sent to vision (`camera/image`, tagged with its
role `before`/`after`/`read` and the FEN it was read against). From those alone:

- no option: print the moves;
- `--pgn FILE`: write the game as standard PGN;
- `--vision`: send each ply's recorded before/after images to the vision service running now
  and print a table (ply, recorded move, what vision reads today, agreement); exit 1 on any
  disagreement. With `--bus` it asks the vision service on that bus; without, it starts a
  router and a vision service of its own on free loopback ports and stops them after.

The file is read by recording_file.py, the re-read done by vision_check.py. Recordings of
`--robot` games work the same: their images come from the hardware gateway, through the same
conductor.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from schemas import keys
from services.common import bus
from services.replay.recording_file import ReplayError, pgn_text, ply_inputs, read_recording
from services.replay.vision_check import check_vision, own_vision, table


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="chessbot replay",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recording", type=Path, help="a recording.rrd (finished or still growing)")
    p.add_argument("--pgn", type=Path, default=None, help="write the game as PGN to this file")
    p.add_argument(
        "--vision",
        action="store_true",
        help="re-read every ply's recorded images with the vision service of today",
    )
    p.add_argument(
        "--bus",
        default=None,
        help="Zenoh endpoint whose vision service to use (default: start one)",
    )
    p.add_argument("--cell", default=keys.DEFAULT_CELL, help="cell id of that vision service")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        plies = ply_inputs(*read_recording(args.recording))
        if not plies:
            raise ReplayError(f"{args.recording}: the recording holds no plies")
        if args.pgn is not None:
            args.pgn.write_text(pgn_text(plies))
            print(f"wrote {args.pgn} ({len(plies)} plies)")
        if not args.vision:
            if args.pgn is None:
                print(" ".join(p.record.uci for p in plies))
            return 0
        if args.bus:
            checks = check_vision(plies, args.bus, cell=args.cell)
        else:
            with own_vision() as endpoint:
                checks = check_vision(plies, endpoint)
    except (ReplayError, bus.BusError, OSError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    print(table(checks))
    return 0 if all(c.agrees for c in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
