"""The timed-plan extension (`s` chunks, `g` run), both halves. Pure.

Controller side: a planned trajectory -> the fewest timed setpoints whose interpolation *in
time* stays within `tolerance_m` of every planned sample at that sample's time (so the path
and its timing survive: the carrying limits, the slow-down near a piece, the magnet dwell),
packed into `s` datagrams of at most protocol.MAX_COMMAND_BYTES.

Robot side: PlanStore keeps the chunks per sender until `g` runs the plan; `to_trajectory`
turns the setpoints back into a fixed-rate ArmTrajectory (linear interpolation, IK per
sample) that the sim (or a real arm's controller) follows.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict

import numpy as np

from schemas.codec import field_array
from schemas.messages import ArmId, ArmTrajectory, MagnetEvent, TrajectoryPoint
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.refusal import Refused
from services.gateway import protocol as proto

PLAN_TOLERANCE_M = 0.0005
"""Largest distance of a planned sample from the time-interpolated setpoints (0.5 mm: a
quarter of the 2 mm path budget, the rest is left to the arm's tracking)."""
ROBOT_PERIOD_S = 0.01
"""Sample period of the trajectory the robot side rebuilds (its control rate)."""
TAG_ROOM = proto.MAX_SEQ_DIGITS + 1
"""Bytes kept free in each chunk for the `<seq>#` tag."""
MAX_PLANS_PER_SENDER = 4
"""Plans kept per sender (uploaded, not yet run); the oldest is dropped first."""
MAX_SENDERS = 16
"""Senders with stored plans; the least recently used is dropped first."""

Setpoint = tuple[float, float, float, float]
"""(t_s, x_m, y_m, z_m), board frame."""


def setpoints(traj: ArmTrajectory, *, tolerance_m: float = PLAN_TOLERANCE_M) -> list[Setpoint]:
    """Keep the ends, the samples at magnet switches, and what time-interpolation needs."""
    t = field_array(traj.points, "t_s")[:, 0]
    xyz = field_array(traj.points, "x_m", "y_m", "z_m")
    n = len(t)
    if n == 0:
        return []
    anchors = sorted({0, n - 1, *(int(np.argmin(np.abs(t - e.t_s))) for e in traj.magnet_events)})
    keep = set(anchors)
    stack = list(itertools.pairwise(anchors))
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        s = (t[a + 1 : b] - t[a]) / (t[b] - t[a])
        interp = xyz[a] + s[:, None] * (xyz[b] - xyz[a])
        d = np.linalg.norm(xyz[a + 1 : b] - interp, axis=1)
        k = int(np.argmax(d))
        if d[k] > tolerance_m:
            mid = a + 1 + k
            keep.add(mid)
            stack += [(a, mid), (mid, b)]
    return [
        (float(t[i]), float(xyz[i, 0]), float(xyz[i, 1]), float(xyz[i, 2])) for i in sorted(keep)
    ]


def chunks(
    arm: ArmId, plan: int, traj: ArmTrajectory, *, tolerance_m: float = PLAN_TOLERANCE_M
) -> list[proto.PlanChunk]:
    """A trajectory as the `s` chunks of plan `plan`, each datagram within the size limit."""
    points = setpoints(traj, tolerance_m=tolerance_m)
    magnet = [(e.t_s, e.on) for e in traj.magnet_events]
    records: list[tuple[float, Setpoint | tuple[float, bool]]] = [(p[0], p) for p in points]
    records += [(m[0] + 1e-9, m) for m in magnet]  # a switch after the setpoint at its time
    records.sort(key=lambda r: r[0])
    head = len(f"s,{arm},{plan},{proto.MAX_PLAN_CHUNKS},{proto.MAX_PLAN_CHUNKS}")
    room = proto.MAX_COMMAND_BYTES - TAG_ROOM - head
    groups: list[tuple[list[Setpoint], list[tuple[float, bool]]]] = [([], [])]
    used = 0
    for _, rec in records:
        pts, mags = groups[-1]
        one = (
            proto.chunk_records((rec,), ()) if len(rec) == 4 else proto.chunk_records((), (rec,))
        )[0]
        if used + len(one) + 1 > room and (pts or mags):
            groups.append(([], []))
            pts, mags = groups[-1]
            used = 0
        if len(rec) == 4:
            pts.append(rec)
        else:
            mags.append(rec)
        used += len(one) + 1
    # Each chunk must hold a setpoint (the grammar wants one): a trailing magnet-only chunk
    # takes the last setpoint of its predecessor along.
    for i in range(1, len(groups)):
        if not groups[i][0]:
            groups[i][0].append(groups[i - 1][0][-1])
    if len(groups) > proto.MAX_PLAN_CHUNKS:
        raise Refused(
            "plan_too_long",
            f"{len(points)} setpoints need {len(groups)} chunks; at most {proto.MAX_PLAN_CHUNKS}",
        )
    return [
        proto.PlanChunk(
            arm=arm, plan=plan, index=i, count=len(groups), points=tuple(p), magnet=tuple(m)
        )
        for i, (p, m) in enumerate(groups)
    ]


class PlanStore:
    """The robot side's uploaded chunks, per sender, bounded in senders and plans."""

    def __init__(self) -> None:
        self._plans: OrderedDict[
            object, OrderedDict[tuple[str, int], dict[int, proto.PlanChunk]]
        ] = OrderedDict()

    def add(self, sender: object, chunk: proto.PlanChunk) -> None:
        """Store a chunk (a repeat replaces itself); Refused when it contradicts the plan."""
        plans = self._plans.setdefault(sender, OrderedDict())
        self._plans.move_to_end(sender)
        while len(self._plans) > MAX_SENDERS:
            self._plans.popitem(last=False)
        key = (chunk.arm, chunk.plan)
        parts = plans.setdefault(key, {})
        plans.move_to_end(key)
        while len(plans) > MAX_PLANS_PER_SENDER:
            plans.popitem(last=False)
        if parts and next(iter(parts.values())).count != chunk.count:
            raise Refused(
                "bad_plan",
                f"plan {chunk.plan} chunk {chunk.index} says "
                f"{chunk.count} chunks, an earlier one "
                f"{next(iter(parts.values())).count}",
            )
        parts[chunk.index] = chunk

    def take(
        self, sender: object, arm: ArmId, plan: int
    ) -> tuple[list[Setpoint], list[tuple[float, bool]]]:
        """The whole plan, removed from the store; Refused `unknown_plan` or
        `incomplete_plan`."""
        parts = self._plans.get(sender, OrderedDict()).get((arm, plan))
        if not parts:
            raise Refused("unknown_plan", f"no chunks of plan {plan} for arm {arm}")
        count = next(iter(parts.values())).count
        missing = [i for i in range(count) if i not in parts]
        if missing:
            raise Refused(
                "incomplete_plan",
                f"plan {plan} lacks chunk(s) {' '.join(map(str, missing[:8]))} of {count}",
            )
        del self._plans[sender][(arm, plan)]
        points: list[Setpoint] = []
        magnet: list[tuple[float, bool]] = []
        for i in range(count):
            for p in parts[i].points:
                if points and p[0] <= points[-1][0]:
                    if p == points[-1]:
                        continue  # the setpoint a magnet-only chunk carried along
                    raise Refused(
                        "bad_plan",
                        f"plan {plan} chunk {i}: setpoint time {p[0]:g} s does not increase",
                    )
                points.append(p)
            magnet += parts[i].magnet
        return points, magnet


def to_trajectory(
    arm: ArmId,
    points: list[Setpoint],
    magnet: list[tuple[float, bool]],
    *,
    geo: g.Geometry,
    period_s: float = ROBOT_PERIOD_S,
) -> ArmTrajectory:
    """Setpoints -> a fixed-rate trajectory interpolated linearly in time; Refused when the
    plan does not start at t = 0, or a magnet switch lies outside it."""
    if not points or points[0][0] != 0.0:
        raise Refused("bad_plan", "a plan's first setpoint is at t = 0")
    t = np.array([p[0] for p in points])
    xyz = np.array([p[1:] for p in points])
    end = float(t[-1])
    for ts, _ in magnet:
        if not 0.0 <= ts <= end + 1e-9:
            raise Refused("bad_plan", f"magnet switch at {ts:g} s is outside 0..{end:g} s")
    steps = max(1, int(np.ceil(end / period_s - 1e-9)))
    times = np.arange(steps + 1) * period_s if end > 0 else np.zeros(1)
    times[-1] = end
    samples = np.stack([np.interp(times, t, xyz[:, k]) for k in range(3)], axis=1)
    spec = geo.arms[arm]
    out = []
    for ts, (x, y, z) in zip(times, samples, strict=True):
        try:
            j = kin.inverse(spec, float(x), float(y), float(z))
        except kin.Unreachable as exc:
            raise Refused("outside_workspace", f"plan at {ts:.3f} s: {exc}") from None
        out.append(
            TrajectoryPoint(
                t_s=float(ts),
                x_m=float(x),
                y_m=float(y),
                z_m=float(z),
                shoulder_rad=j.shoulder_rad,
                elbow_rad=j.elbow_rad,
                quill_m=j.quill_m,
            )
        )
    return ArmTrajectory(
        arm=arm,
        sample_period_s=period_s,
        points=tuple(out),
        magnet_events=tuple(
            MagnetEvent(t_s=min(ts, end), on=on) for ts, on in sorted(magnet, key=lambda m: m[0])
        ),
    )
