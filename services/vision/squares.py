"""Per-square reading of the canonical board: is a piece there, which colour, which type.

The model is a prediction of what a piece looks like from the calibrated camera: its footprint
(config.PieceSetLook) lifted to its height, so its top appears shifted away from the camera's
nadir (tall pieces near the edge lean into the next square), its side walls between base and top.
Everything else shows the empty board (light / dark squares, the frame).

Gray levels are normalized per image from the board itself: dark square = 0, light square = 1
(medians over the squares' visible parts), so a lighting change cancels out.

A hypothesis "piece P on square s" is scored by its gain: how much better it explains the pixels
it covers than the empty board does, with a capped squared loss per pixel:
    gain = sum over P's pixels of  min((n - e)^2, c^2) - min((n - v)^2, c^2)
(n: image, e: empty board, v: P's predicted gray). The gain is maximized over small shifts (pieces
stand up to ~8 mm off centre), and compared with the ideal gain (a perfect image) so that a
hypothesis "explains" a square when it reaches a share of what it could.

That gain decides whether a piece is there and its colour. The type is chosen by `explain`
(inference.read_placement): every pixel of the hypothesis counted at full weight, the walls
allowed any shade the headlight can give them at that square (a black bishop's dark walls then
count as much as a pawn's dark top would), and the pixels of the neighbours' fitted pieces left
out (a bigger footprint shifted toward a leaning neighbour would otherwise claim its top).

Cost: templates are built once per calibration and kept; a fit is one multi-channel
matchTemplate per rotation on gains computed once per square window; rotations are searched
coarse to fine; fits are cached per image and carried over to the next image where nothing
changed around the piece.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import cv2
import numpy as np

from services.common import geometry as g
from services.vision.calibration import Calibration
from services.vision.config import VisionConfig

SUPERSAMPLE = 4
SQUARES: tuple[str, ...] = tuple(f + r for r in g.RANKS for f in g.FILES)
Hypothesis = tuple[str, str]
"""(colour, type) of a piece."""
HYPOTHESES: tuple[Hypothesis, ...] = tuple((c, t) for c in g.COLORS for t in g.PIECE_TYPES)


T = TypeVar("T")


def coarse_to_fine(n: int, evaluate: Callable[[int], T], key: Callable[[T], float]) -> list[T]:
    """Evaluate every other one of n rotations (a period's steps, cyclic), then the two beside
    the best of those: a fit's score changes smoothly with the turn, so the best of all n is
    found with about half the work."""
    if n <= 3:
        return [evaluate(i) for i in range(n)]
    done = {i: evaluate(i) for i in range(0, n, 2)}
    best = max(done, key=lambda i: key(done[i]))
    for i in ((best - 1) % n, (best + 1) % n):
        if i not in done:
            done[i] = evaluate(i)
    return list(done.values())


@dataclass(frozen=True)
class Template:
    """Where a piece of one type on one square shows in the canonical image (coverage 0..1)."""

    u0: int
    """Window's first column."""
    v0: int
    """Window's first row."""
    top: np.ndarray
    """Top face (without the marker)."""
    marker: np.ndarray
    """Marker disc on the top (queen), zeros otherwise."""
    side: np.ndarray
    """Side walls: silhouette minus top."""
    stack: np.ndarray
    """top, side (and marker, where there is one) as one multi-channel array: one
    matchTemplate call scores them all."""

    @property
    def silhouette(self) -> np.ndarray:
        """Everything of the piece that shows."""
        sil: np.ndarray = np.clip(self.top + self.marker + self.side, 0.0, 1.0)
        return sil


def _raster(polys: list[np.ndarray], u0: int, v0: int, shape: tuple[int, int]) -> np.ndarray:
    """Coverage of a union of polygons (canonical px coordinates) in a window, antialiased."""
    ss = SUPERSAMPLE
    canvas = np.zeros((shape[0] * ss, shape[1] * ss), np.uint8)
    for p in polys:
        q = np.stack([(p[:, 0] - u0 + 0.5) * ss - 0.5, (p[:, 1] - v0 + 0.5) * ss - 0.5], axis=1)
        cv2.fillPoly(canvas, [np.round(q * 16).astype(np.int32)], 255, cv2.LINE_8, shift=4)
    out: np.ndarray = cv2.resize(
        canvas.astype(np.float32) / 255.0, (shape[1], shape[0]), interpolation=cv2.INTER_AREA
    )
    return out


def _empty_board(cal: Calibration, config: VisionConfig) -> np.ndarray:
    """The empty board's normalized gray in the canonical image: squares, frame, table."""
    look = config.look
    ss = SUPERSAMPLE
    n = cal.size_px * ss
    idx = (np.arange(n) + 0.5) / ss - 0.5
    x, _ = cal.canonical_to_board(idx, idx)
    _, y = cal.canonical_to_board(idx, idx)
    xx, yy = np.meshgrid(x, y)
    out = np.full(xx.shape, look.normalized(look.table), np.float32)
    grid = cal.grid
    plate = (np.abs(xx) <= grid.half_plate_m) & (np.abs(yy) <= grid.half_plate_m)
    out[plate] = look.normalized(look.border)
    half = grid.half_board_m
    inside = (np.abs(xx) < half) & (np.abs(yy) < half)
    f = np.floor(xx / grid.square_m + 4.0)
    r = np.floor(yy / grid.square_m + 4.0)
    light = (f + r) % 2 == 1
    out[inside & light] = 1.0
    out[inside & ~light] = 0.0
    board: np.ndarray = cv2.resize(out, (cal.size_px, cal.size_px), interpolation=cv2.INTER_AREA)
    return board


class PieceModel:
    """Templates of every type on every square for one calibration (built once per calibration)."""

    def __init__(self, cal: Calibration, config: VisionConfig):
        self.cal = cal
        self.config = config
        self.shift_px = int(np.ceil(config.shift_m / cal.m_per_px))
        self.empty = _empty_board(cal, config)
        self.light_mask, self.dark_mask = self._square_masks()
        self.light_sample = np.flatnonzero(self.light_mask)[::4]
        self.dark_sample = np.flatnonzero(self.dark_mask)[::4]
        """Every 4th pixel of each mask: their medians are the gray levels (a quarter of the
        work, the same levels to well under a gray level)."""
        self._templates: dict[tuple[str, str, float], Template] = {}
        self._ideals: dict[tuple[str, str, float, float, float, float], float] = {}
        self._windows: dict[str, tuple[int, int, int, int]] = {}
        r = self.shift_px
        dv, du = np.mgrid[-r : r + 1, -r : r + 1]
        self.shift_penalty = (1e-3 * (np.abs(du) + np.abs(dv))).astype(np.float32)
        """Prefers the centred fit among equals: a tiny penalty per pixel of shift."""
        self.square_px = {sq: self._square_px(sq) for sq in SQUARES}
        """Square -> (v0, v1, u0, u1): its own area in the canonical image."""
        self.reach = {sq: self._reach(sq) for sq in SQUARES}
        """Square -> (v0, v1, u0, u1): canonical window any piece standing on it can touch."""

    def prepare(self) -> None:
        """Build every square's templates (all types and rotations) now: done once per
        calibration, so no ply of a game pays for the squares it reads first."""
        for sq in SQUARES:
            self.window(sq)

    def _square_px(self, square: str) -> tuple[int, int, int, int]:
        cx, cy = self.cal.grid.square_center(square)
        h = self.cal.grid.square_m / 2
        u, v = self.cal.board_to_canonical(np.array([cx - h, cx + h]), np.array([cy + h, cy - h]))
        return (round(v[0].item()), round(v[1].item()), round(u[0].item()), round(u[1].item()))

    def _reach(self, square: str) -> tuple[int, int, int, int]:
        """The square grown by the search shift, seen at the board and at the tallest top."""
        cx, cy = self.cal.grid.square_center(square)
        half = self.cal.grid.square_m / 2 + self.config.shift_m
        xs = np.array([cx - half, cx + half, cx + half, cx - half] * 2)
        ys = np.array([cy - half, cy - half, cy + half, cy + half] * 2)
        zs = np.array([0.0] * 4 + [max(self.config.look.heights_m.values())] * 4)
        u, v = self.cal.board_to_canonical(xs, ys, zs)
        n = self.cal.size_px
        return (
            max(int(np.floor(v.min())), 0),
            min(int(np.ceil(v.max())) + 1, n),
            max(int(np.floor(u.min())), 0),
            min(int(np.ceil(u.max())) + 1, n),
        )

    def _square_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixels well inside light / dark squares (for the gray-level normalization)."""
        e = self.empty
        inner = cv2.erode(
            ((e > 0.99) | (e < 0.01)).astype(np.uint8), np.ones((5, 5), np.uint8)
        ).astype(bool)
        plate = np.zeros(inner.shape, bool)
        lo = round(
            self.cal.board_to_canonical(np.array(-self.cal.grid.half_board_m), np.array(0.0))[
                0
            ].item()
        )
        hi = self.cal.size_px - lo
        plate[lo:hi, lo:hi] = True
        inner = inner & plate
        return (inner & (e > 0.5)), (inner & (e < 0.5))

    def angles_rad(self, kind: str) -> tuple[float, ...]:
        """Rotations a `kind` is fitted at: one footprint period in rotation_step_deg steps."""
        period = self.config.symmetry_deg[kind]
        steps = max(1, round(period / self.config.rotation_step_deg)) if period < 360 else 1
        return tuple(math.radians(period * k / steps) for k in range(steps))

    def template(self, square: str, kind: str, angle_rad: float = 0.0) -> Template:
        """The template of a piece of `kind` standing centred on `square`, turned by angle_rad
        about its axis (cached)."""
        key = (square, kind, round(angle_rad, 6))
        cached = self._templates.get(key)
        if cached is not None:
            return cached
        look = self.config.look
        h = look.heights_m[kind]
        cx, cy = self.cal.grid.square_center(square)
        tops: list[np.ndarray] = []
        hulls: list[np.ndarray] = []
        c, s_ = math.cos(angle_rad), math.sin(angle_rad)
        turn = np.array([[c, s_], [-s_, c]])
        for part in look.footprints[kind]:
            pts = np.array(part, dtype=np.float64) @ turn
            bu, bv = self.cal.board_to_canonical(cx + pts[:, 0], cy + pts[:, 1], 0.0)
            tu, tv = self.cal.board_to_canonical(cx + pts[:, 0], cy + pts[:, 1], h)
            top = np.stack([tu, tv], axis=1)
            both = np.vstack([np.stack([bu, bv], axis=1), top]).astype(np.float32)
            tops.append(top)
            hulls.append(cv2.convexHull(both).reshape(-1, 2).astype(np.float64))
        allp = np.vstack(hulls)
        u0 = int(np.floor(allp[:, 0].min())) - 1
        v0 = int(np.floor(allp[:, 1].min())) - 1
        shape = (int(np.ceil(allp[:, 1].max())) - v0 + 2, int(np.ceil(allp[:, 0].max())) - u0 + 2)
        top_cov = _raster(tops, u0, v0, shape)
        sil = _raster(hulls, u0, v0, shape)
        marker = np.zeros_like(top_cov)
        if kind == "queen":
            r = look.footprints["queen"][0][0][0] * look.queen_marker_frac
            ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            mu, mv = self.cal.board_to_canonical(cx + r * np.cos(ang), cy + r * np.sin(ang), h)
            marker = np.minimum(_raster([np.stack([mu, mv], axis=1)], u0, v0, shape), top_cov)
        top = (top_cov - marker).astype(np.float32)
        side = np.clip(sil - top_cov, 0.0, 1.0).astype(np.float32)
        t = Template(
            u0=u0,
            v0=v0,
            top=top,
            marker=marker.astype(np.float32),
            side=side,
            stack=np.ascontiguousarray(
                np.dstack([top, side, marker] if marker.any() else [top, side]), np.float32
            ),
        )
        self._templates[key] = t
        return t

    def wall_range(self, color: str, square: str, kind: str) -> tuple[float, float]:
        """Normalized gray a side wall of `kind` on `square` can show. The light is a headlight
        at the camera (ambient + diffuse = 1: a face toward the camera shows its albedo), so a
        vertical wall gets ambient plus diffuse times the cosine between its normal and the
        view ray, which is at most the sine of the ray's angle from vertical there."""
        look = self.config.look
        albedo = look.white_piece if color == "white" else look.black_piece
        cx, cy, cz = self.cal.camera_m
        x, y = self.cal.grid.square_center(square)
        reach = (
            float(np.hypot(x - cx, y - cy))
            + self.cal.grid.square_m / math.sqrt(2)
            + self.config.shift_m
        )
        drop = max(cz - look.heights_m[kind], 1e-3)
        cos_max = reach / math.hypot(reach, drop)
        lit = look.ambient + (1.0 - look.ambient) * cos_max
        return look.normalized(albedo * look.ambient), look.normalized(albedo * lit)

    def window(self, square: str) -> tuple[int, int, int, int]:
        """(v0, v1, u0, u1): the canonical window every fit on `square` reads (all types, all
        rotations, all shifts), so that its gains are computed once (cached)."""
        hit = self._windows.get(square)
        if hit is None:
            r = self.shift_px
            ts = [self.template(square, k, a) for k in g.PIECE_TYPES for a in self.angles_rad(k)]
            hit = (
                min(t.v0 for t in ts) - r,
                max(t.v0 + t.top.shape[0] for t in ts) + r,
                min(t.u0 for t in ts) - r,
                max(t.u0 + t.top.shape[1] for t in ts) + r,
            )
            self._windows[square] = hit
        return hit

    def ideal(
        self, square: str, kind: str, angle_rad: float, values: tuple[float, float, float]
    ) -> float:
        """What the fit gain of a piece showing `values` (top, marker, walls: values(), as the
        image can show them) would be on a perfect image (cached: it depends on the empty board
        and the template only)."""
        key = (
            square,
            kind,
            round(angle_rad, 6),
            round(values[0], 3),
            round(values[1], 3),
            round(values[2], 3),
        )
        hit = self._ideals.get(key)
        if hit is not None:
            return hit
        t = self.template(square, kind, angle_rad)
        th, tw = t.top.shape
        e = self.empty[t.v0 : t.v0 + th, t.u0 : t.u0 + tw]
        c2 = self.config.loss_cap**2
        total = 0.0
        for mask, v, w in zip(
            (t.top, t.marker, t.side), values, (1.0, 1.0, self.config.side_weight), strict=True
        ):
            total += w * float(np.sum(mask * np.minimum((v - e) ** 2, c2)))
        self._ideals[key] = total
        return total

    def values(self, color: str) -> tuple[float, float, float]:
        """Predicted normalized gray of a piece's top, marker and side walls."""
        look = self.config.look
        albedo = look.white_piece if color == "white" else look.black_piece
        return (
            look.normalized(albedo),
            look.normalized(look.marker),
            look.normalized(albedo * look.ambient),
        )


@dataclass(frozen=True)
class Located:
    """A hypothesis' best fit on a square."""

    gain: float
    """Loss reduction over the empty board, at the best shift."""
    ideal: float
    """What the gain would be on a perfect image at zero shift."""
    shift_px: tuple[int, int]
    """(du, dv) of the best fit."""
    angle_rad: float = 0.0
    """Rotation of the best fit about the piece's axis."""

    @property
    def ratio(self) -> float:
        """gain / ideal: about 1 when the piece is there, about 0 or below when not."""
        return self.gain / self.ideal if self.ideal > 0 else 0.0


@dataclass
class BoardImage:
    """One image on the canonical board, normalized, with cached hypothesis fits."""

    model: PieceModel
    canonical: np.ndarray
    """Warped gray (0..255)."""
    normalized: np.ndarray
    """Dark square = 0, light square = 1."""
    levels: tuple[float, float]
    """Measured (dark, light) square gray."""
    _fits: dict[tuple[str, str, str], Located] = field(default_factory=dict)
    _window_gains: dict[tuple[str, str, int], np.ndarray] = field(default_factory=dict)

    @classmethod
    def from_canonical(cls, model: PieceModel, canonical: np.ndarray) -> BoardImage:
        """Normalize a warped image by its own light and dark squares."""
        flat = canonical.ravel()
        dark = float(np.median(flat[model.dark_sample]))
        light = float(np.median(flat[model.light_sample]))
        if light - dark < 10.0:
            raise ValueError(f"no light/dark square contrast (dark {dark:.0f}, light {light:.0f})")
        norm = ((canonical - dark) / (light - dark)).astype(np.float32)
        return cls(model=model, canonical=canonical, normalized=norm, levels=(dark, light))

    def seen(self, value: float) -> float:
        """A predicted normalized gray as this image can show it: the sensor clips at 0 and 255
        (a white top under a brighter light saturates)."""
        dark, light = self.levels
        # Python floats: np.clip on scalars costs more than the fits it feeds (same result).
        return min(max(float(value), -dark / (light - dark)), (255.0 - dark) / (light - dark))

    def seen_values(self, color: str) -> tuple[float, float, float]:
        """PieceModel.values as this image can show them (seen)."""
        vt, vm, vs = self.model.values(color)
        return self.seen(vt), self.seen(vm), self.seen(vs)

    def _gains(self, sl: tuple[slice, slice], color: str) -> np.ndarray:
        """Per-pixel gains of a `color` piece's top, marker and (weighted) walls over the empty
        board in a window, as one 3-channel image (top, walls, marker: Template.stack's
        order)."""
        c2 = self.model.config.loss_cap**2
        n, e = self.normalized[sl], self.model.empty[sl]
        vt, vm, vs = self.seen_values(color)
        empty_loss = np.minimum((n - e) ** 2, c2)
        w = self.model.config.side_weight
        return np.dstack(
            [
                empty_loss - np.minimum((n - vt) ** 2, c2),
                w * (empty_loss - np.minimum((n - vs) ** 2, c2)),
                empty_loss - np.minimum((n - vm) ** 2, c2),
            ]
        ).astype(np.float32)

    def adopt_fits(self, earlier: BoardImage, changed: np.ndarray) -> None:
        """Take over `earlier`'s fits whose whole window (template at its fitted shift, grown by
        2 px) holds no changed pixel: where nothing changed between two images of one
        calibration, the pieces stand where they stood."""
        if earlier.model is not self.model:
            return
        for key, loc in earlier._fits.items():
            if key in self._fits:
                continue
            t = self.model.template(key[0], key[2], loc.angle_rad)
            th, tw = t.top.shape
            v0, u0 = t.v0 + loc.shift_px[1] - 2, t.u0 + loc.shift_px[0] - 2
            if not changed[max(v0, 0) : v0 + th + 4, max(u0, 0) : u0 + tw + 4].any():
                self._fits[key] = loc

    def explain(
        self,
        square: str,
        color: str,
        kind: str,
        weight: np.ndarray | None = None,
        cap: float | None = None,
        near: tuple[int, int] | None = None,
    ) -> float:
        """How much better a `color` `kind` explains its whole window than the empty board does,
        every pixel counted once: top and marker at their albedo, walls anywhere in their
        possible shade range (wall_range), best over shifts and rotations. `weight` (canonical,
        0..1) discounts pixels already explained by other pieces; `cap` replaces the config's
        per-pixel loss cap; `near` (du, dv) limits the shifts to config.near_px around it (where
        another type's fit already found the piece)."""
        r = self.model.shift_px
        lo_v = lo_u = -r
        hi_v = hi_u = r
        if near is not None:
            k = self.model.config.near_px
            lo_u, hi_u = max(-r, near[0] - k), min(r, near[0] + k)
            lo_v, hi_v = max(-r, near[1] - k), min(r, near[1] + k)
        lo, hi = (self.seen(v) for v in self.model.wall_range(color, square, kind))
        vt, vm, _ = (self.seen(v) for v in self.model.values(color))
        c2 = (self.model.config.loss_cap if cap is None else cap) ** 2
        # One window around every rotation of the template: gains computed once.
        ts = [self.model.template(square, kind, a) for a in self.model.angles_rad(kind)]
        v0 = min(t.v0 for t in ts) - r
        u0 = min(t.u0 for t in ts) - r
        v1 = max(t.v0 + t.top.shape[0] for t in ts) + r
        u1 = max(t.u0 + t.top.shape[1] for t in ts) + r
        sl = (slice(v0, v1), slice(u0, u1))
        n, e = self.normalized[sl], self.model.empty[sl]
        d = np.maximum(np.maximum(lo - n, n - hi), 0.0)
        empty_loss = np.minimum((n - e) ** 2, c2)
        gains = np.dstack(
            [
                empty_loss - np.minimum((n - vt) ** 2, c2),
                empty_loss - np.minimum(d**2, c2),
                empty_loss - np.minimum((n - vm) ** 2, c2),
            ]
        ).astype(np.float32)
        if weight is not None:
            gains *= weight[sl][..., None]

        def score(i: int) -> float:
            t = ts[i]
            th, tw = t.top.shape
            win = gains[
                t.v0 + lo_v - v0 : t.v0 + th + hi_v - v0, t.u0 + lo_u - u0 : t.u0 + tw + hi_u - u0
            ]
            return float(
                cv2.matchTemplate(win[..., : t.stack.shape[2]], t.stack, cv2.TM_CCORR).max()
            )

        return max(coarse_to_fine(len(ts), score, float))

    def coverage(self, square: str, kind: str, loc: Located) -> np.ndarray:
        """Canonical-size coverage (0..1) of a piece's silhouette at its fitted shift and turn."""
        t = self.model.template(square, kind, loc.angle_rad)
        out = np.zeros(self.normalized.shape, np.float32)
        th, tw = t.top.shape
        v0, u0 = t.v0 + loc.shift_px[1], t.u0 + loc.shift_px[0]
        out[v0 : v0 + th, u0 : u0 + tw] = t.silhouette
        return out

    def fit(
        self, square: str, color: str, kind: str, near: tuple[int, int] | None = None
    ) -> Located:
        """Best fit of a `color` `kind` on `square` over shifts and rotations (cached). `near`
        (du, dv): search only config.near_px around it first (where another fit found the
        piece), and everywhere when the best lies on that search's edge."""
        key = (square, color, kind)
        hit = self._fits.get(key)
        if hit is not None:
            return hit
        r = self.model.shift_px
        span = (-r, r, -r, r)
        if near is not None:
            k = self.model.config.near_px
            span = (
                max(-r, near[0] - k),
                min(r, near[0] + k),
                max(-r, near[1] - k),
                min(r, near[1] + k),
            )
        best = self._best_turn(square, color, kind, span)
        if near is not None:
            lo_u, hi_u, lo_v, hi_v = span
            du, dv = best.shift_px
            edge = (
                (du == lo_u and lo_u > -r)
                or (du == hi_u and hi_u < r)
                or (dv == lo_v and lo_v > -r)
                or (dv == hi_v and hi_v < r)
            )
            if edge:
                best = self._best_turn(square, color, kind, (-r, r, -r, r))
        self._fits[key] = best
        return best

    def _best_turn(
        self, square: str, color: str, kind: str, span: tuple[int, int, int, int]
    ) -> Located:
        angles = self.model.angles_rad(kind)
        fits = coarse_to_fine(
            len(angles),
            lambda i: self._fit_at(square, color, kind, angles[i], span),
            lambda loc: loc.gain,
        )
        return max(fits, key=lambda loc: loc.gain)

    def _fit_at(
        self, square: str, color: str, kind: str, angle_rad: float, span: tuple[int, int, int, int]
    ) -> Located:
        """The best shift within span = (du_min, du_max, dv_min, dv_max) at one rotation."""
        t = self.model.template(square, kind, angle_rad)
        r = self.model.shift_px
        lo_u, hi_u, lo_v, hi_v = span
        th, tw = t.top.shape
        v0, v1, u0, u1 = self.model.window(square)
        channels = t.stack.shape[2]
        gains = self._window_gains.get((square, color, channels))
        if gains is None:
            gains = self._gains((slice(v0, v1), slice(u0, u1)), color)
            gains = np.ascontiguousarray(gains[..., :channels])
            self._window_gains[(square, color, channels)] = gains
        patch = gains[
            t.v0 + lo_v - v0 : t.v0 + th + hi_v - v0, t.u0 + lo_u - u0 : t.u0 + tw + hi_u - u0
        ]
        # Prefer the centred, unturned fit among equals: a tiny penalty per pixel and radian.
        score = (
            cv2.matchTemplate(patch, t.stack, cv2.TM_CCORR)
            - self.model.shift_penalty[lo_v + r : hi_v + r + 1, lo_u + r : hi_u + r + 1]
            - 1e-3 * angle_rad
        )
        iv, iu = np.unravel_index(int(np.argmax(score)), score.shape)
        return Located(
            gain=float(score[iv, iu]),
            ideal=self.model.ideal(square, kind, angle_rad, self.seen_values(color)),
            shift_px=(int(iu) + lo_u, int(iv) + lo_v),
            angle_rad=angle_rad,
        )

    def silhouette_mask(
        self,
        square: str,
        kind: str,
        shift_px: tuple[int, int],
        dilate_px: int = 2,
        angle_rad: float = 0.0,
    ) -> np.ndarray:
        """Boolean canonical-size mask of a piece's silhouette at a shift and rotation (for
        change masks)."""
        t = self.model.template(square, kind, angle_rad)
        out: np.ndarray = np.zeros(self.normalized.shape, np.uint8)
        th, tw = t.top.shape
        v0, u0 = t.v0 + shift_px[1], t.u0 + shift_px[0]
        out[v0 : v0 + th, u0 : u0 + tw] = (t.silhouette > 0.2).astype(np.uint8)
        if dilate_px > 0:
            k = 2 * dilate_px + 1
            out = cv2.dilate(out, np.ones((k, k), np.uint8))
        return out.astype(bool)

    def candidate_colors(self) -> dict[str, tuple[str, ...]]:
        """Square -> the colours a piece on it may have: white where enough pixels of the square
        are brighter than a light square can be, black where enough are darker than a dark one
        (a piece covers far more of its own square than the threshold, wherever it leans; a
        neighbour's leaning top can add a square here, never take one away)."""
        need = self.model.config.screen_px
        n = self.normalized
        white_top = self.seen(self.model.values("white")[0])
        black_top = self.seen(self.model.values("black")[0])
        # Halfway between a square and a piece's top (as the sensor shows it: a white top
        # under a bright light saturates well below its albedo).
        bright = cv2.integral((n > 0.5 * (1.0 + white_top)).astype(np.uint8))
        dark = cv2.integral((n < 0.5 * black_top).astype(np.uint8))
        out: dict[str, tuple[str, ...]] = {}
        for sq, (v0, v1, u0, u1) in self.model.square_px.items():
            colors = tuple(
                c
                for c, m in (("white", bright), ("black", dark))
                if m[v1, u1] - m[v0, u1] - m[v1, u0] + m[v0, u0] >= need
            )
            if colors:
                out[sq] = colors
        return out

    def read_square(
        self, square: str, colors: tuple[str, ...] = g.COLORS
    ) -> tuple[Hypothesis | None, Located | None]:
        """The best-explaining piece of `colors` on a square, or None when nothing explains
        enough."""
        best: tuple[Hypothesis, Located] | None = None
        # The pawn's disc needs no turning: one full search finds the piece, and the other
        # types are searched around it.
        near = {c: self.fit(square, c, "pawn").shift_px for c in colors}
        for h in (h for h in HYPOTHESES if h[0] in colors):
            loc = self.fit(square, *h, near=near[h[0]])
            if best is None or loc.gain > best[1].gain:
                best = (h, loc)
        assert best is not None
        if best[1].ratio < self.model.config.present_frac:
            return None, best[1]
        return best
