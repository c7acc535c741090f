"""Simple motions the sim makes itself: a jerk-limited straight line (UDP `a`) and a test
helper that builds a seven-point pick/place trajectory. Pure: ruckig + kinematics only.

The planner service builds the game's real trajectories; this is the sim's own minimum, so the
sim can be driven and tested without it. Each segment stops at its end (state-to-state ruckig,
Phase synchronization keeps it a straight line in Cartesian space).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from schemas.messages import ArmTrajectory, MagnetEvent, TrajectoryPoint
from services.common import geometry as g
from services.common import kinematics as kin

SAMPLE_PERIOD_S = 0.002
"""Trajectory sampling: the physics step."""
DWELL_S = 0.15
"""Pause at a grip or release point around the magnet switch."""
CARRY_CLEARANCE_M = 0.03
"""Carry height above the tallest piece top when a helper picks one."""
PLACE_GAP_M = 0.0005
"""Release this far above the surface (the piece's base)."""

Xyz = tuple[float, float, float]


def _segment(start: Xyz, end: Xyz, *, v: float, a: float, j: float) -> Trajectory:
    otg = Ruckig(3)
    inp = InputParameter(3)
    inp.current_position = list(start)
    inp.target_position = list(end)
    inp.max_velocity = [v] * 3
    inp.max_acceleration = [a] * 3
    inp.max_jerk = [j] * 3
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(3)
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise kin.Unreachable(f"ruckig could not plan {start} -> {end}: {result}")
    return traj


def straight_path(arm: str, waypoints: Sequence[Xyz], *, max_velocity_m_s: float = 0.4,
                  max_acceleration_m_s2: float = 2.0, max_jerk_m_s3: float = 20.0,
                  dwell_s: Sequence[float] | None = None,
                  magnet: Sequence[bool | None] | None = None) -> ArmTrajectory:
    """Straight, jerk-limited segments through waypoints, stopping at each; IK on every sample.

    `dwell_s[i]` is a pause at waypoint i (i >= 1); `magnet[i]` (True/False) switches the
    magnet in the middle of that pause. Raises kinematics.Unreachable when a sample cannot be
    reached.
    """
    spec = g.ARMS[arm]
    points: list[TrajectoryPoint] = []
    events: list[MagnetEvent] = []
    t0 = 0.0

    def add(t: float, xyz: Xyz) -> None:
        j = kin.inverse(spec, *xyz)
        points.append(TrajectoryPoint(t_s=round(t, 9), x_m=xyz[0], y_m=xyz[1], z_m=xyz[2],
                                      shoulder_rad=j.shoulder_rad, elbow_rad=j.elbow_rad,
                                      quill_m=j.quill_m))

    add(0.0, waypoints[0])
    for i in range(1, len(waypoints)):
        start, end = waypoints[i - 1], waypoints[i]
        if math.dist(start, end) > 1e-9:
            seg = _segment(start, end, v=max_velocity_m_s, a=max_acceleration_m_s2,
                           j=max_jerk_m_s3)
            n = max(1, math.ceil(seg.duration / SAMPLE_PERIOD_S - 1e-9))
            for k in range(1, n + 1):
                tk = min(k * SAMPLE_PERIOD_S, seg.duration)
                pos, _, _ = seg.at_time(tk)
                add(t0 + k * SAMPLE_PERIOD_S, (pos[0], pos[1], pos[2]))
            t0 += n * SAMPLE_PERIOD_S
        pause = dwell_s[i] if dwell_s else 0.0
        switch = magnet[i] if magnet else None
        if pause > 0:
            n = max(1, math.ceil(pause / SAMPLE_PERIOD_S))
            if switch is not None:
                events.append(MagnetEvent(t_s=round(t0 + (n // 2) * SAMPLE_PERIOD_S, 9),
                                          on=switch))
            for k in range(1, n + 1):
                add(t0 + k * SAMPLE_PERIOD_S, end)
            t0 += n * SAMPLE_PERIOD_S
        elif switch is not None:
            events.append(MagnetEvent(t_s=round(t0, 9), on=switch))
    return ArmTrajectory(arm=arm, sample_period_s=SAMPLE_PERIOD_S,  # type: ignore[arg-type]
                         points=tuple(points), magnet_events=tuple(events))


def pick_place_trajectory(arm: str, start_xyz: Xyz, pick_xy: tuple[float, float],
                          pick_height_m: float, place_xy: tuple[float, float], *,
                          carry_z_m: float | None = None, place_gap_m: float = PLACE_GAP_M,
                          dwell_s: float = DWELL_S, **limits: float) -> ArmTrajectory:
    """Seven points: start, above pick, grip (magnet on), above pick, above place, release
    (magnet off), above place. `pick_height_m` is the piece's height (the tip touches its top)."""
    carry = carry_z_m if carry_z_m is not None else (
        max(pick_height_m, g.TALLEST_PIECE_M) + pick_height_m + CARRY_CLEARANCE_M)
    place_z = pick_height_m + place_gap_m
    pts: list[Xyz] = [start_xyz, (*pick_xy, carry), (*pick_xy, pick_height_m), (*pick_xy, carry),
                      (*place_xy, carry), (*place_xy, place_z), (*place_xy, carry)]
    return straight_path(arm, pts, dwell_s=[0, 0, dwell_s, 0, 0, dwell_s, 0],
                         magnet=[None, None, True, None, None, False, None], **limits)


def move_to_point_trajectory(arm: str, start_xyz: Xyz, target_xyz: Xyz, *,
                             max_velocity_m_s: float = 0.4, max_acceleration_m_s2: float = 2.0,
                             max_jerk_m_s3: float = 20.0) -> ArmTrajectory:
    """A straight jerk-limited move, slowed down (halving the limits, up to 5 times) until every
    joint stays within its speed limit. Raises Unreachable when the line leaves the workspace."""
    spec = g.ARMS[arm]
    for _ in range(6):
        traj = straight_path(arm, [start_xyz, target_xyz], max_velocity_m_s=max_velocity_m_s,
                             max_acceleration_m_s2=max_acceleration_m_s2,
                             max_jerk_m_s3=max_jerk_m_s3)
        if joint_speed_ok(spec, traj):
            return traj
        max_velocity_m_s /= 2
        max_acceleration_m_s2 /= 2
        max_jerk_m_s3 /= 2
    raise kin.Unreachable(f"arm {arm}: the straight line to {target_xyz} needs joint speeds "
                          "beyond the limits (it passes too near the shoulder)")


def joint_speed_ok(spec: g.ArmSpec, traj: ArmTrajectory, tolerance: float = 1.0) -> bool:
    """True when no joint exceeds its speed limit between samples."""
    vmax = (spec.shoulder_max_velocity_rad_s, spec.elbow_max_velocity_rad_s,
            spec.quill_max_velocity_m_s)
    pts = traj.points
    for p0, p1 in itertools.pairwise(pts):
        dt = p1.t_s - p0.t_s
        for a, b, vm in zip((p0.shoulder_rad, p0.elbow_rad, p0.quill_m),
                            (p1.shoulder_rad, p1.elbow_rad, p1.quill_m), vmax, strict=True):
            if abs(b - a) / dt > vm * tolerance:
                return False
    return True
