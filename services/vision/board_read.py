"""Reading a whole board from one image (for --resume and repairs): the frame's light, each
occupied square's piece type, and a position that can stand on a board.

- `frame_gain`: the frame's light against the learned image's, from every square: the empty
  ones agree on it and pieces scatter, so the largest group of squares that agree within a few
  per cent gives it (the squares last known empty may be anything after a repair).
- `PatchBank`: every polar patch learned of each colour and type (look.patch_of), turned
  and mirrored, as spectra over the patch's angles, so that a piece's patch is compared with
  all of them at every turn at once (a circular correlation by FFT), on the samples both can
  tell.
- `TopBank`: a black piece's cross-section, free of the view: its walls are black too and
  lengthen its outline away from the camera's foot, by as much as the square is far from it,
  so a knight's outline from rank 8 is a rook's. On a plane at about the piece's height the
  walls reach inward from the true top, on the board plane outward from the true base: what
  shows the piece on both is its cross-section (of a convex prism at its height, exactly).
- `plausible`: the nearest type of each piece, then the position made one a board can hold
  (one king a side, no pawn on its first or last rank, no more pieces of a type than the start
  set and the promotions its missing pawns allow), changing the pieces that cost least.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import chess
import cv2
import numpy as np

from services.vision import look as lk
from services.vision import sampling
from services.vision.sampling import SquareMaps

BANK_NEWEST = 12
"""Patches kept a colour and type (the newest: a game's confirmed moves add them)."""
FREQS = 13
"""Angular frequencies kept of a patch's 48 angles (the correlation of its low-passed rings:
a fifteen-degree detail and up)."""
GAIN_BAND = 0.05
"""Squares whose light ratio is within this share of each other count as one group."""
START_COUNT = {
    chess.PAWN: 8,
    chess.KNIGHT: 2,
    chess.BISHOP: 2,
    chess.ROOK: 2,
    chess.QUEEN: 1,
    chess.KING: 1,
}
TOP_Z = 1.1
"""Height (squares) of the plane a black piece's cross-section is taken at: about the lowest
pieces' tops. Above a piece's top its cross-section shrinks (a rook's square becomes a pawn's
disc: 1.3 squares misread one rook in six of a game's positions), below it widens by little
(0.9: a queen became a knight in one position in thirty); per type heights fitted to the
start position were no better and varied with the learning image's noise."""
TOP_GRID = tuple(0.05 * k - 0.6 for k in range(25))
"""Offsets (squares) of the grid about the square's centre where a piece's centre is sought."""
TYPES = (chess.PAWN, chess.KNIGHT, chess.BISHOP, chess.ROOK, chess.QUEEN, chess.KING)


def frame_gain(look: lk.Look, maps: SquareMaps, img: np.ndarray) -> float:
    """This frame's light over the learned one's, from the squares' bases: the median of the
    largest group of squares whose ratios agree within GAIN_BAND (the empty squares)."""
    med = np.median(sampling.sample(img, maps.base_px), axis=1)  # 64 x C
    light = np.array(
        [(chess.square_file(s) + chess.square_rank(s)) % 2 == 1 for s in chess.SQUARES]
    )
    own = np.where(
        light[:, None], look.centroids["light"][None, :], look.centroids["dark"][None, :]
    )
    ratio = (med / np.maximum(look.level * own, 1e-3)).mean(axis=1)
    near = np.abs(ratio[:, None] - ratio[None, :]) <= GAIN_BAND * ratio[None, :]
    best = int(np.argmax(near.sum(axis=0)))
    return float(np.clip(np.median(ratio[near[:, best]]), 0.5, 2.0))


@dataclass
class PatchBank:
    """The learned patches of one look as spectra (rebuilt when the look learns more)."""

    spectra: dict[bool, np.ndarray]
    """Colour -> 5 x freqs x radii x E: the spectra of the E learned patches' terms of the
    masked squared difference."""
    types: dict[bool, np.ndarray]
    """Colour -> the type of each of the E patches."""
    stamp: tuple[int, ...]
    by_shape: bool = False
    """Tell the types by look.shape_of's descriptors instead: they tell the learned pieces
    apart better (left out one at a time) than the patches do (a Staunton set from above in
    gray: turned profiles more than outlines)."""

    @staticmethod
    def stamp_of(look: lk.Look) -> tuple[int, ...]:
        """What the bank was built from: the look and its newest patch of each kind."""
        return (
            id(look),
            *(id(look.patches[k][-1]) if look.patches.get(k) else 0 for k in sorted(look.patches)),
            *(id(look.shapes[k][-1]) if look.shapes.get(k) else 0 for k in sorted(look.shapes)),
        )

    @classmethod
    def build(cls, look: lk.Look, first: Patches | None = None) -> PatchBank:
        """The bank of the look's patches: those of the known position it learned from
        (`first`: they cover the back ranks, where a game's later patches seldom come from)
        and the newest BANK_NEWEST of each kind."""
        spectra: dict[bool, np.ndarray] = {}
        types: dict[bool, np.ndarray] = {}
        for color in (True, False):
            rows, kinds = [], []
            for t in TYPES:
                # Of the other colour where this one has none (as look.patch_type does).
                seen = kept(look, first, (color, t)) or kept(look, first, (not color, t))
                for p in seen:
                    for q in (p, p[:, :, ::-1]):
                        rows.append(_exemplar_terms(q))
                        kinds.append(t)
            spectra[color] = (
                np.ascontiguousarray(
                    np.fft.rfft(np.stack(rows), axis=-1)[..., :FREQS].transpose(1, 3, 2, 0)
                ).astype(np.complex64)
                if rows
                else np.zeros((5, FREQS, len(lk.PATCH_R), 0), np.complex64)
            )
            types[color] = np.array(kinds, int)
        bank = cls(spectra, types, cls.stamp_of(look))
        bank.by_shape = shape_misses(look) < bank.misses(look, first)
        return bank

    def distances(self, patches: list[np.ndarray], color: bool) -> np.ndarray:
        """N x E: the least mean squared difference (outline, and the shade at
        look.PATCH_GRAY_W) over the samples both can tell between each patch and each learned
        one, at its best turn."""
        spec = self.spectra[color]  # (terms, freqs, radii, E)
        fb = np.conj(
            np.fft.rfft(np.stack([_piece_terms(p) for p in patches]), axis=-1)[..., :FREQS]
        ).astype(np.complex64)  # N x 5 x R x F
        # c[k] = sum over radii and angles a of A(a + k) B(a), for each term: a product of
        # (pieces x radii) and (radii x exemplars) per term and frequency.
        prod = np.ascontiguousarray(fb.transpose(1, 3, 0, 2)) @ spec  # 5 x F x N x E
        corr = np.fft.irfft(prod.transpose(2, 3, 0, 1), n=lk.PATCH_A, axis=-1)  # N E 5 turns
        num = (
            corr[:, :, 0]
            + corr[:, :, 1]
            - 2.0 * corr[:, :, 2]
            - 2.0 * lk.PATCH_GRAY_W * corr[:, :, 3]
        )
        out: np.ndarray = (num / np.maximum(corr[:, :, 4], 1.0)).min(axis=2)
        return out

    def costs(self, patches: list[np.ndarray], color: bool) -> list[dict[int, float]]:
        """For each patch, type -> its distance to the nearest learned patch of the type."""
        if not patches or not self.spectra[color].shape[-1]:
            return [{} for _ in patches]
        kinds = self.types[color]
        return [
            {t: float(row[kinds == t].min()) for t in TYPES if (kinds == t).any()}
            for row in self.distances(patches, color)
        ]

    def misses(self, look: lk.Look, first: Patches | None = None) -> int:
        """Learned patches taken for another type when compared with all the others (each
        patch and its mirror image left out)."""
        miss = 0
        for color in (True, False):
            own = [(t, p) for t in TYPES for p in kept(look, first, (color, t))]
            if not own or len(own) * 2 != len(self.types[color]):
                continue  # some type borrowed from the other colour: rows do not line up
            d = self.distances([p for _, p in own], color)
            kinds = self.types[color]
            for i, (t, _) in enumerate(own):
                d[i, 2 * i : 2 * i + 2] = np.inf
                near = {k: float(d[i][kinds == k].min()) for k in TYPES if (kinds == k).any()}
                miss += min(near, key=near.__getitem__) != t
        return miss


Patches = dict[tuple[bool, int], list[np.ndarray]]
"""(colour, type) -> polar patches, as look.Look.patches."""


def kept(look: lk.Look, first: Patches | None, key: tuple[bool, int]) -> list[np.ndarray]:
    """The patches the bank keeps of a kind: the known position's, then the newest others."""
    base = (first or {}).get(key, [])
    newer = [p for p in look.patches.get(key, []) if not any(p is q for q in base)]
    return [*base, *newer[-BANK_NEWEST:]]


def shape_misses(look: lk.Look) -> int:
    """Learned shape descriptors (look.shape_of) taken for another type by look.best_type's
    rule when compared with all the others (each left out)."""
    miss = 0
    for (color, t), feats in look.shapes.items():
        for i, feat in enumerate(feats):
            near = {}
            for k in TYPES:
                cached = look.turned.get((color, k))
                if not cached:
                    continue
                rows = [c for j, c in enumerate(cached) if not (k == t and j == i)]
                if rows:
                    near[k] = _shape_distance(feat, np.stack(rows))
            miss += bool(near) and min(near, key=lambda k: near[k]) != t
    return miss


def _shape_distance(feat: np.ndarray, cached: np.ndarray) -> float:
    """look.best_type's distance of a descriptor to the turned descriptors of one type."""
    nr = len(lk.SHAPE_R) * lk.SHAPE_N
    w = np.concatenate([np.full(nr, 1.0 / nr), np.full(len(feat) - nr, 0.5 / (len(feat) - nr))])
    d = (np.abs(cached - feat.astype(np.float32)[None, None, :]) @ w.astype(np.float32)).min(axis=1)
    return float(np.mean(np.sort(d)[:2]))


def _exemplar_terms(p: np.ndarray) -> np.ndarray:
    """5 x R x A: a learned patch's side of the masked squared difference's terms."""
    o, s, m = p[0], p[1], p[2]
    return np.stack([m * (o * o + lk.PATCH_GRAY_W * s * s), m, m * o, m * s, m])


def _piece_terms(p: np.ndarray) -> np.ndarray:
    """5 x R x A: the piece's side, term by term with _exemplar_terms (the last pair: the
    samples both can tell)."""
    o, s, m = p[0], p[1], p[2]
    return np.stack([m, m * (o * o + lk.PATCH_GRAY_W * s * s), m * o, m * s, m])


def plausible(costs: dict[int, tuple[bool, dict[int, float]]]) -> dict[int, chess.Piece]:
    """Square -> piece: each square's cheapest type, then changed where the position cannot
    stand, at the least added cost each time: a pawn on its first or last rank, no king or
    two of a side, more pieces of a type than the start set and its side's promotions allow
    (one per missing pawn)."""
    pick = {s: min(c, key=lambda t: c[t]) for s, (_, c) in costs.items() if c}
    for _ in range(4 * len(pick) + 4):
        fix = _first_fault(pick, costs)
        if fix is None:
            break
        squares, allowed = fix
        best: tuple[float, int, int] | None = None
        for s in squares:
            c = costs[s][1]
            for t in allowed(s):
                if t != pick[s] and t in c:
                    extra = c[t] - c[pick[s]]
                    if best is None or extra < best[0]:
                        best = (extra, s, t)
        if best is None:
            break
        pick[best[1]] = best[2]
    return {s: chess.Piece(t, costs[s][0]) for s, t in pick.items()}


def _first_fault(
    pick: dict[int, int], costs: dict[int, tuple[bool, dict[int, float]]]
) -> tuple[list[int], Callable[[int], tuple[int, ...]]] | None:
    """(the squares one of which must change, the types each may take) for the first way the
    position cannot stand; None when it can."""
    for s, t in pick.items():
        if t == chess.PAWN and chess.square_rank(s) in (0, 7):
            return [s], lambda _s: TYPES[1:5]
    for color in (True, False):
        side = [s for s in pick if costs[s][0] == color]
        kings = [s for s in side if pick[s] == chess.KING]
        if side and not kings:
            return side, lambda _s: (chess.KING,)
        if len(kings) > 1:
            return kings, lambda s: tuple(
                t for t in TYPES[:5] if t != chess.PAWN or chess.square_rank(s) not in (0, 7)
            )
        pawns = sum(pick[s] == chess.PAWN for s in side)
        count = {t: sum(pick[s] == t for s in side) for t in TYPES[1:5]}
        over = [t for t in TYPES[1:5] if count[t] > START_COUNT[t]]
        if pawns > 8:
            return ([s for s in side if pick[s] == chess.PAWN], lambda _s: tuple(TYPES[1:5]))
        if sum(count[t] - START_COUNT[t] for t in over) > 8 - pawns:
            # A piece of a type over its start count becomes one under it (a pawn would
            # leave the promotions as many over as before).
            return (
                [s for s in side if pick[s] in over],
                _always(tuple(t for t in TYPES[1:5] if t not in over)),
            )
    return None


def _always(types: tuple[int, ...]) -> Callable[[int], tuple[int, ...]]:
    """The same types for every square."""
    return lambda _s: types


def _project(maps: SquareMaps, pts: np.ndarray) -> np.ndarray:
    """Nx3 board points -> Nx2 image points: the pose's pinhole by matrix product (as
    BoardPose.project, which has no distortion either, at a tenth of the cost for many)."""
    r, _ = cv2.Rodrigues(maps.pose.rvec)
    cam = pts @ r.T + maps.pose.tvec.reshape(1, 3)
    uvw = cam @ maps.pose.camera_matrix.T
    out: np.ndarray = uvw[:, :2] / uvw[:, 2:3]
    return out


def _shows(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    squares: np.ndarray,
    xy: np.ndarray,
    z_m: np.ndarray,
    color: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(which of the board-frame points xy at heights z_m show the piece's colour on the
    plane and on the board plane below, which can tell, the samples on the plane): one
    sample of each, all at once."""
    want = 2 if color else 3
    pts = np.concatenate([np.column_stack([xy, z_m]), np.column_stack([xy, np.zeros(len(xy))])])
    vals = sampling.sample(img, _project(maps, pts))
    cls = look.classify(np.concatenate([squares, squares]), vals) == want
    seen = lk._on_board(maps, pts) if look.frame_like[color] else np.ones(len(pts), bool)
    n = len(xy)
    return cls[:n] & cls[n:] & seen[:n] & seen[n:], seen[:n] & seen[n:], vals[:n]


def top_patches(
    look: lk.Look, maps: SquareMaps, img: np.ndarray, squares: list[int], color: bool, z: float
) -> list[np.ndarray]:
    """Each piece's polar patch (as look.patch_of: outline, shade, which samples tell) of
    what shows its colour both z squares up and on the board plane, about the centre of
    that: its cross-section, where z is its height."""
    s = maps.pose.square_m
    sq = np.array(squares, int)
    centre = np.array([sampling.square_xy(q, s) for q in squares]).reshape(-1, 2)
    grid = np.array([(u, v) for u in TOP_GRID for v in TOP_GRID]) * s
    xy = (centre[:, None, :] + grid[None, :, :]).reshape(-1, 2)
    shown, _, _ = _shows(
        look, maps, img, np.repeat(sq, len(grid)), xy, np.full(len(xy), z * s), color
    )
    fg = np.stack([_own_piece(row) for row in np.asarray(shown).reshape(len(sq), len(grid))])
    cnt = np.maximum(fg.sum(axis=1), 1)[:, None]
    found = np.asarray(fg.sum(axis=1) > 0)
    mid = np.where(found[:, None], centre + (fg[:, :, None] * grid[None]).sum(axis=1) / cnt, centre)
    rs = np.array([r * s for r in lk.PATCH_R])[:, None]
    ring = np.column_stack([(rs * lk._PATCH_COS).ravel(), (rs * lk._PATCH_SIN).ravel()])
    xy = (mid[:, None, :] + ring[None]).reshape(-1, 2)
    per = len(ring)
    outline, seen, vals = _shows(
        look, maps, img, np.repeat(sq, per), xy, np.full(len(xy), z * s), color
    )
    n, step = len(TOP_GRID), TOP_GRID[1] - TOP_GRID[0]
    cell = np.rint((xy - np.repeat(centre, per, axis=0)) / (step * s) + (n - 1) / 2).astype(int)
    inside = ((cell >= 0) & (cell < n)).all(axis=1)
    ij = np.clip(cell, 0, n - 1)
    own = inside & fg[np.repeat(np.arange(len(sq)), per), ij[:, 0] * n + ij[:, 1]]
    outline = outline & own
    ref = max(float(look.centroids["white" if color else "black"].mean()), 1e-3)
    shade = np.clip(
        (vals / np.maximum(look.level[np.repeat(sq, per)] * look.gain, 1.0)).mean(axis=1) / ref,
        0.0,
        2.0,
    )
    out = np.stack([outline, shade * outline, seen]).astype(np.float32)
    return list(out.reshape(3, len(sq), len(lk.PATCH_R), lk.PATCH_A).transpose(1, 0, 2, 3))


def _own_piece(shown: np.ndarray) -> np.ndarray:
    """Of a square's TOP_GRID cells that show the piece's colour, the piece's own: the
    connected group nearest the square's centre, one cell wider (not a neighbour's edge)."""
    n = len(TOP_GRID)
    mask = shown.reshape(n, n).astype(np.uint8)
    if not mask.any():
        return shown.astype(bool)
    _, labels = cv2.connectedComponents(mask, connectivity=8)
    rows, cols = np.nonzero(mask)
    near = int(np.argmin((rows - (n - 1) / 2) ** 2 + (cols - (n - 1) / 2) ** 2))
    own = (labels == labels[rows[near], cols[near]]).astype(np.uint8)
    out: np.ndarray = (cv2.dilate(own, np.ones((3, 3), np.uint8)) > 0).ravel()
    return out


def bank_of(kinds_patches: dict[int, list[np.ndarray]], color: bool) -> PatchBank:
    """A PatchBank of one colour from type -> patches (each and its mirror image)."""
    rows, kinds = [], []
    for t, seen in kinds_patches.items():
        for p in seen:
            for q in (p, p[:, :, ::-1]):
                rows.append(_exemplar_terms(q))
                kinds.append(t)
    spec = np.ascontiguousarray(
        np.fft.rfft(np.stack(rows), axis=-1)[..., :FREQS].transpose(1, 3, 2, 0)
    ).astype(np.complex64)
    return PatchBank(
        {color: spec, not color: spec[..., :0]},
        {color: np.array(kinds, int), not color: np.zeros(0, int)},
        (),
    )


@dataclass
class TopBank:
    """One colour's cross-sections as learned from the known position (top_patches at TOP_Z,
    its pieces' and their mirror images)."""

    color: bool
    bank: PatchBank

    @classmethod
    def learn(
        cls, look: lk.Look, maps: SquareMaps, img: np.ndarray, board: chess.Board, color: bool
    ) -> TopBank | None:
        """The bank of the position's pieces of the colour; None when it lacks a type."""
        own: dict[int, list[int]] = {t: [] for t in TYPES}
        for s, p in board.piece_map().items():
            if p.color == color:
                own[p.piece_type].append(s)
        if not all(own.values()):
            return None
        return cls(
            color,
            bank_of({t: top_patches(look, maps, img, own[t], color, TOP_Z) for t in TYPES}, color),
        )

    def costs(
        self, look: lk.Look, maps: SquareMaps, img: np.ndarray, squares: list[int]
    ) -> list[dict[int, float]]:
        """For each piece, type -> the distance of its top patch to the nearest learned one
        of the type."""
        if not squares:
            return []
        kinds = self.bank.types[self.color]
        d = self.bank.distances(
            top_patches(look, maps, img, squares, self.color, TOP_Z), self.color
        )
        return [{t: float(row[kinds == t].min()) for t in TYPES} for row in d]
