"""Example requests, one per kind of move: for tests, the benchmark and trying the service;
and single pick/place and straight trajectories for tests and benches that drive a robot
directly (the planner is the one place that plans)."""

from __future__ import annotations

from functools import cache

import chess

from schemas.messages import (
    ArmId,
    ArmTrajectory,
    Color,
    PickPlaceAction,
    PieceType,
    PlanRequest,
)
from services.planner.actions import carry_height_m
from services.planner.config import PlannerConfig
from services.planner.core import Plan, build_plan, plan_move, straight_move

START = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"
CASTLE_W = "r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R w KQkq - 0 1"
CASTLE_B = "r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R b KQkq - 0 1"

CASES: dict[str, PlanRequest] = {
    "quiet": PlanRequest(fen=START, move_uci="e2e4", discard_slot=0),
    "knight": PlanRequest(fen=START, move_uci="g1f3", discard_slot=0),
    "capture": PlanRequest(
        fen="rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 2",
        move_uci="e4d5",
        discard_slot=2,
    ),
    "capture_black": PlanRequest(
        fen="rnbqkbnr/pppp1ppp/8/4p3/3P4/8/PPP1PPPP/RNBQKBNR b KQkq - 0 2",
        move_uci="e5d4",
        discard_slot=0,
    ),
    "castle_w_king": PlanRequest(fen=CASTLE_W, move_uci="e1g1", discard_slot=0),
    "castle_w_queen": PlanRequest(fen=CASTLE_W, move_uci="e1c1", discard_slot=0),
    "castle_b_king": PlanRequest(fen=CASTLE_B, move_uci="e8g8", discard_slot=0),
    "castle_b_queen": PlanRequest(fen=CASTLE_B, move_uci="e8c8", discard_slot=0),
    "en_passant": PlanRequest(
        fen="rnbqkbnr/ppp1p1pp/8/3pPp2/8/8/PPPP1PPP/RNBQKBNR w KQkq f6 0 3",
        move_uci="e5f6",
        discard_slot=0,
    ),
    "promotion": PlanRequest(
        fen="4k3/P7/8/8/8/8/8/4K3 w - - 0 1",
        move_uci="a7a8q",
        discard_slot=5,
        reserve_piece="whitequeen2",
    ),
    "underpromotion": PlanRequest(
        fen="4k3/8/8/8/8/8/6p1/4K3 b - - 0 1",
        move_uci="g2g1n",
        discard_slot=0,
        reserve_piece="blackknight3",
    ),
    "capture_promotion": PlanRequest(
        fen="1n2k3/P7/8/8/8/8/8/4K3 w - - 0 1",
        move_uci="a7b8q",
        discard_slot=21,
        reserve_piece="whitequeen2",
    ),
}

CONFIG = PlannerConfig()


@cache
def planned(name: str) -> Plan:
    """The plan of a case with the default config (planned once per test session)."""
    plan, _ = plan_move(CASES[name], CONFIG)
    return plan


POINT_TO_POINT = PlannerConfig(pass_through=False, blend_fractions=())
"""Stops at every waypoint: straight legs, as a robot re-timing `a` moves would make them."""


def pick_place(
    arm: ArmId,
    src: str,
    dst: str,
    kind: PieceType = "pawn",
    *,
    carry_z_m: float | None = None,
    config: PlannerConfig = POINT_TO_POINT,
) -> ArmTrajectory:
    """Rest -> pick the `kind` on `src` -> place it on `dst` -> rest, nothing else in the way
    (`carry_z_m`: the tip's carry height; default the planner's over a full board)."""
    color: Color = "white" if arm == "w" else "black"
    carry = carry_z_m if carry_z_m is not None else carry_height_m(chess.Board(), kind, config)
    action = PickPlaceAction(
        piece=kind,
        color=color,
        pick_space=src,
        place_space=dst,
        grip_height_m=config.geometry.pieces[kind].height_m,
        carry_height_m=carry,
    )
    return build_plan([action], arm, [], config).trajectory


def straight(
    arm: ArmId, start: tuple[float, float, float], end: tuple[float, float, float]
) -> ArmTrajectory:
    """The planner's straight rest-to-rest move with its free limits."""
    return straight_move(arm, start, end, POINT_TO_POINT.free, POINT_TO_POINT)
