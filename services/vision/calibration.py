"""Find the board in an image and map it to a canonical top-down board (the paper's Fig. 7 plan).

How: the board plate's dark frame on the lighter table is the largest dark outline in the image
(black pieces lie inside it, so they never change its outline). Threshold at 40 % of the table's
gray, take the largest external contour, reduce it to a quadrilateral, then refine each side to
sub-pixel precision from the gray-level edge profile and intersect the four fitted lines. The
four plate corners give the homography to the canonical board; with the camera's intrinsics they
also give the camera's position (solvePnP), which tells where a piece's top appears (parallax).

Pixel convention here: OpenCV's, pixel centres at integer coordinates. Messages report corners
with pixel (i, j) covering [i, i+1), i.e. OpenCV + 0.5, like services/sim/model.board_to_pixel.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from services.common import geometry as g
from services.vision.config import VisionConfig


class CalibrationError(Exception):
    """No board could be found, or what was found is not a plausible board."""


@dataclass(frozen=True)
class Calibration:
    """Where the board is in the image and where the camera is above it."""

    corners_px: np.ndarray
    """4x2 plate corners a8, h8, h1, a1 side (OpenCV pixel convention)."""
    homography: np.ndarray
    """3x3 image -> canonical pixels."""
    camera_m: tuple[float, float, float]
    """Camera centre in the board frame."""
    edge_rms_px: float
    """RMS distance of the edge points from their fitted lines."""
    image_shape: tuple[int, int]
    """(rows, cols) of the image it came from."""
    px_per_square: int
    """Canonical resolution."""
    size_px: int
    """Canonical image is size_px x size_px."""
    origin_m: float
    """Board x of canonical column -0.5 (and y of row -0.5 is -origin_m)."""
    grid: g.Geometry = g.PAPER
    """The board's squares as vision knows them (VisionConfig.grid: the cell's square size)."""

    @property
    def m_per_px(self) -> float:
        """Canonical pixel size on the board surface."""
        return self.grid.square_m / self.px_per_square

    def board_to_canonical(
        self, x_m: np.ndarray, y_m: np.ndarray, z_m: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where a board-frame point appears in the canonical image: its ray from the camera
        meets the board plane (so a piece's top shows shifted away from the camera's nadir)."""
        cx, cy, cz = self.camera_m
        k = cz / (cz - np.asarray(z_m))
        px = cx + (np.asarray(x_m) - cx) * k
        py = cy + (np.asarray(y_m) - cy) * k
        u = (px - self.origin_m) / self.m_per_px - 0.5
        v = (-self.origin_m - py) / self.m_per_px - 0.5
        return u, v

    def canonical_to_board(
        self, u: np.ndarray | float, v: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Board-plane point shown at canonical pixel (u, v)."""
        x = self.origin_m + (np.asarray(u) + 0.5) * self.m_per_px
        y = -self.origin_m - (np.asarray(v) + 0.5) * self.m_per_px
        return x, y


def _order_corners(quad: np.ndarray) -> np.ndarray:
    """Top-left, top-right, bottom-right, bottom-left (a8, h8, h1, a1 for the nominal view)."""
    c = quad.mean(axis=0)
    ang = np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0])
    q = quad[np.argsort(ang)]  # from -pi: top-left first (image y down)
    start = int(np.argmin(q[:, 0] + q[:, 1]))
    return np.roll(q, -start, axis=0)


@dataclass(frozen=True)
class _EdgeGrid:
    """Where the plate edges are sampled: per profile its point on the rough side, the side's
    outward normal and which side (0-3), and the pixel coordinates of the profile's 33 samples
    from 4 px inside to 4 px outside."""

    base: np.ndarray
    normal: np.ndarray
    side: np.ndarray
    map_x: np.ndarray
    map_y: np.ndarray


_OFFSETS = np.linspace(-4.0, 4.0, 33)


def _edge_grid(rough: np.ndarray) -> _EdgeGrid:
    """Profiles across each side between the rough corners (i to i+1), one per 1.5 px of it."""
    bases, normals, sides = [], [], []
    for i in range(4):
        p0, p1 = rough[i], rough[(i + 1) % 4]
        d = p1 - p0
        t_dir = d / float(np.hypot(*d))
        normal = np.array([t_dir[1], -t_dir[0]])  # points outward for a clockwise (image) quad
        ts = np.linspace(0.12, 0.88, max(8, int(float(np.hypot(*d)) / 1.5)))
        bases.append(p0[None, :] + ts[:, None] * d[None, :])
        normals.append(np.repeat(normal[None, :], len(ts), axis=0))
        sides.append(np.full(len(ts), i))
    base, normal = np.concatenate(bases), np.concatenate(normals)
    pts = base[:, None, :] + _OFFSETS[None, :, None] * normal[:, None, :]
    return _EdgeGrid(
        base,
        normal,
        np.concatenate(sides),
        pts[..., 0].astype(np.float32),
        pts[..., 1].astype(np.float32),
    )


@functools.lru_cache(maxsize=8)
def _grid_of(corners: tuple[float, ...]) -> _EdgeGrid:
    """The grid of a calibration's corners (the per-image check samples the same every time)."""
    return _edge_grid(np.array(corners).reshape(4, 2))


def _refine_sides(
    gray: np.ndarray,
    grid: _EdgeGrid,
    level: float,
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Fit the four plate edges: along each side, find the sub-pixel crossing of `level` on
    every gray profile across it, fit a line. Returns, per side (corner i to i+1), a point on
    the line, its direction and the RMS residual. All four sides are sampled in one remap and
    searched in one pass."""
    offs = _OFFSETS
    prof = cv2.remap(
        gray, grid.map_x, grid.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    # inside (dark frame) -> outside (table): per profile, the rise through `level` nearest
    # the rough edge
    rise = (prof[:, :-1] < level) & (prof[:, 1:] >= level)
    dist = np.where(rise, np.abs(offs[:-1])[None, :], np.inf)
    j = np.argmin(dist, axis=1)
    rows = np.arange(len(j))
    found = np.isfinite(dist[rows, j])
    lo, hi = prof[rows, j], prof[rows, j + 1]
    frac = (level - lo) / np.maximum(hi - lo, 1e-6)
    off = offs[j] + frac * (offs[1] - offs[0])
    edge = (grid.base + off[:, None] * grid.normal).astype(np.float32)
    out = []
    for i in range(4):
        arr = edge[found & (grid.side == i)]
        if len(arr) < 6:
            raise CalibrationError("the board's edge could not be traced on one side")
        vx, vy, x0, y0 = cv2.fitLine(arr, cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        point = np.array([x0, y0], dtype=np.float64)
        res = (arr - point) @ np.array([-vy, vx])
        out.append((point, np.array([vx, vy], dtype=np.float64), float(np.sqrt(np.mean(res**2)))))
    return out


def _intersect(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray:
    a = np.array([d, -e]).T
    s = np.linalg.solve(a, q - p)
    out: np.ndarray = p + s[0] * d
    return out


def _levels(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The image as float32, its dark-frame mask, and the gray level halfway between the
    table (the image's rim) and the frame: where an edge is."""
    if gray.ndim != 2 or min(gray.shape) < 32:
        raise CalibrationError(f"want a gray image, got shape {gray.shape}")
    img = gray.astype(np.float32)
    rim = np.concatenate(
        [img[:2].ravel(), img[-2:].ravel(), img[:, :2].ravel(), img[:, -2:].ravel()]
    )
    table = float(np.median(rim))
    if table < 40:
        raise CalibrationError(f"image too dark to find the board (table gray {table:.0f})")
    mask = img < 0.4 * table
    inside = img[mask][::8]
    frame = float(np.median(inside)) if inside.size else 0.0
    return img, mask, 0.5 * (table + frame)


def _corners(
    img: np.ndarray,
    grid: _EdgeGrid,
    level: float,
    rough: np.ndarray,
) -> tuple[np.ndarray, float]:
    sides = _refine_sides(img, grid, level)
    corners = np.array([_intersect(*sides[i - 1][:2], *sides[i][:2]) for i in range(4)])
    if np.max(np.abs(corners - rough)) > 4.0:
        raise CalibrationError("refined corners moved more than 4 px from the outline's")
    return corners, float(np.sqrt(np.mean(np.square([r for _, _, r in sides]))))


def find_corners(gray: np.ndarray) -> tuple[np.ndarray, float]:
    """Plate corners (4x2, a8 h8 h1 a1 side) to sub-pixel precision, and the edge-fit RMS."""
    img, mask, level = _levels(gray)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise CalibrationError("no dark board frame in the image")
    biggest = max(contours, key=cv2.contourArea)
    area = cv2.contourArea(biggest)
    if area < 0.15 * gray.size:
        raise CalibrationError(
            f"largest dark outline covers only {area / gray.size:.0%} of the "
            "image: no board in view"
        )
    hull = cv2.convexHull(biggest)
    quad = cv2.approxPolyDP(hull, 0.02 * cv2.arcLength(hull, True), True).reshape(-1, 2)
    if len(quad) != 4:
        raise CalibrationError(f"board outline has {len(quad)} corners, want 4")
    rough = _order_corners(quad.astype(np.float64))
    return _corners(img, _edge_grid(rough), level, rough)


def calibrate(gray: np.ndarray, config: VisionConfig | None = None) -> Calibration:
    """Find the board, build the homography to the canonical board and locate the camera."""
    config = config or VisionConfig()
    corners, rms = find_corners(gray)
    pps = config.px_per_square
    grid = config.grid
    half_plate = grid.half_plate_m
    mpp = grid.square_m / pps
    origin = -(half_plate + config.margin_m)
    size = round(2 * -origin / mpp)
    plate = np.array(
        [
            [-half_plate, half_plate],
            [half_plate, half_plate],
            [half_plate, -half_plate],
            [-half_plate, -half_plate],
        ]
    )
    canon = np.stack(
        [(plate[:, 0] - origin) / mpp - 0.5, (-origin - plate[:, 1]) / mpp - 0.5], axis=1
    )
    hom = cv2.getPerspectiveTransform(corners.astype(np.float32), canon.astype(np.float32))
    rows, cols = gray.shape
    # Camera position: straight above the board point seen at the principal point, at the
    # height the board's apparent size gives with the known focal length. (solvePnP on four
    # coplanar corners cannot tell a 1 degree tilt from a 20 mm shift; parallax needs neither.)
    f = config.focal_px_per_image_px * rows
    centre = cv2.perspectiveTransform(
        np.array([[[(cols - 1) / 2.0, (rows - 1) / 2.0]]], dtype=np.float32), hom
    )[0, 0]
    side_px = float(np.mean(np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)))
    height = f * 2 * half_plate / side_px
    cam = (
        origin + (float(centre[0]) + 0.5) * mpp,
        -origin - (float(centre[1]) + 0.5) * mpp,
        height,
    )
    side = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    if side.min() < 0.8 * side.max():
        raise CalibrationError(
            f"board sides {side.round(1)} px are too unequal for a board seen from above"
        )
    return Calibration(
        corners_px=corners,
        homography=hom,
        camera_m=cam,
        edge_rms_px=rms,
        image_shape=(rows, cols),
        px_per_square=pps,
        size_px=size,
        origin_m=origin,
        grid=grid,
    )


def warp(gray: np.ndarray, cal: Calibration) -> np.ndarray:
    """The canonical top-down board (float32 gray), rank 8 at the top, file a on the left."""
    return cv2.warpPerspective(
        gray.astype(np.float32),
        cal.homography,
        (cal.size_px, cal.size_px),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def corner_drift_px(gray: np.ndarray, cal: Calibration) -> float:
    """How far this image's board corners are from the calibration's (the per-image check).

    The edges are traced across the calibration's own corners first, on a sampling grid made
    once per calibration (outline finding and the grid were 60 % of the check, on every
    image); a board moved too far for that (an edge not within 4 px) is found from scratch."""
    try:
        img, _, level = _levels(gray)
        rough = cal.corners_px
        corners, _ = _corners(img, _grid_of(tuple(rough.ravel().tolist())), level, rough)
    except CalibrationError:
        corners, _ = find_corners(gray)
    return float(np.max(np.linalg.norm(corners - cal.corners_px, axis=1)))
