"""A sampled arm trajectory -> the few `a` / `m` commands a UDP robot can carry. Pure.

The remote executes each `a` as a jerk-limited straight move that stops at its target, so the
commands must (1) stop where the plan stops (grip, release, the ends: planned speed ~0),
(2) switch the magnet exactly there, and (3) follow the path in between within `tolerance_m`:
Douglas-Peucker on the Cartesian samples between consecutive stops keeps the fewest points
whose straight chords stay within the tolerance of every planned sample.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from schemas.codec import field_array
from schemas.messages import ArmTrajectory

TOLERANCE_M = 0.002
"""Largest distance of any planned sample from the chords sent (2 mm). The planner's blended
paths pass at exactly its clearance margins, so any chord that cuts a corner eats into them:
the chords keep at least the margins less this (tests/test_gateway_protocol.py runs the
planner's own clearance, other-arm and board checks on them with the margins so reduced, for
every kind of move; at 10 mm a castling king's chord went through its rook)."""
REST_SPEED_M_S = 0.005
"""Below this planned tip speed a sample counts as a stop."""
SAME_POINT_M = 1e-4
"""Consecutive targets closer than this are one (dwells repeat the same point)."""


@dataclass(frozen=True)
class MoveStep:
    """Send `a`: straight move of the tip to this point (board frame, metres)."""

    x_m: float
    y_m: float
    z_m: float


@dataclass(frozen=True)
class MagnetStep:
    """Send `m`: switch the magnet (the arm is at rest at the last MoveStep's point)."""

    on: bool


Step = MoveStep | MagnetStep


def subsample(
    traj: ArmTrajectory, *, tolerance_m: float = TOLERANCE_M, rest_speed_m_s: float = REST_SPEED_M_S
) -> list[Step]:
    """The command sequence for a trajectory: moves through the kept points, magnet switches
    after the move to the point where the plan switches them."""
    if not traj.points:
        return [MagnetStep(e.on) for e in traj.magnet_events]
    xyz = field_array(traj.points, "x_m", "y_m", "z_m")
    t = field_array(traj.points, "t_s")[:, 0]
    n = len(xyz)
    events: dict[int, list[bool]] = {}
    for e in traj.magnet_events:
        i = int(np.argmin(np.abs(t - e.t_s)))
        events.setdefault(i, []).append(e.on)
    anchors = {0, n - 1, *events, *_stops(xyz, t, rest_speed_m_s)}
    ordered = sorted(anchors)
    keep: set[int] = set(ordered)
    for a, b in itertools.pairwise(ordered):
        keep.update(_douglas_peucker(xyz, a, b, tolerance_m))
    steps: list[Step] = []
    last: np.ndarray | None = None
    for i in sorted(keep):
        move = MoveStep(float(xyz[i, 0]), float(xyz[i, 1]), float(xyz[i, 2]))
        if last is None or float(np.linalg.norm(xyz[i] - last)) > SAME_POINT_M:
            steps.append(move)
            last = xyz[i]
        elif isinstance(steps[-1], MoveStep):
            steps[-1] = move  # the same stop: aim at its latest sample (the exact end)
        steps.extend(MagnetStep(on) for on in events.get(i, ()))
    return steps


def _stops(xyz: np.ndarray, t: np.ndarray, rest_speed: float) -> list[int]:
    """One index per run of resting samples: the slowest of the run."""
    n = len(xyz)
    if n < 3:
        return list(range(n))
    speed = np.zeros(n)
    dt = np.maximum(t[2:] - t[:-2], 1e-9)
    speed[1:-1] = np.linalg.norm(xyz[2:] - xyz[:-2], axis=1) / dt
    speed[0], speed[-1] = speed[1], speed[-2]
    rest = speed < rest_speed
    out: list[int] = []
    i = 0
    while i < n:
        if rest[i]:
            j = i
            while j + 1 < n and rest[j + 1]:
                j += 1
            out.append(i + int(np.argmin(speed[i : j + 1])))
            i = j + 1
        else:
            i += 1
    return out


def _douglas_peucker(xyz: np.ndarray, first: int, last: int, tol: float) -> list[int]:
    """Indices strictly between first and last to keep so chords stay within tol (iterative)."""
    out: list[int] = []
    stack = [(first, last)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = xyz[a + 1 : b]
        d = _distance_to_segment(seg, xyz[a], xyz[b])
        k = int(np.argmax(d))
        if d[k] > tol:
            mid = a + 1 + k
            out.append(mid)
            stack.append((a, mid))
            stack.append((mid, b))
    return out


def _distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    length2 = float(ab @ ab)
    if length2 < 1e-18:
        return np.asarray(np.linalg.norm(p - a, axis=1))
    s = np.clip((p - a) @ ab / length2, 0.0, 1.0)
    return np.asarray(np.linalg.norm(p - (a + s[:, None] * ab), axis=1))


def max_deviation_m(traj: ArmTrajectory, steps: list[Step]) -> float:
    """Largest distance of a planned sample from the polyline of the steps (for tests/bench)."""
    pts = [(s.x_m, s.y_m, s.z_m) for s in steps if isinstance(s, MoveStep)]
    xyz = field_array(traj.points, "x_m", "y_m", "z_m")
    if len(pts) < 2:
        return float(np.max(np.linalg.norm(xyz - np.array(pts[0]), axis=1))) if pts else math.inf
    best = np.full(len(xyz), np.inf)
    for a, b in itertools.pairwise(pts):
        best = np.minimum(best, _distance_to_segment(xyz, np.array(a), np.array(b)))
    return float(np.max(best))
