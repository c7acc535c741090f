"""A piece's view from above in the frame of its line from the camera's foot: a promoted
piece's type where the start position's patches do not tell it (the Staunton set in gray).

From an overhead camera a piece's image is its base disc and its body and top, displaced
outward from the camera's foot by the parallax of their height: the outline is long along
the radial line and as wide as the base across it. A polar patch compared at every turn
(look.patch_type) takes a type's outline lying along any line for that type's; here the view
is sampled on the board plane on a grid whose first axis is the radial line through the
piece, so that a tall piece's long outline and a short one's round one stay apart, and is
compared with each exemplar's only as seen from its own square (mirrored across the radial
line: a knight's head turns, and the board's two halves mirror each other), at small shifts
(a piece stands up to 8 mm off centre). The sample is the frame's shade against the learned
piece colour (a black piece's outline and shadow; the board behind it): within 0.35 squares
of the piece's centre, so that a neighbour one square away stays out of it (wider, the start
position's crowded ranks made every exemplar its neighbours' as much as its own).
"""

from __future__ import annotations

import chess
import numpy as np

from services.vision import sampling
from services.vision.look import PATCH_Z, Look
from services.vision.sampling import SquareMaps

VIEW_STEP = 0.05
"""Grid step of a view (squares): about 1.3 px on the paper's overhead camera."""
VIEW_HALF = 7
"""Samples each side of the centre compared (7 x 0.05: 0.35 squares)."""
VIEW_SHIFT = 2
"""Shifts (samples, each side) at which a view is compared (0.1 squares: a piece's offset
from the centre the patch's centroid found)."""
MAX_VIEWS = 24
"""Views kept per colour and type (the newest)."""
OUTLINE_GAP = 0.5
"""A colour is seen outlined on both square colours where it lies at least this share of
the light-dark squares' gap from the nearer (the Staunton cell's ebony 0.64, its boxwood
0.35: in gray boxwood beside maple shows only its shading, and its view is the light's)."""


def outlined(look: Look) -> dict[bool, bool]:
    """Per piece colour, whether its learned colour stands apart from both square colours
    (then its view on the board plane is its outline, whatever square it stands on)."""
    light, dark = look.centroids["light"], look.centroids["dark"]
    gap = max(float(np.linalg.norm(light - dark)), 1e-6)
    out = {}
    for color, name in ((True, "white"), (False, "black")):
        c = look.centroids[name]
        near = min(float(np.linalg.norm(c - light)), float(np.linalg.norm(c - dark)))
        out[color] = near >= OUTLINE_GAP * gap
    return out


def _centre(look: Look, maps: SquareMaps, img: np.ndarray, square: int, color: bool) -> np.ndarray:
    """Board-frame centre of what shows the piece's colour on a plane PATCH_Z squares up
    about the square (look.patch_of's centre)."""
    s = maps.pose.square_m
    x, y = sampling.square_xy(square, s)
    g = np.linspace(-0.45, 0.45, 19) * s
    grid = np.array([(x + u, y + v, PATCH_Z * s) for u in g for v in g])
    cls = look.classify(np.full(len(grid), square), sampling.sample(img, maps.pose.project(grid)))
    fg = cls == (2 if color else 3)
    out: np.ndarray = grid[fg, :2].mean(axis=0) if fg.any() else np.array([x, y])
    return out


def view_of(look: Look, maps: SquareMaps, img: np.ndarray, square: int, color: bool) -> np.ndarray:
    """The piece's view (M x M, M = 2 (VIEW_HALF + VIEW_SHIFT) + 1): the frame's shade on the
    board plane against the learned piece colour, on a grid about the piece's centre whose
    rows run outward along the line from the camera's foot and columns across it."""
    s = maps.pose.square_m
    c = _centre(look, maps, img, square, color)
    radial = c - maps.pose.camera_m[:2]
    radial = radial / max(float(np.linalg.norm(radial)), 1e-9)
    across = np.array([-radial[1], radial[0]])
    k = np.arange(-(VIEW_HALF + VIEW_SHIFT), VIEW_HALF + VIEW_SHIFT + 1) * VIEW_STEP * s
    a, b = np.meshgrid(k, k, indexing="ij")
    pts = np.stack(
        [c[0] + a * radial[0] + b * across[0], c[1] + a * radial[1] + b * across[1], 0 * a], -1
    ).reshape(-1, 3)
    vals = sampling.sample(img, maps.pose.project(pts))
    n = (vals / np.maximum(look.level[square] * look.gain, 1.0)).mean(axis=1)
    ref = max(float(look.centroids["white" if color else "black"].mean()), 1e-3)
    out: np.ndarray = np.clip(n / ref, 0.0, 2.0).reshape(a.shape).astype(np.float32)
    return out


def distance(view: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Mean absolute difference of `view`'s centre window to each of `seen` (n x M x M) at its
    best shift and mirror image across the radial line (n)."""
    m = view.shape[0]
    w = m - 2 * VIEW_SHIFT
    c = view[VIEW_SHIFT : m - VIEW_SHIFT, VIEW_SHIFT : m - VIEW_SHIFT][None]
    best = np.full(len(seen), np.inf, np.float32)
    for ex in (seen, seen[:, :, ::-1]):
        for da in range(2 * VIEW_SHIFT + 1):
            for db in range(2 * VIEW_SHIFT + 1):
                d = np.abs(c - ex[:, da : da + w, db : db + w]).mean(axis=(1, 2))
                best = np.minimum(best, d)
    return best


class ViewBank:
    """The views seen of each (colour, type): the known position's pieces and the pieces
    confirmed moves put down (a promoted piece's type is not known: it adds none)."""

    def __init__(self) -> None:
        self.kept: dict[tuple[bool, int], list[np.ndarray]] = {}

    def add(self, key: tuple[bool, int], view: np.ndarray) -> None:
        """Keep one more view of a colour and type (the newest MAX_VIEWS)."""
        seen = self.kept.setdefault(key, [])
        seen.append(view)
        del seen[:-MAX_VIEWS]

    def learn(self, look: Look, maps: SquareMaps, img: np.ndarray, board: chess.Board) -> None:
        """Keep the view of every piece of the known position."""
        for sq, piece in board.piece_map().items():
            self.add((piece.color, piece.piece_type), view_of(look, maps, img, sq, piece.color))

    def fewest(self, color: bool, types: tuple[int, ...]) -> int:
        """The fewest views kept of one of these types of this colour."""
        return min(len(self.kept.get((color, t), [])) for t in types)

    def rank(
        self, view: np.ndarray, color: bool, types: tuple[int, ...]
    ) -> list[tuple[int, float]]:
        """Types of this colour ranked by the distance to their nearest kept view."""
        out = [
            (t, float(distance(view, np.stack(self.kept[(color, t)])).min()))
            for t in types
            if self.kept.get((color, t))
        ]
        return sorted(out, key=lambda kv: kv[1])
