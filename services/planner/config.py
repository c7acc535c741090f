"""Planner limits and margins: one frozen config whose defaults the CLI flags override."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.common import geometry as g

SLIP_MARGIN = 1.25
"""Headroom between the planned lateral acceleration and the slip limit: the servos' tracking
adds to the plan's (a planned 1.41 m/s^2 carry measures 1.46 in the sim)."""


@dataclass(frozen=True, kw_only=True)
class MotionLimits:
    """Per-axis Cartesian limits of the magnet tip (ruckig bounds each of x, y, z separately)."""

    max_velocity_m_s: float
    """Bound on |vx|, |vy| and |vz|."""
    max_acceleration_m_s2: float
    """Bound on |ax|, |ay| and |az|."""
    max_jerk_m_s3: float
    """Bound on |jx|, |jy| and |jz|."""

    def scaled(self, factor: float) -> MotionLimits:
        """The same motion slowed down in time by 1/factor (v*f, a*f^2, j*f^3)."""
        return MotionLimits(
            max_velocity_m_s=self.max_velocity_m_s * factor,
            max_acceleration_m_s2=self.max_acceleration_m_s2 * factor**2,
            max_jerk_m_s3=self.max_jerk_m_s3 * factor**3,
        )


def _free() -> MotionLimits:
    return MotionLimits(max_velocity_m_s=0.5, max_acceleration_m_s2=2.0, max_jerk_m_s3=20.0)


def _carrying() -> MotionLimits:
    return MotionLimits(max_velocity_m_s=0.3, max_acceleration_m_s2=1.0, max_jerk_m_s3=10.0)


def _point_move_limits() -> MotionLimits:
    return MotionLimits(max_velocity_m_s=0.4, max_acceleration_m_s2=2.0, max_jerk_m_s3=20.0)


@dataclass(frozen=True, kw_only=True)
class PointMoveConfig:
    """A robot's own point move (UDP `a`, route PLANNER_STRAIGHT_MOVE): one straight line,
    sampled finer and slowed harder near the shoulder than a pick/place."""

    limits: MotionLimits = field(default_factory=_point_move_limits)
    """Cartesian limits of the line."""
    sample_period_s: float = 0.002
    """Spacing of the samples (the sim's physics step)."""
    velocity_retry_factor: float = 0.5
    """When joint speeds exceed their limits, re-time with limits scaled by this ..."""
    velocity_retries: int = 5
    """... at most this many times, then refuse with `joint_velocity`."""


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Everything the planner core needs; all SI units. The geometry and the arms' limits come
    from the cell file (`PlannerConfig.for_cell`)."""

    geometry: g.Geometry = g.PAPER
    """Board, pieces, arms, trays and reserve of the cell."""

    free: MotionLimits = field(default_factory=_free)
    """Limits with the magnet off."""
    carrying: MotionLimits = field(default_factory=_carrying)
    """Limits with a piece under the magnet (lower, so the piece does not swing or slip)."""
    clearance_m: float = 0.015
    """Vertical margin: the carried piece's bottom above every other piece's top (and the
    carry height is chosen so that it is)."""
    near_clearance_m: float = 0.005
    """Vertical margin above the piece the empty magnet goes down onto or has just let go
    (Leg.near_spaces) instead of clearance_m: the magnet has to come down to that piece, and
    need only never move sideways lower than this above its top (as blend_min_vertical_m)."""
    lateral_clearance_m: float = 0.005
    """Horizontal margin between footprints where the vertical margin is not met (a piece
    lowered onto its square next to a neighbour)."""
    magnet_radius_m: float = 0.012
    """Radius of the magnet and quill, a vertical cylinder from the tip upward."""
    sample_period_s: float = 0.004
    """Spacing of the trajectory samples (250 Hz: a capture + promotion stays under 1 MB of
    JSON; linear interpolation between samples is off the ruckig curve by < 5 µm)."""
    pre_grip_dwell_s: float = 0.03
    """Standstill on a piece's top before the magnet switches on. The magnet grips across a
    gap (the sim's within 4 mm) and pulls in during the post-switch dwell; this wait only lets
    the tip's tracking lag die down, which the sim's weld keeps as an offset of the carried
    piece (placement error over a 100-ply game, max: 0.087 mm with none, 0.034 mm with 0.03 s,
    0.017 mm with 0.05 s)."""
    pre_release_dwell_s: float = 0.05
    """Standstill before the magnet lets go, so the arm is at rest where the piece goes down."""
    post_switch_dwell_s: float = 0.15
    """Standstill after a magnet switch, so the magnet settles before the arm moves."""
    pass_through_fraction: float = 0.5
    """Speed at pass-through points as a fraction of the lower adjoining vertical limit."""
    pass_through: bool = True
    """False: stop at every waypoint (for comparison in the benchmark)."""
    blend_fractions: tuple[float, ...] = (0.0, 0.1, 0.15, 0.25, 0.5, 0.75)
    """Blended corners (trajectory.blend_stretch): the overlaps tried per stretch (0: xy
    moves during the whole lift and lowering, 1: only at the top). () turns blending off
    (today's point-to-point path, for comparison)."""
    blend_min_vertical_m: float = 0.005
    """A blended stretch moves sideways only once the tip has risen this far from a grip or
    release point, and stops moving sideways before it comes this close to one: a piece is
    never slid along the board, and one dropped just after the grip falls onto its square."""
    blend_lifts_m: tuple[float, ...] = (0.01, 0.02, 0.05)
    """Heights of the top above the higher end of a stretch tried besides the action's carry
    height (a move that crosses no piece need not lift over the tallest one)."""
    min_base_distance_m: float = 0.16
    """A straight segment whose xy comes closer than this to the arm's shoulder axis between
    its ends gets a via point (IK fails inside 0.137 m where the elbow reaches its limit, and
    the joints spin fast near it). The nearest squares (d1/e1, d8/e8) are 0.178 m away."""
    via_base_distance_m: float = 0.22
    """Distance from the shoulder axis at which such a via point is placed."""
    other_arm_margin_m: float = 0.05
    """Least xy distance between the moving arm (links, quill) and the resting arm's links
    and quill; both arms' links share one height, so the check is planar."""
    velocity_retry_factor: float = 0.8
    """When joint speeds exceed their limits, re-time with limits scaled by this ..."""
    velocity_retries: int = 4
    """... at most this many times, then refuse with `joint_velocity`."""
    point_move: PointMoveConfig = field(default_factory=PointMoveConfig)
    """A robot's own point move (the sim's `a`; a real robot times its own)."""


def lateral_acceleration_bound_m_s2(limits: MotionLimits) -> float:
    """The most lateral (xy) acceleration a plan under these limits can ask of the tip: ruckig
    bounds |ax| and |ay| separately, so both at the limit on a diagonal make sqrt(2) of it."""
    return math.sqrt(2.0) * limits.max_acceleration_m_s2


def check_slip(config: PlannerConfig, slip_accel_m_s2: float) -> None:
    """Raise ValueError naming the limits whose lateral acceleration, with SLIP_MARGIN, reaches
    the magnet's slip limit: the carrying limits, and the point move's (a robot's own `a`
    moves may carry a piece under a magnet switched on with `m`)."""
    for what, limits in (("carrying", config.carrying), ("point move", config.point_move.limits)):
        bound = lateral_acceleration_bound_m_s2(limits)
        if bound * SLIP_MARGIN > slip_accel_m_s2:
            raise ValueError(
                f"planner {what} acceleration {limits.max_acceleration_m_s2} m/s^2 per axis "
                f"allows {bound:.2f} m/s^2 sideways; with margin {SLIP_MARGIN} that passes the "
                f"magnet's slip limit {slip_accel_m_s2} m/s^2"
            )


def cell_limits(geo: g.Geometry) -> tuple[MotionLimits, MotionLimits]:
    """The free and carrying tip limits of a cell: the lower of its two arms' (one planner
    config serves both arms)."""
    arms = list(geo.arms.values())
    free = MotionLimits(
        max_velocity_m_s=min(a.max_speed_m_s for a in arms),
        max_acceleration_m_s2=min(a.max_accel_m_s2 for a in arms),
        max_jerk_m_s3=min(a.max_jerk_m_s3 for a in arms),
    )
    carrying = MotionLimits(
        max_velocity_m_s=min(a.carry_max_speed_m_s for a in arms),
        max_acceleration_m_s2=min(a.carry_max_accel_m_s2 for a in arms),
        max_jerk_m_s3=min(a.carry_max_jerk_m_s3 for a in arms),
    )
    return free, carrying
