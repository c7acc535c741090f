"""The look-ahead: once a robot move is planned, the next ply's robot move (engine or PGN) and
its plans are prepared on a helper thread while this move executes and is verified, assuming
the executed move. The next ply uses them only when the game advanced exactly as assumed (same
ply, same position, same discard slot and reserve piece) and the ply had no fault; otherwise
they are dropped and redone on the game's thread."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import chess

from schemas.messages import BestMoveReply, PlanReply, PlanRequest, PlyTiming
from services.conductor.game import Game, GameRecord
from services.conductor.ports import GameEnd

AHEAD_WAIT_S = 60.0
"""The longest a ply waits for its prepared move and plan (the helper's requests time out well
before): past it the ply prepares them itself."""

PickMove = Callable[[Game], tuple[chess.Move, BestMoveReply | None]]
"""The robot's move in a game and the engine's reply (None for a PGN move); changes nothing."""
Plan = Callable[[PlanRequest], PlanReply]


@dataclass(frozen=True)
class Prepared:
    """A robot ply's move and plan, made ahead on the helper thread."""

    move: chess.Move
    reply: BestMoveReply | None
    """The engine's reply (None for a PGN move)."""
    engine_done: float
    """perf_counter when the move was known."""
    inputs: tuple[int, str | None]
    """The discard slot and reserve piece the plans were made for."""
    plans: tuple[PlanReply, ...]
    """The move's plans (Game.plan_requests: a capture's two parts)."""
    plan_ms: float
    done: float
    """perf_counter when the plan was back."""


class Ahead:
    """The next ply's move and plan being prepared on a daemon thread for the position `fen`
    at ply `ply`. Any failure there leaves no result: the ply then does the work itself, on the
    game's thread, where retries and errors are handled and reported."""

    def __init__(self, ply: int, fen: str, work: Callable[[], Prepared]):
        self.ply, self.fen = ply, fen
        self.started = time.perf_counter()
        self.result: Prepared | None = None
        self._done = threading.Event()
        threading.Thread(
            target=self._run, args=(work,), name="conductor-ahead", daemon=True
        ).start()

    def _run(self, work: Callable[[], Prepared]) -> None:
        try:
            self.result = work()
        except Exception:  # the ply redoes the work and reports what fails
            self.result = None
        finally:
            self._done.set()

    def wait(self) -> Prepared | None:
        """The prepared work once finished, None if it failed or took too long."""
        return self.result if self._done.wait(AHEAD_WAIT_S) else None


def record_copy(game: Game) -> GameRecord:
    """A private copy of the game's record without its ply rows (they only grow, and are not
    needed to choose or plan a move), made on the game's thread for the helper."""
    rec = game.record
    return replace(
        rec,
        moves_uci=list(rec.moves_uci),
        pieces=dict(rec.pieces),
        tray_used=dict(rec.tray_used),
        reserve_used=list(rec.reserve_used),
        plies=[],
        faults=[],
    )


def start(game: Game, move: chess.Move, pick: PickMove, plan: Plan) -> Ahead:
    """Prepare the move and plan of the ply after `move` (which the game has not played yet)."""
    record = record_copy(game)
    after = game.board.copy(stack=False)
    after.push(move)

    def work() -> Prepared:
        trial = Game(record)
        trial.advance(move, by_robot=True)
        over = trial.over()
        if over is not None:
            raise GameEnd(*over, "the game ends with this move")
        next_move, reply = pick(trial)
        engine_done = time.perf_counter()
        plans = tuple(plan(request) for request in trial.plan_requests(next_move))
        done = time.perf_counter()
        return Prepared(
            move=next_move,
            reply=reply,
            engine_done=engine_done,
            inputs=trial.robot_plan_inputs(next_move),
            plans=plans,
            plan_ms=(done - engine_done) * 1000.0,
            done=done,
        )

    return Ahead(game.ply + 1, after.fen(), work)


def take(
    ahead: Ahead | None, game: Game, started: float, timing: PlyTiming
) -> tuple[Prepared | None, PlyTiming]:
    """The move and plan prepared for this ply, if the game is where they assumed (same ply and
    position, same discard slot and reserve piece); None: do them now. With their times in
    `timing`: solver_ms and plan_ms as measured on the helper, solver_wait_ms the part of the
    engine search inside this ply (which began at `started`), ahead_ms the engine and
    planning done before the ply began."""
    if ahead is None or ahead.ply != game.ply or ahead.fen != game.board.fen():
        return None, timing
    ready = ahead.wait()
    if ready is None or game.robot_plan_inputs(ready.move) != ready.inputs:
        return None, timing
    solver_ms = ready.reply.engine_ms if ready.reply else 0.0
    return ready, replace(
        timing,
        solver_ms=solver_ms,
        solver_wait_ms=min(solver_ms, max(0.0, (ready.engine_done - started) * 1000.0)),
        plan_ms=ready.plan_ms,
        ahead_ms=(min(started, ready.done) - ahead.started) * 1000.0,
    )
