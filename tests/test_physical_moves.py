"""The one rule for what a move physically moves, and that its users agree on it."""

from __future__ import annotations

import chess
import pytest

from services.common import geometry as g
from services.common.chess_moves import anatomy
from services.common.physical_moves import (
    apply_carries,
    carries,
    parse_tray_space,
    space_xy,
    teleport_space,
)
from services.conductor.game import Game
from services.conductor.repair import ply_targets
from services.planner.actions import plan_actions
from services.planner.config import PlannerConfig

CAPTURE_PROMOTION = "1n2k3/P7/8/8/8/8/8/4K3 w - - 0 1"


def test_robot_and_human_send_removed_pieces_to_different_trays() -> None:
    game = Game.new(CAPTURE_PROMOTION)
    move = chess.Move.from_uci("a7b8q")
    tw, tb = game.record.tray_used["w"], game.record.tray_used["b"]
    robot = [(c.piece, c.from_space, c.to_space) for c in game.carries(move, by_robot=True)]
    assert robot == [
        ("blackknight1", "b8", f"tray:w:{tw}"),
        ("whitepawn1", "a7", f"tray:w:{tw + 1}"),
        ("whitequeen2", "reserve:whitequeen2", "b8"),
    ]
    human = [(c.piece, c.to_space) for c in game.carries(move, by_robot=False)]
    assert human == [
        ("blackknight1", f"tray:w:{tw}"),
        ("whitepawn1", f"tray:b:{tb}"),
        ("whitequeen2", "b8"),
    ]
    assert [teleport_space(c) for c in game.carries(move, by_robot=False)] == ["off", "off", "b8"]


def test_planner_teleports_targets_and_bookkeeping_follow_the_same_carries() -> None:
    game = Game.new(CAPTURE_PROMOTION)
    move = chess.Move.from_uci("a7b8q")
    steps = game.carries(move, by_robot=True)
    slot, reserve = game.robot_plan_inputs(move)
    actions = plan_actions(
        game.board,
        anatomy(game.board, move),
        discard_slot=slot,
        reserve_piece=reserve,
        config=PlannerConfig(),
    )
    assert [(a.pick_space, a.place_space, a.piece) for a in actions] == [
        (c.from_space, c.to_space, c.kind) for c in steps
    ]
    assert ply_targets(game, move, by_robot=True) == {c.piece: space_xy(c.to_space) for c in steps}
    assert [(t.piece, t.space) for t in game.hand_teleports(move)] == [
        ("blackknight1", "off"),
        ("whitepawn1", "off"),
        ("whitequeen2", "b8"),
    ]
    before = dict(game.record.tray_used)
    game.advance(move, by_robot=True)
    assert game.record.tray_used == {"w": before["w"] + 2, "b": before["b"]}
    assert game.record.pieces["b8"] == "whitequeen2" and "a7" not in game.record.pieces
    assert game.record.reserve_used[-1] == "whitequeen2"


def test_apply_carries_books_castling_and_en_passant() -> None:
    board = chess.Board("4k3/8/8/3pP3/8/8/8/R3K2R w KQ d6 0 1")
    pieces = {
        "d5": "blackpawn4",
        "e5": "whitepawn5",
        "a1": "whiterook1",
        "e1": "whiteking1",
        "h1": "whiterook2",
        "e8": "blackking1",
    }
    tray = {"w": 3, "b": 0}
    used: list[str] = []
    ep = carries(
        anatomy(board, chess.Move.from_uci("e5d6")),
        pieces=pieces,
        tray_used=tray,
        reserve_piece=None,
        by_robot=False,
    )
    assert [(c.piece, c.from_space, c.to_space) for c in ep] == [
        ("blackpawn4", "d5", "tray:w:3"),
        ("whitepawn5", "e5", "d6"),
    ]
    apply_carries(ep, pieces=pieces, tray_used=tray, reserve_used=used)
    assert tray == {"w": 4, "b": 0} and pieces["d6"] == "whitepawn5" and "d5" not in pieces
    board.push_uci("e5d6")
    board.push_uci("e8d8")
    castle = carries(
        anatomy(board, chess.Move.from_uci("e1g1")),
        pieces=pieces,
        tray_used=tray,
        reserve_piece=None,
        by_robot=True,
    )
    apply_carries(castle, pieces=pieces, tray_used=tray, reserve_used=used)
    assert pieces["g1"] == "whiteking1" and pieces["f1"] == "whiterook2" and used == []


def test_space_grammar_and_a_promotion_without_its_reserve_piece() -> None:
    assert space_xy("e4") == g.square_center("e4")
    assert space_xy("tray:b:3") == g.tray_slot_xy("b", 3)
    assert space_xy("reserve:whitequeen2") == g.reserve_slot_xy("whitequeen2")
    assert parse_tray_space("tray:w:12") == ("w", 12) and parse_tray_space("off") is None
    with pytest.raises(ValueError, match="unknown space 'off'"):
        space_xy("off")
    board = chess.Board(CAPTURE_PROMOTION)
    with pytest.raises(ValueError, match="a7b8q promotes"):
        carries(
            anatomy(board, chess.Move.from_uci("a7b8q")),
            pieces=None,
            tray_used={"w": 0, "b": 0},
            reserve_piece=None,
            by_robot=True,
        )
