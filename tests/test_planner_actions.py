"""Move -> pick/place actions for every kind of move: spaces, order, heights."""

from __future__ import annotations

import pytest

from schemas.messages import PlanRequest
from services.common import geometry
from services.common.physical_moves import space_xy
from services.common.refusal import Refused
from services.planner.actions import carry_height_m, parse_position, plan_actions
from services.planner.core import plan_move
from services.planner.examples import CASES, CONFIG


def actions_of(name: str) -> list[tuple[str, str, str, str]]:
    req = CASES[name]
    board, _, facts = parse_position(req.fen, req.move_uci)
    acts = plan_actions(
        board, facts, discard_slot=req.discard_slot, reserve_piece=req.reserve_piece, config=CONFIG
    )
    for a in acts:
        assert a.grip_height_m == geometry.PIECES[a.piece].height_m
        tallest = max(geometry.PIECES[t].height_m for t in ("king",))  # kings always stand
        assert a.carry_height_m == pytest.approx(
            tallest + geometry.PIECES[a.piece].height_m + CONFIG.clearance_m
        )
        assert a.carry_height_m <= geometry.ARMS["w"].quill_range_m[1]
    return [(a.color, a.piece, a.pick_space, a.place_space) for a in acts]


EXPECTED = {
    "quiet": [("white", "pawn", "e2", "e4")],
    "knight": [("white", "knight", "g1", "f3")],
    "capture": [("black", "pawn", "d5", "tray:w:2"), ("white", "pawn", "e4", "d5")],
    "capture_black": [("white", "pawn", "d4", "tray:b:0"), ("black", "pawn", "e5", "d4")],
    "castle_w_king": [("white", "king", "e1", "g1"), ("white", "rook", "h1", "f1")],
    "castle_w_queen": [("white", "king", "e1", "c1"), ("white", "rook", "a1", "d1")],
    "castle_b_king": [("black", "king", "e8", "g8"), ("black", "rook", "h8", "f8")],
    "castle_b_queen": [("black", "king", "e8", "c8"), ("black", "rook", "a8", "d8")],
    "en_passant": [("black", "pawn", "f5", "tray:w:0"), ("white", "pawn", "e5", "f6")],
    "promotion": [
        ("white", "pawn", "a7", "tray:w:5"),
        ("white", "queen", "reserve:whitequeen2", "a8"),
    ],
    "underpromotion": [
        ("black", "pawn", "g2", "tray:b:0"),
        ("black", "knight", "reserve:blackknight3", "g1"),
    ],
    "capture_promotion": [
        ("black", "knight", "b8", "tray:w:21"),
        ("white", "pawn", "a7", "tray:w:22"),
        ("white", "queen", "reserve:whitequeen2", "b8"),
    ],
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_actions_per_move_type(name: str) -> None:
    assert actions_of(name) == EXPECTED[name]


def test_every_space_has_a_place() -> None:
    assert space_xy("a1") == geometry.square_center("a1")
    assert space_xy("tray:b:3") == geometry.tray_slot_xy("b", 3)
    assert space_xy("reserve:whitequeen2") == geometry.reserve_slot_xy("whitequeen2")
    with pytest.raises(ValueError):
        space_xy("tray:x:1")


def test_carry_height_follows_the_tallest_piece() -> None:
    board, _, _ = parse_position(CASES["quiet"].fen, "e2e4")
    assert carry_height_m(board, "pawn", CONFIG) == pytest.approx(0.096 + 0.050 + 0.015)


@pytest.mark.parametrize(
    ("request_", "code"),
    [
        (PlanRequest(fen="not a fen", move_uci="e2e4", discard_slot=0), "invalid_fen"),
        (PlanRequest(fen=CASES["quiet"].fen, move_uci="e2e5", discard_slot=0), "illegal_move"),
        (PlanRequest(fen=CASES["quiet"].fen, move_uci="zz", discard_slot=0), "illegal_move"),
        (PlanRequest(fen=CASES["promotion"].fen, move_uci="a7a8q", discard_slot=0), "bad_reserve"),
        (
            PlanRequest(
                fen=CASES["promotion"].fen,
                move_uci="a7a8q",
                discard_slot=0,
                reserve_piece="whiterook3",
            ),
            "bad_reserve",
        ),
        (
            PlanRequest(
                fen=CASES["promotion"].fen,
                move_uci="a7a8q",
                discard_slot=0,
                reserve_piece="blackqueen2",
            ),
            "bad_reserve",
        ),
        (
            PlanRequest(
                fen=CASES["capture_promotion"].fen,
                move_uci="a7b8q",
                discard_slot=22,
                reserve_piece="whitequeen2",
            ),
            "tray_full",
        ),
    ],
)
def test_refusals_carry_a_code(request_: PlanRequest, code: str) -> None:
    with pytest.raises(Refused) as info:
        plan_move(request_, CONFIG)
    assert info.value.code == code
