"""How far each piece stands off its square's centre, from one image (the conductor re-centres
a piece far off: the magnet grips a piece only within its grip radius).

Three measures, each colour taking the one that suits it (chosen on the learning image):

- The footprint: what shows something other than the square behind it both on a plane about a
  piece's height up and on the board plane below (board_read's cross-section). On the board
  plane a piece's walls and top reach outward from its base, away from the camera's foot, on
  the upper plane inward, so what both show is the piece itself, wherever the camera is; its
  centroid is the base's centre. Exact where the piece's walls show (a black piece's are
  black); a white piece's lit walls look like a light square and only its top is left, seen
  outward of its base by the parallax of its height.
- The top: the centroid on the board plane of what shows the piece's own colour (its top, seen
  along the camera's rays), C + (X - C) cz / (cz - h) for a piece at X of apparent height h
  and the camera at C (height cz). h is learned per colour and type from the learning image,
  whose pieces stand on their squares' centres as a set-up leaves them.
- The rim (rim.py): a circle of the type's learned radius fitted to the near half of the
  base's outline, where the square gives way to the piece along lines from the camera's foot;
  a piece whose rim a nearer piece hides is unknown, left out.

A colour takes the footprint when the footprints of its pieces in the learning image scatter
about their squares' centres (no parallax left in them: FOOTPRINT_BIAS_M), else the top;
of such a colour, a type whose own footprints lie well outward (a tall king's, TALL_BIAS_M)
takes the top. Where a footprint runs beside the board, only the samples whose mirror image
about the centroid is seen count, as look.patch_of does.

Neither holds on every camera: from the oblique tournament camera nearer pieces hide the feet,
and over the Staunton set from overhead the key lamp's soft shadows beside each piece read
black on a dark square. So the learned measure reads the learning image back, whose pieces
stand on their centres: where a colour's pieces read more than MEASURABLE_M off at the
median, the top and the rim are tried with only the samples near the colour's own (CUTS), and
the try that reads the most centred pieces within MEASURABLE_M kept; a colour none does is
not measured (its pieces are left out of every answer, and nothing is re-centred for them)
rather than measured wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import chess
import cv2
import numpy as np

from services.vision import board_read, rim, sampling
from services.vision import look as lk
from services.vision.sampling import SquareMaps

GRID = tuple(0.025 * k - 0.6 for k in range(49))
"""Offsets (squares) about the square's centre of the samples a piece is sought on."""
NEAR_SQUARES = 0.25
"""A piece's cells reach within this (squares) of where it is sought (8 mm off centre is
0.15 squares of the paper cell's)."""
Z_SQUARES = board_read.TOP_Z
"""Height (squares) of the footprint's upper plane."""
FOOTPRINT_BIAS_M = 0.0015
"""A colour whose learned footprints lie on average this far or more outward of their
squares' centres (away from the camera's foot) is measured by its top instead."""
TALL_BIAS_M = 0.0025
"""A type of a colour measured by its footprint whose own learned footprints lie on average
this far or more outward is measured by its top instead. On the paper cell: the white king,
learned from a kings-and-pawns position, lies 4.7-12.8 mm out, the black king 3.0-3.8 mm (by
its footprint it read 7 mm off on e8 as 1 mm; by its top within 2.5 mm); the black queen's
1.7 mm stays on its footprint: from the top, the dark border beside rank 8 reads as black and
pulls a queen's top inward (a black queen 5.7 mm off on d8 read 1.5 mm the other way)."""
CUTS = (0.25, 0.12)
"""The cuts (rim.classify) the top and the rim are tried at where a colour's measure of all of
its colour reads its centred pieces beyond MEASURABLE_M: the Staunton set's soft shadows (a
share of the lamps' light left) beside each piece read black on a dark square, as does the blur
of an ebony base's rim on the tournament's wood. Not every measure at every cut: each try
looks at every piece again (nine tries took learning the tournament cell to 4.5 s)."""
MIN_READ = 2
"""A measure must read at least this many of a colour's centred learning-image pieces (the
oblique camera's start position shows the rims of the nearest file's two only)."""
MEASURABLE_M = 0.002
"""A colour whose centred learning-image pieces the learned measure reads farther off than this
at the median is not measured by it: the paper cell's read 0.3-0.8 mm, the tournament
camera's and the overhead Staunton set's 5-10 mm by the footprint and the top of all their
colour, worse than saying zero (bench_off_centre: p50 error 7.0 mm against the zero
baseline's 0.0, and 1,540 of 1,711 pieces within 4 mm reported beyond); black's rim and cut
read them 0.1-0.4 mm there."""


@dataclass
class OffCentre:
    """What the learning image taught of measuring offsets: per colour its measure (the
    footprint, the top or the rim) and cut, each (colour, type)'s apparent height for the top
    measure and base radius for the rim, and the median offset the measure read each colour's
    centred pieces at (MEASURABLE_M)."""

    footprint: dict[bool, bool]
    height_m: dict[tuple[bool, int], float]
    learned_off_m: dict[bool, float] = field(default_factory=dict)
    cut: dict[bool, float] = field(default_factory=dict)
    """Colour -> the share of the way from its learned colour to the square's beyond which a
    sample is not taken for the piece (1: every sample look.classify gives it; else CUTS)."""
    by_rim: dict[bool, bool] = field(default_factory=dict)
    """Colour -> whether its pieces are measured by their base's rim (rim.py)."""
    rim_m: dict[tuple[bool, int], float] = field(default_factory=dict)
    """(colour, type) -> its base's learned radius (rim.py; a type without is unknown)."""
    learned_n: dict[bool, int] = field(default_factory=dict)
    """Colour -> how many of its centred learning-image pieces the measure read."""
    by_top: set[tuple[bool, int]] = field(default_factory=set)
    """(colour, type)s of a colour measured by its footprint that are measured by their top
    instead: their own learned footprints lie outward (TALL_BIAS_M). A tall piece's top,
    seen outward by its parallax, weighs in its footprint: the paper cell's white king read
    4-10 mm off on its square's centre while the colour's pawns, most of the colour, read
    under 1 mm."""

    def measured(self, color: bool) -> bool:
        """Whether offsets of this colour's pieces are measured at all."""
        return self.learned_off_m.get(color, 0.0) <= MEASURABLE_M

    @classmethod
    def learn(
        cls, look: lk.Look, maps: SquareMaps, img: np.ndarray, board: chess.Board
    ) -> OffCentre:
        """From an image of `board`'s position, its pieces on their squares' centres: per
        colour the footprint or the top, all of its colour (cut 1); where that reads its
        centred pieces beyond MEASURABLE_M, whichever of the top and the rim, at whichever
        cut (CUTS), reads the most of them within it (the rim leaves pieces whose rim is
        hidden unknown), then the nearest."""
        out = cls({}, {})
        for color in (True, False):
            best = cls._learn_colour(look, maps, img, board, color, 1.0, None)
            if best.learned_off_m[color] > MEASURABLE_M:
                for cut in CUTS:
                    for kind in ("top", "rim"):
                        trial = cls._learn_colour(look, maps, img, board, color, cut, kind)
                        ok = trial.learned_off_m[color] <= MEASURABLE_M
                        if ok and _score(trial, color) > _score(best, color):
                            best = trial
            out.footprint.update(best.footprint)
            out.height_m.update(best.height_m)
            out.cut.update(best.cut)
            out.by_rim.update(best.by_rim)
            out.rim_m.update(best.rim_m)
            out.learned_off_m.update(best.learned_off_m)
            out.learned_n.update(best.learned_n)
            out.by_top |= best.by_top
        return out

    @classmethod
    def _learn_colour(
        cls,
        look: lk.Look,
        maps: SquareMaps,
        img: np.ndarray,
        board: chess.Board,
        color: bool,
        cut: float,
        kind: str | None,
    ) -> OffCentre:
        """One colour's measure at one cut (`kind`: which; None: the footprint where its
        learned footprints show no parallax, FOOTPRINT_BIAS_M, else the top), and the median
        offset it reads its centred pieces at."""
        s = maps.pose.square_m
        cam = maps.pose.camera_m
        foot = np.asarray(cam[:2], float)
        occupied = set(board.piece_map())
        own = {q: p for q, p in board.piece_map().items() if p.color == color}
        feet = kind == "footprint"
        tall: set[tuple[bool, int]] = set()
        if kind is None:
            got = footprints(look, maps, img, {q: (color, cut) for q in own}, occupied)
            bias: dict[int, list[float]] = {}
            for q, d in got.items():
                out_m = float(np.dot(d, _unit(np.array(sampling.square_xy(q, s)) - foot)))
                bias.setdefault(own[q].piece_type, []).append(out_m)
            every = [b for per_type in bias.values() for b in per_type]
            feet = bool(every) and float(np.mean(every)) < FOOTPRINT_BIAS_M
            if feet:
                tall = {(color, t) for t, b in bias.items() if np.mean(b) >= TALL_BIAS_M}
        guess = {t: s for t in board_read.TYPES}
        for _ in range(2 if kind in (None, "top") else 0):
            tops = top_centres(
                look,
                maps,
                img,
                {q: (color, guess[p.piece_type], cut) for q, p in own.items()},
                occupied,
            )
            guess.update(_fit_heights(tops, own, foot, float(cam[2]), s))
        out = cls(
            {color: feet},
            {(color, t): h for t, h in guess.items()},
            cut={color: cut},
            by_top=tall,
        )
        if kind == "rim":
            out.by_rim[color] = True
            out.rim_m = rim.learn_radii(look, maps, img, board, (color, cut))
        read = out.measure(look, maps, img, board.piece_map())
        off = [float(np.hypot(*read[q])) for q in own if q in read]
        out.learned_off_m[color] = float(np.median(off)) if len(off) >= MIN_READ else np.inf
        out.learned_n[color] = len(off)
        return out

    def measure(
        self, look: lk.Look, maps: SquareMaps, img: np.ndarray, pieces: dict[int, chess.Piece]
    ) -> dict[int, tuple[float, float]]:
        """Square -> (dx, dy) metres in the board frame of each piece's base from its
        square's centre (a piece not found, of a colour not measured, or whose rim does not
        show, is left out)."""
        occupied = set(pieces)
        pieces = {q: p for q, p in pieces.items() if self.measured(p.color) and p.color in self.cut}
        s = maps.pose.square_m
        cam = maps.pose.camera_m
        foot = np.asarray(cam[:2], float)
        out = self._by_rim(look, maps, img, pieces, occupied)
        pieces = {q: p for q, p in pieces.items() if not self.by_rim.get(p.color, False)}
        feet = {
            q: (p.color, self.cut[p.color])
            for q, p in pieces.items()
            if self.footprint.get(p.color, True) and (p.color, p.piece_type) not in self.by_top
        }
        for q, d in footprints(look, maps, img, feet, occupied).items():
            out[q] = (float(d[0]), float(d[1]))
        rest = {
            q: (p.color, self._height(p), self.cut[p.color])
            for q, p in pieces.items()
            if q not in feet
        }
        for q, a in top_centres(look, maps, img, rest, occupied).items():
            h = self._height(pieces[q])
            x = foot + (a - foot) * (float(cam[2]) - h) / float(cam[2])
            d = x - np.array(sampling.square_xy(q, s))
            out[q] = (float(d[0]), float(d[1]))
        return out

    def _by_rim(
        self,
        look: lk.Look,
        maps: SquareMaps,
        img: np.ndarray,
        pieces: dict[int, chess.Piece],
        occupied: set[int],
    ) -> dict[int, tuple[float, float]]:
        """The offsets of the pieces of the colours measured by their rim whose rim shows, on
        the circle of its type's learned radius, else of the first of its colour's others it
        fits (rim.fit: a type misread, or whose rim the learning image hid)."""
        out: dict[int, tuple[float, float]] = {}
        for q, p in pieces.items():
            own = self.rim_m.get((p.color, p.piece_type))
            radii = [own] if own else []
            radii += [r for (c, t), r in self.rim_m.items() if c == p.color and t != p.piece_type]
            if not self.by_rim.get(p.color, False) or not radii:
                continue
            pts = rim.rim_points(look, maps, img, q, (p.color, self.cut[p.color]), occupied)
            d = rim.fit(pts, maps, q, radii)
            if d is not None:
                out[q] = (float(d[0]), float(d[1]))
        return out

    def _height(self, piece: chess.Piece) -> float:
        """The learned apparent height of a piece's colour and type (of the colour's nearest
        learned type where its own was not in the learning image)."""
        h = self.height_m.get((piece.color, piece.piece_type))
        if h is not None:
            return h
        own = [v for (c, _), v in self.height_m.items() if c == piece.color]
        return float(np.median(own)) if own else 0.0


def _score(trial: OffCentre, color: bool) -> tuple[bool, int, float]:
    """Measured at all, then how many centred pieces read, then how near (larger: better)."""
    off = trial.learned_off_m[color]
    return (off <= MEASURABLE_M, trial.learned_n[color], -off)


def _fit_heights(
    tops: dict[int, np.ndarray],
    pieces: dict[int, chess.Piece],
    foot: np.ndarray,
    cz: float,
    square_m: float,
) -> dict[int, float]:
    """Type -> the apparent height that puts its pieces' tops where they showed, the pieces
    on their squares' centres (least squares along the rays from the camera's foot; a type
    too near the foot to tell is left out)."""
    out: dict[int, float] = {}
    for t in board_read.TYPES:
        num = den = 0.0
        for q, p in pieces.items():
            if p.piece_type == t and q in tops:
                r = np.array(sampling.square_xy(q, square_m)) - foot
                num += float(np.dot(tops[q] - foot, r))
                den += float(np.dot(r, r))
        if den > (0.5 * square_m) ** 2 and num > 0:
            out[t] = cz * (1.0 - den / num)
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    out: np.ndarray = v / n if n > 1e-9 else v * 0.0
    return out


def footprints(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    pieces: dict[int, tuple[bool, float]],
    occupied: set[int],
) -> dict[int, np.ndarray]:
    """Square -> the piece's footprint centre less the square's centre (board frame,
    metres), for the pieces on `pieces`' squares (their colour and cut)."""
    s = maps.pose.square_m
    grid = np.array([(u, v) for u in GRID for v in GRID]) * s
    out: dict[int, np.ndarray] = {}
    for q, (color, cut) in pieces.items():
        xy = np.array(sampling.square_xy(q, s))[None, :] + grid
        shown, seen = _occupied(look, maps, img, xy, Z_SQUARES * s, (color, cut))
        fg = _own(shown, rim.rivals(q, occupied, s, lambda xy: xy) / s)
        if fg.any():
            out[q] = _centroid(grid, fg, seen)
    return out


def top_centres(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    pieces: dict[int, tuple[bool, float, float]],
    occupied: set[int],
) -> dict[int, np.ndarray]:
    """Square -> board-plane centroid (board frame, metres) of what shows the piece's own
    colour (its top and lit walls, seen along the camera's rays), sought about where a piece
    of the given (colour, apparent height, cut) on the square's centre shows its top (a tall
    piece's top on an edge square shows a third of a square beyond its base)."""
    s = maps.pose.square_m
    cam = maps.pose.camera_m
    foot = np.asarray(cam[:2], float)
    grid = np.array([(u, v) for u in GRID for v in GRID]) * s
    out: dict[int, np.ndarray] = {}
    for q, (color, h, cut) in pieces.items():
        k = float(cam[2]) / max(float(cam[2]) - h, 1e-6)

        def shown_at(xy: np.ndarray, k: float = k) -> np.ndarray:
            out_: np.ndarray = foot + (xy - foot) * k
            return out_

        centre = shown_at(np.array(sampling.square_xy(q, s)))
        pts = np.column_stack([centre[None, :] + grid, np.zeros(len(grid))])
        sq, inside = rim.ground_square(maps, pts)
        # Beside the board only where the frame cannot look like the piece (a tall piece's
        # top on an edge square shows over the frame).
        seen = inside if look.frame_like[color] else np.ones(len(pts), bool)
        cls = rim.classify(
            look, sq, sampling.sample(img, board_read._project(maps, pts)), color, cut
        )
        fg = _own((cls == (2 if color else 3)) & seen, rim.rivals(q, occupied, s, shown_at) / s)
        if fg.any():
            out[q] = centre + _centroid(grid, fg, seen)
    return out


def _occupied(
    look: lk.Look,
    maps: SquareMaps,
    img: np.ndarray,
    xy: np.ndarray,
    z_m: float,
    cut: tuple[bool, float],
) -> tuple[np.ndarray, np.ndarray]:
    """(which board-frame points xy show something other than the square behind them both
    z_m up and on the board plane, which are seen against the squares on both; `cut`: the
    piece's colour and cut)."""
    n = len(xy)
    pts = np.concatenate(
        [np.column_stack([xy, np.full(n, z_m)]), np.column_stack([xy, np.zeros(n)])]
    )
    sq, inside = rim.ground_square(maps, pts)
    cls = rim.classify(look, sq, sampling.sample(img, board_read._project(maps, pts)), *cut)
    occ = (cls >= 2) & inside
    return occ[:n] & occ[n:], inside[:n] & inside[n:]


def _own(shown: np.ndarray, rivals: np.ndarray) -> np.ndarray:
    """The piece's own GRID cells: those nearer its centre than any rival's (where an
    occupied neighbour's piece shows, grid-relative, in squares: two pieces may touch),
    gaps of one cell closed (a thin ring where a queen's marker disc meets its top blurs
    into a square's gray), then the largest connected group that reaches within
    NEAR_SQUARES of the centre (not a neighbour's edge, nor a marker disc alone), its holes
    filled (the marker shows neither colour)."""
    n = len(GRID)
    mask = shown.reshape(n, n).astype(np.uint8)
    if len(rivals):
        cells = np.array([(u, v) for u in GRID for v in GRID])
        d_rival = ((cells[:, None, :] - rivals[None, :, :]) ** 2).sum(axis=2).min(axis=1)
        mask &= ((cells**2).sum(axis=1) <= d_rival).reshape(n, n).astype(np.uint8)
    if not mask.any():
        return np.zeros(n * n, bool)
    closed = np.maximum(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)), mask)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=4)
    g = np.asarray(GRID)
    near = (g[:, None] ** 2 + g[None, :] ** 2) <= NEAR_SQUARES**2
    reach = set(np.unique(labels[near & (closed > 0)]).tolist()) - {0}
    if not reach:
        return np.zeros(n * n, bool)
    best = max(reach, key=lambda k: int(stats[k, cv2.CC_STAT_AREA]))
    own = (labels == best).astype(np.uint8)
    # What the border reaches without crossing the group is outside it; the rest is in.
    outside = np.pad(1 - own, 1, constant_values=1)
    cv2.floodFill(outside, None, (0, 0), 2)
    out: np.ndarray = (outside[1:-1, 1:-1] != 2).ravel()
    return out


def _centroid(grid: np.ndarray, fg: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Centre of the footprint's cells; where some cells are not seen, of the cells whose
    mirror image about the centre is seen too."""
    c: np.ndarray = grid[fg].mean(axis=0)
    if seen.all():
        return c
    step = grid[1, 1] - grid[0, 1] if len(grid) > 1 else 1.0
    n = len(GRID)
    for _ in range(3):
        mirror = 2 * c[None, :] - grid[fg]
        ij = np.rint(mirror / step + (n - 1) / 2).astype(int)
        inside = ((ij >= 0) & (ij < n)).all(axis=1)
        ok = np.zeros(len(ij), bool)
        k = ij[inside, 0] * n + ij[inside, 1]
        ok[inside] = seen[k]
        if ok.any():
            c = grid[fg][ok].mean(axis=0)
    return c
