"""Board-check figures (not a test): the learned vision's check of a later image against the
position it should show (LearnedVision.check, services/vision/board_check.py), on the images of
a recorded game.

A fresh learner learns from the recording's first image, then reads every confirmed ply from
its before and after images as the game did (the look keeps what confirmed moves show) and
checks each after-image against the ply's position: a refusal there is a right board refused.
Then against wrong positions made from it, `--mutations` of each kind a ply: a piece the image
has left out of the position (extra), a piece added on an empty square (missing), a piece's
colour turned (colour); a mutation counts as named when its square is among those refused, and
by how much nearer pieces' bodies leave it seen.

Same-run baseline: the check before board_check (the blind full-board read, compared on the
squares seen at least CHECK_SEEN whole), on the same images and positions.

Run: python bench/bench_board_check.py --recording GAME/recording.rrd
        --cell-file deploy/cells/tournament.toml
"""

from __future__ import annotations

import argparse
import random
import time
from collections.abc import Callable
from pathlib import Path

import chess
import numpy as np

from services.common import recording
from services.common.cell import load_cell
from services.replay.recording_file import ply_inputs, read_recording
from services.vision.learned import CHECK_SEEN, LearnedVision
from services.vision.learned_core import LearnedCore, intrinsics_for_cell

Check = Callable[[np.ndarray, chess.Board], list[int]]


def blind_check(vision: LearnedVision) -> Check:
    """The check before board_check: the blind read on the squares seen CHECK_SEEN whole."""

    def check(image: np.ndarray, board: chess.Board) -> list[int]:
        seen = vision.read_board(image)
        want = board.piece_map()
        return [
            s
            for s in chess.SQUARES
            if vision._seen_share(s, set(want)) >= CHECK_SEEN
            and (
                (seen.get(s) is None) != (want.get(s) is None)
                or (s in seen and s in want and seen[s].color != want[s].color)
            )
        ]

    return check


def mutations(board: chess.Board, n: int, rng: random.Random) -> list[tuple[str, int, chess.Board]]:
    """(kind, square, wrong position) of each kind, n each."""
    occupied = [s for s, p in board.piece_map().items() if p.piece_type != chess.KING]
    empty = [s for s in chess.SQUARES if board.piece_at(s) is None]
    out = []
    for s in rng.sample(occupied, min(n, len(occupied))):
        m = board.copy(stack=False)
        m.remove_piece_at(s)
        out.append(("extra", s, m))
    for s in rng.sample(empty, min(n, len(empty))):
        m = board.copy(stack=False)
        m.set_piece_at(s, chess.Piece(chess.PAWN, rng.random() < 0.5))
        out.append(("missing", s, m))
    for s in rng.sample(occupied, min(n, len(occupied))):
        m = board.copy(stack=False)
        piece = board.piece_at(s)
        assert piece is not None
        m.set_piece_at(s, chess.Piece(piece.piece_type, not piece.color))
        out.append(("colour", s, m))
    return out


class Tally:
    """One check's figures."""

    def __init__(self) -> None:
        self.right = 0
        self.refused: list[str] = []
        self.named: dict[tuple[str, bool], list[int]] = {}
        self.seconds = 0.0

    def add(self, kind: str, whole: bool, named: bool) -> None:
        got = self.named.setdefault((kind, whole), [0, 0])
        got[0] += int(named)
        got[1] += 1

    def line(self, name: str) -> str:
        parts = [f"{name}: right boards refused {len(self.refused)} of {self.right}"]
        if self.refused:
            parts.append(f"({', '.join(self.refused)})")
        for (kind, whole), (hit, n) in sorted(self.named.items()):
            parts.append(f"{kind} {'seen whole' if whole else 'hidden'} {hit}/{n}")
        return "; ".join(parts) + f"; {self.seconds:.1f} s"


def run(args: argparse.Namespace) -> tuple[dict[str, Tally], dict[tuple[bool, int], float]]:
    plies, inputs = read_recording(Path(args.recording))
    core = LearnedCore(intrinsics_for_cell(load_cell(Path(args.cell_file))))
    first = next(v for v in inputs if v.role in ("read", "before"))
    assert core.read_board(recording.decode_png(first.png), first.fen).matches
    vision = core.vision
    checks: dict[str, Check] = {
        "board_check": lambda image, board: vision.check(image, board)[0],
        "blind (baseline)": blind_check(vision),
    }
    tallies = {name: Tally() for name in checks}
    rng = random.Random(args.seed)
    for p in ply_inputs(plies, inputs):
        if p.before is None or p.after is None:
            continue
        after = recording.decode_png(p.after.png)
        core.detect_move(p.fen_before, recording.decode_png(p.before.png), after)
        board = chess.Board(p.record.fen_after)
        wrong = mutations(board, args.mutations, rng)
        for name, check in checks.items():
            t, t0 = tallies[name], time.perf_counter()
            t.right += 1
            if check(after, board):
                t.refused.append(f"ply {p.record.ply}")
            for kind, s, m in wrong:
                whole = vision._seen_share(s, set(m.piece_map())) >= CHECK_SEEN
                t.add(kind, whole, s in check(after, m))
            t.seconds += time.perf_counter() - t0
    return tallies, vision.heights


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recording", required=True)
    ap.add_argument("--cell-file", required=True)
    ap.add_argument("--mutations", type=int, default=2, help="of each kind a ply")
    ap.add_argument("--seed", type=int, default=0)
    tallies, heights = run(ap.parse_args())
    for name, tally in tallies.items():
        print(tally.line(name))
    shown = {chess.Piece(t, c).symbol(): round(h, 2) for (c, t), h in sorted(heights.items())}
    print(f"tallest side views the game showed (squares): {shown}")


if __name__ == "__main__":
    main()
