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
  (its column, sampling.COLUMN_SQUARES high: its head may show there);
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
WHITE, BLACK, OTHER = 2, 3, 4
"""look.CLASSES indices: a white piece, a black piece, the other square colour."""


def heads(maps: SquareMaps, board: chess.Board, square: int, pts: np.ndarray) -> np.ndarray:
    """2 x N: which of these points of `square` the column of a nearer black (row 0) or
    white (row 1) piece of `board` reaches (where that piece's head may show)."""
    out = np.zeros((2, len(pts)), bool)
    d = maps.depth_m[square]
    for other, piece in board.piece_map().items():
        if other != square and maps.depth_m[other] < d:
            out[int(piece.color)] |= sampling.hit(maps.columns[other], pts)
    return out


def contradicts(
    cls: np.ndarray,
    seen: np.ndarray,
    reach: np.ndarray,
    piece: chess.Piece | None,
    white_on_dark_gray: bool = False,
) -> bool:
    """Whether a square's samples contradict `piece` (None: empty) on it. `cls`: each
    sample's class (look.CLASSES); `seen`: those no nearer piece's body hides; `reach`:
    heads() of the same samples. `white_on_dark_gray`: a white piece expected on a dark
    square in gray, where its pale walls show as the light squares (learned._shows_color)."""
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
    return share < PIECE_FRAC or own < max(other, 1)
