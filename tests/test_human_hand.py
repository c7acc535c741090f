"""A human's moves made by a person's hand in the MuJoCo cell (issue 23): every kind of move
(a plain move, a capture, both castlings, en passant, a promotion) carried piece by piece as
the conductor's teleports say, put down with a person's scatter, and read by vision from the
before and after images alone, with the hand gone from the view."""

from __future__ import annotations

import math

import chess
import pytest

from services.common import geometry as g
from services.conductor.game import Game
from services.sim.world import World
from services.vision.learned_core import LearnedCore, intrinsics_for_cell

CASES = [
    ("plain", chess.STARTING_FEN, "e2e4"),
    ("capture", "rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq d6 0 2", "e4d5"),
    (
        "castling kingside",
        "r3k2r/pppq1ppp/2n1bn2/3pp3/3PP3/2N1BN2/PPPQ1PPP/R3K2R w KQkq - 0 1",
        "e1g1",
    ),
    (
        "black castles queenside",
        "r3k2r/pppq1ppp/2n1bn2/3pp3/3PP3/2N1BN2/PPPQ1PPP/R3K2R b KQkq - 0 1",
        "e8c8",
    ),
    ("en passant", "rnbqkbnr/ppp1p1pp/8/3pPp2/8/8/PPPP1PPP/RNBQKBNR w KQkq f6 0 3", "e5f6"),
    # Vision types a promotion by what it learned of the type: the position shows a queen
    # (a kings-and-pawns one is refused as a type unclear, test_vision_learned.py).
    ("promotion", "1k6/4P3/8/8/8/8/8/RNBQK3 w - - 0 1", "e7e8q"),
]


@pytest.mark.parametrize(("name", "fen", "uci"), CASES, ids=[c[0] for c in CASES])
def test_the_hand_makes_every_kind_of_move_and_vision_reads_it(
    name: str, fen: str, uci: str
) -> None:
    world = World()
    world.reset(fen)
    game = Game.new(fen)
    before = world.render()
    move = chess.Move.from_uci(uci)
    t0 = world.time_s
    teleports = game.hand_teleports(move)
    for tp in teleports:
        world.move_by_hand(tp.piece, tp.space)
    took = world.time_s - t0
    assert 1.5 * len(teleports) <= took <= 4.0 * len(teleports) + 0.1
    assert world.hand.reach is None and not world.hand.active()
    # The person's hand never touches the robot arms standing at rest (the one above the
    # tray a captured piece goes to included).
    assert world.hand.contacts == 0
    for tp in teleports:
        pose = next(p for p in world.piece_poses() if p.piece == g.canonical_piece(tp.piece))
        assert pose.tilt_rad < 0.01 and abs(pose.z_m) < 0.002
        if g.is_square(tp.space):
            x, y = g.square_center(tp.space)
            assert math.hypot(pose.x_m - x, pose.y_m - y) < 0.0065  # 3 sigma, both axes
    result = LearnedCore(intrinsics_for_cell(world.cell)).detect_move(fen, before, world.render())
    assert result.move_uci == uci, result.reason


TRAY_FILLERS = [
    f"black{kind}{i}"
    for kind, n in (("pawn", 8), ("knight", 2), ("bishop", 2))
    for i in range(1, n + 1)
] + ["blackrook1", "blackrook2", "blackqueen"]


@pytest.mark.parametrize("already", [0, 8, 14])
def test_a_capture_carried_to_a_filling_tray_never_touches_the_arm_resting_above_it(
    already: int,
) -> None:
    """White's tray fills from the board's edge toward white's arm, whose quill rests above
    its far rows: the hand carrying a captured pawn there keeps clear of it."""
    fen = "rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq d6 0 2"
    world = World()
    world.reset(fen)
    for name in [f for f in TRAY_FILLERS if f != "blackpawn4"][:already]:
        world.teleport(name, "off")
    captured = Game.new(fen).hand_teleports(chess.Move.from_uci("e4d5"))[0]
    assert world.move_by_hand(captured.piece, captured.space) == f"tray:w:{already}"
    assert world.hand.contacts == 0
