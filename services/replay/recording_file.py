"""A recording.rrd as the replay reads it: the confirmed plies (`game/ply_record`) and the
images the conductor sent to vision (`camera/image`), matched ply by ply; and the game as PGN.

It reads the file with Rerun's chunk reader (rerun.chunk, part of rerun-sdk); time columns are
cast to integers, so no pandas is needed.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import chess
import chess.pgn
import pyarrow as pa

from schemas.messages import Image
from services.common import image_codec, recording

PLY_ENTITY = "/game/ply_record"
CAMERA_ENTITY = "/camera/image"


class ReplayError(Exception):
    """A recording that cannot be replayed (missing, unreadable, without plies)."""


@dataclass(frozen=True)
class RecordedPly:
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

    record: RecordedPly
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


def read_recording(path: Path) -> tuple[list[RecordedPly], list[VisionInput]]:
    """The plies (in ply order, the last record of each number) and the vision inputs (in
    sim-time order) of one recording file."""
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    from rerun.chunk import RrdReader

    plies: dict[int, RecordedPly] = {}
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
            for ply, uci, san, fen in zip(
                _column(batch, "ply_number"),
                _column(batch, "uci"),
                _column(batch, "san"),
                _column(batch, "fen_after"),
                strict=True,
            ):
                if ply is not None and uci:
                    plies[int(ply)] = RecordedPly(int(ply), str(uci), str(san), str(fen))
            continue
        for i, (role, fen, stamp, blob) in enumerate(
            zip(
                _column(batch, "role"),
                _column(batch, "fen"),
                _column(batch, "sim_time"),
                _column(batch, "EncodedImage:blob"),
                strict=True,
            )
        ):
            if role is None or blob is None:
                continue
            data = bytes(blob) if not isinstance(blob, bytes) else blob
            inputs.append(
                (
                    int(stamp or 0),
                    order * 100000 + i,
                    VisionInput(str(role), str(fen), int(stamp or 0), data),
                )
            )
    inputs.sort(key=lambda t: (t[0], t[1]))
    return [plies[p] for p in sorted(plies)], [v for _, _, v in inputs]


def ply_inputs(plies: list[RecordedPly], inputs: list[VisionInput]) -> list[PlyInputs]:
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
        return {
            chunk.entity_path.strip("/").split("/")[0]
            for chunk in RrdReader(str(path)).stream()
            if not chunk.entity_path.startswith("/__")
        }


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
