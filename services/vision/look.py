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
- Shape profile of a type: which of a square's profile samples (sampling.PROFILE_*) show its
  piece's colour, averaged over the squares that type stands on (rotation-free: the rings are
  summarised by their mean and spread).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import chess
import numpy as np

from services.vision import sampling
from services.vision.sampling import SquareMaps

CLASSES = ("light", "dark", "white", "black", "piece")
MIN_CONTRAST = 12.0
"""Gray levels between the light and dark squares below which the board cannot be learned."""


class CannotLearn(Exception):
    """The image does not let vision learn the board (the text names what and the measure)."""


def occluded(maps: SquareMaps, occupied: set[int], square: int, pts: np.ndarray,
             tall: bool = False) -> np.ndarray:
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
    profiles: dict[tuple[bool, int], np.ndarray] = field(default_factory=dict)
    """(colour, python-chess piece type) -> shape profile."""
    profile_counts: dict[tuple[bool, int], int] = field(default_factory=dict)

    def classify(self, square_of: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Class index (CLASSES) of each sample: values N x C seen at squares N.

        A sample is its square's own colour (light or dark) when it is within half the
        light-dark gap of it; else it is a piece: white or black when it is nearer that
        colour's learned look than half its gap to the nearest square colour, 4 (a piece of
        either colour) between. A piece's walls take any shade the light gives them, so a
        white piece's wall may be as dark as a dark square: only its square's own colour is
        ruled out, and the colour is told by the samples that show it."""
        n = values / np.maximum(self.level[square_of], 1.0)
        own = np.where((square_of // 8 + square_of % 8) % 2 == 1, 0, 1)
        cents = np.stack([self.centroids[c] for c in CLASSES[:4]])
        gap = float(np.linalg.norm(cents[0] - cents[1]))
        d_own = np.linalg.norm(n - cents[own], axis=1)
        d_w = np.linalg.norm(n - cents[2], axis=1)
        d_b = np.linalg.norm(n - cents[3], axis=1)
        gap_w = min(float(np.linalg.norm(cents[2] - cents[0])),
                    float(np.linalg.norm(cents[2] - cents[1])))
        gap_b = min(float(np.linalg.norm(cents[3] - cents[0])),
                    float(np.linalg.norm(cents[3] - cents[1])))
        piece = np.where(d_w < 0.5 * gap_w, 2, np.where(d_b < 0.5 * gap_b, 3, 4))
        out: np.ndarray = np.where(d_own < 0.5 * gap, own, piece)
        return out


def channels(image: np.ndarray) -> np.ndarray:
    """HxWxC float32 (C = 1 for gray)."""
    img = image.astype(np.float32)
    return img[..., None] if img.ndim == 2 else img


def profile_of(look: Look, maps: SquareMaps, img: np.ndarray, square: int, color: bool,
               occupied: set[int]) -> tuple[np.ndarray, np.ndarray]:
    """A square's shape profile in this image for a piece of `color`, and which of its entries
    are seen (not behind a nearer piece)."""
    pts = maps.profile_px[square]
    vals = sampling.sample(img, pts)
    cls = look.classify(np.full(len(pts), square), vals)
    own = (cls == (2 if color else 3)).astype(np.float64)
    hidden = occluded(maps, occupied, square, pts)
    nv = len(sampling.PROFILE_LATERAL) * len(sampling.PROFILE_Z)
    nz = len(sampling.PROFILE_Z)
    vert = own[:nv].reshape(len(sampling.PROFILE_LATERAL), nz)
    vhid = hidden[:nv].reshape(len(sampling.PROFILE_LATERAL), nz)
    # left and right lines folded together (a piece turned about its axis looks the same)
    side = (vert[0] + vert[2]) / 2
    side_seen = ~(vhid[0] | vhid[2])
    rings = own[nv:].reshape(len(sampling.RING_R), sampling.RING_N)
    rhid = hidden[nv:].reshape(len(sampling.RING_R), sampling.RING_N)
    ring_mean = rings.mean(axis=1)
    ring_spread = rings.std(axis=1)
    ring_seen = ~rhid.any(axis=1)
    feat = np.concatenate([vert[1], side, ring_mean, ring_spread])
    seen = np.concatenate([~vhid[1], side_seen, ring_seen, ring_seen])
    return feat, seen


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
    if len(light) < 2 or len(dark) < 2:
        raise CannotLearn(f"too few empty squares to learn the board ({len(light)} light, "
                          f"{len(dark)} dark)")
    gray = med.mean(axis=1)
    contrast = float(np.median(gray[light]) - np.median(gray[dark]))
    if contrast < MIN_CONTRAST:
        raise CannotLearn(f"light and dark squares look alike: contrast {contrast:.1f} gray "
                          f"levels, want at least {MIN_CONTRAST:.0f}")
    ratio = np.median(med[light], axis=0) / np.maximum(np.median(med[dark], axis=0), 1.0)
    # light level measured on every empty square (dark ones scaled up), interpolated
    known = {s: med[s] for s in light} | {s: med[s] * ratio for s in dark}
    xy = np.array([(chess.square_file(s), chess.square_rank(s)) for s in chess.SQUARES], float)
    ks = np.array(list(known))
    kv = np.array([known[s] for s in ks])
    level = np.zeros_like(med)
    for s in chess.SQUARES:
        if s in known:
            level[s] = known[s]
            continue
        d2 = np.sum((xy[ks] - xy[s]) ** 2, axis=1)
        w = 1.0 / (d2 ** 1.5)
        level[s] = (w[:, None] * kv).sum(axis=0) / w.sum()
    norm_base = base / np.maximum(level[:, None, :], 1.0)
    cents = {"light": np.median(norm_base[light].reshape(-1, img.shape[2]), axis=0),
             "dark": np.median(norm_base[dark].reshape(-1, img.shape[2]), axis=0)}
    axis = sampling.sample(img, maps.axis_px) / np.maximum(level[:, None, :], 1.0)
    for name, color in (("white", chess.WHITE), ("black", chess.BLACK)):
        sqs = [s for s, p in board.piece_map().items() if p.color == color]
        if not sqs:
            raise CannotLearn(f"no {name} piece in the known position to learn its colour")
        cents[name] = np.median(axis[sqs].reshape(-1, img.shape[2]), axis=0)
    look = Look(level=level, centroids=cents, contrast=contrast)
    for sq, piece in board.piece_map().items():
        feat, _ = profile_of(look, maps, img, sq, piece.color, occupied)
        add_profile(look, (piece.color, piece.piece_type), feat)
    return look


def add_profile(look: Look, key: tuple[bool, int], feat: np.ndarray, weight: float = 1.0
                ) -> None:
    """Fold one seen profile into a type's running mean."""
    n = look.profile_counts.get(key, 0)
    if key not in look.profiles:
        look.profiles[key] = feat.copy()
    else:
        look.profiles[key] = (look.profiles[key] * n + feat * weight) / (n + weight)
    look.profile_counts[key] = n + 1


def best_type(look: Look, feat: np.ndarray, seen: np.ndarray, color: bool,
              types: tuple[int, ...]) -> list[tuple[int, float]]:
    """Types ranked by how close their learned profile is to `feat` (seen entries only), with
    their distance."""
    out = []
    for t in types:
        prof = look.profiles.get((color, t))
        if prof is None:
            continue
        w = seen.astype(np.float64)
        d = float((np.abs(prof - feat) * w).sum() / max(w.sum(), 1.0))
        out.append((t, d))
    return sorted(out, key=lambda kv: kv[1])
