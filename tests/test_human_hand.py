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
from services.vision.core import VisionCore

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
    ("promotion", "8/4P1k1/8/8/8/8/6K1/8 w - - 0 1", "e7e8q"),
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
    for tp in teleports:
        pose = next(p for p in world.piece_poses() if p.piece == g.canonical_piece(tp.piece))
        assert pose.tilt_rad < 0.01 and abs(pose.z_m) < 0.002
        if g.is_square(tp.space):
            x, y = g.square_center(tp.space)
            assert math.hypot(pose.x_m - x, pose.y_m - y) < 0.0065  # 3 sigma, both axes
    result = VisionCore().detect_move(fen, before, world.render())
    assert result.move_uci == uci, result.reason
