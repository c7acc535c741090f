"""A piece's type from its side view, where the camera looks at the board obliquely.

From the side a piece's outline is its height and its profile, which the view from above
flattens into a disc. A vertical plane through the square's centre, square to the line from
the camera's foot (the *billboard*: a grid of points in square units, projected with the
solved pose), is sampled where the frame changed and now shows the mover's colour: the piece
that arrived (a captured piece's outline changed too, but what it leaves shows the board or
what stands behind, not the mover's colour). Samples a nearer piece's body hides are left
out. Exemplars are the same view of pieces the game's confirmed moves put down (and of
promotions whose type was clear), per colour and type, compared as the share of samples that
disagree among those either shows (both seen), at small shifts (a piece stands up to 8 mm
off its centre) and mirrored (a knight turns).

The first image cannot teach this view: in a start position a same-coloured piece stands
behind every piece but the a- or h-file's, and its image rises above the front one's top.
So a type no move has shown yet is only taken where the outline's top lies beyond every seen
type's (the one type left unseen; anything else is a refusal of the promotion).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import chess
import numpy as np

from services.vision import look as lk
from services.vision import sampling
from services.vision.sampling import SquareMaps

BILLBOARD_T = tuple(round(0.05 * k, 2) for k in range(-10, 11))
"""Lateral offsets of the billboard's columns (squares)."""
BILLBOARD_Z = tuple(round(0.35 + 0.05 * k, 2) for k in range(30))
"""Heights of its rows (squares): above the lowest third, where the pawn that left a
promotion's neighbour square and the piece's own shadow change the frame too."""
TOP_HALF = 0.3
"""The outline's top is the highest row with two samples within this many squares of the
axis."""
SHIFT_T, SHIFT_Z = 3, 2
"""Shifts (columns, rows) at which two outlines are compared."""
OBLIQUE_DEG = 30.0
"""The side view is used where the line of sight to the square is at least this far from
vertical (from above the billboard collapses onto the square)."""
MAX_EXEMPLARS = 24
"""Newest outlines kept per colour and type."""
NOVEL_TOP = 0.1
"""Squares beyond every seen type's outline tops from which an outline is a type not yet
seen."""


@dataclass(frozen=True)
class Silhouette:
    """One piece's side view: which billboard samples show it, which are seen."""

    shows: np.ndarray
    """len(BILLBOARD_Z) x len(BILLBOARD_T) bool."""
    seen: np.ndarray
    """Same shape: no nearer piece hides the sample."""

    @property
    def top(self) -> float:
        """Height (squares) of its highest row with two samples near the axis; 0 if none."""
        near = np.abs(np.array(BILLBOARD_T)) <= TOP_HALF + 1e-9
        rows = np.nonzero(self.shows[:, near].sum(axis=1) >= 2)[0]
        return float(BILLBOARD_Z[rows.max()]) if len(rows) else 0.0


def oblique(maps: SquareMaps, square: int) -> bool:
    """Whether the camera sees this square at least OBLIQUE_DEG from vertical."""
    x, y = sampling.square_xy(square, maps.pose.square_m)
    d = maps.pose.camera_m - np.array([x, y, 0.0])
    return bool(np.degrees(np.arctan2(np.hypot(d[0], d[1]), d[2])) >= OBLIQUE_DEG)


def billboard_px(maps: SquareMaps, square: int) -> np.ndarray:
    """Z x T x 2 image points of the square's billboard."""
    pose = maps.pose
    s = pose.square_m
    x, y = sampling.square_xy(square, s)
    cam = pose.camera_m
    d = np.array([x - cam[0], y - cam[1]])
    d /= max(float(np.linalg.norm(d)), 1e-9)
    t = np.array(BILLBOARD_T)[None, :] * s
    z = np.array(BILLBOARD_Z)[:, None] * s
    pts = np.stack(np.broadcast_arrays(x - d[1] * t, y + d[0] * t, z + 0.0 * t), axis=-1).reshape(
        -1, 3
    )
    out: np.ndarray = pose.project(pts).reshape(len(BILLBOARD_Z), len(BILLBOARD_T), 2)
    return out


def silhouette_of(
    look: lk.Look,
    maps: SquareMaps,
    changed: np.ndarray,
    img: np.ndarray,
    square: int,
    color: bool,
    occupied: set[int],
) -> Silhouette:
    """The side view of the piece that arrived on `square` (`changed`: the frame's change
    mask; `occupied`: what stood or stands anywhere, whose nearer bodies hide samples)."""
    pts = billboard_px(maps, square).reshape(-1, 2)
    moved = sampling.sample(changed.astype(np.float32)[..., None], pts)[:, 0] > 0.5
    cls = look.classify(np.full(len(pts), square), sampling.sample(img, pts))
    hidden = lk.occluded(maps, occupied - {square}, square, pts)
    shape = (len(BILLBOARD_Z), len(BILLBOARD_T))
    return Silhouette(
        (moved & (cls == (2 if color else 3))).reshape(shape), (~hidden).reshape(shape)
    )


def _shift(a: np.ndarray, dz: int, dt: int) -> np.ndarray:
    """`a` moved by (dz, dt) cells, what comes in False."""
    out = np.zeros_like(a)
    h, w = a.shape
    out[max(0, -dz) : h - max(0, dz), max(0, -dt) : w - max(0, dt)] = a[
        max(0, dz) : h - max(0, -dz), max(0, dt) : w - max(0, -dt)
    ]
    return out


def _variants(sil: Silhouette) -> tuple[np.ndarray, np.ndarray]:
    """Every shift and the mirror image of an outline, stacked (shows, seen)."""
    shows, seen = [], []
    for s, v in ((sil.shows, sil.seen), (sil.shows[:, ::-1], sil.seen[:, ::-1])):
        for dz in range(-SHIFT_Z, SHIFT_Z + 1):
            for dt in range(-SHIFT_T, SHIFT_T + 1):
                shows.append(_shift(s, dz, dt))
                seen.append(_shift(v, dz, dt))
    return np.stack(shows), np.stack(seen)


def distances(a: Silhouette, shows: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Per exemplar (shows, seen: N x variants x Z x T), the least share over its variants of
    the samples either outline shows (both seen) on which they disagree."""
    both = a.seen & seen
    differ = ((a.shows != shows) & both).sum(axis=(2, 3))
    either = ((a.shows | shows) & both).sum(axis=(2, 3))
    out: np.ndarray = (differ / np.maximum(either, 1)).min(axis=1)
    return out


@dataclass
class SilhouetteBank:
    """The side views the game has shown, per (colour, type)."""

    kept: dict[tuple[bool, int], list[tuple[float, np.ndarray, np.ndarray, float]]] = field(
        default_factory=dict
    )
    """(colour, type) -> (outline top, its variants' shows and seen, the degrees off vertical
    its square was seen at), newest last."""
    _stacks: dict[tuple[bool, int], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """(colour, type) -> every kept outline's variants stacked (rebuilt on add)."""

    def add(self, key: tuple[bool, int], sil: Silhouette, view_deg: float) -> None:
        """Keep one outline, seen `view_deg` off vertical (one that shows nothing teaches
        nothing)."""
        if sil.shows.any():
            got = self.kept.setdefault(key, [])
            got.append((sil.top, *_variants(sil), view_deg))
            del got[:-MAX_EXEMPLARS]
            self._stacks[key] = (np.stack([g[1] for g in got]), np.stack([g[2] for g in got]))

    def rank(
        self, sil: Silhouette, color: bool, types: tuple[int, ...]
    ) -> tuple[list[tuple[int, float]], int | None]:
        """(type, distance to its nearest exemplar) nearest first over the types seen, and
        the one type not yet seen when the outline's top lies beyond every seen one's
        (NOVEL_TOP), else None.

        Every type is measured on as many exemplars, its newest, as the type with fewest has:
        the least of more distances is smaller by chance alone. On the tournament cell the
        game had kept 24 outlines of white's rook and 4 of its knight, and 14 of 44 knight
        promotions were read as rook promotions."""
        seen = [t for t in types if (color, t) in self._stacks]
        n = min((len(self.kept[(color, t)]) for t in seen), default=0)
        ranked = sorted(
            (
                (t, float(distances(sil, *(a[-n:] for a in self._stacks[(color, t)])).min()))
                for t in seen
            ),
            key=lambda td: td[1],
        )
        unseen = [t for t in types if t not in seen]
        tops = [g[0] for t in seen for g in self.kept[(color, t)]]
        novel = (
            unseen[0]
            if len(unseen) == 1
            and tops
            and (sil.top > max(tops) + NOVEL_TOP or sil.top < min(tops) - NOVEL_TOP)
            else None
        )
        return ranked, novel

    def views_deg(self, key: tuple[bool, int]) -> list[float]:
        """The degrees off vertical each kept outline of `key` was seen at."""
        return [g[3] for g in self.kept.get(key, [])]


def piece_key(board_after: chess.Board, square: int) -> tuple[bool, int] | None:
    """(colour, type) of the piece standing on `square` after a move."""
    piece = board_after.piece_at(square)
    return None if piece is None else (piece.color, piece.piece_type)
