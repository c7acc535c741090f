"""The first image checked against the position it is said to show, whatever the light.

A blind read (learned.read_board) cannot tell, in gray, a dark square in a low lamp's shadow
from a black piece, nor a white piece in a neighbour's shadow from a dark square, and from a
camera turned 10 degrees a short white piece's lit walls look like the light square under it
while its top leans out of the axis samples. Learning asks less: whether the image
*contradicts* the given position, square by square:

- an expected empty square shows a piece: a white piece's colour, or (only where the image
  has no cast shadows) a black piece's;
- an expected piece is not there: its square shows its own colour (a shadow on it counts as
  the square) and nothing of a piece's colour shows over it either (samples of its volume at
  the heights a piece's top may have: a short piece's top, out of the axis samples);
- an expected piece shows the other colour: a black piece shows white's colour low on its
  axis and no black, or a white piece shows black and nothing of white anywhere over it
  (with cast shadows a white piece in a neighbour's shadow may show black: not a refusal).

Cast shadows are measured on the image itself: the share of the empty squares' base samples
darker than their square's colour allows (`shadowed_share`); only in gray (in colour a
shadow keeps its square's hue, which look.classify already reads as the square).
"""

from __future__ import annotations

import chess
import numpy as np

from services.vision import look as lk
from services.vision import sampling
from services.vision.sampling import SquareMaps

SHADED = 0.75
"""A sample below this share of its square's learned colour lies in a shadow."""
CAST_SHADOWS = 0.01
"""Share of the empty squares' base samples in a shadow from which the image has cast
shadows (a headlight or a lamp above: under 1 %; a low lamp beside the board: 10-40 %)."""
TOP_Z = (0.5, 0.8, 1.1, 1.4, 1.7)
"""Heights (squares) of the planes a piece's top is sought on."""
TOP_R = 0.3
"""Half-side (squares) of the grid, about the square's centre, of those samples (a piece
stands up to 8 mm off centre)."""
TOP_MIN = 3
"""Samples of a piece's colour over a square that show a piece stands there."""
PIECE_FRAC = 0.08
"""As learned.PIECE_FRAC: share of a square's samples showing a piece's colour from which it
is occupied."""
PALE = 1.1
"""A white piece's sample is at least this much paler than the light squares."""
WALL_WEIGHT = 0.2
"""As learned.WALL_WEIGHT: a sample of the other square colour counts this much for a piece."""
UNEVEN_LEVEL = 0.04
"""A sample this far (a share of the square's median) from it is unlike an empty square (a
white pawn's top 6 % paler than a light square is a piece)."""
UNEVEN_NOISE = 5.0
"""...or this many times the sensor noise (a textured square's grain counts as noise)."""
UNEVEN_FRAC = 0.1
"""Share of a square's samples unlike an empty square from which something stands on it."""
PALE_SEEN = 2
"""Samples of a white piece's colour on a square that show a piece stands there (a short
piece's top, leaning out of the axis samples, may show in no more)."""
CLEAR = 0.3
"""Share of a square's samples that must show the other colour for a colour contradiction."""


def shadowed_share(look: lk.Look, maps: SquareMaps, img: np.ndarray, empty: list[int]) -> float:
    """Share of the empty squares' base samples darker than SHADED of their square's colour
    under the learned light (a piece's shadow cast on the square)."""
    if not empty:
        return 0.0
    vals = sampling.sample(img, maps.base_px[empty]).mean(axis=2)  # n x NB
    own = np.array(
        [
            float(
                look.centroids[
                    "light" if (chess.square_file(s) + chess.square_rank(s)) % 2 else "dark"
                ].mean()
            )
            for s in empty
        ]
    )
    ref = look.level[empty].mean(axis=1) * own * look.gain
    return float(np.mean(vals < SHADED * ref[:, None]))


def _top_px(maps: SquareMaps, square: int) -> np.ndarray:
    """Image points of a grid about the square's centre on each TOP_Z plane."""
    s = maps.pose.square_m
    x, y = sampling.square_xy(square, s)
    g = np.linspace(-TOP_R, TOP_R, 5)
    pts = np.array([(x + u * s, y + v * s, z * s) for z in TOP_Z for u in g for v in g])
    out: np.ndarray = maps.pose.project(pts)
    return out


def _classes(
    look: lk.Look, maps: SquareMaps, img: np.ndarray, square: int, pts: np.ndarray, near: set[int]
) -> np.ndarray:
    """look.CLASSES of the points no nearer piece of `near` hides; in gray a white-piece
    sample counted white (2) only when it is paler than PALE of the light squares and nearer
    the learned white than the light squares (else the other square colour's class: a white
    piece's walls in a lamp's light, or a light square under a brighter part of the lamp,
    look alike; in colour the hue tells them)."""
    hidden = lk.occluded(maps, near, square, pts)
    vals = sampling.sample(img, pts[~hidden])
    cls = look.classify(np.full(len(vals), square), vals)
    bright = np.linalg.norm(vals / np.maximum(look.level[square] * look.gain, 1.0), axis=1)
    light = float(np.linalg.norm(look.centroids["light"]))
    white = float(np.linalg.norm(look.centroids["white"]))
    pale = bright >= max(PALE * light, 0.5 * (light + white))
    out: np.ndarray = np.where((cls == 2) & ~pale, 4, cls) if vals.shape[1] == 1 else cls
    return out


def contradictions(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    board: chess.Board,
    squares: list[int],
) -> list[int]:
    """The squares of `squares` (those seen nearly whole) where the image contradicts
    `board`'s position (see the module's docstring)."""
    occupied = set(board.piece_map())
    empty = [s for s in chess.SQUARES if s not in occupied]
    # in colour a shadow keeps its square's hue (look.classify): only gray needs forgiving
    shadows = img.shape[2] == 1 and shadowed_share(look, maps, img, empty) >= CAST_SHADOWS
    out = []
    for s in squares:
        low = _classes(
            look, maps, img, s, np.concatenate([maps.base_px[s], maps.axis_px[s]]), occupied
        )
        if not len(low):
            continue
        piece = board.piece_at(s)
        if piece is None:
            black = 0.0 if shadows else float(np.mean(low == 3))
            if float(np.mean(low == 2)) + black >= PIECE_FRAC:
                out.append(s)
            continue
        top = _classes(look, maps, img, s, _top_px(maps, s), occupied)
        if _wrong_piece(low, top, _uneven(look, maps, img, s, occupied), s, piece.color, shadows):
            out.append(s)
    return out


def _uneven(look: lk.Look, maps: SquareMaps, img: np.ndarray, square: int, near: set[int]) -> float:
    """Share of a square's base and axis samples (those no nearer piece hides) unlike their
    median by more than UNEVEN_LEVEL of it and UNEVEN_NOISE times the noise: a white piece
    as pale as a light square still shows its walls, its marker, its shadow."""
    pts = np.concatenate([maps.base_px[square], maps.axis_px[square]])
    hidden = lk.occluded(maps, near, square, pts)
    vals = sampling.sample(img, pts[~hidden]).mean(axis=1)
    if not len(vals):
        return 1.0
    ref = float(np.median(vals))
    tol = max(UNEVEN_LEVEL * ref, UNEVEN_NOISE * look.noise)
    return float(np.mean(np.abs(vals - ref) > tol))


def _wrong_piece(
    low: np.ndarray, top: np.ndarray, uneven: float, square: int, color: bool, shadows: bool
) -> bool:
    """Whether a square's samples (low: base and axis; top: over it) contradict a piece of
    `color` on it: nothing of a piece shows (`uneven`: the share of its samples unlike an
    empty square), or clearly the other colour."""
    pale, black = int(np.sum(low == 2)), int(np.sum(low == 3))
    top_pale = int(np.sum(top == 2))
    shown = float(np.mean((low == 2) | (low == 3)) + WALL_WEIGHT * np.mean(low == 4))
    if shown < PIECE_FRAC and uneven < UNEVEN_FRAC and pale < PALE_SEEN:
        return True  # the square looks empty
    if color == chess.BLACK:
        return pale >= max(TOP_MIN, CLEAR * len(low)) and black < pale
    # on a dark square a sample of the light squares' colour is a white piece's lit wall
    on_dark = (chess.square_file(square) + chess.square_rank(square)) % 2 == 0
    walls = int(np.sum(low == 4)) if on_dark else 0
    return not shadows and pale + top_pale + walls == 0 and black >= max(TOP_MIN, CLEAR * len(low))
