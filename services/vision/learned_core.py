"""The vision service's core for the learned pipeline (`--pipeline learned`): one cell's
LearnedVision, taught by the first image of a known position the conductor sends.

The conductor's messages carry that position already: a read-board request with its
`expected_fen` (the game's start check) or a detect-move request's `fen_before` with its
before-image (the first ply). Whichever comes first teaches vision the board; every later one
is read with what it learned. Told only the camera's intrinsics and the square size
(`intrinsics_for_cell`), nothing of the set, the colours, the pose or the light.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field

import chess
import numpy as np

from schemas.messages import CameraIntrinsics
from services.common.cell import Cell
from services.vision import board_pose
from services.vision.learned import LearnedVision, MoveResult, PositionMismatch

WHOLE_BOARD_EVERY = 8
"""Every this many detected moves, the reply measures every piece's offset, not only the moved
ones': a piece knocked between two plies' images (a hand, a neighbour's carry) shows in no
detection and would drift unseen (the classic core measured every piece each ply; measuring
all 32 costs about 60 ms, a ply's moved pieces a few)."""
REPORT_OFF_CENTRE_M = 0.003
"""Pieces farther than this from their square's centre are reported (as the classic core's
report_off_centre_m); the conductor re-centres those beyond its own threshold."""


def intrinsics_for_cell(cell: Cell) -> CameraIntrinsics:
    """What the learned pipeline may take of a cell file: the camera's image size and
    vertical field of view, and the square size."""
    return CameraIntrinsics(
        width_px=cell.camera.width_px,
        height_px=cell.camera.height_px,
        fovy_deg=cell.camera.fovy_deg,
        square_m=cell.geometry.square_m,
    )


@dataclass(frozen=True)
class BoardRead:
    """A read board: the FEN placement field and the squares that differ from the expected
    position (empty when none was given or it matches)."""

    placement: str
    mismatched: tuple[str, ...]
    matches: bool | None
    off_centre_m: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Square -> (dx, dy) metres, board frame, of the pieces farther than
    REPORT_OFF_CENTRE_M off their square's centre."""


class LearnedCore:
    """Learns on the first image of a known position, then reads moves and boards."""

    def __init__(self, intrinsics: CameraIntrinsics):
        self.vision = LearnedVision(intrinsics)
        self._outlines: tuple[board_pose.BoardPose, dict[str, np.ndarray]] | None = None
        """The pose the square outlines were last drawn for, and them."""
        self._detected = 0
        """Moves detected so far (every WHOLE_BOARD_EVERY-th reply measures every piece)."""

    @property
    def learned(self) -> bool:
        return self.vision.look is not None

    def unmeasured(self) -> dict[str, float]:
        """Colour -> the median offset (m) the learned off-centre measure read its centred
        learning-image pieces at, for the colours whose offsets are therefore not measured."""
        off = self.vision.off_centre_measure
        if off is None:
            return {}
        return {
            ("white" if c else "black"): m
            for c, m in off.learned_off_m.items()
            if not off.measured(c)
        }

    def square_heat(self) -> np.ndarray | None:
        """8 x 8 (row 0 = rank 8, column 0 = the a-file): the last detection's changed share of
        each square's foot, as the recording's `vision/square_heat` shows it."""
        change = self.vision.square_change
        if change is None:
            return None
        heat = np.zeros((8, 8), np.float32)
        for s in chess.SQUARES:
            heat[7 - chess.square_rank(s), chess.square_file(s)] = change[s]
        return heat

    def square_outlines_px(self) -> dict[str, np.ndarray]:
        """Each square's outline (5 x 2, closed) in camera pixels at the tracked pose, in
        Rerun's convention (pixel centres at +0.5); empty before the board is learned."""
        pose = self.vision.pose
        if pose is None:
            return {}
        if self._outlines is None or self._outlines[0] is not pose:
            s = pose.square_m
            out: dict[str, np.ndarray] = {}
            for sq in chess.SQUARES:
                x0, y0 = (chess.square_file(sq) - 4) * s, (chess.square_rank(sq) - 4) * s
                xs, ys = [x0, x0 + s, x0 + s, x0, x0], [y0, y0, y0 + s, y0 + s, y0]
                corners = np.stack([xs, ys, np.zeros(5)], axis=1)
                out[chess.square_name(sq)] = pose.project(corners) + 0.5
            self._outlines = (pose, out)
        return self._outlines[1]

    def calibrate(self, image: np.ndarray) -> tuple[bool, tuple[float, ...], str]:
        """(ok, outer corners a8, h8, h1, a1 as x0,y0,..., detail). Before a known position
        only the chequer's corners can be found (which corner is a1 needs the position)."""
        if self.learned:
            assert self.vision.pose is not None
            corners = self.vision.pose.outer_corners_px()
            return True, tuple(float(v) + 0.5 for v in np.asarray(corners).ravel()), ""
        try:
            grid = board_pose.find_grid(board_pose.to_gray(image))
        except board_pose.BoardNotFound as exc:
            return False, (), str(exc)
        return (
            True,
            (),
            (
                f"{len(grid.px)} chequer corners found; the board's orientation "
                "is learned from the first image of a known position"
            ),
        )

    def detect_move(self, fen_before: str, before: np.ndarray, after: np.ndarray) -> MoveResult:
        """The move between two images; the before-image teaches vision the board when
        nothing has yet (BoardNotFound, CannotLearn or PositionMismatch when it cannot)."""
        if not self.learned:
            self.vision.learn(before, fen_before)
        return self.vision.detect_move(fen_before, before, after)

    def off_centre_after(
        self, fen_before: str, move_uci: str, after: np.ndarray
    ) -> dict[str, tuple[float, float]]:
        """The moved pieces' offsets (their destination squares: a castling's rook too) in
        the after-image of a detected move, and every WHOLE_BOARD_EVERY-th time every
        piece's; those beyond REPORT_OFF_CENTRE_M."""
        board = chess.Board(fen_before)
        move = chess.Move.from_uci(move_uci)
        castle = board.is_castling(move)
        board.push(move)
        moved = [move.to_square]
        if castle:
            rank = chess.square_rank(move.to_square)
            moved.append(chess.square(5 if chess.square_file(move.to_square) == 6 else 3, rank))
        self._detected += 1
        if self._detected % WHOLE_BOARD_EVERY == 0:
            moved = list(board.piece_map())
        pieces = {s: p for s in moved if (p := board.piece_at(s)) is not None}
        return _reported(self.vision.off_centre(after, pieces))

    def read_board(
        self,
        image: np.ndarray,
        expected_fen: str | None,
        off_centre_of: Collection[int] | None = None,
    ) -> BoardRead:
        """What the board shows. Against an expected position, each square is checked where
        no nearer piece hides it: empty or occupied and the piece's colour (the type of a
        piece that moved is the one of the move vision read); without one, every square is
        read, the type by its learned shape. Offsets are measured of the pieces on
        `off_centre_of` (None: of every piece)."""
        if not self.learned:
            if expected_fen is None:
                raise board_pose.BoardNotFound(
                    "vision has not learned the board yet: send the first image with the "
                    "position it shows (expected_fen)"
                )
            try:
                self.vision.learn(image, expected_fen)
            except PositionMismatch as exc:
                return BoardRead(exc.seen, tuple(exc.squares), False)
            return BoardRead(chess.Board(expected_fen).board_fen(), (), True)
        if expected_fen is None:
            seen = self.vision.read_board(image)
            return BoardRead(
                _placement(seen),
                (),
                None,
                _reported(self.vision.off_centre(image, _only(seen, off_centre_of))),
            )
        wrong, seen = self.vision.check(image, chess.Board(expected_fen))
        want = chess.Board(expected_fen).piece_map()
        shown = {
            s: (want[s] if s in want and want[s].color == p.color else p) for s, p in seen.items()
        }
        return BoardRead(
            _placement(shown),
            tuple(chess.square_name(s) for s in wrong),
            not wrong,
            _reported(self.vision.off_centre(image, _only(shown, off_centre_of))),
        )


def _only(
    pieces: dict[int, chess.Piece], squares: Collection[int] | None
) -> dict[int, chess.Piece]:
    """The pieces on `squares` (None: all of them)."""
    return pieces if squares is None else {s: p for s, p in pieces.items() if s in squares}


def _reported(offsets: dict[int, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """Square name -> offset of those beyond REPORT_OFF_CENTRE_M."""
    return {
        chess.square_name(s): d
        for s, d in offsets.items()
        if float(np.hypot(*d)) > REPORT_OFF_CENTRE_M
    }


def _placement(placement: dict[int, chess.Piece]) -> str:
    board = chess.Board(None)
    for s, p in placement.items():
        board.set_piece_at(s, p)
    return board.board_fen()
