"""The workspace monitor (issue 23): its pure core on synthetic frames, and in the real MuJoCo
cell with the planner's real e2e4 trajectory: a spectator's hand halts the arm with the pawn
kept on the magnet and it resumes; a lost camera halts it; a hand that stays too long refuses
the motion; and with the monitor off the same hand is touched by the arm (the contact test is
live)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import chess
import numpy as np
import pytest

from schemas.messages import ArmTrajectory, SafetyReport
from services.common import geometry as g
from services.common.bus import BusOptions
from services.common.cell import (
    PAPER_CELL,
    PAPER_FOVY_DEG,
    CameraSpec,
    Cell,
    MonitorSpec,
    load_cell,
)
from services.common.refusal import Refused
from services.planner.config import PlannerConfig, cell_limits
from services.sim.hand import Reach
from services.sim.monitor import (
    DepthPinhole,
    Guard,
    MonitorConfig,
    SceneWatch,
    capsule_mask,
    clustered,
    least_separation_m,
    pixels_to_board,
    protective_separation_m,
    slow_rate_accel_limit,
    speed_factor,
    stop_time_s,
)
from services.sim.safety import WorkspaceSafety
from services.sim.world import SimConfig, World
from tests.conftest import ServiceStarter
from tests.safety_motion import follow, move_trajectory

CONFIG = MonitorConfig()
CARRYING_DELAY_S = 1.2
"""Into e2e4's trajectory (grip at 1.1 s, release at 2.4 s), a reach toward e4 seen while
the arm carries its pawn."""
MEETING_DELAY_S = 1.4
"""A reach toward e4 that meets the arm there unless it halts."""


# --- the pure core --------------------------------------------------------------------------------


def test_scene_watch_sees_what_is_nearer_outside_the_arms_and_learns_what_the_arm_left() -> None:
    watch = SceneWatch(CONFIG)
    floor = np.full((64, 64), 1.2, np.float32)
    arm = capsule_mask((64, 64), [((10.0, 10.0), (20.0, 10.0), 3.0)])
    watch.start(floor, arm)
    # The arm puts a piece down under itself: nothing to see while it is masked ...
    placed = floor.copy()
    placed[8:13, 12:17] = 1.15
    assert not watch.check(placed, arm).intrusion
    # ... and once it has moved on, the piece is part of the expected scene.
    gone = np.zeros_like(arm)
    assert not watch.check(placed, gone).intrusion
    assert not watch.check(placed, gone).intrusion
    # A hand at the other side of the board is an intrusion, and where it is is the mask.
    hand = placed.copy()
    hand[40:50, 40:60] = 1.05
    verdict = watch.check(hand, gone)
    assert verdict.intrusion and verdict.pixels == 200
    assert verdict.changed[45, 50] and not verdict.changed[10, 14]
    # Farther than expected (a piece lifted away) is no intrusion.
    assert not watch.check(floor, gone).intrusion


def test_a_still_thing_put_down_inside_the_view_becomes_scene_and_a_hand_never_does() -> None:
    height = 1.2
    settle = int(np.ceil(CONFIG.settle_s * CONFIG.frame_hz))
    floor = np.full((64, 64), height, np.float32)
    none = np.zeros((64, 64), bool)

    above = CameraSpec(position_m=(0.0, 0.0, height), width_px=64, height_px=64)
    pinhole = DepthPinhole(above.position_m, above.axes(), above.focal_px)

    def frames(scene: np.ndarray, n: int) -> list[bool]:
        watch = SceneWatch(CONFIG, pinhole)
        watch.start(floor, none)
        return [watch.check(scene, none).intrusion for _ in range(n)]

    piece = floor.copy()
    piece[30:34, 30:34] = height - 0.06  # a knight put down on an empty square
    seen = frames(piece, settle + 3)
    assert all(seen[: settle - 1]) and not any(seen[settle - 1 :])
    hovering = floor.copy()
    hovering[30:34, 30:34] = height - 0.15  # a hand held still over the board
    assert all(frames(hovering, settle + 3))
    from_edge = floor.copy()
    from_edge[30:34, 0:34] = height - 0.06  # low and still, but it comes from outside
    assert all(frames(from_edge, settle + 3))
    unknown = SceneWatch(CONFIG)  # no sensor pose: nothing settles
    unknown.start(floor, none)
    assert all(unknown.check(piece, none).intrusion for _ in range(settle + 3))


def test_guard_stops_with_ruckig_holds_and_resumes_after_half_a_second_clear() -> None:
    guard = Guard(CONFIG)
    guard.start(0.0)
    guard.frame(0.0, False)
    assert guard.rate(0.01) == 1.0
    guard.frame(1.0, True)
    assert guard.halted
    rates = [guard.rate(1.0 + k * 0.002) for k in range(100)]
    assert rates[0] == pytest.approx(1.0) and rates[-1] == 0.0
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(rates))
    stopped = next(e for e in guard.events if e.kind == "stopped")
    assert stopped.latency_s is not None and 0.05 < stopped.latency_s < 0.1
    t = 1.0
    for _ in range(10):  # the intrusion lasts 0.6 s more
        t += 1 / 15
        guard.frame(t, True)
    for _ in range(8):  # clear since the first of 8 frames (0.47 s): holding
        t += 1 / 15
        guard.frame(t, False)
        assert guard.halted and guard.rate(t) == 0.0
    t += 1 / 15
    guard.frame(t, False)
    assert not guard.halted
    assert guard.rate(t + 0.5) == 1.0
    assert [e.kind for e in guard.events] == ["intrusion", "halt", "stopped", "resume"]


def test_guard_halts_when_frames_stop_and_times_out_a_hand_that_stays() -> None:
    guard = Guard(MonitorConfig(hold_timeout_s=2.0))
    guard.start(0.0)
    guard.frame(0.0, False)
    guard.no_frame(0.1)
    assert not guard.halted  # one late frame is not yet a lost camera
    guard.no_frame(0.2)
    assert guard.halted and guard.events[0].kind == "camera_loss"
    other = Guard(MonitorConfig(hold_timeout_s=2.0))
    other.start(0.0)
    t = 0.0
    while t < 2.5:
        other.frame(t, True)
        t += 1 / 15
    assert other.timed_out is not None and "more than 2 s" in other.timed_out


def test_an_intrusion_that_vanishes_under_an_arm_is_waited_for() -> None:
    guard = Guard(CONFIG)
    guard.start(0.0)
    guard.frame(0.0, True, touches_arm=True)
    t = 0.0
    while t < CONFIG.hidden_s + CONFIG.clear_s - 0.1:  # unseen: maybe under the arm
        t += 1 / 15
        guard.frame(t, False)
        assert guard.halted
    while guard.halted and t < 10:
        t += 1 / 15
        guard.frame(t, False)
    assert CONFIG.hidden_s + CONFIG.clear_s - 0.1 <= t <= CONFIG.hidden_s + CONFIG.clear_s + 0.2


# --- speed and separation monitoring: the pure core ---------------------------------------------


def test_the_protective_separation_is_the_hand_s_travel_while_seen_late_and_stopping() -> None:
    full = protective_separation_m(CONFIG, 1.0)
    stop = stop_time_s(1.0, CONFIG)
    assert full == pytest.approx(1.6 * (1 / 15 + stop) + CONFIG.separation_margin_m)
    # A slowed arm stops sooner, so the hand may come nearer before it must halt.
    assert protective_separation_m(CONFIG, 0.25) < full
    assert stop_time_s(0.0, CONFIG) == 0.0


def test_speed_factor_halts_within_the_protective_separation_and_slows_beyond_it() -> None:
    p = 0.27
    assert speed_factor(0.10, p, CONFIG) == 0.0
    assert speed_factor(p, p, CONFIG) == 0.0
    assert speed_factor(p + 1e-6, p, CONFIG) == pytest.approx(CONFIG.min_speed, abs=1e-4)
    half = speed_factor(p + CONFIG.slow_band_m / 2, p, CONFIG)
    assert half == pytest.approx((1 + CONFIG.min_speed) / 2)
    assert speed_factor(p + CONFIG.slow_band_m, p, CONFIG) == 1.0
    assert speed_factor(float("inf"), p, CONFIG) == 1.0
    assert speed_factor(float("nan"), p, CONFIG) == 0.0  # unmeasured: halt


def test_separation_is_the_least_horizontal_distance_to_the_path_s_capsules() -> None:
    segments = np.array([[[0.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 2.0]]])
    radii = np.array([0.02, 0.02])
    points = np.array([[0.5, 0.3], [2.0, 0.0]])
    assert least_separation_m(points, segments, radii) == pytest.approx(0.28)
    assert least_separation_m(np.array([[0.5, 0.01]]), segments, radii) == 0.0
    assert least_separation_m(np.zeros((0, 2)), segments, radii) == float("inf")
    assert least_separation_m(points, np.zeros((0, 2, 2)), np.zeros(0)) == float("inf")


def test_pixels_to_board_undoes_the_camera_s_projection() -> None:
    spec = CameraSpec(width_px=64, height_px=64)
    truth = np.array([[-0.2, 0.1, 0.15], [0.05, -0.18, 0.0]])
    pix, depth = [], []
    for p in truth:
        col, row, d = spec.project(tuple(p))
        pix.append((row - 0.5, col - 0.5))
        depth.append(d)
    back = pixels_to_board(
        spec.position_m, spec.axes(), spec.focal_px, (64, 64), np.array(pix), np.array(depth)
    )
    assert np.allclose(back, truth, atol=1e-9)


def test_the_separation_s_pixels_are_the_blob_not_a_lone_flickering_edge() -> None:
    changed = np.zeros((16, 16), bool)
    changed[2:5, 3:6] = True  # a hand
    changed[12, 12] = True  # one pixel at a piece's edge
    kept = clustered(changed)
    assert kept[2:5, 3:6].all() and not kept[12, 12]
    lone = np.zeros((16, 16), bool)
    lone[1, 1] = lone[8, 8] = lone[14, 3] = True  # nothing but lone pixels: all of them count
    assert (clustered(lone) == lone).all()


def test_the_touch_margin_is_metres_at_the_sensor_s_own_scale() -> None:
    old = CameraSpec(width_px=64, height_px=64)  # the vision camera's view at 64x64
    wide = CameraSpec(fovy_deg=71.0, width_px=128, height_px=128)
    px = [DepthPinhole(c.position_m, c.axes(), c.focal_px).pixels_for(0.065) for c in (old, wide)]
    assert px == [8, 5]  # 8 mm and 13 mm pixels at the board


def test_the_slow_down_s_ramp_is_limited_by_the_magnet_s_slip() -> None:
    assert slow_rate_accel_limit(float("inf"), 1.4, 0.4, CONFIG) == CONFIG.slow_rate_accel
    assert slow_rate_accel_limit(4.0, 1.41, 0.42, CONFIG) == CONFIG.slow_rate_accel
    weak = slow_rate_accel_limit(2.0, 1.2, 0.4, CONFIG)  # (2 / 1.25 - 1.2) / 0.4
    assert weak == pytest.approx(1.0)
    # The plan's own sideways acceleration plus the ramp's, with the margin, stays under.
    assert (1.2 + weak * 0.4) * 1.25 <= 2.0 + 1e-9


def test_guard_slows_for_a_far_hand_speeds_up_once_clear_and_halts_when_it_comes_near() -> None:
    guard = Guard(CONFIG)
    guard.start(0.0)
    t = 0.0
    guard.frame(t, True, speed=0.5, separation_m=0.345)
    assert guard.slowed and not guard.halted
    for _ in range(15):
        t += 1 / 15
        guard.frame(t, True, speed=0.5, separation_m=0.35)
    assert guard.rate(t) == pytest.approx(0.5)
    rates = [guard.rate(k * 0.01) for k in range(int(t * 100))]
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(rates))  # a smooth ramp down
    for _ in range(9):  # clear for the clear time: full speed
        t += 1 / 15
        guard.frame(t, False)
    assert not guard.slowed and guard.rate(t + 2.0) == 1.0
    assert [e.kind for e in guard.events] == ["intrusion", "slow", "full_speed"]
    slow = guard.events[1]
    assert slow.speed_factor == 0.5 and slow.separation_m == pytest.approx(0.345)
    # A hand seen far, then near: slowed, then halted; the latency counts from the near frame.
    guard.frame(t + 1.0, True, speed=0.4, separation_m=0.3)
    guard.frame(t + 1.0 + 1 / 15, True, speed=0.0, separation_m=0.2)
    assert guard.halted and not guard.slowed
    halt = guard.events[-1]
    assert halt.kind == "halt" and halt.latency_s == 0.0 and halt.separation_m == 0.2
    t += 1.0 + 1 / 15
    assert [guard.rate(t + k * 0.002) for k in range(100)][-1] == 0.0
    stopped = next(e for e in guard.events if e.kind == "stopped")
    assert stopped.latency_s is not None and stopped.latency_s < 0.1


# --- in the MuJoCo cell ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def e2e4() -> ArmTrajectory:
    return move_trajectory(chess.STARTING_FEN, "e2e4")


def _run(
    traj: ArmTrajectory,
    *,
    monitor_on: bool,
    intrusion: float | None = None,
    camera_loss: tuple[float, float] | None = None,
    reach: Reach | None = None,
    config: MonitorConfig = CONFIG,
    cell: Cell = PAPER_CELL,
) -> tuple[World, SafetyReport, dict[str, Any]]:
    """Run the trajectory as the sim's motion loop does; what the arm held when it stopped."""
    world = World(SimConfig(cell=cell))
    world.reset(chess.STARTING_FEN)
    safety = WorkspaceSafety(world, config, monitor_on=monitor_on)
    if intrusion is not None:
        safety.arm_intrusion("e4", intrusion)
    if camera_loss is not None:
        safety.arm_camera_loss(*camera_loss)
    seen: dict[str, Any] = {}

    def watch() -> None:
        _track_slide(world, seen)
        stops = [e for e in (safety.guard.events if safety.guard else []) if e.kind == "stopped"]
        if stops and "held_at_stop" not in seen:
            seen["held_at_stop"] = world.holding("w")
            seen["tip_at_stop"] = world.tip_xyz("w")
        if seen.get("tip_at_stop") and safety.guard and safety.guard.halted:
            seen["tip_while_held"] = world.tip_xyz("w")

    report, done = follow(world, safety, traj, reach=reach, on_step=watch)
    seen["duration_s"] = done.duration_s if done else None
    return world, report, seen


def _slowed_then_halted(kinds: Sequence[str]) -> bool:
    """Seen, perhaps slowed for while far (the monitor's wide view sees a hand well before it
    is near), then halted, stood and resumed."""
    if "halt" not in kinds:
        return False
    halt = kinds.index("halt")
    return (
        kinds[0] == "intrusion"
        and set(kinds[1:halt]) <= {"slow"}
        and kinds[halt:] == ["halt", "stopped", "resume"]
    )


def _track_slide(world: World, seen: dict[str, Any]) -> None:
    """The carried piece's farthest slide under the magnet so far (mm, ground truth): its
    horizontal offset from the tip against the offset it was gripped at."""
    held = world.holding("w")
    if held is None:
        return
    pose = next(p for p in world.piece_poses() if p.piece == held)
    x, y, _ = world.tip_xyz("w")
    offset = np.array([pose.x_m - x, pose.y_m - y])
    gripped = seen.setdefault("gripped_offset", offset)
    slide = float(np.linalg.norm(offset - gripped)) * 1000
    seen["slide_mm"] = max(seen.get("slide_mm", 0.0), slide)


def _pawn_error_mm(world: World) -> float:
    pose = next(p for p in world.piece_poses() if p.piece == "whitepawn5")
    x, y = g.square_center("e4")
    return float(np.hypot(pose.x_m - x, pose.y_m - y)) * 1000


def test_a_hand_halts_the_arm_with_the_pawn_on_the_magnet_and_it_resumes(
    e2e4: ArmTrajectory,
) -> None:
    world, report, seen = _run(e2e4, monitor_on=True, intrusion=CARRYING_DELAY_S)
    assert _slowed_then_halted([e.kind for e in report.events])
    assert seen["held_at_stop"] == "whitepawn5"
    moved = np.subtract(seen["tip_while_held"], seen["tip_at_stop"])
    assert float(np.linalg.norm(moved)) < 0.002  # standing while held
    assert report.hand_contacts == 0
    assert report.least_distance_m is not None and report.least_distance_m > 0.03
    assert report.events[0].least_distance_m == pytest.approx(report.reach_least_m[0])
    assert seen["duration_s"] > e2e4.points[-1].t_s + 0.5
    assert _pawn_error_mm(world) < 1.0
    assert world.holding("w") is None


def test_with_the_monitor_off_the_arm_runs_into_the_hand_it_halts_for(e2e4: ArmTrajectory) -> None:
    _, guarded, _ = _run(e2e4, monitor_on=True, intrusion=MEETING_DELAY_S)
    assert _slowed_then_halted([e.kind for e in guarded.events])
    assert guarded.hand_contacts == 0
    assert guarded.least_distance_m is not None and guarded.least_distance_m > 0.03
    world, report, _ = _run(e2e4, monitor_on=False, intrusion=MEETING_DELAY_S)
    assert report.events == ()
    assert report.hand_contacts > 0
    assert report.least_distance_m is not None and report.least_distance_m < 0
    assert _pawn_error_mm(world) < 1.0  # the hand pushes nothing


def _far_reach() -> Reach:
    """A spectator leaning in over a7 during e2e4 (clear of black's arm at rest at the a8
    corner, which a person does not brush past): 28 cm from the white arm's path at its
    nearest, beyond the protective separation (27 cm at full speed)."""
    return Reach(
        start_s=0.3,
        start_xyz_m=(-0.45, 0.14, 0.18),
        stop_xyz_m=(-0.24, 0.12, 0.15),
        reach_s=0.7,
        dwell_s=1.5,
    )


def test_a_hand_near_but_not_on_the_path_slows_the_arm_and_one_on_it_halts_it(
    e2e4: ArmTrajectory,
) -> None:
    _, alone, plain = _run(e2e4, monitor_on=True)
    assert alone.events == ()
    world, report, seen = _run(e2e4, monitor_on=True, reach=_far_reach())
    kinds = [e.kind for e in report.events]
    assert kinds == ["intrusion", "slow", "full_speed"]  # slowed, never halted
    slow = report.events[1]
    assert slow.speed_factor is not None and CONFIG.min_speed <= slow.speed_factor < 1.0
    assert slow.separation_m is not None
    assert slow.separation_m > protective_separation_m(CONFIG, 1.0) * 0.9
    assert seen["duration_s"] > plain["duration_s"] + 0.2  # a longer motion
    assert report.hand_contacts == 0
    assert _pawn_error_mm(world) < 1.0 and world.holding("w") is None
    # The same hand reaching onto the path (toward e4, as the arm carries the pawn) halts it.
    _, on_path, _ = _run(e2e4, monitor_on=True, intrusion=CARRYING_DELAY_S)
    halt = next(e for e in on_path.events if e.kind == "halt")
    assert _slowed_then_halted([e.kind for e in on_path.events])
    assert halt.separation_m is not None
    assert halt.separation_m <= protective_separation_m(CONFIG, 1.0)
    # With speed and separation monitoring off, the far hand halts the arm as any sighting.
    _, halted, _ = _run(
        e2e4, monitor_on=True, reach=_far_reach(), config=MonitorConfig(separation=False)
    )
    assert [e.kind for e in halted.events][:2] == ["intrusion", "halt"]


CAPTURE_E4D5 = "rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 2"


@pytest.mark.parametrize("name", ["paper", "tournament"])
def test_a_capture_to_the_tray_alone_is_no_intrusion_in_the_monitor_s_wide_view(name: str) -> None:
    """The arms and what they carry are masked in the sensor's own frame: exd5 takes the pawn
    to the tray (now in view) and goes home with nothing seen."""
    cell = load_cell(Path(__file__).resolve().parents[1] / "deploy" / "cells" / f"{name}.toml")
    free, carrying = cell_limits(cell.geometry)
    planner = PlannerConfig(geometry=cell.geometry, free=free, carrying=carrying)
    traj = move_trajectory(CAPTURE_E4D5, "e4d5", planner)
    world = World(SimConfig(cell=cell))
    world.reset(CAPTURE_E4D5)
    report, _ = follow(world, WorkspaceSafety(world, monitor_on=True), traj)
    assert report.monitor_frames > 50 and report.events == ()
    poses = {p.piece: p for p in world.piece_poses()}
    assert poses["whitepawn5"].square == "d5"
    tx, ty = cell.geometry.tray_slot_xy("w", 0)
    assert math.hypot(poses["blackpawn4"].x_m - tx, poses["blackpawn4"].y_m - ty) < 0.01


def test_a_person_stops_short_of_an_arm_at_rest_while_the_other_arm_moves() -> None:
    """The spectator's own eyes: reaching from the east for f1 during black's Bb5-f1, the hand
    passes white's arm standing at rest (0.34, -0.27); it stops 6 cm short of it rather than
    brushing past (it came within 10-18 mm when only a wholly still robot stopped it)."""
    fen = "8/8/8/Pb3kp1/3P3p/1P2KN2/7P/8 b - - 6 49"
    traj = move_trajectory(fen, "b5f1")
    x, y = g.square_center("f1")
    world = World()
    world.reset(fen)
    blocked_steps: list[bool] = []
    report, _ = follow(
        world,
        WorkspaceSafety(world, monitor_on=False),
        traj,
        reach=Reach(0.3, (0.45, y - 0.05, 0.18), (x, y, 0.15), reach_s=0.7, dwell_s=0.5),
        on_step=lambda: blocked_steps.append(world.hand.blocked),
    )
    blocked = any(blocked_steps)
    assert blocked and report.hand_contacts == 0
    assert report.least_distance_m is not None and report.least_distance_m > 0.04


NARROW_VIEW = dataclasses.replace(
    PAPER_CELL, monitor=MonitorSpec(fovy_deg=PAPER_FOVY_DEG, width_px=64, height_px=64)
)
"""The monitor as it was: the vision camera's own view (the board and its edge) at 64x64."""


def test_a_hand_over_the_tray_outside_the_vision_camera_s_view_halts_the_arm_going_home(
    e2e4: ArmTrajectory,
) -> None:
    # The hand comes in from the h-file side over white's tray (x 0.28..0.43 m), where the
    # arm goes home after e4 (rest 0.34, -0.27): an intrusion (the tray is workspace).
    over_tray = (0.33, -0.25, 0.18)
    reach = Reach(
        start_s=2.2,
        start_xyz_m=(0.75, -0.25, 0.20),
        stop_xyz_m=over_tray,
        reach_s=0.7,
        dwell_s=2.0,
    )
    world, report, _ = _run(e2e4, monitor_on=True, reach=reach)
    col, row, _ = world.camera.spec.project(over_tray)
    assert not (0 <= col <= world.camera.width_px and 0 <= row <= world.camera.height_px)
    kinds = [e.kind for e in report.events]
    assert _slowed_then_halted(kinds)
    halt = report.events[kinds.index("halt")]
    assert 2.2 < halt.t_s < 3.2  # while the arm goes home, before it is there
    assert report.hand_contacts == 0
    assert report.least_distance_m is not None and report.least_distance_m > 0.03
    # The old monitor, the vision camera's view, never sees that hand, which the arm going
    # home passes within a finger's width of, as with no monitor at all.
    fresh = dataclasses.replace(reach, phase="wait", clock_s=0.0, waited_s=0.0, u=0.0)
    _, narrow, _ = _run(e2e4, monitor_on=True, reach=fresh, cell=NARROW_VIEW)
    assert narrow.events == ()
    assert narrow.least_distance_m is not None and narrow.least_distance_m < 0.03


def test_a_slow_down_while_the_arm_carries_its_pawn_never_slips_it(e2e4: ArmTrajectory) -> None:
    # The far hand 0.9 s in is seen 1.8 s in, while the pawn is on the magnet (1.1-2.4 s):
    # the slowed clock must move the setpoints smoothly (a reference that advances in whole
    # physics steps is a staircase whose stairs exceed the magnet's slip limit).
    world, report, seen = _run(
        e2e4, monitor_on=True, reach=dataclasses.replace(_far_reach(), start_s=0.9)
    )
    assert [e.kind for e in report.events] == ["intrusion", "slow", "full_speed"]
    assert 1.15 < report.events[1].t_s < 2.35
    assert not [f for f in world.fault_log if "slip" in f or "fell" in f]
    assert seen["slide_mm"] < 0.1
    assert _pawn_error_mm(world) < 1.0 and world.holding("w") is None


def test_a_halt_at_carrying_speed_keeps_the_pawn_on_the_magnet(e2e4: ArmTrajectory) -> None:
    # Halted at the carry's fastest (the hand 1.4 s in): the 84 ms brake asks a little more
    # than the magnet's 4 m/s^2, so the pawn slides a millimetre or so and sticks again; it
    # is never lost and is put down on e4.
    world, report, seen = _run(e2e4, monitor_on=True, intrusion=1.4)
    assert _slowed_then_halted([e.kind for e in report.events])
    assert seen["held_at_stop"] == "whitepawn5"
    assert not [f for f in world.fault_log if "fell" in f]
    assert seen["slide_mm"] < 2.0
    assert _pawn_error_mm(world) < 1.0 and world.holding("w") is None


def test_an_early_move_with_a_bad_square_or_piece_is_refused_bad_fault() -> None:
    safety = WorkspaceSafety(World())
    for piece, square, delay in (
        ("whiteknight2", "i9", 0.5),
        ("knight", "f3", 0.5),
        ("whiteknight2", "f3", -1.0),
    ):
        with pytest.raises(Refused) as exc:
            safety.arm_early_move(piece, square, delay)
        assert exc.value.code == "bad_fault" and "early_move" in exc.value.message
    safety.close()


def test_a_lost_camera_halts_the_arm_until_frames_come_back(e2e4: ArmTrajectory) -> None:
    _, report, seen = _run(e2e4, monitor_on=True, camera_loss=(1.0, 1.0))
    kinds = [e.kind for e in report.events]
    assert kinds == ["camera_loss", "halt", "stopped", "resume"]
    loss, resume = report.events[0], report.events[-1]
    assert 1.0 < loss.t_s < 1.3
    assert resume.t_s - loss.t_s >= 1.0 + CONFIG.clear_s - 0.2
    moved = np.subtract(seen["tip_while_held"], seen["tip_at_stop"])
    assert float(np.linalg.norm(moved)) < 0.002


def test_a_hand_that_stays_refuses_the_motion_workspace_occupied(e2e4: ArmTrajectory) -> None:
    x, y = g.square_center("e4")
    stay = Reach(
        start_s=0.5,
        start_xyz_m=(0.45, y, 0.18),
        stop_xyz_m=(x + 0.05, y, 0.15),
        reach_s=0.6,
        dwell_s=30.0,
    )
    with pytest.raises(Refused) as exc:
        _run(e2e4, monitor_on=True, reach=stay, config=MonitorConfig(hold_timeout_s=3.0))
    assert exc.value.code == "workspace_occupied"
    assert "more than 3 s" in exc.value.message and "--resume" in exc.value.message


# --- over the bus ---------------------------------------------------------------------------------


def test_over_the_bus_a_hand_that_stays_refuses_the_trajectory_and_one_that_goes_is_reported(
    start_service: ServiceStarter, bus_options: BusOptions, e2e4: ArmTrajectory
) -> None:
    from schemas import keys
    from schemas.messages import FaultCommand, OkReply, SafetyQuery, TrajectoryDone
    from services.common import bus

    start_service("sim", "--safety-monitor", "on", "--hold-timeout", "2")
    with bus.client_session(bus_options) as session:

        def ask(route, msg, reply, **kw):  # type: ignore[no-untyped-def]
            return bus.request(session, keys.build(route, **kw), msg, reply, timeout_s=60.0)

        ask(
            keys.Routes.SIM_FAULT,
            FaultCommand(fault="intrusion", square="e4", delay_s=MEETING_DELAY_S),
            OkReply,
        )
        done = ask(keys.Routes.ARM_TRAJECTORY, e2e4, TrajectoryDone, arm="w")
        assert done.duration_s > e2e4.points[-1].t_s + 0.5
        report = ask(keys.Routes.SIM_SAFETY, SafetyQuery(monitor="keep"), SafetyReport)
        assert _slowed_then_halted([e.kind for e in report.events])
        assert report.hand_contacts == 0 and len(report.reach_least_m) == 1
        # The arm is back at rest: the same motion again (its magnet finds no pawn on e2),
        # now with a hand that stays 30 s.
        ask(
            keys.Routes.SIM_FAULT,
            FaultCommand(fault="intrusion", square="e4", delay_s=MEETING_DELAY_S, duration_s=30.0),
            OkReply,
        )
        with pytest.raises(bus.BusError) as err:
            ask(keys.Routes.ARM_TRAJECTORY, e2e4, TrajectoryDone, arm="w")
        assert err.value.code == "workspace_occupied"
        assert err.value.reply is not None and "--resume" in err.value.reply.message


# --- the early mover (the Moscow case) ------------------------------------------------------------

CAPTURE_FEN = "rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 2"
"""Black to take on e4: the robot's arm carries white's pawn to its tray, then moves, then
goes home, while the human (white) reaches for their next move."""


def _early(monitor_on: bool, window: str) -> tuple[SafetyReport, str | None]:
    """Black's d5xe4 with the human's early hand from white's side, timed in `window` (tray:
    the captured pawn on its way to the tray; home: the arm on its way home); the report and
    the square the black pawn ended on."""
    from services.conductor.safety import early_windows

    traj = move_trajectory(CAPTURE_FEN, "d5e4")
    windows = early_windows(traj)
    assert len(windows) == 2 and windows[-1][1] == traj.points[-1].t_s
    start, _ = windows[0 if window == "tray" else -1]
    world = World()
    world.reset(CAPTURE_FEN)
    safety = WorkspaceSafety(world, CONFIG, monitor_on=monitor_on)
    safety.arm_intrusion("e2", max(start - 0.3, 0.0), 1.0, early_side="w")
    report, done = follow(world, safety, traj)
    assert done is not None
    pawn = next(p for p in world.piece_poses() if p.piece == "blackpawn4")
    return report, pawn.square


@pytest.mark.parametrize("window", ["tray", "home"])
def test_the_early_mover_halts_the_robot_which_finishes_its_move_when_clear(window: str) -> None:
    report, square = _early(True, window)
    kinds = [e.kind for e in report.events]
    assert "halt" in kinds and kinds.count("halt") == kinds.count("resume")
    assert kinds[0] == "intrusion" and set(kinds[1 : kinds.index("halt")]) <= {"slow"}
    assert report.hand_contacts == 0
    assert square == "e4"  # the robot's own move, finished after the hand had gone


def test_a_plys_reports_taken_in_parts_merge_into_one_row() -> None:
    """hand_seen asks the monitor mid-ply, which empties its report: the ply's row must still
    hold everything, in order."""
    from schemas.messages import SafetyEvent, SafetyReport
    from services.conductor.safety import merged

    first = SafetyReport(
        stamp_s=1.0,
        monitor_on=True,
        events=(SafetyEvent(kind="intrusion", t_s=0.5), SafetyEvent(kind="halt", t_s=0.5)),
        hand_contacts=2,
        least_distance_m=0.04,
        monitor_frames=15,
        reach_least_m=(0.04,),
    )
    last = SafetyReport(
        stamp_s=3.0,
        monitor_on=True,
        events=(SafetyEvent(kind="resume", t_s=2.0),),
        hand_contacts=1,
        least_distance_m=None,
        monitor_frames=30,
    )
    row = merged([first, last])
    assert [e.kind for e in row.events] == ["intrusion", "halt", "resume"]
    assert (row.hand_contacts, row.least_distance_m, row.monitor_frames) == (3, 0.04, 45)
    assert row.reach_least_m == (0.04,) and row.stamp_s == 3.0
    assert merged([last]) is last
