"""Soft piece shadows baked into the board texture (pure: numpy, no MuJoCo).

MuJoCo's shadow maps render the scene once more per shadow-casting light, plus the map itself:
on this project's CPU renderer (Mesa llvmpipe) that multiplies a frame's cost several times
over (bench/bench_render.py). A chess scene needs far less: pieces throw shadows onto the
board. So each piece is described as a stack of discs (its outline at a dozen heights), each
disc is projected from every shadow-casting light onto the board plane, and the union darkens
the board's albedo. The edge softens with the height of the disc above the board, as a bulb of
finite size makes it. The texture is baked again only when a piece has moved.

Shadows fall on the board only (not on other pieces, trays or the table): the pieces' own
shading comes from the lights' direction.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

DISC_LEVELS = 14
"""Heights at which a piece's outline is sampled."""


@dataclass(frozen=True)
class ShadowLight:
    """A light as the bake needs it."""

    position_m: tuple[float, float, float]
    """Board frame."""
    darkness: float
    """Fraction of the lit albedo its shadow takes away (its diffuse share at the board)."""
    bulb_radius_m: float
    """Penumbra grows with this."""


def discs_of(vertices: np.ndarray, levels: int = DISC_LEVELS) -> np.ndarray:
    """(k, 4) discs (z, cx, cy, r) in the body frame that cover a piece's vertices: the
    vertices binned by height, each bin as the smallest disc about its centroid."""
    z = vertices[:, 2]
    edges = np.linspace(0.0, float(z.max()) + 1e-9, levels + 1)
    out = []
    for lo, hi in itertools.pairwise(edges):
        sel = vertices[(z >= lo) & (z < hi)]
        if len(sel) == 0:
            continue
        c = sel[:, :2].mean(axis=0)
        r = float(np.hypot(*(sel[:, :2] - c).T).max())
        out.append((float(sel[:, 2].mean()), float(c[0]), float(c[1]), r))
    return np.array(out)


def shadow_factor(
    discs: Sequence[np.ndarray],
    positions_m: np.ndarray,
    rotations: np.ndarray,
    lights: Sequence[ShadowLight],
    *,
    half_plate_m: float,
    px: int,
) -> np.ndarray:
    """(px, px) albedo factor over the board plate (row 0 along +y, column 0 along -x): 1 in
    the light, 1 - darkness where a light's view of the board is blocked.

    discs[i]: piece i's (k, 4) discs; positions_m (n, 3) and rotations (n, 3, 3) its pose."""
    texel = 2 * half_plate_m / px
    lit = np.ones((px, px))
    for light in lights:
        lx, ly, lz = light.position_m
        mask = np.zeros((px, px))
        for d, pos, rot in zip(discs, positions_m, rotations, strict=True):
            world = pos[None, :] + d[:, [1, 2, 0]] @ rot.T
            below = world[:, 2] < lz - 1e-3
            world, r = world[below], d[below, 3]
            k = lz / (lz - world[:, 2])
            sx, sy, sr = lx + (world[:, 0] - lx) * k, ly + (world[:, 1] - ly) * k, r * k
            soft = np.maximum(light.bulb_radius_m * world[:, 2] / (lz - world[:, 2]), texel)
            reach = sr + soft
            c0 = max(int((float((sx - reach).min()) + half_plate_m) / texel), 0)
            c1 = min(math.ceil((float((sx + reach).max()) + half_plate_m) / texel), px)
            r0 = max(int((half_plate_m - float((sy + reach).max())) / texel), 0)
            r1 = min(math.ceil((half_plate_m - float((sy - reach).min())) / texel), px)
            if c0 >= c1 or r0 >= r1:
                continue  # a piece in a tray or the reserve: its shadow is off the board
            xs = -half_plate_m + (np.arange(c0, c1) + 0.5) * texel
            ys = half_plate_m - (np.arange(r0, r1) + 0.5) * texel
            dist = np.hypot(
                ys[None, :, None] - sy[:, None, None], xs[None, None, :] - sx[:, None, None]
            )
            cover = np.clip((sr[:, None, None] - dist) / soft[:, None, None] + 0.5, 0.0, 1.0)
            np.maximum(mask[r0:r1, c0:c1], cover.max(axis=0), out=mask[r0:r1, c0:c1])
        lit -= light.darkness * mask
    out: np.ndarray = np.clip(lit, 0.0, 1.0)
    return out
