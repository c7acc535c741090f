"""The hardware gateway's workspace monitor, pure core: is something in the camera's view that
is neither the scene as the motion began nor where the arms go, and when to halt the robot
and let it go on (issue 23). No sockets, no bus; images and times are passed in.

The gateway has only what the wire gives: the robot's `i` images (gray or RGB, its camera's
size) and the motion it sent. It has no joint feedback, and the robot's clock is its own, so
the arms are masked out along the whole motion (`sweep_mask`: every part of every arm at every
planned pose, with a margin), not where they are now. So a hand is seen where it crosses the
view outside the arms' sweep (it reaches in from the edge, across the rest of the board);
within the sweep the robot's own monitor, or none, must see it. `ImageWatch` compares frames
block by block with the first frame of the motion, after dividing out the camera's light
(the median ratio of the two frames outside the mask), so flicker is no intrusion.
`HaltPolicy` turns verdicts into commands: halt on the first frame that shows an intrusion,
lift the halt once the view has been clear for `clear_s`, give up after `hold_timeout_s`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from schemas.messages import ArmId
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.cell import CameraSpec

Xyz = tuple[float, float, float]


@dataclass(frozen=True)
class WatchConfig:
    """What the gateway's monitor reads and how it decides."""

    block_px: int = 5
    """Frames are compared in blocks of this many pixels a side (the mean of each)."""
    rel_change: float = 0.25
    """A block whose light, relative to the expected frame's, changed by this much has
    something new in it."""
    min_blocks: int = 3
    """An intrusion covers at least this many such blocks."""
    arm_radius_m: float = 0.05
    """Half the width masked around each arm part (the link's half width and a margin)."""
    sweep_step_m: float = 0.01
    """Planned poses are taken this far apart along the tip's path for the mask."""
    clear_s: float = 0.5
    """The view must be clear this long before the halt is lifted."""
    hold_timeout_s: float = 60.0
    """Halted longer than this: the motion is given up (the game stops resumably)."""


def _segment_mask(
    shape: tuple[int, int], segments: Sequence[tuple[np.ndarray, np.ndarray, float]]
) -> np.ndarray:
    """Blocks (rows, cols) whose centre lies within a segment's radius (block units)."""
    rows, cols = shape
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    mask = np.zeros(shape, bool)
    for p0, p1, radius in segments:
        d = p1 - p0
        length2 = float(d @ d)
        u = (
            np.zeros(shape)
            if length2 < 1e-12
            else np.clip(((cc - p0[0]) * d[0] + (rr - p0[1]) * d[1]) / length2, 0.0, 1.0)
        )
        mask |= (cc - (p0[0] + u * d[0])) ** 2 + (rr - (p0[1] + u * d[1])) ** 2 <= radius**2
    return mask


def _arm_segments(geo: g.Geometry, arm: ArmId, xyz: Xyz) -> list[tuple[Xyz, Xyz]]:
    """The arm's parts at a tip pose, board frame: both links at their height, the quill
    from the tip (a carried piece's foot lies below it, within the radius) up past the
    links."""
    spec = geo.arms[arm]
    joints = kin.inverse(spec, *xyz)
    zl = spec.link_height_m
    bx, by = spec.base_xy_m
    ex, ey = kin.elbow_xy(spec, joints)
    x, y, z = xyz
    return [
        ((bx, by, zl), (ex, ey, zl)),
        ((ex, ey, zl), (x, y, zl)),
        ((x, y, max(z - 0.05, 0.0)), (x, y, zl + 0.1)),
    ]


def sweep_mask(
    camera: CameraSpec, geo: g.Geometry, paths: Mapping[ArmId, Sequence[Xyz]], config: WatchConfig
) -> np.ndarray:
    """Blocks any arm covers at any of its poses (arm -> tip positions; an arm that does not
    move gives one). Parts are projected with the camera's pinhole."""
    b = config.block_px
    shape = (camera.height_px // b, camera.width_px // b)
    segments: list[tuple[np.ndarray, np.ndarray, float]] = []
    for arm, path in paths.items():
        for xyz in _thin(path, config.sweep_step_m):
            for p0, p1 in _arm_segments(geo, arm, xyz):
                c0, r0, d0 = camera.project(p0)
                c1, r1, d1 = camera.project(p1)
                radius = config.arm_radius_m * camera.focal_px / min(d0, d1) / b
                segments.append((np.array([c0 / b, r0 / b]), np.array([c1 / b, r1 / b]), radius))
    return _segment_mask(shape, segments)


def _thin(path: Sequence[Xyz], step_m: float) -> Iterable[Xyz]:
    """The path's first and last poses and those at least step_m from the last one kept."""
    last: Xyz | None = None
    for i, p in enumerate(path):
        if last is None or i == len(path) - 1 or math.dist(p, last) >= step_m:
            last = p
            yield p


def blocks(frame: np.ndarray, block_px: int) -> np.ndarray:
    """Mean light of each block (colour frames: of the channels' mean)."""
    gray = frame.astype(np.float32)
    if gray.ndim == 3:
        gray = gray.mean(axis=2)
    rows, cols = gray.shape[0] // block_px, gray.shape[1] // block_px
    cut = gray[: rows * block_px, : cols * block_px]
    out: np.ndarray = cut.reshape(rows, block_px, cols, block_px).mean(axis=(1, 3))
    return out


@dataclass(frozen=True)
class Sight:
    """One frame's reading."""

    intrusion: bool
    blocks: int
    """Blocks outside the mask with something new in them."""


class ImageWatch:
    """The expected frame (the motion's first) against each new one, the sweep masked out."""

    def __init__(self, config: WatchConfig, first: np.ndarray, mask: np.ndarray):
        self.config = config
        self.expected = blocks(first, config.block_px) + 1.0
        self.mask = mask

    def check(self, frame: np.ndarray) -> Sight:
        now = blocks(frame, self.config.block_px) + 1.0
        ratio = now / self.expected
        outside = ~self.mask
        gain = float(np.median(ratio[outside])) if outside.any() else 1.0
        changed = (np.abs(ratio / gain - 1.0) > self.config.rel_change) & outside
        n = int(np.count_nonzero(changed))
        return Sight(intrusion=n >= self.config.min_blocks, blocks=n)


class HaltPolicy:
    """Verdicts at times -> `halt`, `go` (lift the halt) or nothing; `timed_out` once a halt
    lasted longer than the hold timeout."""

    def __init__(self, config: WatchConfig):
        self.config = config
        self.halted = False
        self._halted_since: float | None = None
        self._clear_since: float | None = None
        self.timed_out: str | None = None

    def see(self, t_s: float, intrusion: bool) -> str | None:
        """The command to send now, if any."""
        if intrusion:
            self._clear_since = None
            if not self.halted:
                self.halted, self._halted_since = True, t_s
                return "halt"
            since = self._halted_since if self._halted_since is not None else t_s
            if t_s - since > self.config.hold_timeout_s and self.timed_out is None:
                self.timed_out = (
                    f"the workspace stayed occupied for more than "
                    f"{self.config.hold_timeout_s:.0f} s"
                )
            return None
        if not self.halted:
            return None
        if self._clear_since is None:
            self._clear_since = t_s
        if t_s - self._clear_since >= self.config.clear_s - 1e-9:
            self.halted, self._halted_since, self._clear_since = False, None, None
            return "go"
        return None
