"""What the game loop needs from the rest of the system (the bus adapter implements it), and
how a ply ends other than with a move: a fault, a lost robot, the end of the game."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import chess

from schemas.messages import (
    Activity,
    ArmTrajectory,
    BestMoveReply,
    Color,
    DetectMoveReply,
    GameState,
    Image,
    PiecePoses,
    PlanReply,
    PlanRequest,
    ReadBoardReply,
)


class GameFault(RuntimeError):
    """The game cannot go on; the text is the one-line reason."""


class ServiceLost(GameFault):
    """The robot stopped answering in the middle of a command: re-synchronise, then go on."""


class GameEnd(Exception):
    """A player ended the game: resigned, claimed a draw the rules allow, or lost on time."""

    def __init__(self, result: str, termination: str, text: str):
        super().__init__(text)
        self.result, self.termination, self.text = result, termination, text


class Ports(Protocol):
    """What the loop needs from the rest of the system (the bus adapter implements it)."""

    def image(self) -> Image: ...
    def teleport(self, piece: str, space: str) -> None: ...
    def reset(self, fen: str) -> None: ...
    def best_move(
        self, board: chess.Board, color: Color, movetime_s: float | None = None
    ) -> BestMoveReply: ...
    def plan(self, request: PlanRequest) -> PlanReply: ...
    def execute(self, trajectory: ArmTrajectory) -> float: ...
    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply: ...
    def record_vision_inputs(self, fen: str, before: Image, after: Image) -> None: ...
    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply: ...
    def truth(self) -> PiecePoses | None: ...
    def publish(self, state: GameState, image: Image | None) -> None: ...
    def notes(self) -> list[str]: ...


HumanInput = Callable[[chess.Board, str], str]
"""(board, prompt) -> a line typed by the human (raises EOFError when input ends)."""
HandSeen = Callable[[], "bool | None"]
"""Whether the workspace monitor has seen a hand in the ply so far (None: no monitor watched)."""
ActivityListener = Callable[[Activity, str], None]
"""(activity, detail): what the robot side does now (GameView.activity), for a page."""
