"""A later image checked against the position it should show (LearnedVision.check: the
conductor's board check after a refused detection, a repair, a re-centring).

Not by a blind full-board read (learned.read_board, about 67 % of squares right on the oblique
tournament cell): from an oblique camera a tall nearer piece's head shows over the squares
behind it, above the box (sampling.BODY_SQUARES high) that stands for a piece where it hides
what lies behind, so the read took the c7 king's head for a piece on a7 after Nb7-d8. Each
square no nearer piece's body hides for the most part is asked instead whether it
*contradicts* the position:

- an expected empty square shows a piece: samples of a piece's colour (or, weighed
  WALL_WEIGHT, of the other square colour) where no nearer piece of that colour may reach
  (Reach: its column up to the tallest side view of its type the game has shown, the whole
  column for a type not shown yet); only its base and lowest axis samples (learned.LOW_AXIS:
  higher ones look past an empty square at what stands behind it);
- an expected piece is not there (too little of a piece shows: the square looks empty), or
  shows the other colour: fewer of its samples show its own colour than the other's, the
  other counted only where no nearer piece of that colour may reach.

A piece hidden by nearer pieces of its own colour is therefore not told apart from them; that
is no contradiction, and never a refusal of a right board.
"""

from __future__ import annotations

import chess
import numpy as np

from services.vision import sampling
from services.vision.sampling import SquareMaps

PIECE_FRAC = 0.08
"""As learned.PIECE_FRAC: share of a square's seen samples showing a piece from which it is
occupied."""
WALL_WEIGHT = 0.2
"""As learned.WALL_WEIGHT: a sample of the other square colour counts this much for a piece."""
HEAD_SCALE, HEAD_MARGIN = 1.25, 0.2
"""A type's head may reach this many times the tallest side view seen of it, and this many
squares more (a side view's top is its highest billboard row showing the piece's colour: a
lit boxwood crown may show the light squares' instead; the tournament game at seed 4 showed
its white king 1.2 squares tall, 1.67 in truth)."""
WHITE, BLACK, OTHER = 2, 3, 4
"""look.CLASSES indices: a white piece, a black piece, the other square colour."""


class Reach:
    """Where each nearer piece's head may show: its column up to the tallest side view of its
    colour and type that the game's confirmed moves showed (LearnedVision.heights), scaled
    and raised (HEAD_SCALE, HEAD_MARGIN); the whole column (sampling.COLUMN_SQUARES) for one
    not shown yet."""

    def __init__(self, maps: SquareMaps, heights: dict[tuple[bool, int], float]):
        self.maps = maps
        self.heights = heights
        self._regions: dict[tuple[int, float], sampling.Region] = {}

    def region(self, square: int, piece: chess.Piece) -> sampling.Region:
        top = self.heights.get((piece.color, piece.piece_type))
        if top is None:
            return self.maps.columns[square]
        h = round(min(HEAD_SCALE * top + HEAD_MARGIN, sampling.COLUMN_SQUARES), 2)
        if (square, h) not in self._regions:
            self._regions[(square, h)] = sampling.column_of(
                self.maps.pose, square, h, self.maps.shape
            )
        return self._regions[(square, h)]

    def heads(self, board: chess.Board, square: int, pts: np.ndarray) -> np.ndarray:
        """2 x N: which of these points of `square` a nearer black (row 0) or white (row 1)
        piece of `board` may cover (where its head may show)."""
        out = np.zeros((2, len(pts)), bool)
        d = self.maps.depth_m[square]
        for other, piece in board.piece_map().items():
            if other != square and self.maps.depth_m[other] < d:
                out[int(piece.color)] |= sampling.hit(self.region(other, piece), pts)
        return out


def contradicts(
    cls: np.ndarray,
    seen: np.ndarray,
    reach: np.ndarray,
    piece: chess.Piece | None,
    white_on_dark_gray: bool = False,
    stands: bool = False,
) -> bool:
    """Whether a square's samples contradict `piece` (None: empty) on it. `cls`: each
    sample's class (look.CLASSES); `seen`: those no nearer piece's body hides; `reach`:
    heads() of the same samples. `white_on_dark_gray`: a white piece expected on a dark
    square in gray, where its pale walls show as the light squares (learned._shows_color).
    `stands`: something stands on the square however little of a piece's colour shows (its
    samples are uneven, learn_check.uneven): an expected piece is not taken for missing."""
    if not seen.any():
        return False
    cls, reach = cls[seen], reach[:, seen]
    if piece is None:
        shown = ((cls == WHITE) & ~reach[1]) | ((cls == BLACK) & ~reach[0])
        wall = (cls == OTHER) & ~reach.any(axis=0)
        return float(np.mean(shown) + WALL_WEIGHT * np.mean(wall)) >= PIECE_FRAC
    own_cls, other_cls = (WHITE, BLACK) if piece.color else (BLACK, WHITE)
    share = float(np.mean((cls == WHITE) | (cls == BLACK)) + WALL_WEIGHT * np.mean(cls == OTHER))
    own = int(np.sum(cls == own_cls))
    if white_on_dark_gray:
        own += int(np.sum(cls == OTHER))
        share = float(np.mean(cls != 1))
    other = int(np.sum((cls == other_cls) & ~reach[int(not piece.color)]))
    if stands:
        return own < other
    return share < PIECE_FRAC or own < max(other, 1)
