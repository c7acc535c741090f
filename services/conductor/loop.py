"""The game loop (paper Fig. 4, done right), against injected ports: no bus here.

Each ply: image before → robot: solver (or the PGN) → planner → robot executes; human: a typed
move → the sim's hand teleports → image after → vision detects the move → the game advances on
the detected move. A detection that disagrees with what was executed makes the loop re-read the
whole board; if the board does not show the executed move the game stops with a fault — it never
advances on a wrong board.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import chess

from schemas.messages import (
    ArmTrajectory,
    BestMoveReply,
    DetectMoveReply,
    GameState,
    Image,
    PiecePoses,
    PlanReply,
    PlanRequest,
    ReadBoardReply,
)
from services.common import geometry as g
from services.common.chess_moves import anatomy
from services.common.pieces import tray_arm_for
from services.conductor.game import Game, MoveInputError, parse_move


class GameFault(RuntimeError):
    """The game cannot go on; the text is the one-line reason."""


class ServiceLost(GameFault):
    """The robot stopped answering in the middle of a command: re-synchronise, then go on."""


class Ports(Protocol):
    """What the loop needs from the rest of the system (the bus adapter implements it)."""

    def image(self) -> Image: ...
    def teleport(self, piece: str, space: str) -> None: ...
    def reset(self, fen: str) -> None: ...
    def best_move(self, fen: str, color: str) -> BestMoveReply: ...
    def plan(self, request: PlanRequest) -> PlanReply: ...
    def execute(self, trajectory: ArmTrajectory) -> float: ...
    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply: ...
    def read_board(self, image: Image, expected_fen: str | None) -> ReadBoardReply: ...
    def truth(self) -> PiecePoses | None: ...
    def publish(self, state: GameState, image: Image | None) -> None: ...
    def notes(self) -> list[str]: ...


HumanInput = Callable[[chess.Board, str], str]
"""(board, prompt) -> a line typed by the human (raises EOFError when input ends)."""


@dataclass
class Sides:
    """Who plays each colour and where robot moves come from."""

    white: str = "robot"
    black: str = "robot"
    pgn_moves: list[str] | None = None
    """UCI moves the robots play instead of asking the engine (mainline of --pgn-in)."""

    def actor(self, color: bool) -> str:
        return self.white if color == chess.WHITE else self.black


class Conductor:
    """Plays plies of a Game through the ports, recording report rows."""

    def __init__(self, game: Game, ports: Ports, sides: Sides, *,
                 human_input: HumanInput | None = None,
                 on_ply: Callable[[dict[str, Any]], None] | None = None,
                 on_prompt_error: Callable[[str], None] | None = None,
                 persist: Callable[[], None] | None = None):
        self.game = game
        self.ports = ports
        self.sides = sides
        self.human_input = human_input
        self.on_ply = on_ply
        self.on_prompt_error = on_prompt_error
        self.persist = persist
        self.carried_faults: list[str] = []
        """Faults seen since the last ply (a recovery), reported with the next ply."""

    def choose_robot_move(self) -> tuple[chess.Move, float]:
        """The robot's move and the solver's ms (0 for PGN moves)."""
        board = self.game.board
        moves = self.sides.pgn_moves
        if moves is not None:
            if self.game.ply >= len(moves):
                raise GameFault(f"the PGN has only {len(moves)} plies; ply {self.game.ply + 1} "
                                "has no move")
            move = chess.Move.from_uci(moves[self.game.ply])
            if move not in board.legal_moves:
                raise GameFault(f"PGN move {moves[self.game.ply]} is illegal at ply "
                                f"{self.game.ply + 1}")
            return move, 0.0
        color = "white" if board.turn == chess.WHITE else "black"
        reply = self.ports.best_move(board.fen(), color)
        return chess.Move.from_uci(reply.move.uci), reply.engine_ms

    def read_human_move(self) -> chess.Move:
        """Ask until the human types a legal move (SAN or UCI); refused ones say why."""
        if self.human_input is None:
            raise GameFault("a human side needs standard input")
        board = self.game.board
        color = "White" if board.turn == chess.WHITE else "Black"
        for _ in range(1000):
            try:
                text = self.human_input(board, f"{color} to move (SAN or UCI): ")
            except EOFError:
                raise GameFault("standard input ended while waiting for a human move") from None
            try:
                return parse_move(board, text)
            except MoveInputError as exc:
                if self.on_prompt_error:
                    self.on_prompt_error(f"refused: {exc}")
        raise GameFault("no legal move after 1000 tries")

    def play_ply(self) -> dict[str, Any]:
        """One whole ply; returns its report row (also appended to the record)."""
        game, ports = self.game, self.ports
        started = time.perf_counter()
        board = game.board
        color = "white" if board.turn == chess.WHITE else "black"
        actor = self.sides.actor(board.turn)
        before = ports.image()
        solver_ms = plan_ms = motion_s = execute_wall_s = 0.0
        if actor == "robot":
            move, solver_ms = self.choose_robot_move()
            slot, reserve = game.robot_plan_inputs(move)
            t = time.perf_counter()
            plan = ports.plan(PlanRequest(fen=board.fen(), move_uci=move.uci(),
                                          discard_slot=slot, reserve_piece=reserve))
            plan_ms = (time.perf_counter() - t) * 1000.0
        else:
            move = self.read_human_move()
        targets = ply_targets(game, move, by_robot=actor == "robot")
        game.record.pending_uci = move.uci()
        if self.persist:
            self.persist()  # write-ahead: a crash from here on is resumed knowing the move
        if actor == "robot":
            t = time.perf_counter()
            motion_s = ports.execute(plan.trajectory)
            execute_wall_s = time.perf_counter() - t
        else:
            for tp in game.hand_teleports(move):
                ports.teleport(tp.piece, tp.space)
        after = ports.image()
        t = time.perf_counter()
        detection = ports.detect(board.fen(), before, after)
        vision_ms = (time.perf_counter() - t) * 1000.0
        faults: list[str] = [*self.carried_faults, *ports.notes()]
        self.carried_faults = []
        san = board.san(move)
        if detection.move_uci != move.uci():
            seen = detection.move_uci or "no legal move"
            squares = ", ".join(detection.desync_squares) or "none named"
            faults.append(f"detection: vision read {seen} (confidence "
                          f"{detection.confidence:.2f}; {detection.reason or 'no reason'}; "
                          f"squares {squares}) but {move.uci()} was executed")
            expected = board.copy()
            expected.push(move)
            reread = ports.read_board(after, expected.fen())
            if not reread.matches_expected:
                raise GameFault(f"ply {game.ply + 1} ({san}): the board does not show the move; "
                                f"squares {', '.join(reread.mismatched_squares)} differ; "
                                "game stopped without advancing")
            faults.append("resync: a full board read matches the executed move")
        errors = placement_errors_mm(ports.truth(), targets)
        game.advance(move, by_robot=actor == "robot")
        row: dict[str, Any] = {
            "ply": game.ply, "color": color, "actor": actor,
            "move_uci": move.uci(), "san": san,
            "detected_uci": detection.move_uci, "detection_ok": detection.move_uci == move.uci(),
            "detection_confidence": detection.confidence,
            "fen_after": game.fen,
            "timing": {"vision_ms": round(vision_ms, 2), "solver_ms": round(solver_ms, 2),
                       "plan_ms": round(plan_ms, 2), "motion_s": round(motion_s, 3),
                       "execute_wall_s": round(execute_wall_s, 3),
                       "wall_s": round(time.perf_counter() - started, 3)},
            "placement_error_mm": errors,
            "faults": faults,
        }
        game.record.plies.append(row)
        ports.publish(GameState(fen=game.fen, ply=game.ply, last_move_uci=move.uci(),
                                last_move_san=san, result=game.record.result,
                                stamp_s=after.stamp_s), after)
        if self.on_ply:
            self.on_ply(row)
        return row


def ply_targets(game: Game, move: chess.Move, *, by_robot: bool) -> dict[str, tuple[float, float]]:
    """Where each piece a ply moves should end up (square centre or tray slot centre)."""
    facts = anatomy(game.board, move)
    pieces = game.record.pieces
    tray = dict(game.record.tray_used)
    mover_arm = g.ARM_OF_COLOR[facts.color]
    out: dict[str, tuple[float, float]] = {}

    def to_tray(piece: str) -> None:
        arm = mover_arm if by_robot else tray_arm_for(piece)
        out[piece] = g.tray_slot_xy(arm, tray[arm])
        tray[arm] += 1

    if facts.captured_square:
        to_tray(pieces[facts.captured_square])
    mover = pieces[facts.from_square]
    if facts.promotion:
        to_tray(mover)
        out[game.next_reserve(facts.color, facts.promotion)] = g.square_center(facts.to_square)
    else:
        out[mover] = g.square_center(facts.to_square)
    if facts.rook_from_square and facts.rook_to_square:
        out[pieces[facts.rook_from_square]] = g.square_center(facts.rook_to_square)
    return out


def placement_errors_mm(truth: PiecePoses | None,
                        targets: dict[str, tuple[float, float]]) -> dict[str, float]:
    """Ground-truth distance of each moved piece from its target; {} without ground truth."""
    if truth is None:
        return {}
    poses = {p.piece: p for p in truth.poses}
    return {name: round(math.hypot(poses[name].x_m - x, poses[name].y_m - y) * 1000.0, 3)
            for name, (x, y) in targets.items() if name in poses}
