"""Planned trajectories: limits by finite differences, joints, stops, magnet timing, checks."""

from __future__ import annotations

import argparse
import dataclasses
import math
import random

import numpy as np
import pytest

from schemas.messages import ArmTrajectory, PlanRequest
from services.common import geometry
from services.common.kinematics import Joints, forward
from services.common.physical_moves import space_xy
from services.common.refusal import Refused
from services.conductor.game import Game
from services.planner import safety
from services.planner.__main__ import add_config_arguments, config_from_args
from services.planner.actions import (
    parse_position,
    plan_actions,
    standing_piece,
    standing_pieces,
)
from services.planner.config import PlannerConfig
from services.planner.core import _from_rest_s, build_plan, lower_bound_motion_s, plan_move
from services.planner.examples import CASES, CONFIG, planned
from services.planner.trajectory import (
    Leg,
    Samples,
    Segment,
    Waypoint,
    _rest_to_rest,
    finite_differences,
)

TOL = 0.02  # relative slack on finite-difference estimates


@pytest.mark.parametrize("name", sorted(CASES))
def test_no_sample_exceeds_a_limit(name: str) -> None:
    plan = planned(name)
    traj = plan.trajectory
    xyz = np.array([(p.x_m, p.y_m, p.z_m) for p in traj.points])
    joints = np.array([(p.shoulder_rad, p.elbow_rad, p.quill_m) for p in traj.points])
    dt = traj.sample_period_s
    # Cartesian, from the message's samples, against the loosest limit (free motion) ...
    v, a, j = finite_differences(xyz, dt)
    free = CONFIG.free
    assert np.abs(v).max() <= free.max_velocity_m_s * (1 + TOL)
    assert np.abs(a).max() <= free.max_acceleration_m_s2 * (1 + TOL)
    assert np.abs(j).max() <= free.max_jerk_m_s3 * (1 + TOL) + 1e-6
    # ... and while carrying, against the carrying limits (samples strictly inside legs
    # with the magnet on).
    carrying = np.array(
        [plan.segments[int(s)].leg.carrying is not None for s in plan.samples.segment]
    )
    inside = carrying[:-3] & carrying[1:-2] & carrying[2:-1] & carrying[3:]
    c = CONFIG.carrying
    assert np.abs(v[:-2][inside]).max() <= c.max_velocity_m_s * (1 + TOL)
    assert np.abs(a[:-1][inside]).max() <= c.max_acceleration_m_s2 * (1 + TOL)
    assert np.abs(j[inside]).max() <= c.max_jerk_m_s3 * (1 + TOL) + 1e-6
    # Joint ranges and speeds.
    spec = geometry.ARMS[traj.arm]
    for col, (lo, hi) in enumerate(
        (spec.shoulder_range_rad, spec.elbow_range_rad, spec.quill_range_m)
    ):
        assert lo - 1e-9 <= joints[:, col].min() and joints[:, col].max() <= hi + 1e-9
    speeds = np.abs(np.diff(joints, axis=0)) / dt
    assert speeds[:, 0].max() <= spec.shoulder_max_velocity_rad_s * (1 + TOL)
    assert speeds[:, 1].max() <= spec.elbow_max_velocity_rad_s * (1 + TOL)
    assert speeds[:, 2].max() <= spec.quill_max_velocity_m_s * (1 + TOL)
    # Joints and Cartesian agree (FK of the joints is the tip), and z stays on/above the board.
    for p in traj.points[:: max(1, len(traj.points) // 50)]:
        tip = forward(spec, Joints(p.shoulder_rad, p.elbow_rad, p.quill_m))
        assert tip == pytest.approx((p.x_m, p.y_m, p.z_m), abs=1e-9)
    assert xyz[:, 2].min() >= 0.0


@pytest.mark.parametrize("name", sorted(CASES))
def test_rest_to_rest_with_magnet_at_standstill(name: str) -> None:
    plan = planned(name)
    traj: ArmTrajectory = plan.trajectory
    spec = geometry.ARMS[traj.arm]
    first, last = traj.points[0], traj.points[-1]
    assert (first.x_m, first.y_m, first.z_m) == pytest.approx(spec.rest_xyz_m, abs=1e-9)
    assert (last.x_m, last.y_m, last.z_m) == pytest.approx(spec.rest_xyz_m, abs=1e-9)
    ts = np.array([p.t_s for p in traj.points])
    assert np.allclose(np.diff(ts), traj.sample_period_s)
    xyz = np.array([(p.x_m, p.y_m, p.z_m) for p in traj.points])
    events = traj.magnet_events
    assert [e.on for e in events] == [True, False] * len(plan.actions)
    for k, action in enumerate(plan.actions):
        for event, space in (
            (events[2 * k], action.pick_space),
            (events[2 * k + 1], action.place_space),
        ):
            x, y = space_xy(space)
            # Tip on the piece's top, and stopped for the dwell around the switch: from the
            # pre-switch standstill (none before a grip) to the end of the post-switch one.
            pre = CONFIG.pre_grip_dwell_s if event.on else CONFIG.pre_release_dwell_s
            dt = traj.sample_period_s
            lo = math.ceil((event.t_s - pre) / dt - 1e-9)
            hi = math.floor((event.t_s + CONFIG.post_switch_dwell_s) / dt + 1e-9)
            assert hi - lo >= math.floor(CONFIG.post_switch_dwell_s / dt) - 1
            window = xyz[lo : hi + 1]
            assert np.allclose(window, (x, y, action.grip_height_m), atol=1e-6)
    # Chained actions never pass the rest pose in between.
    rest = np.array(spec.rest_xyz_m)
    at_rest = np.nonzero(np.linalg.norm(xyz - rest, axis=1) < 1e-3)[0]
    t_first_on, t_last_off = events[0].t_s, events[-1].t_s
    assert not np.any((ts[at_rest] > t_first_on) & (ts[at_rest] < t_last_off))


def test_message_size_is_reasonable() -> None:
    assert len(planned("capture_promotion").trajectory.to_json()) < 2_000_000


def test_clearance_refuses_a_too_low_carry_height() -> None:
    req = CASES["castle_w_queen"]  # the rook crosses the king standing on c1
    board, _, facts = parse_position(req.fen, req.move_uci)
    acts = plan_actions(board, facts, discard_slot=0, reserve_piece=None, config=CONFIG)
    standing = standing_pieces(board, "w", 0)
    build_plan(acts, "w", standing, CONFIG)  # as planned: fine
    low = [dataclasses.replace(a, carry_height_m=a.carry_height_m - 0.03) for a in acts]
    with pytest.raises(Refused) as info:
        build_plan(low, "w", standing, CONFIG)
    assert info.value.code == "clearance"


def test_clearance_margin_holds_in_every_plan() -> None:
    for name in CASES:
        plan = planned(name)
        assert plan.clearance_margin_m in (CONFIG.clearance_m, CONFIG.near_clearance_m)
        assert (
            plan.clearance_vertical_m >= plan.clearance_margin_m - 1e-6
            or plan.clearance_lateral_m >= CONFIG.lateral_clearance_m - 1e-6
        ), name
        assert plan.other_arm_distance_m >= CONFIG.other_arm_margin_m, name


def test_unreachable_point_is_refused() -> None:
    # A reachable move but the arm cannot reach the far side: shorten the quill range via a
    # carry height above it (the quill tops out at 0.26 m).
    req = CASES["quiet"]
    board, _, facts = parse_position(req.fen, req.move_uci)
    acts = plan_actions(board, facts, discard_slot=0, reserve_piece=None, config=CONFIG)
    high = [dataclasses.replace(a, carry_height_m=0.3) for a in acts]
    point_to_point = dataclasses.replace(CONFIG, blend_fractions=())
    with pytest.raises(Refused) as info:
        build_plan(high, "w", standing_pieces(board, "w", 0), point_to_point)
    assert info.value.code == "unreachable"
    # Blending may carry lower than the carry height where nothing is crossed (e2e4 crosses
    # nothing), never higher: so it stays in reach here.
    plan = build_plan(high, "w", standing_pieces(board, "w", 0), CONFIG)
    assert plan.samples.xyz_m[:, 2].max() < 0.26


def test_blending_beats_passing_through_beats_stopping_and_all_respect_the_bound() -> None:
    point_to_point = dataclasses.replace(CONFIG, blend_fractions=())
    stop_cfg = dataclasses.replace(point_to_point, pass_through=False)
    for name in ("quiet", "capture"):
        blended = planned(name)
        passing, _ = plan_move(CASES[name], point_to_point)
        slow, _ = plan_move(CASES[name], stop_cfg)
        bound = lower_bound_motion_s(blended.path, CONFIG)
        assert bound <= blended.motion_s < passing.motion_s < slow.motion_s
        assert any(s.trajectory.__class__.__name__ == "_Window" for s in blended.segments)


def test_via_point_keeps_the_line_away_from_the_base() -> None:
    # Rest (0.34, -0.27) -> a1 runs within 0.137 m of white's shoulder, where IK fails.
    req = PlanRequest(fen="4k3/8/8/8/8/8/8/R3K3 w - - 0 1", move_uci="a1b1", discard_slot=0)
    plan, _ = plan_move(req, CONFIG)
    assert any(w.kind == "via" for w in plan.path.waypoints)
    base = np.array(geometry.ARMS["w"].base_xy_m)
    assert np.linalg.norm(plan.samples.xyz_m[:, :2] - base, axis=1).min() > 0.137


def test_vectorized_ik_matches_the_scalar_one() -> None:
    from services.common import kinematics as kin

    spec = geometry.ARMS["b"]
    rng = np.random.default_rng(3)
    xyz = np.column_stack(
        [rng.uniform(-0.2, 0.2, 500), rng.uniform(-0.2, 0.2, 500), rng.uniform(0.0, 0.2, 500)]
    )
    many = kin.inverse_many(spec, xyz)
    one = [kin.inverse(spec, *map(float, p)) for p in xyz]
    assert np.allclose(many, [(j.shoulder_rad, j.elbow_rad, j.quill_m) for j in one], atol=1e-12)
    xyz[7, 2] = 0.5
    with pytest.raises(kin.Unreachable, match="above the quill's reach"):
        kin.inverse_many(spec, xyz)


def _hover(z_m: float, over: str, near: tuple[str, ...]) -> tuple[Samples, list[Segment]]:
    """One sample of the empty magnet at z_m above the centre of `over`, on a leg whose
    near_spaces are `near`."""
    x, y = space_xy(over)
    leg = Leg(carrying=None, action_index=0, exclude_space=None, obstacle_set=0, near_spaces=near)
    point = Waypoint(xyz_m=(x, y, z_m), stop=True)
    seg = Segment(start=point, end=point, leg=leg, limits=CONFIG.free)
    xyz = np.array([[x, y, z_m]])
    return Samples(
        period_s=CONFIG.sample_period_s,
        t_s=np.zeros(1),
        xyz_m=xyz,
        joints=np.zeros((1, 3)),
        segment=np.zeros(1, dtype=np.int64),
        magnet_events=(),
    ), [seg]


def test_near_piece_is_held_to_the_smaller_margin_and_others_are_not() -> None:
    board = [standing_piece(s, *space_xy(s), "pawn", geometry.PAPER) for s in ("d2", "e2")]
    top = geometry.PIECES["pawn"].height_m
    between = (CONFIG.near_clearance_m + CONFIG.clearance_m) / 2
    samples, segs = _hover(top + between, "e2", ("e2",))
    safety.check_clearance(samples, segs, [board], CONFIG)  # above the piece it goes down to
    samples, segs = _hover(top + between, "d2", ("e2",))
    with pytest.raises(Refused) as info:
        safety.check_clearance(samples, segs, [board], CONFIG)  # above a neighbour
    assert info.value.code == "clearance" and "d2" in info.value.message
    samples, segs = _hover(top + CONFIG.near_clearance_m / 2, "e2", ("e2",))
    with pytest.raises(Refused) as info:
        safety.check_clearance(samples, segs, [board], CONFIG)  # too low even for that one
    assert "e2" in info.value.message


def test_sideways_motion_near_the_grip_keeps_the_near_margin() -> None:
    """The empty magnet ends its sideways approach lower above the piece it grips than the
    full clearance (the quicker path), never lower than near_clearance_m; with the full
    clearance for it too (the old path) it ends higher and the move takes longer."""

    def lowest_sideways(config: PlannerConfig) -> tuple[float, float]:
        plan, _ = plan_move(CASES["quiet"], config)
        xyz = plan.samples.xyz_m
        x, y = space_xy(plan.actions[0].pick_space)
        top = plan.actions[0].grip_height_m
        grip = round(plan.trajectory.magnet_events[0].t_s / plan.samples.period_s)
        # Samples from which the tip still moves sideways, within 3 cm of the piece's axis.
        moving = np.hypot(*np.diff(xyz[: grip + 1, :2], axis=0).T) > 1e-9
        near = np.hypot(xyz[:grip, 0] - x, xyz[:grip, 1] - y) < 0.03
        return float(np.min(xyz[:grip, 2][moving & near]) - top), plan.motion_s

    low, quick = lowest_sideways(CONFIG)
    old_low, slow = lowest_sideways(
        dataclasses.replace(CONFIG, near_clearance_m=CONFIG.clearance_m)
    )
    assert CONFIG.near_clearance_m - 1e-6 <= low < CONFIG.clearance_m - 1e-3
    assert old_low >= CONFIG.clearance_m - 1e-6
    assert quick < slow


def test_dwell_flags_reach_the_plan() -> None:
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    config = config_from_args(
        parser.parse_args(["--post-switch-dwell", "0.25", "--pre-grip-dwell", "0.0"])
    )
    assert (config.post_switch_dwell_s, config.pre_grip_dwell_s) == (0.25, 0.0)
    plan, _ = plan_move(CASES["quiet"], config)
    base, _ = plan_move(CASES["quiet"], CONFIG)
    stops = 2 * (0.25 - CONFIG.post_switch_dwell_s) - CONFIG.pre_grip_dwell_s
    assert plan.motion_s == pytest.approx(base.motion_s + stops, abs=1e-9)


@pytest.mark.parametrize("distance_m", [0.001, 0.005, 0.02, 0.2])
def test_from_rest_time_never_exceeds_a_real_profile(distance_m: float) -> None:
    """The bound's stub time: no jerk-limited profile from rest covers the distance sooner;
    the time-optimal rest-to-rest profile over twice the distance (symmetric) is halfway at
    half its duration."""
    for limits in (CONFIG.free, CONFIG.carrying):
        full = _rest_to_rest([0.0], [2 * distance_m], limits)
        assert _from_rest_s(distance_m, limits) <= full.duration / 2 + 1e-9
    tiny = 1e-4  # all in the first jerk phase: exact
    assert _from_rest_s(tiny, CONFIG.free) == pytest.approx(
        (6 * tiny / CONFIG.free.max_jerk_m_s3) ** (1 / 3)
    )


def test_bound_never_exceeds_a_plan_over_a_random_game() -> None:
    rng = random.Random(3)
    game = Game.new()
    for _ in range(30):
        move = rng.choice(sorted(game.board.legal_moves, key=lambda m: m.uci()))
        slot, reserve = game.robot_plan_inputs(move)
        req = PlanRequest(
            fen=game.board.fen(), move_uci=move.uci(), discard_slot=slot, reserve_piece=reserve
        )
        for config in (CONFIG, dataclasses.replace(CONFIG, blend_fractions=())):
            plan, _ = plan_move(req, config)
            assert lower_bound_motion_s(plan.path, CONFIG) <= plan.motion_s + 1e-9, move
        game.advance(move, by_robot=True)


@pytest.mark.parametrize("name", ["capture", "en_passant", "capture_promotion"])
def test_a_capture_in_two_parts_carries_what_the_whole_move_carries(name: str) -> None:
    """`victim` carries only the victim to the tray; `rest` the others, from the next slot,
    with the victim's square free (no obstacle) and its tray slot taken (an obstacle)."""
    whole = planned(name)
    victim, _ = plan_move(dataclasses.replace(CASES[name], part="victim"), CONFIG)
    rest, _ = plan_move(dataclasses.replace(CASES[name], part="rest"), CONFIG)
    assert victim.actions + rest.actions == whole.actions
    assert victim.actions[0].place_space.startswith("tray:")
    first = {o.space for o in rest.path.obstacle_sets[0]}  # before its first carry
    assert victim.actions[0].pick_space not in first
    assert victim.actions[0].place_space in first


def test_the_victim_is_picked_where_the_request_says() -> None:
    x, y = space_xy("d5")
    request = dataclasses.replace(
        CASES["capture"], part="victim", victim_xy_m=(x + 0.006, y - 0.004)
    )
    plan, _ = plan_move(request, CONFIG)
    assert plan.actions[0].pick_xy_m == (x + 0.006, y - 0.004)
    grips = [w for w in plan.path.waypoints if w.kind == "grip" and w.magnet_on]
    assert [w.xyz_m[:2] for w in grips] == [(x + 0.006, y - 0.004)]


@pytest.mark.parametrize(
    ("change", "code", "text"),
    [
        ({"move_uci": "e4e5", "part": "victim"}, "bad_request", "e4e5 captures nothing"),
        ({"part": "rest", "victim_xy_m": (0.0, 0.0)}, "bad_request", "only with part 'victim'"),
        ({"part": "victim", "victim_xy_m": (0.3, 0.0)}, "outside_workspace", "victim of e4d5"),
    ],
    ids=["no-capture", "point-on-rest", "point-off-board"],
)
def test_a_part_that_does_not_fit_the_move_is_refused(
    change: dict[str, object], code: str, text: str
) -> None:
    with pytest.raises(Refused, match=text) as caught:
        plan_move(dataclasses.replace(CASES["capture"], **change), CONFIG)  # type: ignore[arg-type]
    assert caught.value.code == code
