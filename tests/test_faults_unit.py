"""The parts of fault handling without the bus: the sim's fault injection, vision's off-centre
measurement, and the conductor's rule for a piece found on the wrong square."""

from __future__ import annotations

import math

import chess
import pytest

from schemas.messages import PlanRequest, ReadBoardReply
from services.common import geometry as g
from services.common.refusal import Refused
from services.conductor.repair import misplaced_piece
from services.planner.config import PlannerConfig
from services.planner.core import plan_move
from services.sim.world import World
from services.vision.learned_core import LearnedCore, intrinsics_for_cell


def test_nudge_place_between_and_drop() -> None:
    world = World()
    world.reset(chess.STARTING_FEN)
    x, y = g.square_center("b1")
    world.nudge("whiteknight1", 0.0, 0.007)
    pose = world.piece_pose("whiteknight1")
    assert (pose.x_m, pose.y_m) == pytest.approx((x, y + 0.007), abs=1e-4)
    with pytest.raises(Refused) as info:
        world.nudge("whiteknight1", 0.2, 0.0)
    assert info.value.code == "bad_fault"
    # The hand's next teleport of the pawn puts it on the d3/d4 line instead of d4.
    dx, _ = g.square_center("d4")
    world.place_between("whitepawn4", dx, -0.052)
    assert "instead of d4" in world.teleport("whitepawn4", "d4")
    assert world.piece_pose("whitepawn4").y_m == pytest.approx(-0.052, abs=1e-4)
    assert world.teleport("whitepawn4", "d4") == "d4"  # once only
    # A drop right after the grip: the pawn falls back onto its own square.
    plan, _ = plan_move(
        PlanRequest(fen=chess.STARTING_FEN, move_uci="e2e4", discard_slot=0), PlannerConfig()
    )
    world.reset(chess.STARTING_FEN)
    world.drop_next_carry("w", 0.3)
    world.run_trajectory(plan.trajectory)
    assert world.piece_on("e2") == "whitepawn5" and world.piece_on("e4") is None
    assert any("dropped whitepawn5" in f for f in world.fault_log)
    world.run_trajectory(plan.trajectory)  # disarmed: the next carry is whole
    assert world.piece_on("e4") == "whitepawn5"


def test_vision_measures_off_centre_pieces() -> None:
    world = World()
    world.reset(chess.STARTING_FEN)
    vision = LearnedCore(intrinsics_for_cell(world.cell))
    start = vision.read_board(world.render(), chess.STARTING_FEN)  # learns the board
    assert start.placement == chess.Board().board_fen() and start.off_centre_m == {}
    pushes = {
        "whiteknight2": (0.007, 0.0),
        "blackking": (0.0, -0.007),
        "whitepawn5": (0.005, 0.005),
    }
    for piece, (dx, dy) in pushes.items():
        world.nudge(piece, dx, dy)
    read = vision.read_board(world.render(), chess.STARTING_FEN)
    offsets = read.off_centre_m
    assert read.placement == chess.Board().board_fen() and read.matches
    assert set(offsets) == {"g1", "e8", "e2"}
    for square, piece in (("g1", "whiteknight2"), ("e8", "blackking"), ("e2", "whitepawn5")):
        mx, my = offsets[square]
        dx, dy = pushes[piece]
        assert math.hypot(mx - dx, my - dy) < 0.0025, (square, offsets[square])


def test_misplaced_piece_is_one_piece_on_the_wrong_square() -> None:
    expected = chess.Board()
    expected.push_uci("e2e4")
    on_e3 = chess.Board()
    on_e3.remove_piece_at(chess.E2)
    on_e3.set_piece_at(chess.E3, chess.Piece(chess.PAWN, chess.WHITE))
    read = ReadBoardReply(
        placement=on_e3.board_fen(), mismatched_squares=("e3", "e4"), matches_expected=False
    )
    assert misplaced_piece(read, expected) == ("e3", "e4")
    missing = chess.Board()
    missing.remove_piece_at(chess.E2)
    read = ReadBoardReply(
        placement=missing.board_fen(), mismatched_squares=("e4",), matches_expected=False
    )
    assert misplaced_piece(read, expected) is None
    assert (
        misplaced_piece(ReadBoardReply(placement="", mismatched_squares=("e4", "e2")), expected)
        is None
    )


def test_a_mover_seen_only_on_its_origin_is_misplaced_where_its_destination_is_unchecked() -> None:
    """An oblique camera's read may check the origin and not the destination (hidden behind
    nearer pieces): a piece of the mover's colour still on the origin is the mover the magnet
    missed, for the robot's own move; not a promotion's pawn, nor without the move."""
    stayed = ReadBoardReply(
        placement=chess.Board().board_fen(), mismatched_squares=("e2",), matches_expected=False
    )
    expected = chess.Board()
    expected.push_uci("e2e4")
    assert misplaced_piece(stayed, expected, chess.Move.from_uci("e2e4")) == ("e2", "e4")
    assert misplaced_piece(stayed, expected) is None
    black_on_origin = chess.Board()
    black_on_origin.set_piece_at(chess.E2, chess.Piece(chess.PAWN, chess.BLACK))
    other = ReadBoardReply(
        placement=black_on_origin.board_fen(), mismatched_squares=("e2",), matches_expected=False
    )
    assert misplaced_piece(other, expected, chess.Move.from_uci("e2e4")) is None
    promoting = chess.Board("4k3/P7/8/8/8/8/8/4K3 w - - 0 1")
    seen = promoting.board_fen()
    promoting.push_uci("a7a8q")
    read = ReadBoardReply(placement=seen, mismatched_squares=("a7",), matches_expected=False)
    assert misplaced_piece(read, promoting, chess.Move.from_uci("a7a8q")) is None
