"""The first image checked against the position it is said to show, whatever the light.

A blind read (learned.read_board) cannot tell, in gray, a dark square in a low lamp's shadow
from a black piece, nor a white piece in a neighbour's shadow from a dark square, and from a
camera turned 10 degrees a short white piece's lit walls look like the light square under it
while its top leans out of the axis samples. Learning asks less: whether the image
*contradicts* the given position, square by square:

- an expected empty square shows a piece: a white piece's colour, or (in gray only where the
  image has no cast shadows) a black piece's; in colour what a shadow may look like is the
  square (_shade), and nothing beside the board counts (_off_board: the frame and a reserve
  tray behind an edge square, a tray's pieces in front of one);
- an expected piece is not there: its square shows its own colour (a shadow on it counts as
  the square) and nothing of a piece's colour shows over it either (samples of its volume at
  the heights a piece's top may have: a short piece's top, out of the axis samples);
- an expected piece shows the other colour: a black piece shows white's colour low on its
  axis and no black, or a white piece shows black and nothing of white anywhere over it
  (with cast shadows a white piece in a neighbour's shadow may show black: not a refusal).

Cast shadows are measured on the image itself: the share of the empty squares' base samples
darker than their square's colour allows (`shadowed_share`); only in gray (in colour a
shadow is told from a piece by its brightness against black's and its hue, _shade).
"""

from __future__ import annotations

import chess
import cv2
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
SHADE_OVER_BLACK = 1.6
"""In colour a black-looking sample on a square said to be empty counts for a black piece
only below this many times the learned black piece's
brightness (normalized by the square's light): a low lamp's shadow on a vinyl board took the
ambient light's tint, not its square's hue, and left the square 2 to 8 times the black
pieces' brightness (random tournament cells at seeds 100 and 300), read as black rooks."""


def shadowed_share(look: lk.Look, maps: SquareMaps, img: np.ndarray, empty: list[int]) -> float:
    """Share of the empty squares' base samples darker than SHADED of their square's colour
    under the learned light (a piece's shadow cast on the square)."""
    if not empty:
        return 0.0
    vals = sampling.sample(img, maps.base_px[empty]).mean(axis=2)  # n x NB
    own = np.array(
        [float(look.centroids["light" if is_light(s) else "dark"].mean()) for s in empty]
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
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    square: int,
    pts: np.ndarray,
    near: set[int],
    shaded: bool = False,
) -> np.ndarray:
    """look.CLASSES of the points no nearer piece of `near` hides; in gray a white-piece
    sample counted white (2) only when it is paler than PALE of the light squares and nearer
    the learned white than the light squares (else the other square colour's class: a white
    piece's walls in a lamp's light, or a light square under a brighter part of the lamp,
    look alike; in colour the hue tells them). `shaded` (colour, a square said to be empty):
    what a shadow on the square may look like is the square (_shade)."""
    hidden = lk.occluded(maps, near, square, pts)
    vals = sampling.sample(img, pts[~hidden])
    cls = look.classify(np.full(len(vals), square), vals)
    norm = vals / np.maximum(look.level[square] * look.gain, 1.0)
    if shaded:
        return np.where(_shade(look, square, norm, cls), 0 if is_light(square) else 1, cls)
    bright = np.linalg.norm(norm, axis=1)
    light = float(np.linalg.norm(look.centroids["light"]))
    white = float(np.linalg.norm(look.centroids["white"]))
    pale = bright >= max(PALE * light, 0.5 * (light + white))
    out: np.ndarray = np.where((cls == 2) & ~pale, 4, cls) if vals.shape[1] == 1 else cls
    return out


def _shows_piece(cls: np.ndarray, shadows: bool) -> bool:
    """Whether an empty square's sample classes show a piece (in gray with cast shadows
    only white's colour: a shadow is as dark as a black piece)."""
    black = 0.0 if shadows else float(np.mean(cls == 3))
    return float(np.mean(cls == 2)) + black >= PIECE_FRAC


OFF_BOARD_OUT = (0.8, 1.2, 1.6)
"""How far (squares) beyond the board's edge it is sampled for what stands there: past the
frame (the tournament's is 0.53 squares wide; a dark one looks like a black piece, the table
beyond it does not); at least two of the three must show the sample's colour (a tray's
pieces stand apart)."""


def _off_board(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    square: int,
    pts: np.ndarray,
    near: set[int],
    cls: np.ndarray,
) -> np.ndarray:
    """Which samples (those _classes kept, their classes `cls`) of a piece's colour may be
    something beside the board: behind the square (the sample's ray, up the square's axis,
    meets the ground beyond the board: the frame, a reserve tray's pieces beside the far
    a-file) or in front of it (a tray's pieces beside the h-file, from a low camera: where
    the sample's ray leaves the board towards the camera it lies at most COLUMN_SQUARES over
    the ground OFF_BOARD_OUT beyond the edge, and past the frame the ground shows the same
    colour; a piece on the square leaves them as they are)."""
    keep = pts[~lk.occluded(maps, near, square, pts)]
    out = np.zeros(len(keep), bool)
    piece = (cls == 2) | (cls == 3)
    cam = maps.pose.camera_m
    s = maps.pose.square_m
    if not piece.any() or max(abs(cam[0]), abs(cam[1])) <= 4 * s:
        return out
    g = _ground(maps, keep[piece])
    u = cam[:2] - g
    dist = np.linalg.norm(u, axis=1)
    u = u / np.maximum(dist, 1e-9)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(u != 0, (np.sign(u) * 4 * s - g) / u, np.inf).min(axis=1)
    low = (t + max(OFF_BOARD_OUT) * s) * cam[2] / np.maximum(dist, 1e-9)
    alike = np.zeros(len(g), int)
    for out_sq in OFF_BOARD_OUT:
        e = g + (t + out_sq * s)[:, None] * u
        px = maps.pose.project(np.c_[e, np.zeros(len(e))])
        alike += look.classify(np.full(len(e), square), sampling.sample(img, px)) == cls[piece]
    front = (low < sampling.COLUMN_SQUARES * s) & (alike >= 2)
    beyond = np.abs(g).max(axis=1) > 4 * s
    out[np.nonzero(piece)[0]] = beyond | front
    return out


def _ground(maps: SquareMaps, px: np.ndarray) -> np.ndarray:
    """N x 2 board-plane points (metres) the image points' rays meet."""
    s = maps.pose.square_m
    corners = np.array([[-4 * s, -4 * s], [4 * s, -4 * s], [4 * s, 4 * s], [-4 * s, 4 * s]])
    img = maps.pose.project(np.c_[corners, np.zeros(4)])
    h = cv2.getPerspectiveTransform(img.astype(np.float32), corners.astype(np.float32))
    out: np.ndarray = cv2.perspectiveTransform(px.reshape(-1, 1, 2).astype(np.float64), h)
    return out.reshape(-1, 2)


def is_light(square: int) -> bool:
    """Whether a square is a light one (a1 is dark)."""
    return (chess.square_file(square) + chess.square_rank(square)) % 2 == 1


def _hue_gap(n: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Angle (radians) between each normalized colour of `n` (N x 3) and `ref`."""
    cos = (n @ ref) / np.maximum(np.linalg.norm(n, axis=1) * np.linalg.norm(ref), 1e-9)
    out: np.ndarray = np.arccos(np.clip(cos, -1.0, 1.0))
    return out


def _shade(look: lk.Look, square: int, norm: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """Which samples read as a piece's colour (cls) are the square in a cast shadow: black
    ones above SHADE_OVER_BLACK of the learned black's brightness; white ones darker than
    the square and nearer its hue than white's, within look.SHADE_HUE_RAD (look.classify
    takes a shadow for the square only where its hue is nearer than the other square's:
    on a vinyl board of one hue in two shades a light square's shadow read white)."""
    own = look.centroids["light" if is_light(square) else "dark"]
    bright = np.linalg.norm(norm, axis=1)
    black = bright >= SHADE_OVER_BLACK * float(np.linalg.norm(look.centroids["black"]))
    gap = _hue_gap(norm, own)
    white = (
        (bright < float(np.linalg.norm(own)))
        & (gap < lk.SHADE_HUE_RAD)
        & (gap < _hue_gap(norm, look.centroids["white"]))
    )
    out: np.ndarray = ((cls == 3) & black) | ((cls == 2) & white)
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
    # in gray a shadow is as dark as a black piece; in colour only one darker than
    # SHADE_OVER_BLACK of black is, and it keeps its square's hue (_shade)
    shadows = img.shape[2] == 1 and shadowed_share(look, maps, img, empty) >= CAST_SHADOWS
    out = []
    for s in squares:
        pts = np.concatenate([maps.base_px[s], maps.axis_px[s]])
        low = _classes(look, maps, img, s, pts, occupied)
        if not len(low):
            continue
        piece = board.piece_at(s)
        if piece is None:
            if img.shape[2] == 3:
                low = _classes(look, maps, img, s, pts, occupied, shaded=True)
            if _shows_piece(low, shadows) and _shows_piece(
                np.where(_off_board(look, maps, img, s, pts, occupied, low), 0, low), shadows
            ):
                out.append(s)
            continue
        top = _classes(look, maps, img, s, _top_px(maps, s), occupied)
        if _wrong_piece(low, top, uneven(look, maps, img, s, occupied), s, piece.color, shadows):
            out.append(s)
    return out


def uneven(look: lk.Look, maps: SquareMaps, img: np.ndarray, square: int, near: set[int]) -> float:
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
