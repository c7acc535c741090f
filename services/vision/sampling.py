"""Where each square, and what may stand on it, shows in the image, from the camera pose.

Everything is in units of the square (told by the intrinsics message), nothing about a piece
set: a square's *column* is the volume above its inner part up to COLUMN_SQUARES squares high,
a bound on any chess piece (a Staunton king is about 1.7 squares tall), not a shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import chess
import cv2
import numpy as np

from services.vision.board_pose import BoardPose

COLUMN_SQUARES = 1.9
"""Height of the volume a piece may fill above its square, in squares."""
COLUMN_INSET = 0.1
"""The column's footprint leaves this share of the square's side free at each edge."""
REACH_OUTSET = 0.25
"""A square's reach: its column widened by this share of the side at each edge (a piece
stands up to 8 mm off centre and overhangs into the next square)."""
BASE_INSET = 0.15
"""The base samples keep this share of the side free (a neighbour's base may overhang)."""
AXIS_Z = (0.15, 0.3, 0.45, 0.6, 0.75)
"""Heights (squares) of the samples on a square's vertical axis: inside any piece's body."""


BODY_HALF = 0.35
"""Half-side (squares) of the box that stands for a piece when it hides what is behind it."""
BODY_SQUARES = 1.0
"""Height of that box (squares): most of a piece's outline is below one square (a tall
piece's narrow top hides little); COLUMN_SQUARES bounds what may change, this what hides."""


FOOT_SQUARES = 0.3
"""Height of a square's foot (squares)."""


Region = tuple[int, int, np.ndarray]
"""(row0, col0, mask): a boolean mask placed in the image."""


def square_xy(square: int, square_m: float) -> tuple[float, float]:
    """Centre of a python-chess square in the board frame."""
    return (
        (chess.square_file(square) - 3.5) * square_m,
        (chess.square_rank(square) - 3.5) * square_m,
    )


@dataclass
class SquareMaps:
    """Per pose: every square's sample points and column mask in the image."""

    pose: BoardPose
    shape: tuple[int, int]
    base_px: np.ndarray
    """64 x NB x 2 image points of each square's base samples."""
    axis_px: np.ndarray
    """64 x NA x 2: samples on each square's vertical axis."""
    columns: list[Region]
    """Per square: (row0, col0, mask) of its column's image region."""
    reaches: list[Region]
    """Per square: its reach (what a change on it may touch), same form."""
    feet: list[Region]
    """Per square: the low part of its column (where a piece on it always shows, unless a
    nearer piece hides it; a column's upper part overlaps the squares behind)."""
    bodies: list[Region]
    """Per square: what a piece on it hides of the squares behind, same form."""
    owns: list[Region]
    """Per square: its column less every farther square's foot (where only a piece on it,
    or something beyond every foot, shows)."""
    depth_m: np.ndarray
    """64: distance from the camera to each square's centre (nearer occludes farther)."""
    board_mask: np.ndarray
    """The 8x8 squares' image region (what happens beside the board is no move)."""
    box: tuple[int, int, int, int]
    """(row0, row1, col0, col1): the bounding box of every square's reach."""
    areas: dict[str, np.ndarray]
    """Region kind -> 64 pixel counts (column_area, computed once)."""
    hides: list[frozenset[int]]
    """Per square: the farther squares whose foot a piece on it may partly hide (its whole
    column: a change on it may change their feet too)."""

    @classmethod
    def build(cls, pose: BoardPose, shape: tuple[int, int]) -> SquareMaps:
        s = pose.square_m
        cam = pose.camera_m
        g = np.linspace(-0.5 + BASE_INSET, 0.5 - BASE_INSET, 6)
        base_rel = np.array([(u, v, 0.0) for u in g for v in g])
        axis_rel = np.array([(0.0, 0.0, z) for z in AXIS_Z])
        base, axis, depth = [], [], []
        columns: list[Region] = []
        reaches: list[Region] = []
        bodies: list[Region] = []
        feet: list[Region] = []
        for sq in chess.SQUARES:
            x, y = square_xy(sq, s)
            c = np.array([x, y, 0.0])
            base.append(pose.project(c + base_rel * s))
            axis.append(pose.project(c + axis_rel * s))
            columns.append(_prism(pose, x, y, 0.5 - COLUMN_INSET, shape))
            reaches.append(_prism(pose, x, y, 0.5 + REACH_OUTSET, shape))
            bodies.append(_prism(pose, x, y, BODY_HALF, shape, BODY_SQUARES))
            feet.append(_prism(pose, x, y, 0.5 - COLUMN_INSET, shape, FOOT_SQUARES))
            depth.append(float(np.linalg.norm(cam - c)))
        board = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(board, np.round(pose.outer_corners_px()).astype(np.int32), 1)
        base_px = np.array(base)
        return cls(
            pose=pose,
            shape=shape,
            base_px=base_px,
            axis_px=np.array(axis),
            columns=columns,
            reaches=reaches,
            feet=feet,
            bodies=bodies,
            owns=_owns(columns, feet, depth, shape),
            depth_m=np.array(depth),
            board_mask=board.astype(bool),
            box=_box(reaches, shape),
            areas={},
            hides=_hides(columns, base_px, depth),
        )

    def _regions(self, which: str) -> list[Region]:
        return {"column": self.columns, "foot": self.feet, "own": self.owns}[which]

    def column_sum(self, img: np.ndarray, which: str = "column") -> np.ndarray:
        """64: sum of a 2-D map over each square's column region (or its foot, or own)."""
        out = np.zeros(64)
        for sq, (r0, c0, m) in enumerate(self._regions(which)):
            if m.size:
                out[sq] = float(img[r0 : r0 + m.shape[0], c0 : c0 + m.shape[1]][m].sum())
        return out

    def column_area(self, which: str = "column") -> np.ndarray:
        """64: pixels in each square's column region (or its foot, or own)."""
        if which not in self.areas:
            self.areas[which] = np.array([float(m.sum()) for _, _, m in self._regions(which)])
        return self.areas[which]

    def reach_mask(self, squares: list[int]) -> np.ndarray:
        """Full-image boolean mask of the union of these squares' reaches."""
        out = np.zeros(self.shape, bool)
        for sq in squares:
            r0, c0, m = self.reaches[sq]
            if m.size:
                out[r0 : r0 + m.shape[0], c0 : c0 + m.shape[1]] |= m
        return out

    def inside(self) -> bool:
        """True when every square's base is inside the image."""
        p = self.base_px.reshape(-1, 2)
        rows, cols = self.shape
        return bool(
            (p[:, 0] >= 0).all()
            and (p[:, 0] <= cols - 1).all()
            and (p[:, 1] >= 0).all()
            and (p[:, 1] <= rows - 1).all()
        )


def _box(regions: list[Region], shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """Bounding box (row0, row1, col0, col1) of the regions, inside the image."""
    rows = [r0 for r0, _, m in regions if m.size] + [
        r0 + m.shape[0] for r0, _, m in regions if m.size
    ]
    cols = [c0 for _, c0, m in regions if m.size] + [
        c0 + m.shape[1] for _, c0, m in regions if m.size
    ]
    return (
        max(0, min(rows)),
        min(shape[0], max(rows)),
        max(0, min(cols)),
        min(shape[1], max(cols)),
    )


def hit(region: Region, pts: np.ndarray) -> np.ndarray:
    """Which image points (Nx2) fall inside a region."""
    r0, c0, m = region
    out = np.zeros(len(pts), bool)
    if m.size:
        u = np.round(pts[:, 0]).astype(int) - c0
        v = np.round(pts[:, 1]).astype(int) - r0
        ok = (u >= 0) & (v >= 0) & (u < m.shape[1]) & (v < m.shape[0])
        out[ok] = m[v[ok], u[ok]]
    return out


def _hides(columns: list[Region], base_px: np.ndarray, depth: list[float]) -> list[frozenset[int]]:
    """Per square, the farther squares at least 15 % of whose base samples its column
    covers."""
    flat = base_px.reshape(-1, 2)
    owner = np.repeat(np.arange(64), base_px.shape[1])
    out = []
    for sq in range(64):
        share = np.bincount(owner[hit(columns[sq], flat)], minlength=64) / base_px.shape[1]
        out.append(
            frozenset(
                int(o) for o in np.nonzero(share >= 0.15)[0] if o != sq and depth[o] > depth[sq]
            )
        )
    return out


def _owns(
    columns: list[Region], feet: list[Region], depth: list[float], shape: tuple[int, int]
) -> list[Region]:
    """Each column less the feet of the squares farther than it."""
    feet_all = np.zeros(shape, bool)
    owns: dict[int, Region] = {}
    for sq in sorted(range(64), key=lambda q: -depth[q]):
        r0, c0, m = columns[sq]
        own = m & ~feet_all[r0 : r0 + m.shape[0], c0 : c0 + m.shape[1]] if m.size else m
        owns[sq] = (r0, c0, own)
        fr0, fc0, fm = feet[sq]
        if fm.size:
            feet_all[fr0 : fr0 + fm.shape[0], fc0 : fc0 + fm.shape[1]] |= fm
    return [owns[sq] for sq in range(64)]


def column_of(pose: BoardPose, square: int, height: float, shape: tuple[int, int]) -> Region:
    """A square's column cut at `height` squares (what a piece that tall may cover)."""
    x, y = square_xy(square, pose.square_m)
    return _prism(pose, x, y, 0.5 - COLUMN_INSET, shape, height)


def _prism(
    pose: BoardPose,
    x: float,
    y: float,
    half: float,
    shape: tuple[int, int],
    height: float = COLUMN_SQUARES,
) -> Region:
    """(row0, col0, mask) of the image region of the box of half-side `half` squares about
    (x, y), from the board up to `height` squares."""
    s = pose.square_m
    rows, cols = shape
    foot = np.array(
        [
            (x + a * s, y + b * s, z * s)
            for a in (-half, half)
            for b in (-half, half)
            for z in (0.0, height)
        ]
    )
    hull = cv2.convexHull(pose.project(foot).astype(np.float32)).reshape(-1, 2)
    r0 = int(max(0, np.floor(hull[:, 1].min())))
    c0 = int(max(0, np.floor(hull[:, 0].min())))
    r1 = int(min(rows, np.ceil(hull[:, 1].max()) + 1))
    c1 = int(min(cols, np.ceil(hull[:, 0].max()) + 1))
    mask = np.zeros((max(r1 - r0, 0), max(c1 - c0, 0)), np.uint8)
    if mask.size:
        cv2.fillConvexPoly(mask, np.round(hull - [c0, r0]).astype(np.int32), 1)
    return r0, c0, mask.astype(bool)


SAMPLE_CHUNK = 32000
"""Points sampled by one cv2.remap (which takes maps under 32767 points a side: one row of
every point raised on a full-board read of a board seen nearly full)."""


def sample(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of an HxW or HxWxC float32 image at ...x2 points -> ...xC."""
    flat = pts.reshape(-1, 2).astype(np.float32)
    parts = []
    for i in range(0, max(flat.shape[0], 1), SAMPLE_CHUNK):
        chunk = flat[i : i + SAMPLE_CHUNK]
        mx = np.ascontiguousarray(chunk[:, 0]).reshape(1, -1)
        my = np.ascontiguousarray(chunk[:, 1]).reshape(1, -1)
        got = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        parts.append(got.reshape(chunk.shape[0], -1))
    out = parts[0] if len(parts) == 1 else np.concatenate(parts)
    res: np.ndarray = out.reshape(*pts.shape[:-1], out.shape[-1])
    return res
