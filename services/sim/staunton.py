"""Staunton-style piece meshes, generated from profile curves (pure: numpy only, no MuJoCo).

Each piece is a few closed triangle meshes in its body frame (base centre at the origin, z up):
a lathe-turned body (a profile curve of (radius, height) points turned about z), plus convex
parts where a lathe cannot go (the rook's merlons, the king's cross, the knight's head). The
profiles are fractions of the piece's height and base diameter, so any size a cell asks for
gives the same shape: the widest point of every piece is its base (radius base_m / 2 at z=0),
its highest point is at height_m.

White's knight faces +y (toward rank 8, the opponent), black's faces -y.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

SEGMENTS = 28
"""Lathe sides: a 30 mm piece seen from 1.2 m over 250 px is 6 px wide, 28 sides are smooth."""

Profile = Sequence[tuple[float, float]]
"""(radius, height) points from the bottom pole (r=0) to the top pole (r=0), fractions of the
base radius and of the height."""
Warp = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(r, z, theta) of every ring vertex -> new (r, z): carves what a lathe alone cannot."""


@dataclass(frozen=True)
class Mesh:
    """One closed triangle mesh: faces wind counter-clockwise seen from outside."""

    name: str
    """Part name, unique within a piece (`body`, `merlon2`, `head0`, ...)."""
    vertices: np.ndarray
    """(n, 3) metres, piece body frame."""
    faces: np.ndarray
    """(m, 3) vertex indices."""


def lathe(
    name: str,
    profile: Profile,
    *,
    base_radius_m: float,
    height_m: float,
    segments: int = SEGMENTS,
    warp: Warp | None = None,
) -> Mesh:
    """Turn a profile about z: a pole vertex at each end, a ring of `segments` vertices for
    every inner profile point, quads between rings, fans at the poles (closed and manifold)."""
    pts = np.asarray(profile, dtype=float)
    if pts[0, 0] != 0 or pts[-1, 0] != 0 or len(pts) < 3:
        raise ValueError(f"{name}: a profile starts and ends on the axis (r=0)")
    ring_r, ring_z = pts[1:-1, 0] * base_radius_m, pts[1:-1, 1] * height_m
    theta = np.arange(segments) * (2 * math.pi / segments)
    r = np.repeat(ring_r[:, None], segments, axis=1)
    z = np.repeat(ring_z[:, None], segments, axis=1)
    t = np.broadcast_to(theta, r.shape)
    if warp is not None:
        r, z = warp(r, z, t)
    rings = np.stack([r * np.cos(t), r * np.sin(t), z], axis=-1).reshape(-1, 3)
    bottom = np.array([[0.0, 0.0, pts[0, 1] * height_m]])
    top = np.array([[0.0, 0.0, pts[-1, 1] * height_m]])
    vertices = np.concatenate([bottom, rings, top])
    n_rings = len(ring_r)
    top_i = len(vertices) - 1

    def v(i: int, j: int) -> int:
        return 1 + i * segments + j % segments

    faces: list[tuple[int, int, int]] = []
    for j in range(segments):
        faces.append((0, v(0, j + 1), v(0, j)))
        for i in range(n_rings - 1):
            a, b, c, d = v(i, j), v(i, j + 1), v(i + 1, j + 1), v(i + 1, j)
            faces += [(a, b, c), (a, c, d)]
        faces.append((top_i, v(n_rings - 1, j), v(n_rings - 1, j + 1)))
    return Mesh(name, vertices, np.array(faces, dtype=np.int64))


def prism(
    name: str,
    polygon: Sequence[tuple[float, float]],
    lo: float,
    hi: float,
    axis: str = "z",
    taper: Sequence[float] | None = None,
) -> Mesh:
    """A convex polygon (counter-clockwise, metres) extruded from lo to hi along an axis:
    `z` takes the polygon in (x, y), `x` in (y, z). `taper`: per corner, a factor on lo and hi
    (a knight's muzzle narrower than its skull). Each face has its own vertices, so that it
    renders flat (shared corners would smooth a box into a blob)."""
    poly = np.asarray(polygon, dtype=float)
    n = len(poly)
    if n < 3:
        raise ValueError(f"{name}: a prism needs a polygon of 3 or more corners")
    area2 = float(
        np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    )
    if area2 <= 0:
        raise ValueError(f"{name}: the polygon must wind counter-clockwise")
    f = np.ones(n) if taper is None else np.asarray(taper, dtype=float)
    w_lo, w_hi = (lo * f)[:, None], (hi * f)[:, None]
    if axis == "z":
        bottom, top = np.hstack([poly, w_lo]), np.hstack([poly, w_hi])
    elif axis == "x":
        bottom, top = np.hstack([w_lo, poly]), np.hstack([w_hi, poly])
    else:
        raise ValueError(f"{name}: axis {axis!r}, want z or x")
    verts: list[np.ndarray] = [bottom, top]
    faces: list[tuple[int, int, int]] = []
    for k in range(1, n - 1):
        faces.append((0, k + 1, k))
        faces.append((n, n + k, n + k + 1))
    base = 2 * n
    for k in range(n):
        k1 = (k + 1) % n
        verts.append(np.stack([bottom[k], bottom[k1], top[k1], top[k]]))
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        base += 4
    return Mesh(name, np.concatenate(verts), np.array(faces, dtype=np.int64))


def _arc(
    rc: float, zc: float, radius: float, deg0: float, deg1: float, n: int
) -> list[tuple[float, float]]:
    """Profile points on a circle (a ball's outline), from angle deg0 to deg1 (0: outward)."""
    out = []
    for k in range(n + 1):
        a = math.radians(deg0 + (deg1 - deg0) * k / n)
        out.append((rc + radius * math.cos(a), zc + radius * math.sin(a)))
    return out


_FOOT: list[tuple[float, float]] = [
    (0.0, 0.0),
    (1.0, 0.0),
    (1.0, 0.045),
    (0.93, 0.075),
    (0.84, 0.095),
    (0.86, 0.125),
    (0.72, 0.16),
]
"""The turned foot every piece stands on (base radius 1 at z=0): rim, bevel, bead."""


def _pawn(height_m: float, base_m: float) -> list[Mesh]:
    rb_h = 0.125
    """Ball radius as a fraction of the height; its centre sits rb_h below the top."""
    rb_r = rb_h * height_m / (base_m / 2)
    ball = [
        (rb_r * math.cos(math.radians(a)), 1.0 - rb_h + rb_h * math.sin(math.radians(a)))
        for a in (-55, -30, 0, 30, 60)
    ]
    profile = [
        *_FOOT,
        (0.55, 0.26),
        (0.42, 0.42),
        (0.38, 0.56),
        (0.66, 0.60),
        (0.66, 0.64),
        (0.34, 0.68),
        *ball,
        (0.0, 1.0),
    ]
    return [lathe("body", profile, base_radius_m=base_m / 2, height_m=height_m)]


def _rook(height_m: float, base_m: float) -> list[Mesh]:
    r0 = base_m / 2
    z_rim = 0.84
    profile = [
        *_FOOT,
        (0.66, 0.24),
        (0.60, 0.55),
        (0.62, 0.62),
        (0.80, 0.68),
        (0.80, z_rim),
        (0.0, z_rim),
    ]
    parts = [lathe("body", profile, base_radius_m=r0, height_m=height_m)]
    merlons = 6
    r_in, r_out = 0.56 * r0, 0.80 * r0 * math.cos(math.pi / SEGMENTS)
    half = 0.55 * math.pi / merlons
    for k in range(merlons):
        c = (k + 0.5) * 2 * math.pi / merlons
        arc = [c - half + 2 * half * i / 3 for i in range(4)]
        poly = [(r_in * math.cos(arc[0]), r_in * math.sin(arc[0]))]
        poly += [(r_out * math.cos(a), r_out * math.sin(a)) for a in arc]
        poly.append((r_in * math.cos(arc[-1]), r_in * math.sin(arc[-1])))
        parts.append(prism(f"merlon{k}", poly, (z_rim - 0.01) * height_m, height_m))
    return parts


def _bishop(height_m: float, base_m: float) -> list[Mesh]:
    r0 = base_m / 2
    rb_h = 0.045
    rb_r = rb_h * height_m / r0
    mitre = [
        (0.30, 0.57),
        (0.46, 0.61),
        (0.56, 0.65),
        (0.60, 0.69),
        (0.59, 0.72),
        (0.55, 0.75),
        (0.49, 0.78),
        (0.41, 0.81),
        (0.32, 0.84),
        (0.22, 0.87),
        (0.12, 0.895),
    ]
    ball = [
        (rb_r * math.cos(math.radians(a)), 1.0 - rb_h + rb_h * math.sin(math.radians(a)))
        for a in (-60, -20, 20, 60)
    ]
    profile = [
        *_FOOT,
        (0.50, 0.24),
        (0.36, 0.40),
        (0.30, 0.50),
        (0.58, 0.53),
        (0.58, 0.555),
        *mitre,
        *ball,
        (0.0, 1.0),
    ]
    # The mitre's cut: a slot falling from the front (+x) toward the back, to past the axis.
    slope, z0, half_w = 0.9, 0.70 * height_m, 0.022 * height_m

    def cut(r: np.ndarray, z: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = r * np.cos(t)
        in_slot = (
            (np.abs(z - (z0 + slope * x)) < half_w)
            & (x > -0.1 * r0)
            & (z > 0.60 * height_m)
            & (z < 0.88 * height_m)
        )
        return np.where(in_slot, r * 0.25, r), z

    return [lathe("body", profile, base_radius_m=r0, height_m=height_m, warp=cut)]


def _queen(height_m: float, base_m: float) -> list[Mesh]:
    r0 = base_m / 2
    rb_h = 0.05
    rb_r = rb_h * height_m / r0
    ball = [
        (rb_r * math.cos(math.radians(a)), 1.0 - rb_h + rb_h * math.sin(math.radians(a)))
        for a in (-60, -20, 20, 60)
    ]
    profile = [
        *_FOOT,
        (0.52, 0.24),
        (0.36, 0.42),
        (0.30, 0.55),
        (0.56, 0.58),
        (0.56, 0.61),
        (0.32, 0.64),
        (0.40, 0.72),
        (0.56, 0.79),
        (0.62, 0.83),
        (0.50, 0.835),
        (0.34, 0.86),
        (0.20, 0.89),
        (0.10, 0.905),
        *ball,
        (0.0, 1.0),
    ]
    points, amp = 7, 0.05 * height_m

    def coronet(r: np.ndarray, z: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rim = (z > 0.80 * height_m) & (z < 0.84 * height_m) & (r > 0.45 * r0)
        return r, np.where(rim, z + amp * ((1 + np.cos(points * t)) / 2) ** 3, z)

    return [lathe("body", profile, base_radius_m=r0, height_m=height_m, warp=coronet)]


def _king(height_m: float, base_m: float) -> list[Mesh]:
    r0 = base_m / 2
    z_top = 0.82
    profile = [
        *_FOOT,
        (0.52, 0.24),
        (0.37, 0.42),
        (0.31, 0.53),
        (0.56, 0.56),
        (0.56, 0.59),
        (0.33, 0.62),
        (0.42, 0.70),
        (0.58, 0.77),
        (0.60, 0.79),
        (0.42, 0.80),
        (0.20, z_top),
        (0.0, z_top),
    ]
    h = height_m
    t, w = 0.07 * r0, 0.11 * r0
    vertical = prism("cross_post", [(-w, -t), (w, -t), (w, t), (-w, t)], (z_top - 0.01) * h, h)
    arm = 0.34 * r0
    bar = prism("cross_bar", [(-arm, -t), (arm, -t), (arm, t), (-arm, t)], 0.885 * h, 0.935 * h)
    return [lathe("body", profile, base_radius_m=r0, height_m=h), vertical, bar]


_KNIGHT_HEAD: tuple[tuple[tuple[float, float], ...], ...] = (
    ((-0.62, 0.30), (0.46, 0.30), (0.34, 0.58), (-0.22, 0.76), (-0.64, 0.62)),
    ((-0.36, 0.60), (0.24, 0.60), (0.42, 0.80), (0.12, 0.93), (-0.30, 0.90)),
    ((0.10, 0.54), (0.62, 0.50), (0.95, 0.57), (0.95, 0.68), (0.55, 0.80), (0.10, 0.82)),
    ((-0.32, 0.86), (-0.06, 0.88), (-0.22, 1.00)),
    ((-0.72, 0.34), (-0.56, 0.32), (-0.34, 0.90), (-0.48, 0.90)),
)
"""The knight's head seen from its right side, (forward, up) in base radii and heights: neck,
skull, muzzle, ear, mane. Each polygon is convex; extruded across, they overlap into one
head."""
_KNIGHT_WIDTH = (0.36, 0.32, 0.26, 0.10, 0.16)
"""Half widths of those parts, in base radii ..."""
_KNIGHT_TAPER = 0.6
"""... the muzzle narrowing to this fraction of its width at the nose."""


def _knight(height_m: float, base_m: float, facing: float) -> list[Mesh]:
    r0 = base_m / 2
    profile = [*_FOOT, (0.74, 0.22), (0.70, 0.31), (0.0, 0.33)]
    parts = [lathe("body", profile, base_radius_m=r0, height_m=height_m)]
    for k, (poly, half) in enumerate(zip(_KNIGHT_HEAD, _KNIGHT_WIDTH, strict=True)):
        yz = [(facing * f * r0, u * height_m) for f, u in poly]
        fwd = [f for f, _ in poly]
        taper = (
            [1.0 - (1.0 - _KNIGHT_TAPER) * (f - min(fwd)) / (max(fwd) - min(fwd)) for f in fwd]
            if k == 2
            else None
        )
        if facing < 0:
            yz.reverse()
            taper = taper[::-1] if taper else None
        parts.append(prism(f"head{k}", yz, -half * r0, half * r0, axis="x", taper=taper))
    return parts


def piece_meshes(kind: str, color: str, *, height_m: float, base_m: float) -> list[Mesh]:
    """The closed meshes of one Staunton piece of this type, colour (the knight's facing) and
    size; raise ValueError naming an unknown type or a size that is not positive."""
    if not (height_m > 0 and base_m > 0):
        raise ValueError(f"{kind}: height {height_m} m and base {base_m} m must be positive")
    if kind == "pawn":
        return _pawn(height_m, base_m)
    if kind == "rook":
        return _rook(height_m, base_m)
    if kind == "knight":
        return _knight(height_m, base_m, 1.0 if color == "white" else -1.0)
    if kind == "bishop":
        return _bishop(height_m, base_m)
    if kind == "queen":
        return _queen(height_m, base_m)
    if kind == "king":
        return _king(height_m, base_m)
    raise ValueError(f"unknown piece type {kind!r}")


def is_closed(mesh: Mesh) -> bool:
    """Watertight and consistently wound: with vertices at one place taken as one (a flat
    face has its own copies of its corners), every directed edge appears once and its reverse
    once."""
    _, weld = np.unique(np.round(mesh.vertices, 9), axis=0, return_inverse=True)
    f = weld.reshape(-1)[mesh.faces]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    directed = {(int(a), int(b)) for a, b in edges}
    if len(directed) != len(edges) or any(a == b for a, b in directed):
        return False
    return all((b, a) in directed for a, b in directed)


def signed_volume_m3(mesh: Mesh) -> float:
    """Enclosed volume (positive when the faces wind outward)."""
    v = mesh.vertices[mesh.faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)
