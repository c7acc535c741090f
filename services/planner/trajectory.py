"""Waypoints -> chained ruckig state-to-state segments -> fixed-rate samples with IK (pure).

Ruckig's open-source build has no offline intermediate waypoints (its Community Version
computes them only through the cloud API), so every leg of the seven-point path is its own
segment, Phase-synchronized (a straight line when both ends are at rest or move along the
line). Grip and release points are full stops; the other points are passed with a velocity
that the segment ending there gets as target_velocity and the next one as current_velocity:

- at the top of a pick/place column the velocity is vertical (down when entering, up when
  leaving), so the column itself stays exactly vertical and any rounding of the corner goes
  *up*, away from the pieces, instead of cutting the corner toward them;
- at a via point (inserted where a straight line passes too close to the shoulder axis) it
  points along the chord from the previous to the next point.

Its magnitude is `pass_through_fraction` of the lower adjoining limit, so no segment starts or
ends above its own limits.

Blending (`blend_stretch`): a stretch from one full stop to the next that is a plain
lift - across - lower (up the pick column, straight across at the top, down the place column)
is timed instead as three rest-to-rest profiles that overlap in time: z up to the top, then z
down, and xy straight across while z is above `fraction` of its way up (at the start) and of
its way down (at the end). Each axis keeps its own limits (x and y come from one profile, z
from the others, which never run at once), so the corners round off without any axis going
faster; the caller checks clearance on every sample and picks the largest overlap that passes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
import ruckig

from services.common.geometry import ArmSpec
from services.common.kinematics import Unreachable, inverse_many, reachable
from services.common.refusal import Refused
from services.planner.config import MotionLimits, PlannerConfig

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
    """Magnet switched to this state `switch_after_s` into the dwell (None: no switch)."""
    switch_after_s: float = 0.0
    """When in the dwell the magnet switches (the standstill before the switch)."""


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
    near_spaces: tuple[str, ...] = ()
    """Spaces of the pieces an empty-magnet leg starts above (just let go) or ends above
    (about to be gripped): held to a smaller vertical margin (safety.clearance_m), so a blend
    may move sideways closer above them than above the pieces it passes."""


class Profile(Protocol):
    """What sampling needs of a timed motion (ruckig.Trajectory has it)."""

    @property
    def duration(self) -> float: ...

    def at_time(self, time: float) -> tuple[list[float], list[float], list[float]]: ...


@dataclass
class Segment:
    """One ruckig state-to-state motion between two waypoints, or one time window of a
    blended stretch."""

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
    trajectory: Profile | None = field(default=None, repr=False)
    """Position etc. at a time local to this segment."""
    leg_index: int = 0
    """Which of the path's legs this segment (or window) runs on."""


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


def ruckig_segment(
    start: Vec3,
    end: Vec3,
    limits: MotionLimits,
    *,
    start_velocity: Vec3 = (0.0, 0.0, 0.0),
    end_velocity: Vec3 = (0.0, 0.0, 0.0),
) -> ruckig.Trajectory:
    """One phase-synchronized Cartesian segment; Refused `trajectory` if ruckig fails."""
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
        raise Refused("trajectory", f"ruckig could not time {start} -> {end}: {result}")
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


def time_segments(
    waypoints: Sequence[Waypoint],
    legs: Sequence[Leg],
    limits: Sequence[MotionLimits],
    config: PlannerConfig,
    *,
    start_s: float = 0.0,
    first_leg: int = 0,
) -> list[Segment]:
    """Ruckig segments through the waypoints; legs[i] and limits[i] hold from point i to i+1.
    `start_s`, `first_leg`: where these waypoints start on the plan's timeline and legs."""
    n = len(waypoints)
    if len(legs) != n - 1 or len(limits) != n - 1:
        raise ValueError("need one leg and one limit per pair of consecutive waypoints")
    velocities: list[Vec3] = [(0.0, 0.0, 0.0)] * n
    if config.pass_through:
        for i in range(1, n - 1):
            speed = config.pass_through_fraction * min(
                limits[i - 1].max_velocity_m_s, limits[i].max_velocity_m_s
            )
            velocities[i] = pass_velocity(waypoints[i - 1], waypoints[i], waypoints[i + 1], speed)
    segments: list[Segment] = []
    t = start_s
    for i in range(n - 1):
        a, b = waypoints[i], waypoints[i + 1]
        traj = ruckig_segment(
            a.xyz_m,
            b.xyz_m,
            limits[i],
            start_velocity=velocities[i],
            end_velocity=velocities[i + 1],
        )
        seg = Segment(
            start=a,
            end=b,
            leg=legs[i],
            limits=limits[i],
            start_time_s=t,
            duration_s=traj.duration,
            min_duration_s=max(traj.independent_min_durations),
            start_velocity=velocities[i],
            end_velocity=velocities[i + 1],
            trajectory=traj,
            leg_index=first_leg + i,
        )
        segments.append(seg)
        t += traj.duration + b.dwell_s
    return segments


def _rest_to_rest(
    start: Sequence[float],
    end: Sequence[float],
    limits: MotionLimits,
    *,
    start_acceleration: float = 0.0,
    end_acceleration: float = 0.0,
) -> ruckig.Trajectory:
    """Time-optimal profile in len(start) axes (phase-synchronized) from rest to rest, or
    (one axis) from or to standstill with a given acceleration (the apex of a lift)."""
    dofs = len(start)
    inp = ruckig.InputParameter(dofs)
    inp.current_position = list(start)
    inp.target_position = list(end)
    if dofs == 1:
        inp.current_acceleration = [start_acceleration]
        inp.target_acceleration = [end_acceleration]
    inp.max_velocity = [limits.max_velocity_m_s] * dofs
    inp.max_acceleration = [limits.max_acceleration_m_s2] * dofs
    inp.max_jerk = [limits.max_jerk_m_s3] * dofs
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(dofs)
    result = ruckig.Ruckig(dofs).calculate(inp, traj)
    if result not in _OK:
        raise Refused("trajectory", f"ruckig could not time {start} -> {end}: {result}")
    return traj


def _time_at_fraction(
    profile: ruckig.Trajectory, start: float, end: float, fraction: float
) -> float:
    """First time a 1-D profile from start to end has covered `fraction` of the way."""
    if abs(end - start) < 1e-9 or fraction <= 0.0:
        return 0.0
    if fraction >= 1.0:
        return float(profile.duration)
    found = profile.get_first_time_at_position(0, start + fraction * (end - start))
    return float(profile.duration) if found is None else float(found)


def profile_positions(traj: ruckig.Trajectory, times: FloatArray) -> FloatArray:
    """Positions (n, dofs) of a rest-started ruckig trajectory at many times at once, from its
    seven constant-jerk phases per axis (the same numbers at_time evaluates one by one)."""
    out = np.empty((len(times), traj.degrees_of_freedom))
    for dof, prof in enumerate(traj.profiles[0]):
        if prof.brake.duration > 0.0:
            raise ValueError("profile_positions needs a profile without a brake phase")
        starts = np.concatenate(([0.0], np.cumsum(prof.t)))
        k = np.minimum(np.maximum(np.searchsorted(starts, times, side="right") - 1, 0), 6)
        dt = np.minimum(np.maximum(times, 0.0), starts[-1]) - starts[k]
        j, a, v, p = (np.asarray(x)[k] for x in (prof.j, prof.a[:7], prof.v[:7], prof.p[:7]))
        out[:, dof] = p + dt * (v + dt * (a / 2 + dt * j / 6))
    return out


class Blend:
    """A stretch as overlapped profiles: z up (0 .. up.duration), xy across (from
    `across_start_s`), z down (from `down_start_s`); positions add up."""

    def __init__(
        self,
        start: Vec3,
        end: Vec3,
        top_z_m: float,
        limits: MotionLimits,
        *,
        fraction: float,
        column_at_start: bool,
        column_at_end: bool,
        min_vertical_m: float = 0.0,
        end_fraction: float | None = None,
    ):
        self.start, self.end, self.top_z_m = start, end, top_z_m
        # Lateral motion waits for `fraction` of the lift, and at least min_vertical_m of it
        # (likewise before the lowering ends).
        rise, drop = top_z_m - start[2], top_z_m - end[2]
        f_up = max(fraction, min_vertical_m / rise) if rise > 1e-9 else fraction
        last = fraction if end_fraction is None else end_fraction
        f_down = max(last, min_vertical_m / drop) if drop > 1e-9 else last
        self.up = _rest_to_rest([start[2]], [top_z_m], limits)
        self.down = _rest_to_rest([top_z_m], [end[2]], limits)
        self.across = _rest_to_rest(start[:2], end[:2], limits)
        up_s, down_s, across_s = self.up.duration, self.down.duration, self.across.duration
        self.across_start_s = (
            _time_at_fraction(self.up, start[2], top_z_m, f_up) if column_at_start else 0.0
        )
        self.across_end_s = self.across_start_s + across_s
        if column_at_end:
            # The lowering may have done (1 - fraction) of its way when xy arrives.
            early = _time_at_fraction(self.down, top_z_m, end[2], 1.0 - f_down)
            self.down_start_s = max(up_s, self.across_end_s - early)
        else:
            self.down_start_s = max(up_s, self.across_end_s - down_s)
        if column_at_start and column_at_end and self.down_start_s == up_s:
            self._try_apex(limits, f_up, f_down)
        self.duration = max(self.across_end_s, self.down_start_s + self.down.duration)

    def _try_apex(self, limits: MotionLimits, f_up: float, f_down: float) -> None:
        """When z goes straight from up to down (xy is done early enough), pass the top
        turning at full deceleration instead of coming to rest there: continuous in
        acceleration, and quicker. Kept only if xy still fits within the z motion."""
        start, end, top = self.start[2], self.end[2], self.top_z_m
        if top - start < 1e-6 or top - end < 1e-6:
            return
        turn = -limits.max_acceleration_m_s2
        try:
            up = _rest_to_rest([start], [top], limits, end_acceleration=turn)
            down = _rest_to_rest([top], [end], limits, start_acceleration=turn)
        except Refused:
            return
        across_start = _time_at_fraction(up, start, top, f_up)
        across_end = across_start + self.across.duration
        if across_end - _time_at_fraction(down, top, end, 1.0 - f_down) > up.duration:
            return
        self.up, self.down = up, down
        self.across_start_s, self.across_end_s = across_start, across_end
        self.down_start_s = up.duration

    def positions(self, times: FloatArray) -> FloatArray:
        """Positions (n, 3) at many times of the stretch at once."""
        out = np.empty((len(times), 3))
        out[:, :2] = profile_positions(self.across, times - self.across_start_s)
        up = profile_positions(self.up, times)[:, 0]
        down = profile_positions(self.down, times - self.down_start_s)[:, 0]
        out[:, 2] = np.where(times >= self.down_start_s, down, up)
        return out

    def at_time(self, time: float) -> tuple[list[float], list[float], list[float]]:
        """Position, velocity, acceleration at a time of the stretch."""
        x, y = self.start[0], self.start[1]
        vx = vy = ax = ay = 0.0
        if time >= self.across_end_s:
            x, y = self.end[0], self.end[1]
        elif time > self.across_start_s:
            (x, y), (vx, vy), (ax, ay) = self.across.at_time(time - self.across_start_s)
        z, vz, az = self.start[2], 0.0, 0.0
        if time >= self.down_start_s:
            if time >= self.down_start_s + self.down.duration:
                z = self.end[2]
            else:
                (z,), (vz,), (az,) = self.down.at_time(time - self.down_start_s)
        elif time < self.up.duration:
            (z,), (vz,), (az,) = self.up.at_time(time)
        else:
            z = self.top_z_m
        return [x, y, z], [vx, vy, vz], [ax, ay, az]


@dataclass(frozen=True)
class _Window:
    """A time window of a Blend, as a Profile of its own."""

    blend: Blend
    offset_s: float
    length_s: float

    @property
    def duration(self) -> float:
        return self.length_s

    def at_time(self, time: float) -> tuple[list[float], list[float], list[float]]:
        return self.blend.at_time(self.offset_s + time)

    def positions(self, times: FloatArray) -> FloatArray:
        return self.blend.positions(self.offset_s + np.minimum(times, self.length_s))


def blend_stretch(
    waypoints: Sequence[Waypoint],
    legs: Sequence[Leg],
    limits: MotionLimits,
    fraction: float,
    *,
    start_s: float,
    first_leg: int,
    top_z_m: float | None = None,
    min_vertical_m: float = 0.0,
    end_fraction: float | None = None,
) -> list[Segment] | None:
    """A stop-to-stop stretch as one Blend cut into windows (lift, across, lower), each on
    the leg the unblended path has there; None when the stretch is not a plain
    lift - across - lower (via points, or no point at the top). `top_z_m`: the height of
    the top instead of the path's (never below either end); `end_fraction`: the lowering's
    own fraction (default: `fraction`)."""
    columns = _lift_across_lower(waypoints)
    if columns is None:
        return None
    column_at_start, column_at_end = columns
    first, last = waypoints[0], waypoints[-1]
    top = (
        max(w.xyz_m[2] for w in waypoints)
        if top_z_m is None
        else max(top_z_m, first.xyz_m[2], last.xyz_m[2])
    )
    blend = Blend(
        first.xyz_m,
        last.xyz_m,
        top,
        limits,
        fraction=fraction,
        column_at_start=column_at_start,
        column_at_end=column_at_end,
        min_vertical_m=min_vertical_m,
        end_fraction=end_fraction,
    )
    return _windows(blend, columns, first, last, legs, limits, start_s=start_s, first_leg=first_leg)


def _lift_across_lower(waypoints: Sequence[Waypoint]) -> tuple[bool, bool] | None:
    """Whether a stop-to-stop stretch lifts straight up at its start and lowers straight down
    at its end; None when it is not a plain lift - across - lower."""
    first, last = waypoints[0], waypoints[-1]
    inner = waypoints[1:-1]
    if (
        not (first.stop and last.stop)
        or not inner
        or len(inner) > 2
        or any(w.stop or w.kind != "above" for w in inner)
    ):
        return None
    column_at_start = _same_xy(inner[0], first)
    column_at_end = _same_xy(inner[-1], last)
    if len(inner) == 2 and not (column_at_start and column_at_end):
        return None
    if len(inner) == 1 and column_at_start == column_at_end:
        return None
    return column_at_start, column_at_end


def _windows(
    blend: Blend,
    columns: tuple[bool, bool],
    first: Waypoint,
    last: Waypoint,
    legs: Sequence[Leg],
    limits: MotionLimits,
    *,
    start_s: float,
    first_leg: int,
) -> list[Segment]:
    """The blend cut into one segment per leg (lift, across, lower), each a window of it;
    `columns`: whether it lifts straight up at the start, lowers straight down at the end."""
    column_at_start, column_at_end = columns
    cuts = [0.0]
    if column_at_start:
        cuts.append(blend.across_start_s)
    if column_at_end:
        cuts.append(blend.across_end_s)
    cuts.append(blend.duration)
    segments: list[Segment] = []
    for k, leg in enumerate(legs):
        a, b = cuts[k], cuts[k + 1]
        pos, _, _ = blend.at_time(b)
        end = (
            last
            if k == len(legs) - 1
            else Waypoint(xyz_m=(pos[0], pos[1], pos[2]), stop=False, kind="above")
        )
        begin = first if k == 0 else segments[-1].end
        segments.append(
            Segment(
                start=begin,
                end=end,
                leg=leg,
                limits=limits,
                start_time_s=start_s + a,
                duration_s=b - a,
                min_duration_s=b - a,
                trajectory=_Window(blend, a, b - a),
                leg_index=first_leg + k,
            )
        )
    return segments


def total_duration_s(segments: Sequence[Segment]) -> float:
    """Motion time including dwells."""
    last = segments[-1]
    return last.start_time_s + last.duration_s + last.end.dwell_s


def positions(
    segments: Sequence[Segment], times: FloatArray, seg_index: npt.NDArray[np.intp]
) -> FloatArray:
    """Tip positions (n, 3) at plan times, each in its segment (index given); a time at or
    past a segment's end holds its end point (its dwell)."""
    xyz = np.empty((len(times), 3))
    for k, seg in enumerate(segments):
        rows = np.nonzero(seg_index == k)[0]
        if rows.size == 0:
            continue
        local = times[rows] - seg.start_time_s
        past = local >= seg.duration_s
        xyz[rows[past]] = seg.end.xyz_m
        moving = rows[~past]
        if moving.size == 0:
            continue
        traj = seg.trajectory
        assert traj is not None
        if isinstance(traj, _Window):
            xyz[moving] = traj.positions(local[~past])
        else:
            for i, t in zip(moving, local[~past], strict=True):
                pos, _, _ = traj.at_time(float(t))
                xyz[i] = pos
    return xyz


def sample(segments: Sequence[Segment], spec: ArmSpec, config: PlannerConfig) -> Samples:
    """Sample at config.sample_period_s from 0 to the end (the last sample holds the end
    point) and run IK on every sample; Refused `unreachable` names the first failure."""
    dt = config.sample_period_s
    total = total_duration_s(segments)
    count = math.ceil(total / dt - 1e-9) + 1
    t_all = np.arange(count, dtype=np.float64) * dt
    starts = np.array([s.start_time_s for s in segments])
    seg_index = np.clip(np.searchsorted(starts, t_all, side="right") - 1, 0, len(segments) - 1)
    xyz = positions(segments, t_all, seg_index)
    try:
        joints = inverse_many(spec, xyz)
    except Unreachable as exc:
        bad = next(i for i in range(count) if not reachable(spec, *(float(c) for c in xyz[i])))
        raise Refused("unreachable", f"t={t_all[bad]:.3f} s: {exc}") from None
    events: list[tuple[float, bool]] = []
    for seg in segments:
        if seg.end.magnet_on is not None:
            events.append(
                (seg.start_time_s + seg.duration_s + seg.end.switch_after_s, seg.end.magnet_on)
            )
    return Samples(
        period_s=dt,
        t_s=t_all,
        xyz_m=xyz,
        joints=joints,
        segment=seg_index.astype(np.int64),
        magnet_events=tuple(events),
    )


def finite_differences(
    values: FloatArray, period_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Velocity, acceleration and jerk of (n, k) samples by backward differences."""
    v = np.diff(values, axis=0) / period_s
    a = np.diff(v, axis=0) / period_s
    j = np.diff(a, axis=0) / period_s
    return v, a, j
