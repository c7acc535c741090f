"""The game loop (paper Fig. 4, done right), against injected ports: no bus here.

Each ply: image before → robot: solver (or the PGN) → planner → robot executes; human: a typed
move → the sim's hand teleports → image after → vision detects the move → the game advances on
the detected move. A detection that disagrees with what was executed makes the loop re-read the
whole board; if the board does not show the executed move the game stops with a fault — it never
advances on a wrong board.

Physical faults: a piece vision sees more than RECENTRE_MM off its square's centre is put back
on the centre by an arm (planner repositions), then checked. A robot move whose piece ended on
another square (dropped mid-carry, upright) is re-placed where the move says it belongs, then
checked. A human move whose board is wrong (a piece left between squares) asks the human to put
it right. Anything else stops the game with one line naming the squares; the move stays pending
in the persisted state, so `--resume` after a human fixed the board goes on from there.

Robots claim threefold-repetition and fifty-move draws as an arbiter would (against a human only
when their engine sees no more than +0.5 for them), at their turn or with the move that makes
the claim good. With clocks (services.conductor.clock) each ply is charged to the mover once its
move is confirmed; a flag that falls during an arm's motion ends the game after that ply, with
the arm at rest and the board confirmed.

Two things overlap or are reused, each with a rule that falls back to doing the work afresh:
- A ply's last image is the next ply's before-image, so consecutive images chain: a change to
  the board between plies that nobody announced falls inside the next ply's before/after pair,
  where move detection sees it as it sees a change during a ply. A recovery or resume (the
  session calls `forget`), a ply that raised, or a ply that had any fault drops it, and the next
  ply takes a fresh image.
- Once a robot move is planned, the next ply's robot move (engine or PGN) and its plan are
  prepared on a helper thread while this move executes and is verified, assuming the executed
  move. The next ply uses them only when the game advanced exactly as assumed (same ply, same
  position, same discard slot and reserve piece) and the ply had no fault; otherwise they are
  dropped and redone.
"""

from __future__ import annotations

import copy
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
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
    Reposition,
)
from services.common import geometry as g
from services.common.chess_moves import color_name
from services.common.physical_moves import targets_xy
from services.conductor.clock import (
    MOTION_GUESS_S,
    Clocks,
    clock_text,
    flag_result,
    robot_charge_s,
    think_time_s,
)
from services.conductor.game import (
    Game,
    GameRecord,
    MoveInputError,
    board_diagram,
    claimable_draw,
    parse_move,
    why_no_draw,
)
from services.conductor.safety import moved_before_finished

RECENTRE_MM = 4.0
"""A piece farther than this from its square's centre is re-centred by an arm after the ply."""
MAX_RECENTRES = 4
"""Re-centres per ply at most (each is a motion and a check): every loop bounded."""
HUMAN_FIX_TRIES = 3
"""Times a human is asked to put the board right before the game stops."""
CLAIM_MAX_SCORE_CP = 50
"""A robot playing a human claims an available draw unless its engine scores the position above
this (+0.5 pawns, from the robot's side)."""
AHEAD_WAIT_S = 60.0
"""The longest a ply waits for its prepared move and plan (the helper's requests time out well
before): past it the ply prepares them itself."""


class GameFault(RuntimeError):
    """The game cannot go on; the text is the one-line reason."""


class ServiceLost(GameFault):
    """The robot stopped answering in the middle of a command: re-synchronise, then go on."""


class GameEnd(Exception):
    """A player ended the game: resigned, claimed a draw the rules allow, or lost on time."""

    def __init__(self, result: str, termination: str, text: str):
        super().__init__(text)
        self.result, self.termination, self.text = result, termination, text


DRAW_RULES = {"threefold_repetition": "threefold repetition",
              "fifty_moves": "fifty moves without a capture or pawn move"}

HUMAN_HELP = """Type a move in SAN (Nf3, exd5, O-O, e8=Q) or UCI (g1f3, e7e8q), or:
  help          this text and the legal moves
  resign        give up the game
  draw          claim a draw: granted when this position has occurred three times, or after
                fifty moves without a capture or pawn move
  draw MOVE     play MOVE and claim the draw that the position after it allows
  offer MOVE    play MOVE and offer a draw: the robot answers before its reply move"""


class Ports(Protocol):
    """What the loop needs from the rest of the system (the bus adapter implements it)."""

    def image(self) -> Image: ...
    def teleport(self, piece: str, space: str) -> None: ...
    def reset(self, fen: str) -> None: ...
    def best_move(self, board: chess.Board, color: str, movetime_s: float | None = None
                  ) -> BestMoveReply: ...
    def plan(self, request: PlanRequest) -> PlanReply: ...
    def execute(self, trajectory: ArmTrajectory) -> float: ...
    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply: ...
    def record_vision_inputs(self, fen: str, before: Image, after: Image) -> None: ...
    def read_board(self, image: Image, expected_fen: str | None) -> ReadBoardReply: ...
    def truth(self) -> PiecePoses | None: ...
    def publish(self, state: GameState, image: Image | None) -> None: ...
    def notes(self) -> list[str]: ...


HumanInput = Callable[[chess.Board, str], str]
"""(board, prompt) -> a line typed by the human (raises EOFError when input ends)."""
Activity = Callable[[str, str], None]
"""(activity, detail): what the robot side does now (GameView.activity), for a page."""


@dataclass
class Sides:
    """Who plays each colour and where robot moves come from."""

    white: str = "robot"
    black: str = "robot"
    pgn_moves: list[str] | None = None
    """UCI moves the robots play instead of asking the engine (mainline of --pgn-in)."""

    def actor(self, color: bool) -> str:
        return self.white if color == chess.WHITE else self.black


@dataclass
class _PlyTimes:
    """Where a ply's time went (the report row's `timing`)."""

    image_ms: float = 0.0
    solver_ms: float = 0.0
    plan_ms: float = 0.0
    plan_compute_ms: float = 0.0
    motion_s: float = 0.0
    execute_wall_s: float = 0.0
    persist_ms: float = 0.0
    vision_ms: float = 0.0
    truth_ms: float = 0.0
    solver_wait_ms: float = 0.0
    ahead_ms: float = 0.0

    def row(self, wall_s: float) -> dict[str, float]:
        return {"vision_ms": round(self.vision_ms, 2), "solver_ms": round(self.solver_ms, 2),
                "solver_wait_ms": round(self.solver_wait_ms, 2),
                "ahead_ms": round(self.ahead_ms, 2),
                "plan_ms": round(self.plan_ms, 2),
                "plan_compute_ms": round(self.plan_compute_ms, 2),
                "motion_s": round(self.motion_s, 3),
                "execute_wall_s": round(self.execute_wall_s, 3),
                "image_ms": round(self.image_ms, 2), "truth_ms": round(self.truth_ms, 2),
                "persist_ms": round(self.persist_ms, 2), "wall_s": round(wall_s, 3)}


@dataclass(frozen=True)
class _Prepared:
    """A robot ply's move and plan, made ahead on the helper thread."""

    move: chess.Move
    reply: BestMoveReply | None
    """The engine's reply (None for a PGN move)."""
    engine_done: float
    """perf_counter when the move was known."""
    inputs: tuple[int, str | None]
    """The discard slot and reserve piece the plan was made for."""
    plan: PlanReply
    plan_ms: float
    done: float
    """perf_counter when the plan was back."""


class _Ahead:
    """The next ply's move and plan being prepared on a daemon thread for the position `fen`
    at ply `ply`. Any failure there leaves no result: the ply then does the work itself, on the
    game's thread, where retries and errors are handled and reported."""

    def __init__(self, ply: int, fen: str, work: Callable[[], _Prepared]):
        self.ply, self.fen = ply, fen
        self.started = time.perf_counter()
        self.result: _Prepared | None = None
        self._done = threading.Event()
        threading.Thread(target=self._run, args=(work,), name="conductor-ahead",
                         daemon=True).start()

    def _run(self, work: Callable[[], _Prepared]) -> None:
        try:
            self.result = work()
        except Exception:  # the ply redoes the work and reports what fails
            self.result = None
        finally:
            self._done.set()

    def wait(self) -> _Prepared | None:
        """The prepared work once finished, None if it failed or took too long."""
        return self.result if self._done.wait(AHEAD_WAIT_S) else None


class Conductor:
    """Plays plies of a Game through the ports, recording report rows."""

    def __init__(self, game: Game, ports: Ports, sides: Sides, *,
                 human_input: HumanInput | None = None,
                 on_ply: Callable[[dict[str, Any]], None] | None = None,
                 on_prompt_error: Callable[[str], None] | None = None,
                 persist: Callable[[], None] | None = None,
                 show: Callable[[str], None] | None = None,
                 clocks: Clocks | None = None, draw_claims: bool = True,
                 movetime_s: float = 0.1, geo: g.Geometry = g.PAPER,
                 on_accepted: Callable[[str], None] | None = None,
                 on_activity: Activity | None = None,
                 human_fix: HumanInput | None = None):
        self.geo = geo
        """The cell's geometry: square centres for re-placing and placement errors."""
        self.game = game
        self.ports = ports
        self.sides = sides
        self.human_input = human_input
        self.on_ply = on_ply
        self.on_prompt_error = on_prompt_error
        self.persist = persist
        self.show = show
        """Shows the human the board and help (None: nothing is shown)."""
        self.claim_after: GameEnd | None = None
        """A draw claimed with the move just played ("draw MOVE", or a robot's claim with its
        move): the game ends after it."""
        self.flag_fell: GameEnd | None = None
        """The mover's clock ran out during the ply just played: the game ends after it (the
        arm at rest, the board confirmed)."""
        self.clocks = clocks
        """The sides' clocks (None: no time control)."""
        self.draw_claims = draw_claims
        """Robots claim the draws they are entitled to (False: --no-draw-claims)."""
        self.movetime_s = movetime_s
        """The most an engine thinks per move (--movetime); a clock may give it less."""
        self._motion_s: dict[str, float] = {}
        """Colour -> its robot's last arm motion (sim s): the motion its next move expects."""
        self._turn_started = time.perf_counter()
        """When the side to move's clock started (the ply's start)."""
        self.carried_faults: list[str] = []
        """Faults seen since the last ply (a recovery), reported with the next ply."""
        self.last_ply: int | None = None
        """The game stops after this ply (--max-plies): nothing is prepared beyond it."""
        self._last_image: Image | None = None
        """The latest image of a clean ply: the next ply's before-image."""
        self._ahead: _Ahead | None = None
        self.on_accepted = on_accepted
        """Told (in words) each human input that was taken: a move, a resignation, a claim."""
        self.on_activity = on_activity
        self.human_fix = human_fix
        """Asks the human to put a wrong board right (None: the human input asks)."""
        self.draw_offer: str | None = None
        """The colour whose draw offer stands (made with its move); the robot answers it
        before its reply move."""
        self.offer_answer = ""
        """The robot's answer to the last offer, in words (for a page)."""

    def activity(self, what: str, detail: str = "") -> None:
        """Say what the robot side does now (no-op without a listener)."""
        if self.on_activity:
            self.on_activity(what, detail)

    def forget(self) -> None:
        """Something outside the loop changed the board or the robot (a recovery, a resume):
        the next ply takes a fresh image and prepares its move itself; a claim made with a
        move that was not confirmed is void."""
        self._last_image, self._ahead = None, None
        self.claim_after = self.flag_fell = None
        self.draw_offer = None

    def choose_robot_move(self) -> tuple[chess.Move, BestMoveReply | None]:
        """The robot's move and the engine's reply (None for PGN moves)."""
        move, reply = self._pick_move(self.game)
        self._note_engine(reply)
        return move, reply

    def _pick_move(self, game: Game) -> tuple[chess.Move, BestMoveReply | None]:
        """The robot's move in `game` and the engine's reply (None for a PGN move); changes
        nothing, so the helper thread can ask it for a copy of the game."""
        board = game.board
        moves = self.sides.pgn_moves
        if moves is not None:
            if game.ply >= len(moves):
                raise GameFault(f"the PGN has only {len(moves)} plies; ply {game.ply + 1} "
                                "has no move")
            move = chess.Move.from_uci(moves[game.ply])
            if move not in board.legal_moves:
                raise GameFault(f"PGN move {moves[game.ply]} is illegal at ply "
                                f"{game.ply + 1}")
            return move, None
        color = color_name(board.turn)
        if self.clocks is not None and self.clocks.runs(color):
            control = self.clocks.controls[color]
            assert control is not None
            think = think_time_s(self.clocks.left_s(color), control.increment_s,
                                 self._motion_s.get(color, MOTION_GUESS_S), self.movetime_s)
            reply = self.ports.best_move(board, color, movetime_s=think)
        else:
            reply = self.ports.best_move(board, color)
        return chess.Move.from_uci(reply.move.uci), reply

    def _note_engine(self, reply: BestMoveReply | None) -> None:
        """Which engine played the side to move, for the PGN tags."""
        if reply is None:
            return
        color = color_name(self.game.board.turn)
        options = self.game.record.options
        if reply.engine_name:
            options[f"engine_{color}"] = reply.engine_name
        options[f"skill_emulated_{color}"] = reply.skill_emulated

    def read_human_move(self) -> chess.Move:
        """Show the board, then ask until the human types a legal move (SAN or UCI) or a
        command (help, resign, draw); refused input says why. GameEnd on resign or a granted
        draw claim."""
        if self.human_input is None:
            raise GameFault("a human side needs standard input")
        board = self.game.board
        color = "White" if board.turn == chess.WHITE else "Black"
        if self.show:
            self.show(board_diagram(board, board.turn))
        self.activity("waiting_for_you", f"{color} to move")
        for _ in range(1000):
            try:
                text = self.human_input(board, f"{color} to move (SAN or UCI, or help)"
                                               f"{self._clocks_shown()}: ")
            except EOFError:
                raise GameFault("standard input ended while waiting for a human move") from None
            self._flag_before_move()
            try:
                move = self._human_command(board, color, text)
            except MoveInputError as exc:
                if self.on_prompt_error:
                    self.on_prompt_error(f"refused: {exc}")
                continue
            except GameEnd as end:
                if self.on_accepted:
                    self.on_accepted(end.text)
                raise
            if move is not None:
                if self.on_accepted:
                    self.on_accepted(f"{board.san(move)}: the hand makes it, then the camera "
                                     "confirms it")
                return move
        raise GameFault("no legal move after 1000 tries")

    def _clocks_shown(self) -> str:
        """Both clocks as they stand now, the side to move's running (for the prompt)."""
        if self.clocks is None or not self.clocks.remaining_s:
            return ""
        mover = color_name(self.game.board.turn)
        elapsed = time.perf_counter() - self._turn_started
        shown = ", ".join(
            f"{c.capitalize()} {clock_text(self.clocks.left_s(c, elapsed if c == mover else 0))}"
            for c in self.clocks.remaining_s)
        return f" [clocks: {shown}]"

    def clock_elapsed_s(self) -> float:
        """Wall seconds since the side to move's turn began (its clock runs from then)."""
        return time.perf_counter() - self._turn_started

    def out_of_time(self) -> bool:
        """Whether the side to move's clock has run out (its flag falls at its next input)."""
        color = color_name(self.game.board.turn)
        if self.clocks is None or not self.clocks.runs(color):
            return False
        return self.clock_elapsed_s() >= self.clocks.left_s(color)

    def _flag_before_move(self) -> None:
        """GameEnd when the side to move ran out of time before its move was made: nothing
        moves (a robot's arm has not started; a human's move is not played)."""
        board = self.game.board
        color = color_name(board.turn)
        if self.clocks is None or not self.clocks.runs(color):
            return
        if time.perf_counter() - self._turn_started < self.clocks.left_s(color):
            return
        self.clocks.remaining_s[color] = 0.0
        self.game.record.clocks_s = dict(self.clocks.remaining_s)
        raise GameEnd(*flag_result(board, board.turn), self._flag_text(board, board.turn))

    @staticmethod
    def _flag_text(board: chess.Board, flagged: chess.Color, san: str | None = None) -> str:
        who = "White" if flagged == chess.WHITE else "Black"
        when = f"during its move {san}" if san else "before it moved"
        if board.has_insufficient_material(not flagged):
            other = "Black" if flagged == chess.WHITE else "White"
            return f"{who}'s flag fell {when}; {other} cannot mate: drawn"
        return f"{who} lost on time (its flag fell {when})"

    def _robot_claims(self, board: chess.Board, reply: BestMoveReply | None) -> bool:
        """Whether the robot to move in `board` claims an available draw: always against a
        robot (an arbiter's rule: the moment it is entitled); against a human unless its engine
        scores the position above CLAIM_MAX_SCORE_CP for it."""
        if not self.draw_claims or self.sides.pgn_moves is not None:
            return False  # robots replaying --pgn-in play its moves to its own end
        if self.sides.actor(not board.turn) == "robot" or reply is None:
            return True
        if reply.mate_in is not None:
            return reply.mate_in < 0
        return reply.score_cp is None or reply.score_cp <= CLAIM_MAX_SCORE_CP

    def _human_command(self, board: chess.Board, color: str, text: str) -> chess.Move | None:
        """A move to play, None after help; GameEnd, or MoveInputError saying why not."""
        words = text.strip().split()
        command = words[0].lower() if words else ""
        if command in ("help", "?"):
            if self.show:
                legal = " ".join(sorted(board.san(m) for m in board.legal_moves))
                self.show(f"{HUMAN_HELP}\nlegal moves: {legal}")
            return None
        if command == "resign" and len(words) == 1:
            result = "0-1" if board.turn == chess.WHITE else "1-0"
            raise GameEnd(result, "resignation", f"{color} resigned")
        if command == "draw":
            if len(words) == 1:
                rule = claimable_draw(board)
                if rule is None:
                    raise MoveInputError(f"no draw to claim: {why_no_draw(board)}")
                raise GameEnd("1/2-1/2", rule, f"draw claimed by {color}: {DRAW_RULES[rule]}")
            move = parse_move(board, " ".join(words[1:]))
            after = board.copy()
            after.push(move)
            rule = claimable_draw(after)
            if rule is None:
                raise MoveInputError(f"no draw to claim after {board.san(move)}: "
                                     f"{why_no_draw(after)}")
            self.claim_after = GameEnd("1/2-1/2", rule, f"draw claimed by {color} with "
                                       f"{board.san(move)}: {DRAW_RULES[rule]}")
            return move
        if command == "offer":
            if len(words) == 1:
                raise MoveInputError("offer a draw with your move: offer MOVE")
            if self.sides.actor(not board.turn) != "robot":
                raise MoveInputError("a draw offer goes to a robot; the other side is human")
            move = parse_move(board, " ".join(words[1:]))
            self.draw_offer = color.lower()
            return move
        return parse_move(board, text)

    def _answer_offer(self, board: chess.Board, reply: BestMoveReply | None) -> None:
        """The robot to move answers a draw offer made with the last move: it accepts
        (GameEnd) when it would claim a draw now (`_robot_claims`: its engine sees no more than
        +0.5 for it), otherwise declines and plays on."""
        offered, self.draw_offer = self.draw_offer, None
        if offered is None:
            return
        robot = color_name(board.turn).capitalize()
        if self.sides.pgn_moves is None and reply is not None and \
                self._robot_claims(board, reply):
            raise GameEnd("1/2-1/2", "draw_agreed",
                          f"draw agreed: {offered.capitalize()} offered, {robot} accepted")
        self.offer_answer = f"{robot} declined the draw offer"

    def play_ply(self) -> dict[str, Any]:
        """One whole ply: the robot's or the human's turn, verify (move detection), repair (a
        full read, re-placing, re-centring); returns its report row (also appended to the
        record)."""
        started = self._turn_started = time.perf_counter()
        before, self._last_image = self._last_image, None
        try:
            return self._play(started, before)
        except BaseException:
            self._ahead = None
            raise

    def _play(self, started: float, before: Image | None) -> dict[str, Any]:
        game, ports = self.game, self.ports
        board = game.board
        color = color_name(board.turn)
        actor = self.sides.actor(board.turn)
        times = _PlyTimes()
        if before is None:
            before = self._image(times)
        move = self.robot_turn(times, started) if actor == "robot" else self.human_turn(times)
        targets = ply_targets(game, move, by_robot=actor == "robot", geo=self.geo)
        after = self._image(times)
        san = board.san(move)
        self.activity("verifying", f"vision reads {san} from the camera")
        expected = board.copy()
        expected.push(move)
        detection, reread, faults = self.verify(move, expected, before, after, times)
        if faults:
            self._ahead = None  # when in doubt: the next ply starts afresh
        after = self.repair(move, san, expected, detection, reread, after, actor, faults)
        clock_s, used_s = self._charge_clock(color, actor, started, times, expected, san)
        t = time.perf_counter()
        errors = placement_errors_mm(ports.truth(), targets)
        times.truth_ms = (time.perf_counter() - t) * 1000.0
        game.advance(move, by_robot=actor == "robot")
        row: dict[str, Any] = {
            "ply": game.ply, "color": color, "actor": actor,
            "move_uci": move.uci(), "san": san,
            "detected_uci": detection.move_uci, "detection_ok": detection.move_uci == move.uci(),
            "detection_confidence": detection.confidence,
            "confirmed_by": "detection" if detection.move_uci == move.uci() else "board_read",
            "fen_after": game.fen,
            "timing": times.row(time.perf_counter() - started),
            "placement_error_mm": errors,
            "faults": faults,
            "clock_s": clock_s, "clock_used_s": used_s,
        }
        game.record.plies.append(row)
        ports.publish(GameState(fen=game.fen, ply=game.ply, last_move_uci=move.uci(),
                                last_move_san=san, result=game.record.result,
                                stamp_s=after.stamp_s), after)
        if not faults:
            self._last_image = after
        if self.on_ply:
            self.on_ply(row)
        return row

    def _charge_clock(self, color: str, actor: str, started: float, times: _PlyTimes,
                      after: chess.Board, san: str) -> tuple[float | None, float | None]:
        """The mover's clock once its move is confirmed: (clock after the move, time used),
        (None, None) without a clock. A robot is charged its motion in robot time
        (clock.robot_charge_s), a human wall time. A flag that fell during the move ends the
        game after this ply: the arm is at rest and the board confirmed (flag_fell)."""
        if actor == "robot":
            self._motion_s[color] = times.motion_s
        if self.clocks is None or not self.clocks.runs(color):
            return None, None
        wall = time.perf_counter() - started
        used = (robot_charge_s(wall, times.execute_wall_s, times.motion_s)
                if actor == "robot" else wall)
        flagged = not after.turn
        if self.clocks.charge(color, used):
            self.flag_fell = GameEnd(*flag_result(after, flagged),
                                     self._flag_text(after, flagged, san))
        self.game.record.clocks_s = dict(self.clocks.remaining_s)
        return self.clocks.remaining_s[color], round(used, 3)

    def _image(self, times: _PlyTimes) -> Image:
        t = time.perf_counter()
        image = self.ports.image()
        times.image_ms += (time.perf_counter() - t) * 1000.0
        return image

    def robot_turn(self, times: _PlyTimes, started: float | None = None) -> chess.Move:
        """The robot's move: chosen (solver or PGN) and planned, or taken as prepared during
        the last ply; then the next ply's preparation starts, and this move is written ahead
        and executed. `started`: when the ply began (for the time it waited on the engine)."""
        game, ports = self.game, self.ports
        board = game.board
        rule = claimable_draw(board)
        if rule is not None and self._robot_claims(board, None) \
                and self.sides.actor(not board.turn) == "robot":
            raise GameEnd("1/2-1/2", rule, f"draw claimed by {color_name(board.turn).capitalize()}"
                                           f": {DRAW_RULES[rule]}")
        self.activity("thinking")
        ready = self._take_prepared(started or time.perf_counter(), times)
        if ready is not None:
            move, plan, reply = ready.move, ready.plan, ready.reply
            self._note_engine(ready.reply)
        else:
            move, reply = self.choose_robot_move()
            times.solver_ms = reply.engine_ms if reply else 0.0
            times.solver_wait_ms = times.solver_ms
            slot, reserve = game.robot_plan_inputs(move)
            t = time.perf_counter()
            plan = ports.plan(PlanRequest(fen=game.board.fen(), move_uci=move.uci(),
                                          discard_slot=slot, reserve_piece=reserve))
            times.plan_ms = (time.perf_counter() - t) * 1000.0
        times.plan_compute_ms = plan.plan_ms
        self._answer_offer(board, reply)
        self._robot_claim(board, move, reply)
        self._flag_before_move()
        self._prepare_next(move)
        self._write_ahead(move, times)
        self.activity("moving", f"the arm plays {board.san(move)}")
        t = time.perf_counter()
        times.motion_s = ports.execute(plan.trajectory)
        times.execute_wall_s = time.perf_counter() - t
        return move

    def _robot_claim(self, board: chess.Board, move: chess.Move,
                     reply: BestMoveReply | None) -> None:
        """The robot's draw claim once its move is known: GameEnd (no move) when the position
        allows one now, else a claim made with `move` when the position after it allows one
        (claim_after); nothing when it does not claim (`_robot_claims`)."""
        color = color_name(board.turn).capitalize()
        rule = claimable_draw(board)
        if rule is not None and self._robot_claims(board, reply):
            raise GameEnd("1/2-1/2", rule, f"draw claimed by {color}: {DRAW_RULES[rule]}")
        after = board.copy()
        after.push(move)
        rule = claimable_draw(after)
        if rule is not None and self._robot_claims(board, reply):
            self.claim_after = GameEnd("1/2-1/2", rule, f"draw claimed by {color} with "
                                       f"{board.san(move)}: {DRAW_RULES[rule]}")

    def _take_prepared(self, started: float, times: _PlyTimes) -> _Prepared | None:
        """The move and plan prepared for this ply, if the game is where they assumed (same
        ply and position, same discard slot and reserve piece); None: do them now. Fills in
        their times: solver_ms and plan_ms as measured on the helper, solver_wait_ms the part
        of the engine search inside this ply, ahead_ms the engine and planning done before the
        ply began."""
        ahead, self._ahead = self._ahead, None
        game = self.game
        if ahead is None or ahead.ply != game.ply or ahead.fen != game.board.fen():
            return None
        ready = ahead.wait()
        if ready is None or game.robot_plan_inputs(ready.move) != ready.inputs:
            return None
        times.solver_ms = ready.reply.engine_ms if ready.reply else 0.0
        times.solver_wait_ms = min(times.solver_ms,
                                   max(0.0, (ready.engine_done - started) * 1000.0))
        times.plan_ms = ready.plan_ms
        times.ahead_ms = (min(started, ready.done) - ahead.started) * 1000.0
        return ready

    def _prepare_next(self, move: chess.Move) -> None:
        """Start preparing the next ply's robot move and plan, assuming `move` goes through;
        nothing when the next side is a human, or the game ends with this move or this ply."""
        game = self.game
        if (self.sides.actor(not game.board.turn) != "robot" or self.claim_after is not None
                or (self.last_ply is not None and game.ply + 1 >= self.last_ply)
                or (self.sides.pgn_moves is not None
                    and game.ply + 1 >= len(self.sides.pgn_moves))):
            return
        record = record_copy(game)
        after = game.board.copy(stack=False)
        after.push(move)

        def work() -> _Prepared:
            trial = Game(record)
            trial.advance(move, by_robot=True)
            over = trial.over()
            if over is not None:
                raise GameEnd(*over, "the game ends with this move")
            next_move, reply = self._pick_move(trial)
            engine_done = time.perf_counter()
            slot, reserve = trial.robot_plan_inputs(next_move)
            plan = self.ports.plan(PlanRequest(fen=trial.board.fen(), move_uci=next_move.uci(),
                                               discard_slot=slot, reserve_piece=reserve))
            done = time.perf_counter()
            return _Prepared(move=next_move, reply=reply, engine_done=engine_done,
                             inputs=(slot, reserve), plan=plan,
                             plan_ms=(done - engine_done) * 1000.0, done=done)

        self._ahead = _Ahead(game.ply + 1, after.fen(), work)

    def human_turn(self, times: _PlyTimes) -> chess.Move:
        """The human's typed move, written ahead, then made by hand (the sim's teleports)."""
        move = self.read_human_move()
        self._write_ahead(move, times)
        self.activity("moving", f"the hand makes {self.game.board.san(move)}")
        for tp in self.game.hand_teleports(move):
            self.ports.teleport(tp.piece, tp.space)
        return move

    def _write_ahead(self, move: chess.Move, times: _PlyTimes) -> None:
        self.game.record.pending_uci = move.uci()
        t = time.perf_counter()
        if self.persist:
            self.persist()  # write-ahead: a crash from here on is resumed knowing the move
        times.persist_ms = (time.perf_counter() - t) * 1000.0

    def verify(self, move: chess.Move, expected: chess.Board, before: Image, after: Image,
               times: _PlyTimes) -> tuple[DetectMoveReply, ReadBoardReply | None, list[str]]:
        """Vision's reading of the move; where it disagrees with what was made, a fault and a
        full board read against the expected position. Returns the detection, that read (None
        when the detection agreed) and the ply's faults so far."""
        ports = self.ports
        fen = self.game.board.fen()
        t = time.perf_counter()
        try:
            detection = ports.detect(fen, before, after)
            times.vision_ms = (time.perf_counter() - t) * 1000.0
        finally:
            # Recorded once vision has answered (or failed to): the images' PNG took 2-3 ms,
            # and the report's vision round trip is vision's own.
            ports.record_vision_inputs(fen, before, after)
        faults: list[str] = [*self.carried_faults, *ports.notes()]
        self.carried_faults = []
        if detection.move_uci == move.uci():
            return detection, None, faults
        seen = detection.move_uci or "no legal move"
        squares = ", ".join(detection.desync_squares) or "none named"
        faults.append(f"detection: vision read {seen} (confidence "
                      f"{detection.confidence:.2f}; {detection.reason or 'no reason'}; "
                      f"squares {squares}) but {move.uci()} was executed")
        return detection, ports.read_board(after, expected.fen()), faults

    def repair(self, move: chess.Move, san: str, expected: chess.Board,
               detection: DetectMoveReply, reread: ReadBoardReply | None, after: Image,
               actor: str, faults: list[str]) -> Image:
        """Put the board right after verify: a board that does not show the move is repaired
        or stops the game (GameFault); pieces far off centre are re-centred. Returns the
        latest image of the board."""
        offsets = detection.off_centre_xy_m
        if reread is not None:
            if reread.matches_expected:
                faults.append("resync: a full board read matches the executed move")
            else:
                reread, after = self._repair_or_stop(move, san, expected, reread, actor,
                                                     detection, faults)
            offsets = reread.off_centre_xy_m
        return self._recentre(move, expected, offsets, faults) or after

    def _repair_or_stop(self, move: chess.Move, san: str, expected: chess.Board,
                        read: ReadBoardReply, actor: str, detection: DetectMoveReply,
                        faults: list[str]) -> tuple[ReadBoardReply, Image]:
        """The board does not show the executed move: re-place a robot's dropped piece, or ask
        a human to put the board right; GameFault naming the squares when neither works."""
        ports, game = self.ports, self.game
        what = f"ply {game.ply + 1} ({san})"
        if actor == "robot":
            early = moved_before_finished(read.placement, expected, game.board.turn)
            if early is not None:
                raise GameFault(f"{what}: {early}")
            found = misplaced_piece(read, expected)
            if found is not None:
                seen_on, belongs_on = found
                dx, dy = read.off_centre_xy_m.get(seen_on, (0.0, 0.0))[:2]
                cx, cy = self.geo.square_center(seen_on)
                name = game_after(game, move).record.pieces.get(belongs_on, "the piece")
                self._reposition(move, expected, Reposition(square=belongs_on, x_m=cx + dx,
                                                            y_m=cy + dy))
                image = ports.image()
                check = ports.read_board(image, expected.fen())
                if check.matches_expected:
                    faults.append(f"repaired: {name} of {move.uci()} lay on {seen_on} instead "
                                  f"of {belongs_on} (dropped?); re-placed on {belongs_on}")
                    return check, image
                read = check
            raise GameFault(self._board_fault(what, read, detection))
        ask = self.human_fix or self.human_input
        if ask is not None:
            for _ in range(HUMAN_FIX_TRIES):
                prompt = (f"{self._board_fault(what, read, detection, stopped=False)}: put "
                          "the pieces right and press Enter (or type stop): ")
                try:
                    text = ask(game.board, prompt)
                except EOFError:
                    break
                if text.strip().lower() == "stop":
                    break
                image = ports.image()
                read = ports.read_board(image, expected.fen())
                if read.matches_expected:
                    faults.append(f"human fixed the board after {move.uci()}; a full read "
                                  "matches it")
                    return read, image
        raise GameFault(self._board_fault(what, read, detection))

    @staticmethod
    def _board_fault(what: str, read: ReadBoardReply, detection: DetectMoveReply, *,
                     stopped: bool = True) -> str:
        text = (f"{what}: the board does not show the move; squares "
                f"{', '.join(read.mismatched_squares)} differ")
        if detection.desync_squares:
            text += f" (vision saw changes at {', '.join(detection.desync_squares)})"
        if stopped:
            text += ("; game stopped without advancing (a piece fallen or standing between "
                     "squares? put it right, then --resume)")
        return text

    def _reposition(self, move: chess.Move, expected: chess.Board, fix: Reposition) -> None:
        """Plan and execute one reposition in the position after `move` (`expected`), by the
        arm on the square's half of the board (both reach every square)."""
        arm = "w" if fix.square[1] in "1234" else "b"
        actor = self.sides.actor(self.game.board.turn)
        slots = game_after(self.game, move, by_robot=actor == "robot").record.tray_used
        plan = self.ports.plan(PlanRequest(fen=expected.fen(), move_uci="",
                                           discard_slot=slots[arm], repositions=(fix,),
                                           arm=arm))  # type: ignore[arg-type]
        self.ports.execute(plan.trajectory)

    def _recentre(self, move: chess.Move, expected: chess.Board,
                  offsets: dict[str, tuple[float, ...]], faults: list[str]) -> Image | None:
        """Re-centre every piece standing more than RECENTRE_MM off; returns the last check
        image (None when nothing was done). GameFault if a check shows a wrong board."""
        far = sorted((sq for sq, d in offsets.items() if math.hypot(d[0], d[1]) * 1e3
                      > RECENTRE_MM), key=lambda sq: -math.hypot(*offsets[sq][:2]))
        if not far:
            return None
        names = game_after(self.game, move).record.pieces
        image: Image | None = None
        for sq in far[:MAX_RECENTRES]:
            dx, dy = offsets[sq][:2]
            cx, cy = self.geo.square_center(sq)
            self._reposition(move, expected, Reposition(square=sq, x_m=cx + dx, y_m=cy + dy))
            image = self.ports.image()
            check = self.ports.read_board(image, expected.fen())
            if not check.matches_expected:
                raise GameFault(f"ply {self.game.ply + 1}: re-centring the piece on {sq} left "
                                f"a wrong board; squares {', '.join(check.mismatched_squares)} "
                                "differ; game stopped without advancing")
            now = check.off_centre_mm.get(sq, 0.0)
            mm = math.hypot(dx, dy) * 1e3
            faults.append(f"repaired: {names.get(sq, 'the piece')} on {sq} was {mm:.1f} mm off "
                          f"centre; re-centred" + (f" (still {now:.1f} mm off)"
                                                   if now > RECENTRE_MM else ""))
        return image


def record_copy(game: Game) -> GameRecord:
    """A private copy of the game's record without its ply rows (they only grow, and are not
    needed to choose or plan a move), made on the game's thread for the helper."""
    rec = game.record
    return replace(rec, moves_uci=list(rec.moves_uci), pieces=dict(rec.pieces),
                   tray_used=dict(rec.tray_used), reserve_used=list(rec.reserve_used),
                   plies=[], options=copy.deepcopy(rec.options), faults=[])


def game_after(game: Game, move: chess.Move, *, by_robot: bool = True) -> Game:
    """A copy of the game with `move` played (piece names, trays); the game is unchanged."""
    trial = Game(copy.deepcopy(game.record))
    trial.advance(move, by_robot=by_robot)
    return trial


def misplaced_piece(read: ReadBoardReply, expected: chess.Board) -> tuple[str, str] | None:
    """(square seen on, square it belongs on) when the read board differs from the expected one
    by exactly one piece standing on the wrong square, else None."""
    seen = chess.Board(None)
    try:
        seen.set_board_fen(read.placement)
    except ValueError:
        return None
    if len(read.mismatched_squares) != 2:
        return None
    a, b = (chess.parse_square(s) for s in read.mismatched_squares)
    for on, home in ((a, b), (b, a)):
        piece = seen.piece_at(on)
        if (piece is not None and expected.piece_at(home) == piece
                and seen.piece_at(home) is None and expected.piece_at(on) is None):
            return chess.square_name(on), chess.square_name(home)
    return None


def ply_targets(game: Game, move: chess.Move, *, by_robot: bool,
                geo: g.Geometry = g.PAPER) -> dict[str, tuple[float, float]]:
    """Where each piece a ply moves should end up (square centre or tray slot centre)."""
    return targets_xy(game.carries(move, by_robot=by_robot), geo)


def placement_errors_mm(truth: PiecePoses | None,
                        targets: dict[str, tuple[float, float]]) -> dict[str, float]:
    """Ground-truth distance of each moved piece from its target; {} without ground truth."""
    if truth is None:
        return {}
    poses = {p.piece: p for p in truth.poses}
    return {name: round(math.hypot(poses[name].x_m - x, poses[name].y_m - y) * 1000.0, 3)
            for name, (x, y) in targets.items() if name in poses}
