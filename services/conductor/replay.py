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

It reads the file with Rerun's chunk reader (rerun.chunk, part of rerun-sdk); time columns are
cast to integers, so no pandas is needed. Recordings of `--robot` games work the same: their
images come from the hardware gateway, through the same conductor.
"""

from __future__ import annotations

import argparse
import io
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import chess
import chess.pgn
import pyarrow as pa

from schemas import keys
from schemas.messages import DetectMoveReply, DetectMoveRequest, Image
from services.common import bus, image_codec, recording

PLY_ENTITY = "/game/ply_record"
CAMERA_ENTITY = "/camera/image"
ROOT = Path(__file__).resolve().parents[2]
VISION_TIMEOUT_S = 30.0


class ReplayError(Exception):
    """A recording that cannot be replayed (missing, unreadable, without plies)."""


@dataclass(frozen=True)
class PlyRecord:
    """One confirmed ply as the conductor logged it."""

    ply: int
    uci: str
    san: str
    fen_after: str


@dataclass(frozen=True)
class VisionInput:
    """One image the conductor sent to vision."""

    role: str
    fen: str
    stamp_ns: int
    png: bytes

    def message(self) -> Image:
        """The image as the Image message vision was sent."""
        return image_codec.encode(recording.decode_png(self.png), self.stamp_ns / 1e9)


@dataclass(frozen=True)
class PlyInputs:
    """A ply with the position before it and the images its move was read from."""

    record: PlyRecord
    fen_before: str
    before: VisionInput | None
    after: VisionInput | None


def _column(batch: pa.RecordBatch, name: str) -> list[Any]:
    """A column as Python values; lists of one element are unwrapped; durations become ns."""
    if name not in batch.schema.names:
        return [None] * batch.num_rows
    col = batch.column(batch.schema.names.index(name))
    if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
        return list(col.cast(pa.int64()).to_pylist())
    values = col.to_pylist()
    return [v[0] if isinstance(v, list) and len(v) == 1 else v for v in values]


def read_recording(path: Path) -> tuple[list[PlyRecord], list[VisionInput]]:
    """The plies (in ply order, the last record of each number) and the vision inputs (in
    sim-time order) of one recording file."""
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    from rerun.chunk import RrdReader

    plies: dict[int, PlyRecord] = {}
    inputs: list[tuple[int, int, VisionInput]] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a file still being written has no footer yet
        try:
            chunks = list(RrdReader(str(path)).stream())
        except Exception as exc:
            raise ReplayError(f"{path}: not a readable Rerun recording ({exc})") from None
    for order, chunk in enumerate(chunks):
        if chunk.entity_path not in (PLY_ENTITY, CAMERA_ENTITY):
            continue
        batch = chunk.to_record_batch()
        if chunk.entity_path == PLY_ENTITY:
            for ply, uci, san, fen in zip(_column(batch, "ply_number"), _column(batch, "uci"),
                                          _column(batch, "san"), _column(batch, "fen_after"),
                                          strict=True):
                if ply is not None and uci:
                    plies[int(ply)] = PlyRecord(int(ply), str(uci), str(san), str(fen))
            continue
        for i, (role, fen, stamp, blob) in enumerate(zip(
                _column(batch, "role"), _column(batch, "fen"), _column(batch, "sim_time"),
                _column(batch, "EncodedImage:blob"), strict=True)):
            if role is None or blob is None:
                continue
            data = bytes(blob) if not isinstance(blob, bytes) else blob
            inputs.append((int(stamp or 0), order * 100000 + i,
                           VisionInput(str(role), str(fen), int(stamp or 0), data)))
    inputs.sort(key=lambda t: (t[0], t[1]))
    return [plies[p] for p in sorted(plies)], [v for _, _, v in inputs]


def ply_inputs(plies: list[PlyRecord], inputs: list[VisionInput]) -> list[PlyInputs]:
    """Each ply with its before/after images: the last pair read against the FEN that the
    ply's move turns into its recorded FEN after (a FEN names one ply of a game)."""
    by_fen: dict[str, dict[str, VisionInput]] = {}
    for v in inputs:
        if v.role in ("before", "after"):
            by_fen.setdefault(v.fen, {})[v.role] = v
    out = []
    previous_after: str | None = None
    for rec in plies:
        fen_before = previous_after
        for fen in by_fen:
            board = chess.Board(fen)
            try:
                board.push_uci(rec.uci)
            except ValueError:
                continue
            if board.fen() == rec.fen_after:
                fen_before = fen
        pair = by_fen.get(fen_before or "", {})
        out.append(PlyInputs(rec, fen_before or "", pair.get("before"), pair.get("after")))
        previous_after = rec.fen_after
    return out


def moves_in_recording(path: Path) -> list[str]:
    """UCI moves of the game in a recording, in ply order."""
    return [p.uci for p in read_recording(path)[0]]


def entity_roots(path: Path) -> set[str]:
    """The first path component of every entity in a recording."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {chunk.entity_path.strip("/").split("/")[0]
                for chunk in RrdReader(str(path)).stream()
                if not chunk.entity_path.startswith("/__")}


def pgn_text(plies: list[PlyInputs]) -> str:
    """The recorded game as standard PGN (SetUp/FEN headers when it did not start at the
    standard position; the result from the final position, `*` when undecided)."""
    if not plies:
        raise ReplayError("the recording holds no plies")
    start = plies[0].fen_before or chess.STARTING_FEN
    board = chess.Board(start)
    game = chess.pgn.Game()
    game.headers["Event"] = "ChessBot game (from its recording)"
    if start != chess.STARTING_FEN:
        game.setup(board)
    node: chess.pgn.GameNode = game
    for p in plies:
        move = chess.Move.from_uci(p.record.uci)
        if move not in board.legal_moves:
            raise ReplayError(f"ply {p.record.ply}: {p.record.uci} is not legal in {board.fen()}")
        node = node.add_variation(move)
        board.push(move)
    outcome = board.outcome(claim_draw=True)
    game.headers["Result"] = outcome.result() if outcome else "*"
    out = io.StringIO()
    print(game, file=out, end="\n\n")
    return out.getvalue()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def own_vision() -> Iterator[str]:
    """A router and a vision service of our own on free loopback ports; yields the endpoint."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-m", "services.router", "--listen", endpoint],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(0.3)
        procs.append(subprocess.Popen([sys.executable, "-m", "services.vision", "--bus",
                                       endpoint], cwd=ROOT, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        yield endpoint
    finally:
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@dataclass(frozen=True)
class Check:
    """One ply's re-read: what vision says today about the recorded images."""

    ply: int
    recorded: str
    seen: str
    agrees: bool


def check_vision(plies: list[PlyInputs], endpoint: str, *, cell: str = keys.DEFAULT_CELL,
                 ready_timeout_s: float = 60.0) -> list[Check]:
    """Each ply's recorded before/after images through the vision service on `endpoint`."""
    checks = []
    with bus.client_session(bus.BusOptions(connect=(endpoint,))) as session:
        bus.wait_for_services(session, cell, ["vision"], timeout_s=ready_timeout_s)
        key = keys.build(keys.Routes.VISION_DETECT_MOVE, cell)
        for p in plies:
            if p.before is None or p.after is None:
                checks.append(Check(p.record.ply, p.record.uci, "(no images recorded)", False))
                continue
            request = DetectMoveRequest(fen_before=p.fen_before, image_before=p.before.message(),
                                        image_after=p.after.message())
            try:
                reply = bus.request(session, key, request, DetectMoveReply,
                                    timeout_s=VISION_TIMEOUT_S)
                seen = reply.move_uci or f"desync ({', '.join(reply.desync_squares)})"
            except bus.BusError as exc:
                seen = f"refused: {exc}"
            checks.append(Check(p.record.ply, p.record.uci, seen, seen == p.record.uci))
    return checks


def table(checks: list[Check]) -> str:
    """The agreement table, one line a ply."""
    lines = [f"{'ply':>4}  {'recorded':<8}  {'vision now':<28}  agrees"]
    lines += [f"{c.ply:>4}  {c.recorded:<8}  {c.seen:<28}  {'yes' if c.agrees else 'NO'}"
              for c in checks]
    bad = [c.ply for c in checks if not c.agrees]
    lines.append(f"{len(checks) - len(bad)}/{len(checks)} plies agree"
                 + (f"; disagreement at ply {', '.join(map(str, bad))}" if bad else ""))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="chessbot replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", type=Path, help="a recording.rrd (finished or still growing)")
    p.add_argument("--pgn", type=Path, default=None, help="write the game as PGN to this file")
    p.add_argument("--vision", action="store_true",
                   help="re-read every ply's recorded images with the vision service of today")
    p.add_argument("--bus", default=None,
                   help="Zenoh endpoint whose vision service to use (default: start one)")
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
