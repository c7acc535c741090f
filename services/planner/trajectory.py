"""Waypoints -> chained ruckig state-to-state segments -> fixed-rate samples with IK (pure).

Ruckig's open-source build has no offline intermediate waypoints (FACTS.md), so every leg of
the seven-point path is its own segment, Phase-synchronized (a straight line when both ends
are at rest or move along the line). Grip and release points are full stops; the other points
are passed with a velocity that the segment ending there gets as target_velocity and the next
one as current_velocity:

- at the top of a pick/place column the velocity is vertical (down when entering, up when
  leaving), so the column itself stays exactly vertical and any rounding of the corner goes
  *up*, away from the pieces, instead of cutting the corner toward them;
- at a via point (inserted where a straight line passes too close to the shoulder axis) it
  points along the chord from the previous to the next point.

Its magnitude is `pass_through_fraction` of the lower adjoining limit, so no segment starts or
ends above its own limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import ruckig

from services.common.geometry import ArmSpec
from services.common.kinematics import Unreachable, inverse
from services.planner.config import MotionLimits, PlannerConfig
from services.planner.errors import PlanError

Vec3 = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]
_OK = (ruckig.Result.Working, ruckig.Result.Finished)


@dataclass(frozen=True, kw_only=True)
class Waypoint:
    """A point of the path and how the arm passes it."""

    xyz_m: Vec3
    """Tip position."""
    stop: bool
    """True: velocity zero here (grip, release, rest)."""
    kind: str = "point"
    """`rest`, `above`, `grip`, `via`: what the point is (for logs and velocity choice)."""
    dwell_s: float = 0.0
    """Standstill after arriving (magnet switches)."""
    magnet_on: bool | None = None
    """Magnet switched to this state after `pre_switch_dwell_s` of the dwell (None: no switch)."""


@dataclass(frozen=True, kw_only=True)
class Leg:
    """What holds while the arm travels from one waypoint to the next (set by the caller)."""

    carrying: str | None
    """Type of the piece under the magnet, or None."""
    action_index: int
    """Which pick/place action this leg belongs to (-1: final return to rest)."""
    exclude_space: str | None
    """The space of the piece under the magnet (gripped, about to be, or just released):
    the safety check does not treat it as an obstacle."""
    obstacle_set: int
    """Index of the obstacle set (board state) that holds during the leg."""


@dataclass
class Segment:
    """One ruckig state-to-state motion between two waypoints."""

    start: Waypoint
    end: Waypoint
    leg: Leg
    limits: MotionLimits
    start_time_s: float = 0.0
    """Start on the plan's timeline."""
    duration_s: float = 0.0
    """Motion time (without the end point's dwell)."""
    min_duration_s: float = 0.0
    """Time-optimal duration with these end states (ruckig's independent minimum)."""
    start_velocity: Vec3 = (0.0, 0.0, 0.0)
    end_velocity: Vec3 = (0.0, 0.0, 0.0)
    trajectory: ruckig.Trajectory | None = field(default=None, repr=False)


@dataclass(frozen=True, kw_only=True)
class Samples:
    """The sampled plan: fixed-rate Cartesian and joint arrays, plus the segment of each."""

    period_s: float
    t_s: FloatArray
    xyz_m: FloatArray
    """(n, 3) tip positions."""
    joints: FloatArray
    """(n, 3) shoulder rad, elbow rad, quill m."""
    segment: npt.NDArray[np.int64]
    """Index of the segment each sample lies in (a dwell belongs to the segment before it)."""
    magnet_events: tuple[tuple[float, bool], ...]
    """(t_s, on) switches."""


def _unit(v: Sequence[float]) -> Vec3:
    n = math.sqrt(sum(c * c for c in v))
    if n < 1e-12:
        return (0.0, 0.0, 0.0)
    return (v[0] / n, v[1] / n, v[2] / n)


def ruckig_segment(start: Vec3, end: Vec3, limits: MotionLimits, *,
                   start_velocity: Vec3 = (0.0, 0.0, 0.0),
                   end_velocity: Vec3 = (0.0, 0.0, 0.0)) -> ruckig.Trajectory:
    """One phase-synchronized Cartesian segment; PlanError `trajectory` if ruckig fails."""
    inp = ruckig.InputParameter(3)
    inp.current_position = list(start)
    inp.current_velocity = list(start_velocity)
    inp.current_acceleration = [0.0, 0.0, 0.0]
    inp.target_position = list(end)
    inp.target_velocity = list(end_velocity)
    inp.target_acceleration = [0.0, 0.0, 0.0]
    inp.max_velocity = [limits.max_velocity_m_s] * 3
    inp.max_acceleration = [limits.max_acceleration_m_s2] * 3
    inp.max_jerk = [limits.max_jerk_m_s3] * 3
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(3)
    result = ruckig.Ruckig(3).calculate(inp, traj)
    if result not in _OK:
        raise PlanError("trajectory", f"ruckig could not time {start} -> {end}: {result}")
    return traj


def pass_velocity(prev: Waypoint, point: Waypoint, nxt: Waypoint, speed_m_s: float) -> Vec3:
    """Velocity at a pass-through point (see the module docstring)."""
    if point.stop or speed_m_s <= 0.0:
        return (0.0, 0.0, 0.0)
    if point.kind == "above":
        # Entering a column (next point straight below) or leaving one (previous below).
        below = nxt if _same_xy(point, nxt) else prev if _same_xy(point, prev) else None
        if below is None:
            return (0.0, 0.0, 0.0)
        sign = -1.0 if below is nxt else 1.0
        return (0.0, 0.0, sign * speed_m_s)
    direction = _unit([b - a for a, b in zip(prev.xyz_m, nxt.xyz_m, strict=True)])
    return (direction[0] * speed_m_s, direction[1] * speed_m_s, direction[2] * speed_m_s)


def _same_xy(a: Waypoint, b: Waypoint) -> bool:
    return math.hypot(a.xyz_m[0] - b.xyz_m[0], a.xyz_m[1] - b.xyz_m[1]) < 1e-9


def time_segments(waypoints: Sequence[Waypoint], legs: Sequence[Leg],
                  limits: Sequence[MotionLimits], config: PlannerConfig) -> list[Segment]:
    """Ruckig segments through the waypoints; legs[i] and limits[i] hold from point i to i+1."""
    n = len(waypoints)
    if len(legs) != n - 1 or len(limits) != n - 1:
        raise ValueError("need one leg and one limit per pair of consecutive waypoints")
    velocities: list[Vec3] = [(0.0, 0.0, 0.0)] * n
    if config.pass_through:
        for i in range(1, n - 1):
            speed = config.pass_through_fraction * min(limits[i - 1].max_velocity_m_s,
                                                       limits[i].max_velocity_m_s)
            velocities[i] = pass_velocity(waypoints[i - 1], waypoints[i], waypoints[i + 1], speed)
    segments: list[Segment] = []
    t = 0.0
    for i in range(n - 1):
        a, b = waypoints[i], waypoints[i + 1]
        traj = ruckig_segment(a.xyz_m, b.xyz_m, limits[i], start_velocity=velocities[i],
                              end_velocity=velocities[i + 1])
        seg = Segment(start=a, end=b, leg=legs[i], limits=limits[i], start_time_s=t,
                      duration_s=traj.duration,
                      min_duration_s=max(traj.independent_min_durations),
                      start_velocity=velocities[i], end_velocity=velocities[i + 1],
                      trajectory=traj)
        segments.append(seg)
        t += traj.duration + b.dwell_s
    return segments


def total_duration_s(segments: Sequence[Segment]) -> float:
    """Motion time including dwells."""
    last = segments[-1]
    return last.start_time_s + last.duration_s + last.end.dwell_s


def sample(segments: Sequence[Segment], spec: ArmSpec, config: PlannerConfig) -> Samples:
    """Sample at config.sample_period_s from 0 to the end (the last sample holds the end
    point) and run IK on every sample; PlanError `unreachable` names the first failure."""
    dt = config.sample_period_s
    total = total_duration_s(segments)
    count = math.ceil(total / dt - 1e-9) + 1
    t_all = np.arange(count, dtype=np.float64) * dt
    starts = np.array([s.start_time_s for s in segments])
    seg_index = np.clip(np.searchsorted(starts, t_all, side="right") - 1, 0, len(segments) - 1)
    xyz = np.empty((count, 3))
    for i in range(count):
        seg = segments[int(seg_index[i])]
        local = t_all[i] - seg.start_time_s
        if local >= seg.duration_s:
            xyz[i] = seg.end.xyz_m
        else:
            assert seg.trajectory is not None
            pos, _, _ = seg.trajectory.at_time(local)
            xyz[i] = pos
    joints = np.empty((count, 3))
    for i in range(count):
        x, y, z = (float(c) for c in xyz[i])
        try:
            j = inverse(spec, x, y, z)
        except Unreachable as exc:
            raise PlanError("unreachable", f"t={t_all[i]:.3f} s: {exc}") from None
        joints[i] = (j.shoulder_rad, j.elbow_rad, j.quill_m)
    events: list[tuple[float, bool]] = []
    for seg in segments:
        if seg.end.magnet_on is not None:
            events.append((seg.start_time_s + seg.duration_s + config.pre_switch_dwell_s,
                           seg.end.magnet_on))
    return Samples(period_s=dt, t_s=t_all, xyz_m=xyz, joints=joints,
                   segment=seg_index.astype(np.int64), magnet_events=tuple(events))


def finite_differences(values: FloatArray, period_s: float) -> tuple[FloatArray, FloatArray,
                                                                       FloatArray]:
    """Velocity, acceleration and jerk of (n, k) samples by backward differences."""
    v = np.diff(values, axis=0) / period_s
    a = np.diff(v, axis=0) / period_s
    j = np.diff(a, axis=0) / period_s
    return v, a, j
