"""The board's and the pieces' look, learned from one image of a known position.

A position known to stand on the board labels every square of the first image: the empty ones
give the two square colours and the light across the board, the occupied ones each side's piece
colour and each type's shape profile. Nothing of the set or the light is known beforehand.

- Light: every square's light level `level[s]` (per channel), measured on the empty squares and
  interpolated to the occupied ones (inverse distance); colours are compared divided by it, so
  fall-off and a lamp's gradient cancel.
- Colours: the normalized medians of light squares, dark squares, white pieces and black pieces
  (a piece's colour from samples on its square's vertical axis, inside any piece's body: where
  a nearer piece hides it, in a start position the nearer piece is of the same colour).
- Shape of a type: the descriptors (shape_of: rings about the piece's centre) of every piece
  of that type in the known position, compared at every turn, nearest first; each confirmed
  move adds the moved piece's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import chess
import numpy as np

from services.vision import sampling
from services.vision.sampling import SquareMaps

CLASSES = ("light", "dark", "white", "black", "piece")
SHADE_HUE_RAD = 0.05
"""How near its square's hue (radians, in RGB) a darker sample must be to be taken for the
square in a shadow."""
MIN_CONTRAST = 12.0
"""Gray levels between the light and dark squares below which the board cannot be learned."""


class CannotLearn(Exception):
    """The image does not let vision learn the board (the text names what and the measure)."""


def occluded(
    maps: SquareMaps, occupied: set[int], square: int, pts: np.ndarray, tall: bool = False
) -> np.ndarray:
    """Which of these image points of `square` a nearer occupied square's piece hides (its
    body; `tall`: anything its column may hold, for a check that must see past every piece)."""
    out = np.zeros(len(pts), bool)
    d = maps.depth_m[square]
    regions = maps.columns if tall else maps.bodies
    for other in occupied:
        if other != square and maps.depth_m[other] < d:
            out |= sampling.hit(regions[other], pts)
    return out


@dataclass
class Look:
    """What vision learned of one cell."""

    level: np.ndarray
    """64 x C light level of each square (the light squares' colour there)."""
    centroids: dict[str, np.ndarray]
    """Class -> normalized colour."""
    contrast: float
    """Light minus dark squares, gray levels."""
    dark_to_light: np.ndarray
    """Light square / dark square colour under the same light (per channel)."""
    noise: float = 2.0
    """Sensor noise on an empty square, gray levels (robust sigma)."""
    least_gap: float = 0.0
    """The smallest difference between two of the four colours (light and dark squares, white
    and black pieces), gray levels under the median light: a change of a quarter of it is a
    change."""
    shapes: dict[tuple[bool, int], list[np.ndarray]] = field(default_factory=dict)
    """(colour, python-chess piece type) -> the shape descriptors seen of it."""
    turned: dict[tuple[bool, int], list[np.ndarray]] = field(default_factory=dict)
    """The same, each at every turn (for best_type)."""
    gain: float = 1.0
    """The light of the frame being read against the learned image's (a lamp or the sun
    brightening or dimming every square alike; set_gain measures it per frame)."""
    frame_like: dict[bool, bool] = field(default_factory=lambda: {True: True, False: True})
    """Piece colour -> whether what lies beside the board (the frame, the table) may look
    like a piece of it (then a piece's outline is not sought there)."""
    light_top: float = 1.0
    """The palest an empty light square's sample is (its grain, noise and the light across
    it), as a share of the light squares' colour: a white piece's sample paler than this
    is a piece, one within it may be the square (wood grain 6 % paler than maple)."""
    patches: dict[tuple[bool, int], list[np.ndarray]] = field(default_factory=dict)
    """(colour, type) -> the polar patches seen of it (patch_of; for patch_type: a promoted
    piece's type)."""

    def classify(self, square_of: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Class index (CLASSES) of each sample: values N x C seen at squares N.

        Nearest of the four learned colours: its square's own colour (light or dark), a white
        or a black piece, or the other square colour, which on this square can only be a
        piece (4: a piece's wall, whose shade the light sets; a white piece's wall in shade
        may look like a dark square)."""
        n = values / np.maximum(self.level[square_of] * self.gain, 1.0)
        own = np.where((square_of // 8 + square_of % 8) % 2 == 1, 0, 1)
        cents = np.stack([self.centroids[c] for c in CLASSES[:4]])
        d = np.linalg.norm(n[:, None, :] - cents[None, :, :], axis=2)
        near = np.argmin(d, axis=1)
        out: np.ndarray = np.where(near >= 2, near, np.where(near == own, own, 4))
        if n.shape[1] == 3:
            # In colour, a shadow keeps its square's hue: a sample darker than its square but
            # of its hue, more than the pieces' and the other square's, is the square in shade.
            def hue_gap(ref: np.ndarray) -> np.ndarray:
                cos = (n @ ref.T) / np.maximum(
                    np.linalg.norm(n, axis=1)[:, None] * np.linalg.norm(ref, axis=1)[None, :], 1e-9
                )
                out_: np.ndarray = np.arccos(np.clip(cos, -1.0, 1.0))
                return out_

            gaps = hue_gap(cents)  # N x 4
            own_gap = gaps[np.arange(len(n)), own]
            others = np.where(np.arange(4)[None, :] == own[:, None], np.inf, gaps).min(axis=1)
            ratio = np.linalg.norm(n, axis=1) / np.linalg.norm(cents[own], axis=1)
            shade = (
                (own_gap < SHADE_HUE_RAD)
                & (own_gap < 0.5 * others)
                & (ratio > 0.15)
                & (ratio < 1.0)
            )
            out = np.where(shade, own, out)
        return out


def channels(image: np.ndarray) -> np.ndarray:
    """HxWxC view of a frame (C = 1 for gray), its own dtype (sampling interpolates it)."""
    return image[..., None] if image.ndim == 2 else image


SHAPE_Z = 0.5
"""Height (squares) of the plane a piece's outline is sampled in."""
SHAPE_R = tuple(0.05 * k for k in range(1, 9))
"""Ring radii (squares) about the piece's centre."""
SHAPE_N = 24
"""Samples per ring."""
SHAPE_VERTICAL = tuple(0.1 + 0.2 * k for k in range(10))
"""Heights (squares) of the samples up the piece's axis (an oblique camera sees its height)."""


def _on_board(maps: SquareMaps, pts: np.ndarray) -> np.ndarray:
    """Which board-frame points are seen against the board (their line of sight meets the
    board plane inside the squares, not on the frame or the table)."""
    cam = maps.pose.camera_m
    t = cam[2] / np.maximum(cam[2] - pts[:, 2], 1e-6)
    ground = cam[None, :2] + t[:, None] * (pts[:, :2] - cam[None, :2])
    half = 4 * maps.pose.square_m
    out: np.ndarray = (np.abs(ground) < half).all(axis=1)
    return out


def shape_of(look: Look, maps: SquareMaps, img: np.ndarray, square: int, color: bool) -> np.ndarray:
    """A piece's shape descriptor in this image, free of where on the square it stands:
    which samples show the piece's colour on rings about the centre of what does (its turn is
    left to best_type, which compares rings at every turn), and up its axis. Only the piece's
    own colour counts (a wall in shade may look like either square) and only against the
    board (a dark frame looks like a black piece)."""
    s = maps.pose.square_m
    want = 2 if color else 3
    x, y = sampling.square_xy(square, s)
    g = np.linspace(-0.35, 0.35, 8) * s
    grid = np.array([(x + u, y + v, SHAPE_Z * s) for u in g for v in g])
    cls = look.classify(np.full(len(grid), square), sampling.sample(img, maps.pose.project(grid)))
    fg = (cls == want) & _on_board(maps, grid)
    cx, cy = grid[fg, :2].mean(axis=0) if fg.any() else np.array([x, y])
    ang = 2 * np.pi * np.arange(SHAPE_N) / SHAPE_N
    pts = [
        (cx + r * s * np.cos(a), cy + r * s * np.sin(a), SHAPE_Z * s) for r in SHAPE_R for a in ang
    ]
    pts += [(cx, cy, z * s) for z in SHAPE_VERTICAL]
    arr = np.array(pts)
    cls = look.classify(np.full(len(arr), square), sampling.sample(img, maps.pose.project(arr)))
    chan: np.ndarray = ((cls == want) & _on_board(maps, arr)).astype(np.float64)
    return chan


PATCH_R = tuple(0.03 * k for k in range(16))
"""Radii (squares) of a polar patch about a piece's centre."""
PATCH_A = 48
"""Angles per radius of a polar patch."""
PATCH_Z = 0.8
"""Height (squares) of the plane a polar patch is sampled in."""
PATCH_GRAY_W = 4.0
"""Weight of the patch's shade (what the piece's top shows: a ring's hole, a wall) against
its outline."""
PATCH_WHITE_GRAY = 4.0
"""A white piece's shade counts this much more (it is all of the patch where it is seen:
a boxwood top on maple is within 15 % of it in gray, its outline is unsure)."""


_PATCH_COS = np.array([np.cos(a) for a in 2 * np.pi * np.arange(PATCH_A) / PATCH_A])
_PATCH_SIN = np.array([np.sin(a) for a in 2 * np.pi * np.arange(PATCH_A) / PATCH_A])
"""The angles of a polar patch (each as patch_of computed it per sample before)."""


def patch_of(look: Look, maps: SquareMaps, img: np.ndarray, square: int, color: bool) -> np.ndarray:
    """A piece's polar patch (4 x radii x angles): on a plane PATCH_Z squares up, about the
    centre of what shows the piece's colour, which samples do (its outline), the shade
    relative to the learned piece colour on the outline's samples, which samples can tell
    (not those seen beside the board where the frame may look like the piece), and the shade
    on every one of them (what patch_type compares of a white piece). Finer than shape_of and
    with the shade: what tells a promoted piece's type from the types learned of the known
    position. The first three channels are what board_read's full-board read compares."""
    s = maps.pose.square_m
    want = 2 if color else 3
    x, y = sampling.square_xy(square, s)
    g = np.linspace(-0.45, 0.45, 19) * s
    grid = np.array([(x + u, y + v, PATCH_Z * s) for u in g for v in g])
    cls = look.classify(np.full(len(grid), square), sampling.sample(img, maps.pose.project(grid)))
    fg = (cls == want) & (_on_board(maps, grid) if look.frame_like[color] else True)
    cx, cy = grid[fg, :2].mean(axis=0) if fg.any() else np.array([x, y])
    if look.frame_like[color] and fg.any():
        # Beside the board the outline is unknown: its centre from the samples whose mirror
        # image about the centre is seen too (a piece cut by the board's edge keeps its centre).
        for _ in range(3):
            mirror = grid[fg].copy()
            mirror[:, :2] = 2 * np.array([cx, cy]) - mirror[:, :2]
            both = _on_board(maps, mirror)
            if both.any():
                cx, cy = grid[fg][both, :2].mean(axis=0)
    rs = np.array([r * s for r in PATCH_R])[:, None]
    pts = np.column_stack(
        [
            (cx + rs * _PATCH_COS).ravel(),
            (cy + rs * _PATCH_SIN).ravel(),
            np.full(rs.size * PATCH_A, PATCH_Z * s),
        ]
    )
    vals = sampling.sample(img, maps.pose.project(pts))
    cls = look.classify(np.full(len(pts), square), vals)
    seen = np.ones(len(pts), bool) if not look.frame_like[color] else _on_board(maps, pts)
    outline = ((cls == want) & seen).astype(np.float32)
    ref = max(float(look.centroids["white" if color else "black"].mean()), 1e-3)
    shade = np.clip(
        (vals / np.maximum(look.level[square] * look.gain, 1.0)).mean(axis=1) / ref, 0.0, 2.0
    )
    seen_f = seen.astype(np.float32)
    out: np.ndarray = np.stack([outline, shade * outline, seen_f, shade * seen_f])
    return out.reshape(4, len(PATCH_R), PATCH_A).astype(np.float32)


def add_patch(look: Look, key: tuple[bool, int], patch: np.ndarray) -> None:
    """Keep one more seen patch of a colour and type (the newest MAX_SHAPES)."""
    seen = look.patches.setdefault(key, [])
    seen.append(patch)
    del seen[:-MAX_SHAPES]


def patch_type(
    look: Look, patch: np.ndarray, color: bool, types: tuple[int, ...]
) -> list[tuple[int, float]]:
    """Types ranked by how unlike `patch` the nearest seen patch of each is (of this colour;
    of the other where this one has none), `patch` at its best turn or mirror image."""
    # A white piece's detail is its lit top's shade, beside the board's (a crown's points,
    # crenels, a mitre's slit are paler or darker than a light square, not another class);
    # a black piece's is its outline's, its shade is the noise of a dark surface.
    pick = [0, 3 if color else 1, 2]
    p = patch[pick]
    turns = np.stack(
        [np.roll(p, k, axis=2) for k in range(PATCH_A)]
        + [np.roll(p[:, :, ::-1], k, axis=2) for k in range(PATCH_A)]
    )
    w = np.array([1.0, PATCH_GRAY_W * (PATCH_WHITE_GRAY if color else 1.0)], np.float32)[
        None, None, :, None, None
    ]
    out = []
    for t in types:
        key = (color, t) if look.patches.get((color, t)) else (not color, t)
        seen = look.patches.get(key)
        if not seen:
            continue
        ex = np.stack([q[pick] for q in seen])[:, None]
        both = ex[:, :, 2] * turns[None, :, 2]  # samples that can tell in both
        diff = (np.abs(ex[:, :, :2] - turns[None, :, :2]) * w).sum(axis=2)
        d = (diff * both).sum(axis=(2, 3)) / np.maximum(both.sum(axis=(2, 3)), 1.0)
        out.append((t, float(d.min()) * both[0, 0].size))
    return sorted(out, key=lambda kv: kv[1])


def promoted_type(
    look: Look,
    patch: np.ndarray,
    feat: np.ndarray,
    color: bool,
    types: tuple[int, ...],
) -> list[tuple[int, float]]:
    """Types ranked by the sum of the patch's distance (patch_type) and the shape
    descriptor's (best_type), each divided by its mean over the types: on a piece far from
    where its type was learned (a promotion, on the far ranks) the two err apart, so where
    they agree the type is clearer."""
    by_patch = dict(patch_type(look, patch, color, types))
    by_shape = dict(best_type(look, feat, color, types))
    kinds = [t for t in types if t in by_patch and t in by_shape]
    if not kinds:
        return []
    mp = max(float(np.mean([by_patch[t] for t in kinds])), 1e-9)
    ms = max(float(np.mean([by_shape[t] for t in kinds])), 1e-9)
    return sorted(((t, by_patch[t] / mp + by_shape[t] / ms) for t in kinds), key=lambda kv: kv[1])


PROMOTION_TYPES = (chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT)


def darker(look: Look) -> bool:
    """The colour whose learned pieces are the darker (chess.BLACK on every shipped set)."""
    return bool(look.centroids["white"].mean() < look.centroids["black"].mean())


def told_apart(
    look: Look, maps: SquareMaps, img: np.ndarray, board: chess.Board
) -> dict[bool, tuple[int, int]]:
    """Per colour, how many of the known position's rooks, bishops and knights promoted_type
    reads right with the piece's own exemplars left out, of how many: whether a piece standing
    elsewhere than where its type was learned is typed right (on the paper cell 7 to 12 of 12;
    on the Staunton cell, whose key light shapes each piece by where it stands, 1 to 6)."""
    seen: dict[tuple[bool, int], int] = {}
    counts = {chess.WHITE: [0, 0], chess.BLACK: [0, 0]}
    for sq, piece in board.piece_map().items():
        key = (piece.color, piece.piece_type)
        i = seen[key] = seen.get(key, -1) + 1
        if piece.piece_type not in PROMOTION_TYPES[1:] or len(look.patches.get(key, [])) < 2:
            continue
        rest = replace(
            look,
            patches=_without(look.patches, key, i),
            shapes=_without(look.shapes, key, i),
            turned=_without(look.turned, key, i),
        )
        ranked = promoted_type(
            rest,
            patch_of(look, maps, img, sq, piece.color),
            shape_of(look, maps, img, sq, piece.color),
            piece.color,
            PROMOTION_TYPES,
        )
        counts[piece.color][0] += bool(ranked) and ranked[0][0] == piece.piece_type
        counts[piece.color][1] += 1
    return {c: (right, total) for c, (right, total) in counts.items()}


def share(counts: dict[bool, tuple[int, int]]) -> float:
    """The share right of told_apart's counts over both colours (0 where none was tried)."""
    right = sum(r for r, _ in counts.values())
    total = sum(t for _, t in counts.values())
    return right / total if total else 0.0


def _without(
    bank: dict[tuple[bool, int], list[np.ndarray]], key: tuple[bool, int], i: int
) -> dict[tuple[bool, int], list[np.ndarray]]:
    """A bank of exemplars less the i-th of a key's."""
    return {k: [q for j, q in enumerate(v) if (k, j) != (key, i)] for k, v in bank.items()}


def relevel(look: Look, maps: SquareMaps, img: np.ndarray, square: int, occupied: set[int]) -> None:
    """Measure an empty square's light level again (where it stood under a piece at the
    start, it was only interpolated), where no nearer piece hides its base."""
    pts = maps.base_px[square]
    hidden = occluded(maps, occupied, square, pts, tall=True)
    if hidden.mean() > 0.5:
        return
    v = np.median(sampling.sample(img, pts)[~hidden], axis=0)
    if (chess.square_file(square) + chess.square_rank(square)) % 2 == 0:
        v = v * look.dark_to_light
    look.level[square] = v / look.gain


def set_gain(look: Look, maps: SquareMaps, img: np.ndarray, empty: list[int]) -> None:
    """Measure this frame's light against the learned one on squares known to be empty (the
    median over them of their base's median over what the look expects there)."""
    if not empty:
        return
    med = np.median(sampling.sample(img, maps.base_px[empty]), axis=1)  # n x C
    own = np.stack(
        [
            look.centroids["light"]
            if (chess.square_file(s) + chess.square_rank(s)) % 2
            else look.centroids["dark"]
            for s in empty
        ]
    )
    ratio = (med / np.maximum(look.level[empty] * own, 1e-3)).mean(axis=1)
    look.gain = float(np.clip(np.median(ratio), 0.5, 2.0))


def _interpolate(known: dict[int, np.ndarray]) -> np.ndarray:
    """64 x C: the known squares' values, inverse-distance interpolated to the others."""
    xy = np.array([(chess.square_file(s), chess.square_rank(s)) for s in chess.SQUARES], float)
    ks = np.array(list(known))
    kv = np.array([known[s] for s in ks])
    out = np.zeros((64, kv.shape[1]))
    for s in chess.SQUARES:
        if s in known:
            out[s] = known[s]
            continue
        w = 1.0 / (np.sum((xy[ks] - xy[s]) ** 2, axis=1) ** 1.5)
        out[s] = (w[:, None] * kv).sum(axis=0) / w.sum()
    return out


def learn(image: np.ndarray, maps: SquareMaps, board: chess.Board) -> Look:
    """The look of the cell from an image of `board`'s position; CannotLearn if the squares'
    colours cannot be told apart."""
    img = channels(image)
    occupied = set(board.piece_map())
    base = sampling.sample(img, maps.base_px)  # 64 x NB x C
    med = np.median(base, axis=1)  # 64 x C
    empty = [s for s in chess.SQUARES if s not in occupied]
    light = [s for s in empty if (chess.square_file(s) + chess.square_rank(s)) % 2 == 1]
    dark = [s for s in empty if (chess.square_file(s) + chess.square_rank(s)) % 2 == 0]
    contrast = _square_contrast(med, light, dark)
    ratio = np.median(med[light], axis=0) / np.maximum(np.median(med[dark], axis=0), 1.0)
    # Light level measured on every empty square (dark ones scaled up) and interpolated to
    # the occupied ones; there, the rim of the base samples (around the piece) measures it
    # again, where it is seen: only its samples that show the square's own colour under the
    # interpolated light (a lamp's gradient is not a plane: four empty ranks do not
    # extrapolate it; a piece's own samples would bias it).
    lit = _lit_medians(base, med, empty)
    known = {s: lit[s] for s in light} | {s: lit[s] * ratio for s in dark}
    level = _interpolate(known)
    norm_base = base / np.maximum(level[:, None, :], 1.0)
    cents = {
        "light": np.median(norm_base[light].reshape(-1, img.shape[2]), axis=0),
        "dark": np.median(norm_base[dark].reshape(-1, img.shape[2]), axis=0),
    }
    gap = float(np.linalg.norm(cents["light"] - cents["dark"]))
    _rim_levels(level, base, maps, board, cents, gap, img)
    axis = sampling.sample(img, maps.axis_px) / np.maximum(level[:, None, :], 1.0)
    for name, color in (("white", chess.WHITE), ("black", chess.BLACK)):
        sqs = [s for s, p in board.piece_map().items() if p.color == color]
        if not sqs:
            raise CannotLearn(f"no {name} piece in the known position to learn its colour")
        cents[name] = np.median(axis[sqs].reshape(-1, img.shape[2]), axis=0)
    names = list(cents)
    light_level = float(np.median(level.mean(axis=1)))
    gaps = [
        colour_gap(cents, a, b, light_level) for i, a in enumerate(names) for b in names[i + 1 :]
    ]
    spread = np.median(np.abs(base[empty] - med[empty][:, None, :]), axis=1).mean(axis=1)
    look = Look(
        level=level,
        centroids=cents,
        contrast=contrast,
        dark_to_light=ratio,
        noise=float(1.48 * np.median(spread)),
        least_gap=min(gaps),
        frame_like=_frame_like(img, maps, level, cents),
        light_top=_light_top(norm_base[light], cents["light"]),
    )
    for sq, piece in board.piece_map().items():
        add_shape(look, (piece.color, piece.piece_type), shape_of(look, maps, img, sq, piece.color))
        add_patch(look, (piece.color, piece.piece_type), patch_of(look, maps, img, sq, piece.color))
    return look


def colour_gap(cents: dict[str, np.ndarray], a: str, b: str, light_level: float) -> float:
    """Gray levels between two learned colours (light-normalized centroids) under the
    board's median light."""
    return float(np.linalg.norm(cents[a] - cents[b]) / np.sqrt(len(cents[a])) * light_level)


def gap(look: Look, a: str, b: str) -> float:
    """colour_gap of a learned look's colours `a` and `b` (light, dark, white, black)."""
    return colour_gap(look.centroids, a, b, float(np.median(look.level.mean(axis=1))))


LIT_DIM = 0.75
"""An empty square whose darker samples' median is at most this share of its lit samples'
is part lit, part in a shadow (a shadow leaves 0.15-0.55 of the light)."""
LIT_SHARE = 0.1
"""Share of an empty square's base samples that must be lit to measure its light on them."""
LIT_NEAR = 1.25
"""The most a part-lit square's lit samples may be paler than the empty squares of its
colour within two squares (the lamp's gradient across them)."""


def _lit_medians(base: np.ndarray, med: np.ndarray, empty: list[int]) -> np.ndarray:
    """Per square medians (64 x C) where an empty square's part-lit base measures its light
    on the lit samples: a low lamp's long shadows cover most of some empty squares (their
    median then is the shadow, and the lit rest looked like a white piece). The lit part
    must be no paler than LIT_NEAR times the empty squares of its colour about it (a white
    piece on a square said to be empty is paler: the check must still see it); a square in
    a shadow whole stays as it is (it is that dark until the piece that shades it moves)."""
    out = med.copy()
    gray_med = med.mean(axis=1)
    for s in empty:
        gray = base[s].mean(axis=1)
        lit = gray >= 0.8 * float(np.percentile(gray, 90))
        if lit.mean() < LIT_SHARE or lit.all():
            continue
        if float(np.median(gray[~lit])) > LIT_DIM * float(np.median(gray[lit])):
            continue  # no shadow: grain, or a white piece beside a light square
        near = [
            q
            for q in empty
            if q != s
            and chess.square_distance(q, s) <= 2
            and (chess.square_file(q) + chess.square_rank(q)) % 2
            == (chess.square_file(s) + chess.square_rank(s)) % 2
        ]
        value = np.median(base[s][lit], axis=0)
        if near and float(value.mean()) <= LIT_NEAR * float(gray_med[near].max()):
            out[s] = value
    return out


def _light_top(norm_light: np.ndarray, light: np.ndarray) -> float:
    """Look.light_top from the empty light squares' normalized base samples (n x NB x C)."""
    if not norm_light.size:
        return 1.0
    bright = np.linalg.norm(norm_light.reshape(-1, norm_light.shape[-1]), axis=1)
    return float(np.percentile(bright, 99)) / max(float(np.linalg.norm(light)), 1e-6)


def _square_contrast(med: np.ndarray, light: list[int], dark: list[int]) -> float:
    """The gray levels between the empty light and dark squares (per-square medians `med`);
    CannotLearn when too few are empty or they look alike."""
    if len(light) < 2 or len(dark) < 2:
        raise CannotLearn(
            f"too few empty squares to learn the board ({len(light)} light, {len(dark)} dark)"
        )
    gray = med.mean(axis=1)
    contrast = float(np.median(gray[light]) - np.median(gray[dark]))
    if contrast < MIN_CONTRAST:
        raise CannotLearn(
            f"light and dark squares look alike: contrast {contrast:.1f} gray "
            f"levels, want at least {MIN_CONTRAST:.0f}"
        )
    return contrast


RIM_BAND = float(np.log(1.15))
"""How far (a factor) a rim sample may lie from its square's interpolated light to measure it
again: a low lamp's long shadows fall on the rims of the occupied squares, and on a dark square
a shadow is still nearer the dark colour than the light one (a shadowed rim made a black queen's
square three times too dark, the queen white)."""


RIM_UP = float(np.log(1.35))
"""How much paler than the interpolated light a black piece's rim may measure its square
(a lamp's gradient is not a plane: four empty ranks do not extrapolate it)."""


def _white_step(
    img: np.ndarray,
    maps: SquareMaps,
    level: np.ndarray,
    whites: set[int],
    cents: dict[str, np.ndarray],
) -> float:
    """log(white / light squares) under the interpolated light (before the rims measure it
    again): how much paler than the light squares the white pieces are."""
    if not whites:
        return 0.0
    sqs = sorted(whites)
    axis = sampling.sample(img, maps.axis_px[sqs]) / np.maximum(level[sqs][:, None, :], 1.0)
    white = np.median(axis.reshape(-1, img.shape[2]), axis=0)
    return float(np.log(max(float(np.linalg.norm(white)), 1e-6) / np.linalg.norm(cents["light"])))


def _rim_levels(
    level: np.ndarray,
    base: np.ndarray,
    maps: SquareMaps,
    board: chess.Board,
    cents: dict[str, np.ndarray],
    gap: float,
    img: np.ndarray,
) -> None:
    """An occupied square's light level (in place) from the rim of its base samples, where
    they show the square's own colour and no nearer piece hides them; within RIM_BAND of
    the interpolated light below it (a shadow), and above it too where a white piece stands
    (its walls may be as pale; up to half the way to the learned white where that is paler),
    RIM_UP where a black one does (nothing of it is paler)."""
    side = round(float(np.sqrt(maps.base_px.shape[1])))
    rim = np.ones((side, side), bool)
    rim[1:-1, 1:-1] = False
    rim_idx = np.nonzero(rim.ravel())[0]
    occupied = set(board.piece_map())
    whites = {q for q, p in board.piece_map().items() if p.color == chess.WHITE}
    white_step = _white_step(img, maps, level, whites, cents)
    for s in occupied:
        hidden = occluded(maps, occupied, s, maps.base_px[s][rim_idx], tall=True)
        own = (
            cents["light"]
            if (chess.square_file(s) + chess.square_rank(s)) % 2 == 1
            else cents["dark"]
        )
        vals = base[s][rim_idx][~hidden]
        n = vals / np.maximum(level[s], 1.0)
        ratio = np.linalg.norm(n, axis=1) / max(float(np.linalg.norm(own)), 1e-6)
        log_r = np.log(np.maximum(ratio, 1e-6))
        up = RIM_UP if s not in whites else float(np.clip(0.5 * white_step, RIM_BAND, RIM_UP))
        ok = (np.linalg.norm(n - own, axis=1) < 0.4 * gap) & (log_r > -RIM_BAND) & (log_r < up)
        if ok.sum() >= 4:
            level[s] = np.median(vals[ok], axis=0) / own


def _frame_like(
    img: np.ndarray, maps: SquareMaps, level: np.ndarray, cents: dict[str, np.ndarray]
) -> dict[bool, bool]:
    """Per piece colour, whether what shows just beside the board (a quarter square out,
    along every edge, under the nearest edge square's light) is nearer that colour than both
    square colours are: a dark frame is a black piece's look-alike, never a white one's."""
    s = maps.pose.square_m
    out = 4.25 * s
    t = np.linspace(-3.5, 3.5, 8) * s
    pts = np.array(
        [(u, v, 0.0) for u in t for v in (-out, out)]
        + [(v, u, 0.0) for u in t for v in (-out, out)]
    )
    px = maps.pose.project(pts)
    h, w = img.shape[:2]
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    if not inside.any():
        return {True: True, False: True}
    edge = np.array(
        [
            chess.square(
                int(np.clip(round(x / s + 3.5), 0, 7)), int(np.clip(round(y / s + 3.5), 0, 7))
            )
            for x, y, _ in pts
        ]
    )
    n = sampling.sample(img, px[inside]) / np.maximum(level[edge[inside]], 1.0)
    frame = np.median(n, axis=0)
    squares = min(float(np.linalg.norm(frame - cents[c])) for c in ("light", "dark"))
    return {
        color: float(np.linalg.norm(frame - cents[name])) < squares
        for color, name in ((True, "white"), (False, "black"))
    }


MAX_SHAPES = 24
"""Descriptors kept per colour and type (the newest)."""


def add_shape(look: Look, key: tuple[bool, int], feat: np.ndarray) -> None:
    """Keep one more seen descriptor of a colour and type."""
    seen = look.shapes.setdefault(key, [])
    seen.append(feat)
    del seen[:-MAX_SHAPES]
    turned = look.turned.setdefault(key, [])
    turned.append(_turned(feat).astype(np.float32))
    del turned[:-MAX_SHAPES]


def _turn_index() -> np.ndarray:
    """Index arrays that lay a descriptor's rings out at every turn and its mirror image."""
    nr = len(SHAPE_R) * SHAPE_N
    rings = np.arange(nr).reshape(len(SHAPE_R), SHAPE_N)
    turns = [np.roll(rings, k, axis=1) for k in range(SHAPE_N)]
    turns += [np.roll(rings[:, ::-1], k, axis=1) for k in range(SHAPE_N)]
    return np.stack([t.ravel() for t in turns])


TURNS = _turn_index()


def _turned(feat: np.ndarray) -> np.ndarray:
    """A shape descriptor at every turn of its rings and their mirror image (2N x len)."""
    nr = len(SHAPE_R) * SHAPE_N
    out: np.ndarray = np.concatenate(
        [feat[TURNS], np.broadcast_to(feat[nr:], (len(TURNS), len(feat) - nr))], axis=1
    )
    return out


def best_type(
    look: Look, feat: np.ndarray, color: bool, types: tuple[int, ...]
) -> list[tuple[int, float]]:
    """Types ranked by how unlike `feat` their seen descriptors are (of this colour; of the
    other colour where this one has none): the rings compared at every turn and its mirror
    image, the best kept, plus the axis samples at half weight; the mean of the two nearest
    descriptors (a type seen often has more chances of one close by luck)."""
    nr = len(SHAPE_R) * SHAPE_N
    w = np.concatenate([np.full(nr, 1.0 / nr), np.full(len(feat) - nr, 0.5 / (len(feat) - nr))])
    out = []
    for t in types:
        key = (color, t) if look.shapes.get((color, t)) else (not color, t)
        seen = look.shapes.get(key)
        if not seen:
            continue
        cached = np.stack(look.turned[key])
        d = (np.abs(cached - feat.astype(np.float32)[None, None, :]) @ w.astype(np.float32)).min(
            axis=1
        )
        out.append((t, float(np.mean(np.sort(d)[:2]))))
    return sorted(out, key=lambda kv: kv[1])
