"""What a human types at their turn: a move in SAN or UCI, or a command (help, resign, draw,
draw MOVE, offer MOVE). Pure: the loop asks for the line and acts on the choice."""

from __future__ import annotations

from dataclasses import dataclass

import chess

from services.conductor import draws
from services.conductor.game import MoveInputError, claimable_draw, parse_move, why_no_draw
from services.conductor.ports import GameEnd

HUMAN_HELP = """Type a move in SAN (Nf3, exd5, O-O, e8=Q) or UCI (g1f3, e7e8q), or:
  help          this text and the legal moves
  resign        give up the game
  draw          claim a draw: granted when this position has occurred three times, or after
                fifty moves without a capture or pawn move
  draw MOVE     play MOVE and claim the draw that the position after it allows
  offer MOVE    play MOVE and offer a draw: the robot answers before its reply move"""


@dataclass(frozen=True)
class HumanChoice:
    """What a typed line asks for: a move to play (None: help was asked, `shown` is it)."""

    move: chess.Move | None
    shown: str = ""
    """The help text with the legal moves (when `move` is None)."""
    claim_after: GameEnd | None = None
    """A draw claimed with the move ("draw MOVE"): the game ends after it."""
    offers_draw: bool = False
    """The move comes with a draw offer ("offer MOVE")."""


def human_command(board: chess.Board, text: str, *, robot_opponent: bool) -> HumanChoice:
    """The human to move's choice from a typed line; GameEnd on a resignation or a granted
    draw claim, MoveInputError saying why a line is refused."""
    color = "White" if board.turn == chess.WHITE else "Black"
    words = text.strip().split()
    command = words[0].lower() if words else ""
    if command in ("help", "?"):
        legal = " ".join(sorted(board.san(m) for m in board.legal_moves))
        return HumanChoice(None, shown=f"{HUMAN_HELP}\nlegal moves: {legal}")
    if command == "resign" and len(words) == 1:
        result = "0-1" if board.turn == chess.WHITE else "1-0"
        raise GameEnd(result, "resignation", f"{color} resigned")
    if command == "draw":
        if len(words) == 1:
            rule = claimable_draw(board)
            if rule is None:
                raise MoveInputError(f"no draw to claim: {why_no_draw(board)}")
            raise draws.claimed(rule, color)
        move = parse_move(board, " ".join(words[1:]))
        position = draws.after(board, move)
        rule = claimable_draw(position)
        if rule is None:
            raise MoveInputError(
                f"no draw to claim after {board.san(move)}: {why_no_draw(position)}"
            )
        return HumanChoice(move, claim_after=draws.claimed(rule, color, board.san(move)))
    if command == "offer":
        if len(words) == 1:
            raise MoveInputError("offer a draw with your move: offer MOVE")
        if not robot_opponent:
            raise MoveInputError("a draw offer goes to a robot; the other side is human")
        return HumanChoice(parse_move(board, " ".join(words[1:])), offers_draw=True)
    return HumanChoice(parse_move(board, text))
