"""Safety checks on a sampled plan, as pure functions that raise Refused with the reason.

Obstacles are vertical cylinders: every piece standing still (board squares from the FEN, the
moving arm's taken tray slots as queen-sized stand-ins, every reserve slot). The carried piece
is a cylinder hanging under the tip, the magnet a cylinder of `magnet_radius_m` from the tip
up. Two cylinders conflict when their footprints are closer than `lateral_clearance_m` AND
their heights closer than `clearance_m`; so a piece may be lowered onto a square beside a
taller neighbour (footprints apart) and may cross over pieces (heights apart), never both
close. The piece under the magnet (being gripped, carried, just released) is not its own
obstacle; on the empty magnet's legs to and from it, it is one held to the smaller vertical
margin `near_clearance_m` (the magnet must come down to it, and only never move sideways
lower than that above it). The other arm rests off the board; both arms' links share one
height, so the check against it is planar: the moving arm's links and quill vs the resting
arm's links and quill.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.common.geometry import ArmSpec
from services.common.kinematics import Joints, elbow_xy, forward, inverse
from services.common.refusal import Refused
from services.planner.actions import Standing
from services.planner.config import MotionLimits, PlannerConfig
from services.planner.trajectory import FloatArray, Samples, Segment, finite_differences

_EPS = 1e-6


def check_above_board(samples: Samples) -> None:
    """Every sample at or above the board surface."""
    low = int(np.argmin(samples.xyz_m[:, 2]))
    if samples.xyz_m[low, 2] < -_EPS:
        raise Refused(
            "unreachable",
            f"t={samples.t_s[low]:.3f} s: tip z "
            f"{samples.xyz_m[low, 2]:.4f} m is below the board surface",
        )


def check_joint_limits(spec: ArmSpec, samples: Samples) -> None:
    """Every sample's joints inside their ranges (IK checked them; this states it)."""
    for col, name, (lo, hi) in (
        (0, "shoulder", spec.shoulder_range_rad),
        (1, "elbow", spec.elbow_range_rad),
        (2, "quill", spec.quill_range_m),
    ):
        values = samples.joints[:, col]
        bad = np.nonzero((values < lo - _EPS) | (values > hi + _EPS))[0]
        if bad.size:
            i = int(bad[0])
            raise Refused(
                "unreachable",
                f"t={samples.t_s[i]:.3f} s: {name} {values[i]:.4f} outside [{lo}, {hi}]",
            )


def joint_velocity_violations(
    spec: ArmSpec, samples: Samples, tolerance: float = 1e-3
) -> dict[int, float]:
    """Segments whose finite-difference joint speeds exceed the ArmSpec limits, with the worst
    ratio speed/limit of each."""
    limits = np.array(
        [
            spec.shoulder_max_velocity_rad_s,
            spec.elbow_max_velocity_rad_s,
            spec.quill_max_velocity_m_s,
        ]
    )
    speed = np.abs(np.diff(samples.joints, axis=0)) / samples.period_s
    ratio = np.max(speed / limits, axis=1)
    out: dict[int, float] = {}
    for i in np.nonzero(ratio > 1.0 + tolerance)[0]:
        seg = int(samples.segment[i + 1])
        out[seg] = max(out.get(seg, 0.0), float(ratio[i]))
    return out


def cartesian_limit_excess(
    samples: Samples, segments: Sequence[Segment], tolerance: float = 0.02
) -> str | None:
    """The first finite-difference velocity/acceleration/jerk above its segment's limit
    (per axis, `tolerance` relative plus a small absolute slack), or None."""
    v, a, j = finite_differences(samples.xyz_m, samples.period_s)
    names = ("velocity", "acceleration", "jerk")
    per_segment = np.array([[_limit(s.limits, k) for k in range(3)] for s in segments])
    for order, values in enumerate((v, a, j)):
        # A difference of order k spans samples i..i+k+1; judge it by the looser of the
        # segments it touches (the limits change only at standstill or pass-through points).
        lo_seg = samples.segment[: len(values)]
        hi_seg = samples.segment[order + 1 : order + 1 + len(values)]
        lim = np.maximum(per_segment[lo_seg, order], per_segment[hi_seg, order])
        worst = np.max(np.abs(values), axis=1)
        bad = np.nonzero(worst > lim * (1 + tolerance) + 1e-6)[0]
        if bad.size:
            i = int(bad[0])
            return f"t={samples.t_s[i]:.3f} s: |{names[order]}| {worst[i]:.4f} > limit {lim[i]:.4f}"
    return None


def _limit(limits: MotionLimits, order: int) -> float:
    return (limits.max_velocity_m_s, limits.max_acceleration_m_s2, limits.max_jerk_m_s3)[order]


@dataclass(frozen=True)
class Tightest:
    """The sample and obstacle pair that comes closest to its margins (see clearance_m)."""

    vertical_m: float
    """Height of the magnet tip (or the carried piece's bottom) above the obstacle's top."""
    lateral_m: float
    """Distance between their footprints."""
    index: int
    """Sample index (-1: no obstacle anywhere)."""
    what: str
    """Which body and which piece."""
    vertical_margin_m: float
    """The vertical margin this obstacle is held to: config.clearance_m, or
    config.near_clearance_m for a piece the magnet goes down onto or rises from."""

    def conflict(self, lateral_margin_m: float) -> bool:
        """Both margins missed."""
        return (
            self.index >= 0
            and self.vertical_m < self.vertical_margin_m - _EPS
            and self.lateral_m < lateral_margin_m - _EPS
        )


def clearance_m(
    samples: Samples,
    segments: Sequence[Segment],
    obstacle_sets: Sequence[Sequence[Standing]],
    config: PlannerConfig,
) -> Tightest:
    """Worst pair over the plan: the sample and obstacle pair that comes closest in the
    margin-normalised sense, where the score max(gap_v / vertical margin, gap_h / lateral) is
    least (< 1 means a conflict). A leg's `near_spaces` (the piece the empty magnet goes down
    onto, or the one it just let go) are held to config.near_clearance_m above their tops
    instead of clearance_m."""
    best = Tightest(math.inf, math.inf, -1, "", config.clearance_m)
    best_score = math.inf
    for index, seg in enumerate(segments):
        rows = np.nonzero(samples.segment == index)[0]
        obstacles, (ox, oy, oh, orad, margin) = _obstacle_arrays(
            tuple(obstacle_sets[seg.leg.obstacle_set]),
            seg.leg.exclude_space,
            seg.leg.near_spaces,
            config.clearance_m,
            config.near_clearance_m,
        )
        if rows.size == 0 or not obstacles:
            continue
        xyz = samples.xyz_m[rows]
        dist = np.hypot(xyz[:, :1] - ox, xyz[:, 1:2] - oy)
        bodies: list[tuple[str, float, float]] = [("magnet", 0.0, config.magnet_radius_m)]
        if seg.leg.carrying is not None:
            spec = config.geometry.pieces[seg.leg.carrying]
            bodies.append((f"carried {seg.leg.carrying}", spec.height_m, spec.base_diameter_m / 2))
        for body, hang_m, radius_m in bodies:
            gap_h = dist - radius_m - orad
            gap_v = (xyz[:, 2:3] - hang_m) - oh
            score = np.maximum(gap_v / margin, gap_h / config.lateral_clearance_m)
            r, c = np.unravel_index(int(np.argmin(score)), score.shape)
            if score[r, c] < best_score:
                best_score = float(score[r, c])
                best = Tightest(
                    float(gap_v[r, c]),
                    float(gap_h[r, c]),
                    int(rows[r]),
                    f"{body} vs {obstacles[c].piece} on {obstacles[c].space}",
                    float(margin[c]),
                )
    return best


@functools.lru_cache(maxsize=256)
def _obstacle_arrays(
    standing: tuple[Standing, ...],
    exclude: str | None,
    near: tuple[str, ...],
    clearance: float,
    near_margin: float,
) -> tuple[tuple[Standing, ...], tuple[FloatArray, ...]]:
    """The obstacles of a board state (less the excluded space) as x, y, height, radius and
    vertical-margin arrays; cached, since a plan's candidate blends check the same states many
    times."""
    obstacles = tuple(o for o in standing if o.space != exclude)
    arrays = tuple(
        np.array([getattr(o, name) for o in obstacles], dtype=np.float64)
        for name in ("x_m", "y_m", "height_m", "radius_m")
    )
    margin = np.array(
        [near_margin if o.space in near else clearance for o in obstacles], dtype=np.float64
    )
    return obstacles, (*arrays, margin)


def check_clearance(
    samples: Samples,
    segments: Sequence[Segment],
    obstacle_sets: Sequence[Sequence[Standing]],
    config: PlannerConfig,
) -> None:
    """Refuse (`clearance`) when the carried piece or the magnet comes within the margins of
    a standing piece."""
    worst = clearance_m(samples, segments, obstacle_sets, config)
    if worst.conflict(config.lateral_clearance_m):
        raise Refused(
            "clearance",
            f"t={samples.t_s[worst.index]:.3f} s: {worst.what}: "
            f"{worst.vertical_m * 1000:.1f} mm above its top (margin "
            f"{worst.vertical_margin_m * 1000:.0f} mm) and "
            f"{worst.lateral_m * 1000:.1f} mm beside it (margin "
            f"{config.lateral_clearance_m * 1000:.0f} mm)",
        )


def _point_segment(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points p (n, 2) to segments a-b (n, 2 each)."""
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    t = np.clip(np.sum((p - a) * ab, axis=1) / denom, 0.0, 1.0)
    closest = a + ab * t[:, None]
    d: FloatArray = np.hypot(*(p - closest).T)
    return d


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    c: FloatArray = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return c


def segment_distance(p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray) -> FloatArray:
    """Planar distance between segments p0-p1 and q0-q1, row by row ((n, 2) arrays)."""
    d = np.minimum.reduce(
        [
            _point_segment(p0, q0, q1),
            _point_segment(p1, q0, q1),
            _point_segment(q0, p0, p1),
            _point_segment(q1, p0, p1),
        ]
    )
    r, s = p1 - p0, q1 - q0
    den = _cross(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(q0 - p0, s) / den
        u = _cross(q0 - p0, r) / den
    crossing = (np.abs(den) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    out: FloatArray = np.where(crossing, 0.0, d)
    return out


def arm_links_xy(spec: ArmSpec, joints: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Base, elbow and tip (x, y) of every joint sample ((n, 3) -> three (n, 2))."""
    a1 = spec.base_yaw_rad + joints[:, 0]
    a2 = a1 + joints[:, 1]
    base = np.broadcast_to(np.array(spec.base_xy_m), (len(joints), 2))
    elbow = base + spec.upper_link_m * np.stack([np.cos(a1), np.sin(a1)], axis=1)
    tip = elbow + spec.fore_link_m * np.stack([np.cos(a2), np.sin(a2)], axis=1)
    return base, elbow, tip


def other_arm_distance_m(
    spec: ArmSpec, other: ArmSpec, samples: Samples, other_joints: Joints | None = None
) -> tuple[float, int]:
    """Least planar distance between the moving arm (links, quill) and the other arm, standing
    still at `other_joints` (None: its rest pose; else where it stopped, halted mid-board),
    and the sample where it occurs."""
    at = other_joints if other_joints is not None else inverse(other, *other.rest_xyz_m)
    ob = np.array(other.base_xy_m)
    oe = np.array(elbow_xy(other, at))
    ot = np.array(forward(other, at)[:2])
    base, elbow, tip = arm_links_xy(spec, samples.joints)
    n = len(base)
    worst = np.full(n, np.inf)
    for p0, p1 in ((base, elbow), (elbow, tip)):
        for q0, q1 in ((ob, oe), (oe, ot)):
            worst = np.minimum(
                worst,
                segment_distance(p0, p1, np.broadcast_to(q0, (n, 2)), np.broadcast_to(q1, (n, 2))),
            )
    i = int(np.argmin(worst))
    return float(worst[i]), i


def check_other_arm(
    spec: ArmSpec,
    other: ArmSpec,
    samples: Samples,
    config: PlannerConfig,
    other_joints: Joints | None = None,
) -> None:
    """Refuse (`other_arm`) when the moving arm comes within the margin of the other one,
    standing still at rest or at `other_joints`."""
    d, i = other_arm_distance_m(spec, other, samples, other_joints)
    if d < config.other_arm_margin_m:
        where = "at rest" if other_joints is None else "where it stands"
        raise Refused(
            "other_arm",
            f"t={samples.t_s[i]:.3f} s: arm {spec.arm} comes "
            f"{d * 1000:.0f} mm from arm {other.arm} {where} "
            f"(margin {config.other_arm_margin_m * 1000:.0f} mm)",
        )
