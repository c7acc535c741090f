"""A piece's cast shadow under a lamp: a promoted piece's type where its look from above
does not tell it (boxwood beside maple in gray: its lit top is the square's shade).

A lamp casts every piece's shadow away from the point under it (its *foot*), as long as the
piece is tall and shaped as its top: a queen's runs farthest and ends in her crown, a
bishop's about as far as a rook's but narrow at its end (the mitre's tip), a rook's ends as
wide as its top, a knight's is shorter. A shadow does not take the piece's colour, and a
promoted piece stands on the other side's back rank, where the start position showed that
side's rooks, knights, bishops and queen: their shadows, measured from the start image, are
the exemplars (the king's is not a promotion's type). The lamp's foot is fitted to the start
position's pieces' shadows (the direction in which the darkness lies beyond each piece); the
shadow's length is divided by the piece's distance from the foot (a shadow is longer the
farther its piece stands from the lamp). What is measured is a sample's brightness over its
lit brightness: on the board the learned light of its square's colour, beside it the
brightest of the ground at the same distance beyond the board's edge (LIT_PCT: the frame's
stretch between shadows)."""

from __future__ import annotations

from dataclasses import dataclass

import chess
import cv2
import numpy as np

from services.vision import sampling
from services.vision.look import PROMOTION_TYPES, Look, darker
from services.vision.sampling import SquareMaps

STEP = 0.025
"""Grid step of a shadow's view (squares)."""
RAY_T = np.arange(0.3, 2.0, STEP)
"""Distances along the shadow from the square's centre (squares)."""
RAY_W = np.arange(-0.6, 0.6 + STEP / 2, STEP)
"""Offsets across it (squares)."""
SEED_T = 12
"""The shadow is the dark region that reaches within RAY_T[SEED_T] of the square's centre
(a piece's shadow starts at its base)."""
SEED_W = 0.2
"""... and within this of the ray's line (squares)."""
DARK = 0.8
"""A sample below this share of its lit brightness lies in a shadow."""
LIT_PCT = 85
"""Percentile of the ground's brightness along the board's edge taken for its lit level."""
TIP_BACK = (0.1, 0.2, 0.35)
"""How far back from its end (squares) the shadow's width is measured."""
SCALE = np.array([0.5, 0.08, 0.08, 0.08])
"""Spread of each measure (length per 100 squares from the foot; widths in squares): the
distance to an exemplar sums the differences over these."""
CLEAR_T = 0.5
"""A shadow clear of other pieces is so from this far along it (squares: beyond the piece's
own body, which an 8 mm offset takes into a neighbour's square) ..."""
CLEAR_W = 0.25
"""... and this near its line (squares: a neighbour's dark body beside it may join it) ..."""
CLEAR_R = 0.35
"""... comes no nearer another piece's square's centre than this (squares: its body)."""
EDGE_NEAR = 4
"""Steps (STEP each: 0.1 squares in all) about a shadow's end within which a step in the
ground's light makes its length a least one."""
EDGE_STEP = 0.1
"""A step in the ground's lit brightness (share, over EDGE_NEAR either way) that marks an
edge between two grounds (the frame's wood and the table: 0.15)."""
LAMP_PAWNS = 0.75
"""Share of the paler side's start pawns that must cast a shadow for the cell to have a lamp
(the Staunton cell: 8 of 8)."""
FIT_T = np.arange(0.5, 1.3, 0.05)
"""The stretch of each start piece's shadow the lamp's foot is fitted on (squares)."""
FIT_GRID = 0.1
"""Grid step (squares) of the darkness map the foot is fitted on."""


@dataclass(frozen=True)
class Shadows:
    """The lamp's foot and the start position's shadows on each back rank."""

    foot: np.ndarray
    """Board-frame xy (metres) of the point under the lamp."""
    refs: dict[int, list[tuple[int, np.ndarray, bool]]]
    """Back rank (0 or 7) -> (type, measures, whether the frame's edge cuts it) of the start
    pieces there whose shadows were seen; a rank is kept only where every promotion type has
    one."""


def _ground(maps: SquareMaps, img: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image points of board-plane points (metres) and whether they lie inside the frame."""
    px = maps.pose.project(np.column_stack([xy, np.zeros(len(xy))]))
    h, w = img.shape[:2]
    inside = (px[:, 0] > 0) & (px[:, 0] < w - 1) & (px[:, 1] > 0) & (px[:, 1] < h - 1)
    return px, inside


def _brightness(img: np.ndarray, px: np.ndarray) -> np.ndarray:
    out: np.ndarray = sampling.sample(img, px).astype(np.float32).mean(axis=-1) + 1.0
    return out


def _lit(look: Look, maps: SquareMaps, img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The lit brightness of board-plane points: on the board its square's learned colour
    under its learned light, beside it the LIT_PCT percentile of the ground at the same
    distance beyond the same edge."""
    s = maps.pose.square_m
    u = xy / s
    out = np.ones(len(u), np.float32)
    on = (np.abs(u) < 4).all(axis=1)
    f, r = np.floor(u[on] + 4).astype(int).T
    light, dark = (float(look.centroids[c].mean()) for c in ("light", "dark"))
    own = np.where((f + r) % 2 == 1, light, dark)
    out[on] = look.level[r * 8 + f].mean(axis=1) * look.gain * own
    axis = np.argmax(np.abs(u), axis=1)
    bins = np.round(u[np.arange(len(u)), axis] / STEP).astype(int)
    if on.all():
        return out
    keys, which = np.unique(np.column_stack([axis, bins])[~on], axis=0, return_inverse=True)
    along = np.linspace(-4.5, 4.5, 37)
    rows = np.zeros((len(keys), len(along), 2))
    pick = np.arange(len(keys))
    rows[pick, :, keys[:, 0]] = (keys[:, 1] * STEP)[:, None]
    rows[pick, :, 1 - keys[:, 0]] = along[None, :]
    px, inside = _ground(maps, img, rows.reshape(-1, 2) * s)
    seen = np.where(inside, _brightness(img, px), np.nan).reshape(len(keys), len(along))
    lit = np.full(len(keys), 1.0)
    some = inside.reshape(len(keys), len(along)).any(axis=1)
    lit[some] = np.nanpercentile(seen[some], LIT_PCT, axis=1)
    out[~on] = lit[which.ravel()]
    return out


def _ratio(
    look: Look, maps: SquareMaps, img: np.ndarray, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Brightness over lit brightness of board-plane points (metres; 1 outside the frame),
    and which lie inside the frame."""
    px, inside = _ground(maps, img, xy)
    out = np.ones(len(xy), np.float32)
    out[inside] = _brightness(img, px[inside]) / _lit(look, maps, img, xy[inside])
    return out, inside


def measure(
    look: Look,
    maps: SquareMaps,
    img: np.ndarray,
    square: int,
    foot: np.ndarray,
    others: set[int] | None = None,
) -> tuple[np.ndarray, bool] | None:
    """The shadow of the piece on `square`: its length per 100 squares of the piece's
    distance from the lamp's foot and its width TIP_BACK before its end (squares), and
    whether the frame's edge cuts it (its length is then a least one); None where no dark
    region starts at the piece, or where it reaches the piece on one of the squares `others`
    (its body joins the shadow, or the shadow falls on it)."""
    s = maps.pose.square_m
    c = np.array(sampling.square_xy(square, s))
    away = c - foot
    n = float(np.linalg.norm(away))
    u = away / max(n, 1e-9)
    w = np.array([-u[1], u[0]])
    xy = c + RAY_T[:, None, None] * s * u + RAY_W[None, :, None] * s * w
    ratio, inside = _ratio(look, maps, img, xy.reshape(-1, 2))
    mask = ((ratio < DARK) & inside).reshape(len(RAY_T), len(RAY_W)).astype(np.uint8)
    _, labels = cv2.connectedComponents(mask, connectivity=4)
    seeds = labels[:SEED_T, np.abs(RAY_W) <= SEED_W]
    ids = [i for i in np.unique(seeds) if i > 0]
    if not ids:
        return None
    shadow = np.isin(labels, ids)
    core = shadow & (RAY_T[:, None] >= CLEAR_T) & (np.abs(RAY_W)[None, :] <= CLEAR_W)
    if others and _near_pieces(xy[core], s, others):
        return None
    tip = int(np.nonzero(shadow.any(axis=1))[0].max())
    cut = tip == len(RAY_T) - 1 or not inside.reshape(mask.shape)[tip + 1].all()
    cut = cut or _at_edge(look, maps, img, xy[:, len(RAY_W) // 2], tip)
    widths = [shadow[max(tip - round(b / STEP), 0)].sum() * STEP for b in TIP_BACK]
    return np.array([RAY_T[tip] * s / n * 100, *widths]), bool(cut)


def _near_pieces(xy: np.ndarray, s: float, squares: set[int]) -> bool:
    """Whether any board-plane point (metres) lies within CLEAR_R of these squares' centres
    (where their pieces stand)."""
    centres = np.array([sampling.square_xy(q, s) for q in squares])
    d = np.linalg.norm(xy[:, None, :] - centres[None, :, :], axis=2)
    return bool((d < CLEAR_R * s).any())


def _at_edge(look: Look, maps: SquareMaps, img: np.ndarray, line: np.ndarray, tip: int) -> bool:
    """Whether the shadow's end along `line` (its axis, metres) lies within EDGE_NEAR of
    where the ground's lit brightness steps by EDGE_STEP (a square's edge, the frame's, the
    board's own edge, beyond which the shadow falls lower, on the table: its end there is
    the edge's, not the piece's)."""
    near = slice(max(tip - EDGE_NEAR, 0), min(tip + EDGE_NEAR + 1, len(line)))
    _, inside = _ground(maps, img, line[near])
    if not inside.all():
        return True
    lit = _lit(look, maps, img, line[near])
    return bool(lit.max() > (1.0 + EDGE_STEP) * max(float(lit.min()), 1.0))


def fit_foot(look: Look, maps: SquareMaps, img: np.ndarray, board: chess.Board) -> np.ndarray:
    """The lamp's foot (board-frame xy, metres) that lays the most darkness along the rays
    from it through the known position's pieces, FIT_T beyond each (other pieces' squares,
    dark pieces among them, not counted): first on a coarse grid of directions and
    distances, then about the best."""
    s = maps.pose.square_m
    g = np.arange(-5.5, 5.5 + FIT_GRID / 2, FIT_GRID)
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    ratio, inside = _ratio(look, maps, img, xy * s)
    dark = np.where(inside, np.clip(0.85 - ratio, 0.0, None), 0.0).reshape(len(g), len(g))
    occ = np.zeros((8, 8), bool)
    for q in board.piece_map():
        occ[chess.square_file(q), chess.square_rank(q)] = True
    pieces = np.array([sampling.square_xy(q, 1.0) for q in board.piece_map()])

    def best(feet: np.ndarray) -> np.ndarray:
        away = pieces[None] - feet[:, None]
        u = away / np.maximum(np.linalg.norm(away, axis=2, keepdims=True), 1e-9)
        pts = pieces[None, :, None] + FIT_T[None, None, :, None] * u[:, :, None]
        ij = np.clip(np.round((pts + 5.5) / FIT_GRID).astype(int), 0, len(g) - 1)
        fr = np.floor(pts + 4).astype(int)
        onb = ((fr >= 0) & (fr < 8)).all(axis=-1)
        own = (fr == np.floor(pieces + 4).astype(int)[None, :, None]).all(axis=-1)
        other = onb & ~own & occ[np.clip(fr[..., 0], 0, 7), np.clip(fr[..., 1], 0, 7)]
        score = np.where(other, 0.0, dark[ij[..., 0], ij[..., 1]]).sum(axis=(1, 2))
        out: np.ndarray = feet[int(np.argmax(score))]
        return out

    ang = np.radians(np.arange(0, 360, 4))
    dist = np.arange(6.0, 60.0, 1.5)
    a, d = np.meshgrid(ang, dist, indexing="ij")
    foot = best(np.column_stack([(d * np.cos(a)).ravel(), (d * np.sin(a)).ravel()]))
    da, dd = np.meshgrid(np.linspace(-0.6, 0.6, 13), np.linspace(-0.6, 0.6, 13), indexing="ij")
    fine = foot[None] + np.column_stack([da.ravel(), dd.ravel()]) * np.linalg.norm(foot) * 0.1
    out: np.ndarray = best(fine) * s
    return out


def lamp_foot(
    look: Look, maps: SquareMaps, img: np.ndarray, board: chess.Board
) -> np.ndarray | None:
    """The lamp's foot (board-frame xy, metres); None where the paler side's pawns do not
    cast shadows (LAMP_PAWNS of them: a dark piece's own body is dark, a pale one's shadow is
    what is dark beside it; the paper cell's headlight casts none: 1 of 8 seen)."""
    foot = fit_foot(look, maps, img, board)
    pale = not darker(look)
    pawns = [q for q, p in board.piece_map().items() if p == chess.Piece(chess.PAWN, pale)]
    cast = sum(measure(look, maps, img, q, foot) is not None for q in pawns)
    return foot if pawns and cast >= LAMP_PAWNS * len(pawns) else None


def learn(
    look: Look,
    maps: SquareMaps,
    img: np.ndarray,
    board: chess.Board,
    foot: np.ndarray | None = None,
) -> Shadows | None:
    """The lamp's foot (lamp_foot's, unless given) and the shadows of the known position's
    back-rank pieces; None where there is no foot, or neither back rank shows the shadow of
    every promotion type clear of the other pieces (a low lamp beside the board casts a
    back-rank piece's shadow on its neighbours: on a random cell c2b1n was confirmed as a
    rook)."""
    foot = lamp_foot(look, maps, img, board) if foot is None else foot
    if foot is None:
        return None
    refs: dict[int, list[tuple[int, np.ndarray, bool]]] = {}
    for rank in (0, 7):
        got = []
        for sq in chess.SQUARES[rank * 8 : rank * 8 + 8]:
            piece = board.piece_at(sq)
            if piece is None or piece.piece_type not in PROMOTION_TYPES:
                continue
            m = measure(look, maps, img, sq, foot, set(board.piece_map()) - {sq})
            if m is not None:
                got.append((piece.piece_type, m[0], m[1]))
        if {t for t, _, _ in got} >= set(PROMOTION_TYPES):
            refs[rank] = got
    return Shadows(foot, refs) if refs else None


def rank(
    shadows: Shadows,
    look: Look,
    maps: SquareMaps,
    img: np.ndarray,
    square: int,
    types: tuple[int, ...],
) -> list[tuple[int, float]]:
    """Types ranked by how unlike the shadow of the piece on `square` the nearest start
    shadow of each on its rank is (empty where the rank has none or no shadow is seen); a
    shadow the frame's edge cuts is only as long as it shows, and its width is not compared
    (cut, a queen's or a bishop's shadow ends as wide as a rook's: at seed 1 c7b8b and
    d7c8q were confirmed as rooks)."""
    refs = shadows.refs.get(chess.square_rank(square))
    m = measure(look, maps, img, square, shadows.foot) if refs else None
    if refs is None or m is None:
        return []
    meas, cut = m
    dist: dict[int, float] = {}
    for t, ref, ref_cut in refs:
        if t not in types:
            continue
        d = np.abs(meas - ref) / SCALE
        if cut or ref_cut:
            # a cut shadow is at least as long as it shows: only the other's falling short
            # of it tells (nothing where both are cut)
            d[0] = 0.0 if cut and ref_cut else max(ref[0] - meas[0], 0.0) / SCALE[0]
        if cut:
            d[1:] = 0.0  # its width where it is cut is not its end's
        dist[t] = min(dist.get(t, np.inf), float(d.sum()))
    return sorted(dist.items(), key=lambda kv: kv[1])
