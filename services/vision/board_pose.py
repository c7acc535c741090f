"""Find the board in an image by the chequer's own features and solve the camera's pose.

Nothing about the board's colours, frame or the pieces is assumed: the squares' inner corners
are saddle points of the image (two light and two dark quadrants meet), whatever the colours,
the light, the frame or the angle. How:

1. Saddle points: the Hessian's determinant of the smoothed gray image is strongly negative at
   an X-corner; local minima below a share of the strongest are refined with cornerSubPix.
2. Grid: from a corner and two of its neighbours (plus the fourth corner of their cell) a
   homography grid -> image is hypothesised, then grown: every grid point next to a matched one
   is predicted and matched to the nearest saddle, and the homography refitted, until nothing
   new is found. The hypothesis that matches most corners wins. Its grid spans at most the
   board's 7 x 7 inner corners.
3. Which grid lines are which, and which corner is a1, are not in the grid: `BoardPose.
   candidates` lists every placement of the found corners on the board (the four turns, and the
   offsets when pieces hide whole rows of corners), each with its pose from cv2.solvePnP and
   the intrinsics; the known position picks one (services/vision/look.py).

Pixel convention: OpenCV's (pixel centres at integer coordinates); intrinsics given with
pixel (i, j) covering [i, i+1) are shifted by 0.5 here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from schemas.messages import CameraIntrinsics


class BoardNotFound(Exception):
    """The image shows no chequer board that vision can make out (the text says what)."""


def camera_matrix(intr: CameraIntrinsics) -> np.ndarray:
    """3x3 K in OpenCV's pixel convention, from the fov or the given matrix."""
    if (
        intr.fx_px is not None
        and intr.fy_px is not None
        and intr.cx_px is not None
        and intr.cy_px is not None
    ):
        fx, fy, cx, cy = intr.fx_px, intr.fy_px, intr.cx_px - 0.5, intr.cy_px - 0.5
    elif intr.fovy_deg is not None:
        fy = (intr.height_px / 2.0) / math.tan(math.radians(intr.fovy_deg) / 2.0)
        fx, cx, cy = fy, intr.width_px / 2.0 - 0.5, intr.height_px / 2.0 - 0.5
    else:
        raise ValueError("camera intrinsics need fovy_deg or fx_px, fy_px, cx_px, cy_px")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def to_gray(image: np.ndarray) -> np.ndarray:
    """float32 gray of a gray or RGB image."""
    img = image.astype(np.float32)
    if img.ndim == 3:
        img = 0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]
    return img


def _chess_response(img: np.ndarray, radius: float) -> np.ndarray:
    """ChESS response (Bennett & Lasenby): 16 samples on a circle; an X-corner has opposite
    samples alike and quarter-turn samples unlike, an edge or an L-corner does not."""
    rows, cols = img.shape
    ys, xs = np.mgrid[0:rows, 0:cols].astype(np.float32)
    ring = []
    for k in range(16):
        a = 2 * math.pi * k / 16
        ring.append(
            cv2.remap(
                img,
                xs + radius * math.cos(a),
                ys + radius * math.sin(a),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
        )
    total = np.zeros_like(img)
    for k in range(4):
        total += np.abs(ring[k] + ring[k + 8] - ring[k + 4] - ring[k + 12])
    for k in range(8):
        total -= np.abs(ring[k] - ring[k + 8])
    mean = sum(ring) / 16.0
    total -= 16.0 * np.abs(mean - cv2.blur(img, (3, 3)))
    return total


def saddle_points(gray: np.ndarray, max_points: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """X-corner candidates (Nx2, sub-pixel) and their strength, strongest first."""
    rows, cols = gray.shape
    img = cv2.GaussianBlur(gray, (0, 0), 1.0)
    scale = max(1.0, min(rows, cols) / 250.0)
    resp = np.maximum(_chess_response(img, 3.0 * scale), _chess_response(img, 5.0 * scale))
    b = int(6 * scale) + 1
    resp[:b], resp[-b:], resp[:, :b], resp[:, -b:] = 0, 0, 0, 0
    peak = float(resp.max())
    if peak <= 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.float32)
    local = resp == cv2.dilate(resp, np.ones((5, 5), np.uint8))
    vs, us = np.nonzero(local & (resp > 0.1 * peak))
    strength = resp[vs, us]
    order = np.argsort(-strength)[:max_points]
    pts = np.stack([us[order], vs[order]], axis=1).astype(np.float32)
    if len(pts):
        win = max(2, round(2 * scale))
        refined: np.ndarray = cv2.cornerSubPix(
            gray,
            pts.reshape(-1, 1, 2).copy(),
            (win, win),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.03),
        ).reshape(-1, 2)
        pts = refined.astype(np.float32)
    return pts, strength[order]


@dataclass(frozen=True)
class Grid:
    """Saddle points matched to integer grid coordinates (a homography apart)."""

    ij: np.ndarray
    """Nx2 int grid coordinates, each column's minimum 0."""
    px: np.ndarray
    """Nx2 image points."""
    homography: np.ndarray
    """Grid -> image."""


def _fit(ij: np.ndarray, px: np.ndarray) -> np.ndarray | None:
    h, _ = cv2.findHomography(ij.astype(np.float64), px.astype(np.float64), 0)
    return None if h is None else np.asarray(h)


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ h.T
    out: np.ndarray = p[:, :2] / p[:, 2:3]
    return out


def _grow(
    pts: np.ndarray, tree_px: np.ndarray, seed: dict[tuple[int, int], int]
) -> dict[tuple[int, int], int]:
    """Grow a grid match from a seed cell (grid point -> index of its saddle point)."""
    match = dict(seed)
    for _ in range(40):
        ij = np.array(list(match), np.float64)
        h = _fit(ij, pts[list(match.values())])
        if h is None:
            break
        used = set(match.values())
        frontier = {
            (i + di, j + dj) for i, j in match for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
        } - set(match)
        if not frontier:
            break
        fr = np.array(sorted(frontier), np.float64)
        pred = _apply(h, fr)
        step = np.linalg.norm(_apply(h, fr + np.array([1.0, 0.0])) - pred, axis=1)
        step2 = np.linalg.norm(_apply(h, fr + np.array([0.0, 1.0])) - pred, axis=1)
        tol = 0.2 * np.minimum(step, step2)
        d = np.linalg.norm(tree_px[None, :, :] - pred[:, None, :], axis=2)
        best = np.argmin(d, axis=1)
        added = False
        imin, jmin = ij.min(axis=0)
        imax, jmax = ij.max(axis=0)
        for k, (g_ij, b) in enumerate(zip(fr, best, strict=True)):
            gi, gj = int(g_ij[0]), int(g_ij[1])
            if d[k, b] > tol[k] or int(b) in used:
                continue
            if max(imax, gi) - min(imin, gi) > 6 or max(jmax, gj) - min(jmin, gj) > 6:
                continue
            match[(gi, gj)] = int(b)
            used.add(int(b))
            imin, imax, jmin, jmax = min(imin, gi), max(imax, gi), min(jmin, gj), max(jmax, gj)
            added = True
        if not added:
            break
    return match


def find_grid(gray: np.ndarray, min_corners: int = 12) -> Grid:
    """The board's inner-corner grid; BoardNotFound when no grid of min_corners is there."""
    pts, _ = saddle_points(gray)
    if len(pts) < min_corners:
        raise BoardNotFound(f"no chequer board found: only {len(pts)} square corners in view")
    best = _largest_grid(pts, gray)
    if len(best) < min_corners:
        raise BoardNotFound(
            f"no chequer board found: the best grid of square corners has "
            f"{len(best)} corners, want {min_corners}"
        )
    ij = np.array(list(best), np.int64)
    px = pts[list(best.values())].astype(np.float64)
    ij, px = _drop_off_fit(ij, px, min_corners)
    keep = _chequer_corners(gray, ij, px)
    if keep.sum() >= min_corners:
        ij, px = ij[keep], px[keep]
    keep = ~_lone_edge(ij)
    if keep.sum() >= min_corners:
        ij, px = ij[keep], px[keep]
    ij = ij - ij.min(axis=0)
    h = _fit(ij, px)
    assert h is not None
    return Grid(ij=ij, px=px, homography=h)


def _largest_grid(pts: np.ndarray, gray: np.ndarray) -> dict[tuple[int, int], int]:
    """The largest grid grown from a seed cell (a corner, two neighbours, the fourth corner
    of their cell), over the first 120 corners' seeds until one is large enough."""
    d = np.linalg.norm(pts[None, :, :] - pts[:, None, :], axis=2)
    np.fill_diagonal(d, np.inf)
    near = np.argsort(d, axis=1)[:, :8]
    best: dict[tuple[int, int], int] = {}
    tried = 0
    for c in range(min(len(pts), 120)):
        for x in range(len(near[c])):
            for y in range(x + 1, len(near[c])):
                seed = _seed_cell(pts, gray, c, int(near[c][x]), int(near[c][y]))
                if seed is None:
                    continue
                tried += 1
                grown = _grow(pts, pts, seed)
                if len(grown) > len(best):
                    best = grown
                break
            if len(best) >= 40:
                break
        if len(best) >= 40 or (tried > 60 and len(best) >= 25):
            break
    return best


def _seed_cell(
    pts: np.ndarray, gray: np.ndarray, c: int, a: int, b: int
) -> dict[tuple[int, int], int] | None:
    """Corners c, a, b and the one nearest c + (a - c) + (b - c) as a grid cell, when the two
    sides are alike in length, far from parallel, and that fourth corner is there."""
    u, v = pts[a] - pts[c], pts[b] - pts[c]
    lu, lv = float(np.hypot(*u)), float(np.hypot(*v))
    if not (0.6 < lu / lv < 1.6):
        return None
    cos = float(np.dot(u, v)) / (lu * lv)
    if abs(cos) > 0.7:
        return None
    diag = pts[c] + u + v
    k = int(np.argmin(np.linalg.norm(pts - diag, axis=1)))
    if float(np.linalg.norm(pts[k] - diag)) > 0.25 * min(lu, lv) or k in (a, b, c):
        return None
    if _corner_between(pts, c, a, b, k, 0.15 * min(lu, lv)) or not _one_square(gray, pts[c], u, v):
        return None
    return {(0, 0): c, (1, 0): a, (0, 1): b, (1, 1): k}


def _corner_between(pts: np.ndarray, c: int, a: int, b: int, k: int, tol: float) -> bool:
    """Whether a corner lies at the middle of the cell c, a, k, b or of a side from c: then
    its sides span two squares (every other corner of a row, or the squares' diagonals, form
    a lattice too; from a low camera it grew larger than the board's own, hidden by pieces)."""
    mids = np.array([pts[c] + pts[k], pts[c] + pts[a], pts[c] + pts[b]]) * 0.5
    d = np.linalg.norm(pts[None, :, :] - mids[:, None, :], axis=2)
    return bool(d.min() < tol)


def _one_square(gray: np.ndarray, c: np.ndarray, u: np.ndarray, v: np.ndarray) -> bool:
    """Whether the cell c + s u + t v (0 < s, t < 1) is one square: its inside evenly shaded
    (within half the step across its corner c), as no cell of a side and a diagonal (half in
    a light square, half in a dark one; its corners a lattice too) or of two squares is."""
    f = np.array([0.25, 0.5, 0.75])
    st: np.ndarray = np.array(
        [(x, y) for x in f for y in f] + [(0.3, 0.3), (-0.3, 0.3), (0.3, -0.3)]
    )
    pts = (c[None, :] + st[:, :1] * u[None, :] + st[:, 1:] * v[None, :]).astype(np.float32)
    vals = cv2.remap(
        gray,
        pts[:, 0].reshape(1, -1),
        pts[:, 1].reshape(1, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).ravel()
    step = max(abs(float(vals[9] - vals[10])), abs(float(vals[9] - vals[11])))
    return float(np.ptp(vals[:9])) < CELL_EVEN * step


CELL_EVEN = 0.5
"""How uneven (a share of the step across its corner) a square's inside may look."""


def _drop_off_fit(
    ij: np.ndarray, px: np.ndarray, min_corners: int
) -> tuple[np.ndarray, np.ndarray]:
    """Saddles of a piece's outline that happened to lie near a grid point: off the fit."""
    for _ in range(3):
        h = _fit(ij, px)
        assert h is not None
        res = np.linalg.norm(_apply(h, ij.astype(np.float64)) - px, axis=1)
        keep = res <= max(0.75, 3.0 * float(np.median(res)))
        if keep.all() or keep.sum() < min_corners:
            break
        ij, px = ij[keep], px[keep]
    return ij, px


def _lone_edge(ij: np.ndarray) -> np.ndarray:
    """The corners alone on the grid's first or last line either way: where the frame meets
    the squares its junction may pass for a corner (a grey frame beside a flat board's edge
    placed the board a square off), an inner line all but one of whose corners pieces hide
    loses little."""
    out = np.zeros(len(ij), bool)
    for axis in (0, 1):
        for line in (ij[:, axis].min(), ij[:, axis].max()):
            on = ij[:, axis] == line
            if on.sum() == 1:
                out |= on
    return out


def _chequer_corners(gray: np.ndarray, ij: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Which matched corners are true chequer corners: the four cells around one show two
    alike diagonal pairs of opposite shade, and the shade turns from corner to corner as on a
    chequer (a piece's outline near a grid point fits the homography, not this)."""
    h = _fit(ij, px)
    assert h is not None
    f = ij.astype(np.float64)
    d = 0.3
    q = {}
    for di, dj in ((d, d), (-d, -d), (d, -d), (-d, d)):
        pts = _apply(h, f + np.array([di, dj])).astype(np.float32)
        q[(di > 0, dj > 0)] = cv2.remap(
            gray,
            pts[:, 0].reshape(1, -1),
            pts[:, 1].reshape(1, -1),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).ravel()
    pol = q[(True, True)] + q[(False, False)] - q[(True, False)] - q[(False, True)]
    alike = np.abs(q[(True, True)] - q[(False, False)]) + np.abs(
        q[(True, False)] - q[(False, True)]
    )
    sign = np.where((ij.sum(axis=1) % 2) == 0, 1.0, -1.0) * np.sign(pol)
    major = 1.0 if np.sum(sign > 0) >= np.sum(sign < 0) else -1.0
    keep: np.ndarray = (sign == major) & (alike < 0.6 * np.abs(pol)) & (np.abs(pol) > 8.0)
    return keep


@dataclass(frozen=True)
class BoardPose:
    """The board's placement in the image: the camera pose in the board frame.

    Board frame: origin at the board's centre, x toward the h-file, y toward rank 8, z up, in
    metres (services' board frame)."""

    rvec: np.ndarray
    tvec: np.ndarray
    camera_matrix: np.ndarray
    square_m: float
    rms_px: float
    """Reprojection RMS of the matched corners."""
    corners_used: int

    def project(self, xyz_m: np.ndarray) -> np.ndarray:
        """Nx3 board points -> Nx2 image points (OpenCV convention)."""
        out, _ = cv2.projectPoints(
            np.asarray(xyz_m, np.float64).reshape(-1, 1, 3),
            self.rvec,
            self.tvec,
            self.camera_matrix,
            None,
        )
        res: np.ndarray = out.reshape(-1, 2)
        return res

    @property
    def camera_m(self) -> np.ndarray:
        """The camera's centre in the board frame."""
        r, _ = cv2.Rodrigues(self.rvec)
        out: np.ndarray = (-r.T @ self.tvec).ravel()
        return out

    def outer_corners_px(self) -> np.ndarray:
        """4x2 image points of the squares' outer corners a8, h8, h1, a1."""
        h = 4 * self.square_m
        return self.project(np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]]))


def _turns() -> list[np.ndarray]:
    """The four turns of the grid and their mirror images (2x2 integer matrices): the grid's
    axes come out in either handedness; the mirrored placement fits no camera."""
    turns = [
        np.array([[1, 0], [0, 1]]),
        np.array([[0, -1], [1, 0]]),
        np.array([[-1, 0], [0, -1]]),
        np.array([[0, 1], [-1, 0]]),
    ]
    return turns + [t @ np.array([[1, 0], [0, -1]]) for t in turns]


def solve(px: np.ndarray, k: np.ndarray, square_m: float, board_ij: np.ndarray) -> BoardPose | None:
    """solvePnP of image corners `px` whose board lines are `board_ij` (line 0..8 along the
    files, along the ranks)."""
    obj = np.zeros((len(px), 3))
    obj[:, 0] = (board_ij[:, 0] - 4) * square_m
    obj[:, 1] = (board_ij[:, 1] - 4) * square_m
    ok, rvec, tvec = cv2.solvePnP(obj, px.reshape(-1, 1, 2), k, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, px.reshape(-1, 1, 2), k, None, rvec, tvec)
    proj, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, k, None)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - px) ** 2, axis=1))))
    pose = BoardPose(
        rvec=rvec, tvec=tvec, camera_matrix=k, square_m=square_m, rms_px=rms, corners_used=len(px)
    )
    if pose.camera_m[2] <= 0:
        return None  # the camera under the board: the grid's mirror, not a view of it
    return pose


def candidates(grid: Grid, k: np.ndarray, square_m: float) -> list[BoardPose]:
    """Every placement of the grid's corners on the board with a camera above it: four turns
    times the offsets left open when rows of corners are hidden."""
    out: list[BoardPose] = []
    for turn in _turns():
        t = grid.ij @ turn.T
        t -= t.min(axis=0)
        span = t.max(axis=0)
        for oi in range(1, 8 - int(span[0])):
            for oj in range(1, 8 - int(span[1])):
                pose = solve(grid.px, k, square_m, t + np.array([oi, oj]))
                if pose is not None:
                    out.append(pose)
    if not out:
        return out
    # A placement of the wrong handedness reprojects badly; the right ones all alike.
    best = min(p.rms_px for p in out)
    return [p for p in out if p.rms_px <= 2.0 * best + 0.5]
