"""The planner's pure core: PlanRequest -> actions -> seven-point paths -> checked trajectory.

Each pick/place is the paper's seven-point path (section VIII): rest -> above the piece ->
down to its top (stop, magnet on) -> up to carry height -> across -> down (stop, magnet off)
-> up -> rest. Chained actions go from one place straight to the next pick; only the last
returns to rest. "Above" points are at the action's carry height. A straight line whose xy
passes closer than `min_base_distance_m` to the shoulder axis (IK fails or the joints spin
too fast there: the SCARA folds up) is bent through a via point at `via_base_distance_m`.

Refusal codes (Refused): invalid_fen, illegal_move, bad_reserve, tray_full, unreachable,
joint_velocity, clearance, other_arm, trajectory; repositions and a capture's parts:
bad_request, bad_reposition, outside_workspace.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import chess
import numpy as np

from schemas.codec import records_from_columns
from schemas.messages import (
    ArmId,
    ArmTrajectory,
    MagnetEvent,
    MoveAnatomy,
    PickPlaceAction,
    PlanRequest,
    TrajectoryPoint,
)
from services.common import geometry
from services.common.chess_moves import PIECE_TYPE_NAMES, color_name, victim_gone
from services.common.kinematics import Joints
from services.common.physical_moves import space_xy
from services.common.refusal import Refused
from services.planner import safety
from services.planner.actions import (
    Standing,
    carry_height_m,
    parse_position,
    plan_actions,
    standing_piece,
    standing_pieces,
)
from services.planner.config import MotionLimits, PlannerConfig
from services.planner.trajectory import (
    Leg,
    Samples,
    Segment,
    Vec3,
    Waypoint,
    blend_stretch,
    positions,
    ruckig_segment,
    sample,
    time_segments,
    total_duration_s,
)


@dataclass(frozen=True, kw_only=True)
class Path:
    """Waypoints and what holds between them, before timing."""

    waypoints: tuple[Waypoint, ...]
    legs: tuple[Leg, ...]
    """legs[i]: from waypoints[i] to waypoints[i + 1]."""
    limits: tuple[MotionLimits, ...]
    """limits[i]: the nominal limits of legs[i]."""
    obstacle_sets: tuple[tuple[Standing, ...], ...]
    """Board states referred to by Leg.obstacle_set."""


@dataclass(frozen=True, kw_only=True)
class Plan:
    """A checked plan: the actions, the message for the robot, and what the checks saw."""

    actions: tuple[PickPlaceAction, ...]
    trajectory: ArmTrajectory
    path: Path
    segments: tuple[Segment, ...]
    samples: Samples
    motion_s: float
    """Duration including dwells."""
    clearance_vertical_m: float
    """Vertical gap at the tightest sample/obstacle pair (see safety.clearance_m)."""
    clearance_lateral_m: float
    """Lateral gap at that pair."""
    clearance_margin_m: float
    """The vertical margin that pair is held to (safety.Tightest.vertical_margin_m)."""
    other_arm_distance_m: float
    """Least planar distance to the resting arm."""
    slowdowns: dict[int, float]
    """Segments that were re-timed for joint speed: index -> limit scale factor."""


def _via_points(
    a: Vec3, b: Vec3, base: tuple[float, float], config: PlannerConfig, depth: int = 0
) -> list[Vec3]:
    """Via points that keep the straight xy line a-b away from the shoulder axis."""
    ax, ay, bx, by = a[0] - base[0], a[1] - base[1], b[0] - base[0], b[1] - base[1]
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    if length2 < 1e-12 or depth >= 3:
        return []
    t = -(ax * dx + ay * dy) / length2
    cx, cy = ax + t * dx, ay + t * dy
    d = math.hypot(cx, cy)
    # Only a line that dips toward the base between its ends needs bending; an end point that
    # is itself close to the base (squares d1/e1 for white) is where the arm must go anyway.
    if not 0.05 < t < 0.95 or d >= config.min_base_distance_m:
        return []
    if d < 1e-6:
        n = math.sqrt(length2)
        ux, uy = -dy / n, dx / n
    else:
        ux, uy = cx / d, cy / d
    via = (
        base[0] + ux * config.via_base_distance_m,
        base[1] + uy * config.via_base_distance_m,
        max(a[2], b[2]),
    )
    return [
        *_via_points(a, via, base, config, depth + 1),
        via,
        *_via_points(via, b, base, config, depth + 1),
    ]


def build_path(
    actions: Sequence[PickPlaceAction],
    arm: ArmId,
    standing: Sequence[Standing],
    config: PlannerConfig,
) -> Path:
    """The seven-point paths of the actions, chained, from rest to rest."""
    spec = config.geometry.arms[arm]
    path = _PathBuilder(
        config, spec.base_xy_m, [Waypoint(xyz_m=spec.rest_xyz_m, stop=True, kind="rest")]
    )
    occupancy = {o.space: o for o in standing}
    released: tuple[str, ...] = ()
    for k, act in enumerate(actions):
        path.pick_and_place(k, act, occupancy, released)
        released = (act.place_space,)
    path.go(
        Waypoint(xyz_m=spec.rest_xyz_m, stop=True, kind="rest"),
        Leg(
            carrying=None,
            action_index=-1,
            exclude_space=None,
            obstacle_set=len(path.sets) - 1,
            near_spaces=released,
        ),
        config.free,
    )
    return Path(
        waypoints=tuple(path.waypoints),
        legs=tuple(path.legs),
        limits=tuple(path.limits),
        obstacle_sets=tuple(path.sets),
    )


@dataclass
class _PathBuilder:
    """A path being built: its waypoints, each one's leg and limits, the obstacle sets."""

    config: PlannerConfig
    base_xy_m: tuple[float, float]
    waypoints: list[Waypoint]
    legs: list[Leg] = field(default_factory=list)
    limits: list[MotionLimits] = field(default_factory=list)
    sets: list[tuple[Standing, ...]] = field(default_factory=list)

    def go(self, point: Waypoint, leg: Leg, lim: MotionLimits, *, straight: bool = False) -> None:
        """Add `point`; unless `straight`, through the via points the line to it needs."""
        if not straight:
            last = self.waypoints[-1].xyz_m
            for via in _via_points(last, point.xyz_m, self.base_xy_m, self.config):
                self.waypoints.append(Waypoint(xyz_m=via, stop=False, kind="via"))
                self.legs.append(leg)
                self.limits.append(lim)
        self.waypoints.append(point)
        self.legs.append(leg)
        self.limits.append(lim)

    def pick_and_place(
        self,
        k: int,
        act: PickPlaceAction,
        occupancy: dict[str, Standing],
        released: tuple[str, ...],
    ) -> None:
        """Action `k`'s seven-point path (less the rests); books the piece's move in
        `occupancy`. `released` is the space the previous action let go of."""
        config, geo = self.config, self.config.geometry
        post = config.post_switch_dwell_s
        grip_pre, release_pre = config.pre_grip_dwell_s, config.pre_release_dwell_s
        self.sets.append(tuple(occupancy.values()))
        before = len(self.sets) - 1
        px, py = (
            (act.pick_xy_m[0], act.pick_xy_m[1])
            if act.pick_xy_m
            else (space_xy(act.pick_space, geo))
        )
        qx, qy = space_xy(act.place_space, geo)
        above_pick = Waypoint(xyz_m=(px, py, act.carry_height_m), stop=False, kind="above")
        above_place = Waypoint(xyz_m=(qx, qy, act.carry_height_m), stop=False, kind="above")
        empty = Leg(
            carrying=None,
            action_index=k,
            exclude_space=None,
            obstacle_set=before,
            near_spaces=(*released, act.pick_space),
        )
        to_grip = Leg(
            carrying=None, action_index=k, exclude_space=act.pick_space, obstacle_set=before
        )
        held = Leg(
            carrying=act.piece, action_index=k, exclude_space=act.pick_space, obstacle_set=before
        )
        self.go(above_pick, empty, config.free)
        grip = _magnet_point(px, py, act.grip_height_m, pre_s=grip_pre, post_s=post, on=True)
        self.go(grip, to_grip, config.free, straight=True)
        self.go(above_pick, held, config.carrying, straight=True)
        self.go(above_place, held, config.carrying)
        release = _magnet_point(qx, qy, act.grip_height_m, pre_s=release_pre, post_s=post, on=False)
        self.go(release, held, config.carrying, straight=True)
        occupancy.pop(act.pick_space, None)
        occupancy[act.place_space] = standing_piece(act.place_space, qx, qy, act.piece, geo)
        self.sets.append(tuple(occupancy.values()))
        leave = Leg(
            carrying=None,
            action_index=k,
            exclude_space=act.place_space,
            obstacle_set=len(self.sets) - 1,
        )
        self.go(above_place, leave, config.free, straight=True)


def _magnet_point(
    x: float, y: float, z: float, *, pre_s: float, post_s: float, on: bool
) -> Waypoint:
    """A stop at grip height where the magnet switches `on` (or off) after `pre_s`, the arm
    staying `post_s` more."""
    return Waypoint(
        xyz_m=(x, y, z),
        stop=True,
        kind="grip",
        dwell_s=pre_s + post_s,
        magnet_on=on,
        switch_after_s=pre_s,
    )


def _stretch_is_clear(segments: Sequence[Segment], path: Path, config: PlannerConfig) -> bool:
    """The clearance check of the whole plan, on one stretch's samples only (no IK)."""
    dt = config.sample_period_s
    # The plan's own sample times (multiples of dt) inside the stretch, and both its ends.
    t0 = segments[0].start_time_s
    end = segments[-1].start_time_s + segments[-1].duration_s
    grid = np.arange(math.ceil(t0 / dt - 1e-9), math.floor(end / dt + 1e-9) + 1) * dt
    times = np.asarray(np.concatenate(([t0], grid, [end])), dtype=np.float64)
    starts = np.array([s.start_time_s for s in segments])
    index = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(segments) - 1)
    xyz = positions(segments, times, index)
    probe = Samples(
        period_s=dt,
        t_s=times,
        xyz_m=xyz,
        joints=np.zeros_like(xyz),
        segment=index.astype(np.int64),
        magnet_events=(),
    )
    worst = safety.clearance_m(probe, segments, path.obstacle_sets, config)
    return not worst.conflict(config.lateral_clearance_m)


def _end_s(segments: Sequence[Segment]) -> float:
    return segments[-1].start_time_s + segments[-1].duration_s


def _best_blend(
    path: Path,
    i: int,
    j: int,
    limits: Sequence[MotionLimits],
    start_s: float,
    config: PlannerConfig,
) -> list[Segment] | None:
    """The quickest blend of the stretch from stop i to stop j that keeps the clearance
    margins on every sample, over the tops (config.blend_lifts_m above the higher end, and
    the path's own) and config.blend_fractions; None when none does or the stretch cannot
    blend.

    Candidates are checked quickest first. A lower top and more overlap only bring the
    xy motion closer to the pieces, so once (top, fraction) fails, every candidate with a
    top and a fraction no higher is skipped unchecked: a few checks per stretch."""
    wps = path.waypoints[i : j + 1]
    lowest = MotionLimits(
        max_velocity_m_s=min(m.max_velocity_m_s for m in limits),
        max_acceleration_m_s2=min(m.max_acceleration_m_s2 for m in limits),
        max_jerk_m_s3=min(m.max_jerk_m_s3 for m in limits),
    )
    ends = max(wps[0].xyz_m[2], wps[-1].xyz_m[2])
    highest = max(w.xyz_m[2] for w in wps)
    tops: list[float | None] = [
        ends + dz for dz in sorted(config.blend_lifts_m) if ends + dz < highest
    ]
    tops.append(None)  # the path's own top: the highest
    candidates: list[tuple[float, int, int, list[Segment]]] = []
    for ti, top in enumerate(tops):
        for fi, fraction in enumerate(sorted(config.blend_fractions)):
            blended = blend_stretch(
                wps,
                path.legs[i:j],
                lowest,
                fraction,
                start_s=start_s,
                first_leg=i,
                top_z_m=top,
                min_vertical_m=config.blend_min_vertical_m,
            )
            if blended is None:
                return None
            candidates.append((_end_s(blended), ti, fi, blended))
    candidates.sort(key=lambda c: c[0])
    failed: list[tuple[int, int]] = []
    for _, ti, fi, blended in candidates:
        if any(ti <= tf and fi <= ff for tf, ff in failed):
            continue
        if _stretch_is_clear(blended, path, config):
            return _tighten_one_end(blended, path, ti, fi, tops, lowest, start_s, i, j, config)
        failed.append((ti, fi))
    return None


def _tighten_one_end(
    found: list[Segment],
    path: Path,
    ti: int,
    fi: int,
    tops: Sequence[float | None],
    limits: MotionLimits,
    start_s: float,
    i: int,
    j: int,
    config: PlannerConfig,
) -> list[Segment]:
    """The chosen blend uses one fraction at both ends; often only one end needs it. Try
    more overlap at the lowering end, then at the lifting end (bisection over the smaller
    fractions: a few checks each)."""
    fractions = sorted(config.blend_fractions)
    start_f, end_f = fi, fi
    for side in ("end", "start"):
        lo, hi = 0, fi
        while lo < hi:
            mid = (lo + hi) // 2
            s_f, e_f = (start_f, mid) if side == "end" else (mid, end_f)
            trial = blend_stretch(
                path.waypoints[i : j + 1],
                path.legs[i:j],
                limits,
                fractions[s_f],
                start_s=start_s,
                first_leg=i,
                top_z_m=tops[ti],
                min_vertical_m=config.blend_min_vertical_m,
                end_fraction=fractions[e_f],
            )
            if trial is not None and _stretch_is_clear(trial, path, config):
                hi, found = mid, trial
            else:
                lo = mid + 1
        if side == "end":
            end_f = hi
        else:
            start_f = hi
    return found


def time_path(path: Path, limits: Sequence[MotionLimits], config: PlannerConfig) -> list[Segment]:
    """Segments for the whole path: each stretch between full stops blended (_best_blend)
    or, where it cannot be, point to point."""
    wps = path.waypoints
    segments: list[Segment] = []
    t = 0.0
    i = 0
    while i < len(wps) - 1:
        j = next(k for k in range(i + 1, len(wps)) if wps[k].stop or k == len(wps) - 1)
        chosen = _best_blend(path, i, j, limits[i:j], t, config)
        if chosen is None:
            chosen = time_segments(
                wps[i : j + 1], path.legs[i:j], limits[i:j], config, start_s=t, first_leg=i
            )
        segments.extend(chosen)
        last = chosen[-1]
        t = last.start_time_s + last.duration_s + last.end.dwell_s
        i = j
    return segments


def _to_message(arm: ArmId, samples: Samples) -> ArmTrajectory:
    # From the sample arrays directly (thousands of points: a constructor call each was a
    # tenth of a quiet move's planning), and the reply is encoded from the same columns.
    points = records_from_columns(
        TrajectoryPoint,
        {
            "t_s": samples.t_s,
            "x_m": samples.xyz_m[:, 0],
            "y_m": samples.xyz_m[:, 1],
            "z_m": samples.xyz_m[:, 2],
            "shoulder_rad": samples.joints[:, 0],
            "elbow_rad": samples.joints[:, 1],
            "quill_m": samples.joints[:, 2],
        },
    )
    events = tuple(MagnetEvent(t_s=t, on=on) for t, on in samples.magnet_events)
    return ArmTrajectory(
        arm=arm, sample_period_s=samples.period_s, points=points, magnet_events=events
    )


def straight_move(
    arm: ArmId, start: Vec3, end: Vec3, limits: MotionLimits, config: PlannerConfig
) -> ArmTrajectory:
    """A straight rest-to-rest move of the tip (a robot's own point move, UDP `a`), re-timed
    slower (config.velocity_retry_factor, config.velocity_retries times) while a joint would
    be too fast; Refused `unreachable` (a sample out of reach) or `joint_velocity`."""
    spec = config.geometry.arms[arm]
    points = [Waypoint(xyz_m=start, stop=True, kind="rest"), Waypoint(xyz_m=end, stop=True)]
    leg = Leg(carrying=None, action_index=-1, exclude_space=None, obstacle_set=0)
    ratio = 1.0
    for _ in range(config.velocity_retries + 1):
        samples = sample(time_segments(points, [leg], [limits], config), spec, config)
        too_fast = safety.joint_velocity_violations(spec, samples)
        if not too_fast:
            return _to_message(arm, samples)
        ratio = max(too_fast.values())
        limits = limits.scaled(min(config.velocity_retry_factor, 1.0 / ratio))
    raise Refused(
        "joint_velocity",
        f"arm {arm}: the straight line to {end} still needs "
        f"{ratio:.2f}x the joint speed limit after {config.velocity_retries} "
        "slow-downs (it passes too near the shoulder)",
    )


def build_plan(
    actions: Sequence[PickPlaceAction],
    arm: ArmId,
    standing: Sequence[Standing],
    config: PlannerConfig,
    *,
    other_joints: Joints | None = None,
) -> Plan:
    """Time, sample and check the actions' path; Refused names the first failed check.
    `other_joints`: where the other arm stands still (None: at rest; else halted mid-board).

    Joint speeds above the ArmSpec limits re-time the offending segments with lower limits
    (config.velocity_retry_factor, at most config.velocity_retries times) before refusing.
    """
    spec = config.geometry.arms[arm]
    other = config.geometry.arms["b" if arm == "w" else "w"]
    path = build_path(actions, arm, standing, config)
    segments, samples, factors = _time_within_joint_speeds(path, spec, config)
    safety.check_above_board(samples)
    safety.check_joint_limits(spec, samples)
    excess = safety.cartesian_limit_excess(samples, segments)
    if excess is not None:
        raise Refused("trajectory", f"sampled trajectory exceeds a Cartesian limit: {excess}")
    try:
        safety.check_clearance(samples, segments, path.obstacle_sets, config)
    except Refused:
        if not config.blend_fractions:
            raise
        # Blends were checked stretch by stretch; should the whole plan still come too
        # close, today's point-to-point path is planned instead.
        return build_plan(
            actions, arm, standing, replace(config, blend_fractions=()), other_joints=other_joints
        )
    safety.check_other_arm(spec, other, samples, config, other_joints)
    tightest = safety.clearance_m(samples, segments, path.obstacle_sets, config)
    other_d, _ = safety.other_arm_distance_m(spec, other, samples, other_joints)
    return Plan(
        actions=tuple(actions),
        trajectory=_to_message(arm, samples),
        path=path,
        segments=tuple(segments),
        samples=samples,
        motion_s=total_duration_s(segments),
        clearance_vertical_m=tightest.vertical_m,
        clearance_lateral_m=tightest.lateral_m,
        clearance_margin_m=tightest.vertical_margin_m,
        other_arm_distance_m=other_d,
        slowdowns={i: f for i, f in enumerate(factors) if f != 1.0},
    )


def _time_within_joint_speeds(
    path: Path, spec: geometry.ArmSpec, config: PlannerConfig
) -> tuple[list[Segment], Samples, list[float]]:
    """The path timed and sampled, its legs slowed (each leg's factor returned) until no
    joint is too fast; Refused `joint_velocity` when the retries run out."""
    factors = [1.0] * len(path.legs)
    for attempt in range(config.velocity_retries + 1):
        limits = [
            lim.scaled(f) if f != 1.0 else lim for lim, f in zip(path.limits, factors, strict=True)
        ]
        segments = time_path(path, limits, config)
        samples = sample(segments, spec, config)
        too_fast = safety.joint_velocity_violations(spec, samples)
        if not too_fast:
            break
        if attempt == config.velocity_retries:
            worst = max(too_fast, key=lambda i: too_fast[i])
            raise Refused(
                "joint_velocity",
                f"segment {worst} ({segments[worst].start.kind} "
                f"-> {segments[worst].end.kind}) still needs "
                f"{too_fast[worst]:.2f}x the joint speed limit after "
                f"{attempt} slow-downs",
            )
        for i, ratio in too_fast.items():
            factors[segments[i].leg_index] *= min(config.velocity_retry_factor, 1.0 / ratio)
    return segments, samples, factors


def plan_move(
    request: PlanRequest, config: PlannerConfig, *, clock: Callable[[], float] = time.perf_counter
) -> tuple[Plan, float]:
    """Plan a request; returns the plan and the wall milliseconds it took (clock injected)."""
    started = clock()
    if not request.move_uci:
        board, by, fixes = reposition_actions(request, config)
        plan = build_plan(
            fixes, by, standing_pieces(board, by, request.discard_slot, config.geometry), config
        )
        return plan, (clock() - started) * 1000.0
    if request.repositions:
        raise Refused(
            "bad_request", "repositions go in a request of their own (with an empty move_uci)"
        )
    board, _, facts = parse_position(request.fen, request.move_uci)
    arm: ArmId = geometry.arm_of(facts.color)
    actions = plan_actions(
        board,
        facts,
        discard_slot=request.discard_slot,
        reserve_piece=request.reserve_piece,
        config=config,
    )
    actions, board, slots_used = move_part(request, facts, board, actions, config)
    others = standing_pieces(board, arm, slots_used, config.geometry)
    plan = build_plan(actions, arm, others, config)
    return plan, (clock() - started) * 1000.0


def move_part(
    request: PlanRequest,
    facts: MoveAnatomy,
    board: chess.Board,
    actions: list[PickPlaceAction],
    config: PlannerConfig,
) -> tuple[list[PickPlaceAction], chess.Board, int]:
    """The actions of the part of the move the request asks for, the board they move in and
    the tray slots taken before them. A capture's victim is always its first carry (to the
    tray); `rest` plans what follows in the position with the victim gone and its slot taken.
    Refused bad_request for a part of a move that captures nothing, or a victim point off the
    board's squares."""
    if request.victim_xy_m is not None and request.part != "victim":
        raise Refused("bad_request", "victim_xy_m goes only with part 'victim'")
    if request.part == "whole":
        return actions, board, request.discard_slot
    if facts.captured_square is None:
        raise Refused(
            "bad_request", f"{facts.uci} captures nothing: it has no part {request.part!r}"
        )
    victim, without = victim_gone(board, chess.Move.from_uci(facts.uci))
    if request.part == "rest":
        return actions[1:], without, request.discard_slot + 1
    take = actions[0]
    if request.victim_xy_m is not None:
        x, y = request.victim_xy_m[:2]
        _on_squares(x, y, config, f"the victim of {facts.uci} on {victim}")
        take = replace(take, pick_xy_m=(x, y))
    return [take], board, request.discard_slot


def _on_squares(x: float, y: float, config: PlannerConfig, what: str) -> None:
    """Refused outside_workspace for a measured pick point off the board's squares."""
    half = config.geometry.half_board_m
    if not (abs(x) < half and abs(y) < half):
        raise Refused(
            "outside_workspace", f"{what}: ({x:.3f}, {y:.3f}) m is off the board's squares"
        )


def reposition_actions(
    request: PlanRequest, config: PlannerConfig
) -> tuple[chess.Board, ArmId, list[PickPlaceAction]]:
    """A repositions-only request as actions: each picks its piece where it was measured and
    puts it on its square's centre. Refused names a bad square or a point off the board."""
    try:
        board = chess.Board(request.fen)
    except ValueError as exc:
        raise Refused("invalid_fen", f"bad FEN {request.fen!r}: {exc}") from None
    if not request.repositions:
        raise Refused("bad_request", "no move_uci and no repositions: nothing to plan")
    arm: ArmId = request.arm or geometry.arm_of(color_name(board.turn))
    actions: list[PickPlaceAction] = []
    for r in request.repositions:
        if not geometry.is_square(r.square):
            raise Refused("bad_reposition", f"reposition to {r.square!r}: not a square")
        piece = board.piece_at(chess.parse_square(r.square))
        if piece is None:
            raise Refused(
                "bad_reposition", f"reposition to {r.square}: the position has no piece there"
            )
        _on_squares(r.x_m, r.y_m, config, f"reposition of the piece of {r.square}")
        kind = PIECE_TYPE_NAMES[piece.piece_type]
        color = color_name(piece.color)
        actions.append(
            PickPlaceAction(
                piece=kind,
                color=color,
                pick_space=r.square,
                place_space=r.square,
                grip_height_m=config.geometry.pieces[kind].height_m,
                carry_height_m=carry_height_m(board, kind, config),
                pick_xy_m=(r.x_m, r.y_m),
            )
        )
    return board, arm, actions


def _double_integrator_s(distance_m: float, limits: MotionLimits) -> float:
    """Least time to cover a distance from rest to rest with only the speed and acceleration
    limits (jerk ignored, so never more than the jerk-limited time)."""
    d, v, a = abs(distance_m), limits.max_velocity_m_s, limits.max_acceleration_m_s2
    return 2.0 * math.sqrt(d / a) if d <= v * v / a else d / v + v / a


def _from_rest_s(distance_m: float, limits: MotionLimits) -> float:
    """Least time to cover a distance starting from rest, ending at any speed: full jerk up
    to full acceleration, then full acceleration (the speed limit ignored, so never more than
    any profile that keeps it); by symmetry also the least time to cover it ending at rest."""
    d, a, j = abs(distance_m), limits.max_acceleration_m_s2, limits.max_jerk_m_s3
    t1 = a / j
    p1, v1 = j * t1**3 / 6.0, a * t1 / 2.0
    if d <= p1:
        return float((6.0 * d / j) ** (1.0 / 3.0))
    rest = d - p1
    return t1 + (-v1 + math.sqrt(v1 * v1 + 2.0 * a * rest)) / a


def lower_bound_motion_s(path: Path, config: PlannerConfig) -> float:
    """A time no plan through these stops can beat, at these limits and under the planner's
    own rules: per stretch between full stops, the largest of (a) the x and y time-optimal
    rest-to-rest times (ruckig, jerk included), plus, at each grip or release end, the least
    time z takes to cover config.blend_min_vertical_m from or to rest there (no sideways
    motion before or after that), and (b) the z time to lift and lower again: up from the
    lower end to at least the higher end plus the least lift the planner uses
    (min(config.blend_lifts_m), or the path's top when it is lower) and down to the other end,
    each from rest to rest with the speed and acceleration limits only. Plus the dwells. Each
    stretch with its lowest limits."""
    total = 0.0
    start = 0
    wps = path.waypoints
    lift = min(config.blend_lifts_m, default=0.0)
    for i in range(1, len(wps)):
        if not wps[i].stop:
            continue
        lims = path.limits[start:i]
        lowest = MotionLimits(
            max_velocity_m_s=min(m.max_velocity_m_s for m in lims),
            max_acceleration_m_s2=min(m.max_acceleration_m_s2 for m in lims),
            max_jerk_m_s3=min(m.max_jerk_m_s3 for m in lims),
        )
        a, b = wps[start].xyz_m, wps[i].xyz_m
        traj = ruckig_segment(a, b, lowest)
        xy = max(traj.independent_min_durations[:2])
        top = min(max(a[2], b[2]) + lift, max(w.xyz_m[2] for w in wps[start : i + 1]))
        if xy > 0.0:
            for end in (wps[start], wps[i]):
                if end.kind == "grip":
                    stub = min(config.blend_min_vertical_m, max(top - end.xyz_m[2], 0.0))
                    xy += _from_rest_s(stub, lowest)
        z = _double_integrator_s(top - a[2], lowest) + _double_integrator_s(top - b[2], lowest)
        total += max(xy, z) + wps[i].dwell_s
        start = i
    return total
