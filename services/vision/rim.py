"""A piece's offset from the near half of its base's outline (off_centre's third measure).

Whatever the camera, on the board plane a piece's upper parts show beyond its base, away from
the camera's foot: along each line from the foot, where the square gives way to the piece's
colour is its base's rim, on the half facing the camera. A circle of the radius learned for
the piece's colour and type (from the learning image, whose pieces stand on their centres)
fitted to those rim points gives the base's centre. What a nearer piece hides, or a rival's
ground holds, is not read: a rim seen on too few lines, or over too narrow an arc, leaves the
piece unknown (the oblique camera's start position hides every foot but the nearest file's),
rather than measured wrong.
"""

from __future__ import annotations

from collections.abc import Callable

import chess
import numpy as np

from services.vision import board_read, sampling
from services.vision import look as lk
from services.vision.sampling import SquareMaps

RIM_A = tuple(0.02 * k - 0.7 for k in range(46))
"""Offsets (squares) toward and away from the camera's foot at which each line is sampled."""
RIM_B = tuple(0.02 * k - 0.6 for k in range(61))
"""Offsets (squares) across, of the lines."""
RIM_LINES = 8
"""Fewest lines on which the rim must show."""
RIM_ARC = 1.0
"""The lines the rim shows on must span at least this many radii across."""
RIM_REACH = 0.6
"""A rim point lies within this (squares) of the square's centre."""
CLOSED = 0.6
"""The rim's two ends lie at least this share of its half-width beyond its nearest point where
its whole near half shows (a circle's: all of it; the grazing ends' last cells blur)."""
MAX_RADIUS = 0.45
"""A base's radius (squares) is at most this (a base fits its square; FIDE's is 75-80 % of
it across): a larger learned radius is something else's edge."""
LEARN_LINES = 3
"""Fewest lines on which a centred piece's rim must show to teach its radius (its centre is
known: a short arc beside the nearer piece that hides the rest will do)."""
ROUND = 0.1
"""The rim points' distances from the centre (learned) or from the fitted circle (measured)
scatter by at most this share of the radius (median absolute), and reach across at most this
share beyond it: a rim that is no circle about the centre (a pale base's walls taken for a
light square, its top's edge found instead) is not the base's."""


def classify(
    look: lk.Look, square_of: np.ndarray, values: np.ndarray, color: bool, cut: float
) -> np.ndarray:
    """look.classify, a sample of the piece's colour farther from its learned colour than
    `cut` of the way to the nearer square colour taken for its square (a shadow on a dark
    square is nearer black than the square, but paler than a black piece)."""
    cls = look.classify(square_of, values)
    if cut >= 1.0:
        return cls
    n = values / np.maximum(look.level[square_of] * look.gain, 1.0)
    c = look.centroids["white" if color else "black"]
    gap = min(float(np.linalg.norm(c - look.centroids[k])) for k in ("light", "dark"))
    far = np.linalg.norm(n - c[None, :], axis=1) > cut * gap
    own = np.where((square_of // 8 + square_of % 8) % 2 == 1, 0, 1)
    out: np.ndarray = np.where((cls == (2 if color else 3)) & far, own, cls)
    return out


def ground_square(maps: SquareMaps, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the square each board-frame point's line of sight meets the board plane in, whether
    it meets it inside the squares)."""
    cam = maps.pose.camera_m
    t = cam[2] / np.maximum(cam[2] - pts[:, 2], 1e-6)
    ground = cam[None, :2] + t[:, None] * (pts[:, :2] - cam[None, :2])
    fr = np.floor(ground / maps.pose.square_m + 4.0).astype(int)
    inside = ((fr >= 0) & (fr < 8)).all(axis=1)
    fr = np.clip(fr, 0, 7)
    return fr[:, 1] * 8 + fr[:, 0], inside


def rivals(
    square: int, occupied: set[int], square_m: float, shown_at: Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """Where the occupied neighbours of a square show their pieces (shown_at of their
    centres), relative to where the square's own shows."""
    f, r = chess.square_file(square), chess.square_rank(square)
    near = [
        chess.square(f + i, r + j)
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        if (i or j) and 0 <= f + i < 8 and 0 <= r + j < 8
    ]
    own = shown_at(np.array(sampling.square_xy(square, square_m)))
    pts = [shown_at(np.array(sampling.square_xy(n, square_m))) - own for n in near if n in occupied]
    return np.array(pts).reshape(-1, 2)


def _frame(maps: SquareMaps, square: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the square's centre, the unit vector away from the camera's foot, across)."""
    c = np.array(sampling.square_xy(square, maps.pose.square_m))
    d = c - np.asarray(maps.pose.camera_m[:2], float)
    n = float(np.linalg.norm(d))
    u = d / n if n > 1e-6 else np.array([1.0, 0.0])
    return c, u, np.array([-u[1], u[0]])


def rim_points(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    square: int,
    piece: tuple[bool, float],
    occupied: set[int],
) -> np.ndarray:
    """Rim points (board frame, metres, about the square's centre) of the piece of
    `piece`'s (colour, cut) on `square`: per line from the camera's side, the first two cells
    in a row that show its colour, where the cell before shows the square."""
    s = maps.pose.square_m
    c, u, w = _frame(maps, square)
    a, b = np.array(RIM_A), np.array(RIM_B)
    rel = a[:, None, None] * u[None, None, :] + b[None, :, None] * w[None, None, :]
    flat = rel.reshape(-1, 2)
    pts = np.column_stack([c[None, :] + flat * s, np.zeros(len(flat))])
    sq, inside = ground_square(maps, pts)
    px = board_read._project(maps, pts)
    cls = classify(look, sq, sampling.sample(img, px), *piece)
    near = rivals(square, occupied, s, lambda xy: xy) / s
    mine = np.ones(len(flat), bool)
    if len(near):
        d_rival = ((flat[:, None, :] - near[None, :, :]) ** 2).sum(axis=2).min(axis=1)
        mine = (flat**2).sum(axis=1) <= d_rival
    seen = inside & mine & ~lk.occluded(maps, occupied, square, px)
    shape = (len(a), len(b))
    own = ((cls == (2 if piece[0] else 3)) & seen).reshape(shape)
    ground = ((cls <= 1) & seen).reshape(shape)
    pair = own[1:-1] & own[2:]
    first = pair.argmax(axis=0) + 1
    cols = np.arange(len(b))
    ok = pair.any(axis=0) & ground[first - 1, cols]
    at = np.column_stack([a[first] - 0.5 * (a[1] - a[0]), b])[ok]
    at = at[(at**2).sum(axis=1) <= RIM_REACH**2]
    out: np.ndarray = (at[:, :1] * u[None, :] + at[:, 1:] * w[None, :]) * s
    return out


def enough(points: np.ndarray, maps: SquareMaps, square: int, radius_m: float) -> bool:
    """Whether rim points show on enough lines over a wide enough arc to fit a circle."""
    if len(points) < RIM_LINES or radius_m <= 0:
        return False
    _, _, w = _frame(maps, square)
    across = points @ w
    return float(across.max() - across.min()) >= RIM_ARC * radius_m


def centre(points: np.ndarray, radius_m: float) -> np.ndarray:
    """The centre of the circle of this radius nearest the points (Gauss-Newton from the
    square's centre; the points lie on the arc facing the camera)."""
    c: np.ndarray = np.zeros(2)
    for _ in range(10):
        d = points - c[None, :]
        n = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        jac = -d / n[:, None]
        step = np.linalg.lstsq(jac, radius_m - n, rcond=None)[0]
        c = c + step
        if float(np.hypot(*step)) < 1e-5:
            break
    return c


def fit(points: np.ndarray, maps: SquareMaps, square: int, radii: list[float]) -> np.ndarray | None:
    """The centre of the circle of the first of these radii (the read type's) that the rim
    points show enough of (enough) and lie round (ROUND); None if none. Where the whole near
    half shows (_closed) but narrower than that radius, the radius nearest its half-width
    instead (a type misread: a rook read as a bishop fits the near arc nearly as well)."""
    first = [r for r in radii if enough(points, maps, square, r)][:1]
    half = _closed(points, maps, square) if first else float("inf")
    if first and half < (1 - ROUND) * first[0]:
        first = [min(radii, key=lambda r: abs(r - half))]
    for r in first + [r for r in radii if r not in first]:
        if enough(points, maps, square, r):
            c = centre(points, r)
            if round_about(points, c, maps, square, r):
                return c
    return None


def _closed(points: np.ndarray, maps: SquareMaps, square: int) -> float:
    """Half the rim's width across where it is seen to both its sides' ends (the two points
    farthest across lie about as far from the camera as each other, and CLOSED of half the
    width beyond the nearest point: the near half shows to its grazing ends); infinite where
    not."""
    _, u, w = _frame(maps, square)
    across, along = points @ w, points @ u
    lo, hi = int(np.argmin(across)), int(np.argmax(across))
    half = 0.5 * float(across[hi] - across[lo])
    depth = np.array([along[lo], along[hi]]) - float(along.min())
    if abs(float(depth[0] - depth[1])) <= 2 * ROUND * half and depth.min() >= CLOSED * half:
        return half
    return float("inf")


def round_about(points: np.ndarray, c: np.ndarray, maps: SquareMaps, square: int, r: float) -> bool:
    """Whether the rim points lie on the circle of radius r about c (ROUND)."""
    n = np.linalg.norm(points - c[None, :], axis=1)
    _, _, w = _frame(maps, square)
    across = np.abs((points - c[None, :]) @ w)
    return (
        r > 0
        and float(np.median(np.abs(n - r))) <= ROUND * r
        and float(across.max()) <= (1 + ROUND) * r
    )


def learn_radii(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    board: chess.Board,
    piece: tuple[bool, float],
) -> dict[tuple[bool, int], float]:
    """(colour, type) -> the median distance of its centred pieces' rim points from their
    squares' centres, for the types some piece of `piece`'s (colour, cut) shows its rim on
    (LEARN_LINES, ROUND, MAX_RADIUS)."""
    color = piece[0]
    got: dict[int, list[float]] = {}
    occupied = set(board.piece_map())
    for q, p in board.piece_map().items():
        if p.color != color:
            continue
        pts = rim_points(look, maps, img, q, piece, occupied)
        if len(pts) < LEARN_LINES:
            continue
        r = float(np.median(np.linalg.norm(pts, axis=1)))
        if r <= MAX_RADIUS * maps.pose.square_m and round_about(pts, np.zeros(2), maps, q, r):
            got.setdefault(p.piece_type, []).append(r)
    return {(color, t): float(np.median(v)) for t, v in got.items()}
