"""Draw claims and offers as an arbiter rules them: threefold repetition and fifty moves, and
when a robot claims or accepts one. Pure."""

from __future__ import annotations

import chess

from schemas.messages import Actor, BestMoveReply
from services.conductor.ports import GameEnd

CLAIM_MAX_SCORE_CP = 50
"""A robot playing a human claims an available draw unless its engine scores the position above
this (+0.5 pawns, from the robot's side)."""
DRAW_RULES = {
    "threefold_repetition": "threefold repetition",
    "fifty_moves": "fifty moves without a capture or pawn move",
}
"""report.json's termination token of each claimable draw -> the rule in words."""


def claimed(rule: str, by: str, san: str | None = None) -> GameEnd:
    """The end of a game by a draw claimed under `rule` by `by` (White, Black), with the move
    `san` when the claim was made with it."""
    with_move = f" with {san}" if san else ""
    return GameEnd("1/2-1/2", rule, f"draw claimed by {by}{with_move}: {DRAW_RULES[rule]}")


def robot_claims(reply: BestMoveReply | None, *, opponent: Actor) -> bool:
    """Whether a robot claims (or accepts) an available draw: always against a robot (an
    arbiter's rule: the moment it is entitled); against a human unless its engine (`reply`,
    None: not asked yet) scores the position above CLAIM_MAX_SCORE_CP for it."""
    if opponent == "robot" or reply is None:
        return True
    if reply.mate_in is not None:
        return reply.mate_in < 0
    return reply.score_cp is None or reply.score_cp <= CLAIM_MAX_SCORE_CP


def after(board: chess.Board, move: chess.Move) -> chess.Board:
    """The position after `move` (the board is unchanged)."""
    out = board.copy()
    out.push(move)
    return out
