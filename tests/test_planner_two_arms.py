"""The planner's two-arm check and its sideways clearance margin, each made to refuse.

A plan that sweeps past the other arm is refused `other_arm`, whether that arm rests or was
halted mid-board (the workspace monitor stops every arm where it is). And a piece lowered
beside a taller neighbour is refused `clearance` at a 4 mm sideways gap, which a halved
`lateral_clearance_m` (2.5 mm) would let through, and planned at 7 mm.
"""

from __future__ import annotations

import dataclasses

import chess
import pytest

from schemas.messages import PickPlaceAction
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.refusal import Refused
from services.planner import safety
from services.planner.actions import Standing, parse_position, plan_actions, standing_pieces
from services.planner.config import PlannerConfig
from services.planner.core import build_plan

CONFIG = PlannerConfig()


def _e2e4() -> tuple[list[PickPlaceAction], list[Standing]]:
    board, _, facts = parse_position(chess.STARTING_FEN, "e2e4")
    actions = plan_actions(board, facts, discard_slot=0, reserve_piece=None, config=CONFIG)
    return actions, standing_pieces(board, "w", 0)


def _black_at(square: str, z_m: float = 0.12) -> kin.Joints:
    x, y = g.square_center(square)
    return kin.inverse(g.ARMS["b"], x, y, z_m)


def test_a_plan_past_the_other_arm_halted_mid_board_is_refused_other_arm() -> None:
    actions, standing = _e2e4()
    clear = build_plan(actions, "w", standing, CONFIG)
    assert clear.other_arm_distance_m >= CONFIG.other_arm_margin_m
    # Black's arm halted with its magnet over e4, where white's pawn is going.
    with pytest.raises(Refused) as exc:
        build_plan(actions, "w", standing, CONFIG, other_joints=_black_at("e4"))
    assert exc.value.code == "other_arm"
    assert "where it stands" in exc.value.message
    # Halted over a8, far from white's path: the same plan goes ahead.
    far = build_plan(actions, "w", standing, CONFIG, other_joints=_black_at("a8"))
    assert far.other_arm_distance_m >= CONFIG.other_arm_margin_m


def test_a_plan_past_the_other_arm_at_rest_is_refused_other_arm() -> None:
    """The shipped cell's rest poses lie beyond the other arm's reach, so no plan comes near
    a resting arm there; a cell whose black arm rests over the board shows the check at
    rest: 30 mm beyond e4 it is refused, over e6 it is not."""
    actions, standing = _e2e4()
    plan = build_plan(actions, "w", standing, CONFIG)
    black = g.ARMS["b"]
    x, y = g.square_center("e6")
    near = dataclasses.replace(black, rest_xyz_m=(x, y, 0.2))
    safety.check_other_arm(g.ARMS["w"], black, plan.samples, CONFIG)
    x4, y4 = g.square_center("e4")
    nearer = dataclasses.replace(black, rest_xyz_m=(x4, y4 + 0.03, 0.2))
    with pytest.raises(Refused) as exc:
        safety.check_other_arm(g.ARMS["w"], nearer, plan.samples, CONFIG)
    assert exc.value.code == "other_arm"
    assert "at rest" in exc.value.message
    d, _ = safety.other_arm_distance_m(g.ARMS["w"], near, plan.samples)
    assert d >= CONFIG.other_arm_margin_m


def _neighbour_of_e4(gap_m: float) -> Standing:
    """A queen east of e4 whose footprint is `gap_m` from the pawn put down on e4."""
    x, y = g.square_center("e4")
    pawn_r = g.PIECES["pawn"].base_diameter_m / 2
    queen_r = g.PIECES["queen"].base_diameter_m / 2
    return Standing(
        space="f4",
        x_m=x + pawn_r + queen_r + gap_m,
        y_m=y,
        piece="queen",
        height_m=g.PIECES["queen"].height_m,
        radius_m=queen_r,
    )


def test_a_4_mm_sideways_near_miss_is_refused_and_7_mm_is_planned() -> None:
    assert CONFIG.lateral_clearance_m > 0.004 > CONFIG.lateral_clearance_m / 2
    actions, standing = _e2e4()
    with pytest.raises(Refused) as exc:
        build_plan(actions, "w", [*standing, _neighbour_of_e4(0.004)], CONFIG)
    assert exc.value.code == "clearance"
    assert "queen on f4" in exc.value.message
    plan = build_plan(actions, "w", [*standing, _neighbour_of_e4(0.007)], CONFIG)
    assert plan.clearance_lateral_m >= CONFIG.lateral_clearance_m
