"""The game loop (paper Fig. 4, done right), against injected ports: no bus here.

Each ply: image before → robot: solver (or the PGN) → planner → robot executes (a capture in
two plans, the camera checking between them that the victim left its square); human: a typed
move (human_input.py) → the sim's hand teleports → image after → vision detects the move, and
the board is put right where it does not show it (repair.py) → the game advances on the
detected move; it never advances on a wrong board.

Robots claim threefold-repetition and fifty-move draws as an arbiter would (draws.py), at their
turn or with the move that makes the claim good. With clocks (clock.py) each ply is charged to
the mover once its move is confirmed; a flag that falls during an arm's motion ends the game
after that ply, with the arm at rest and the board confirmed.

Two things overlap or are reused, each with a rule that falls back to doing the work afresh:
- A ply's last image is the next ply's before-image, so consecutive images chain: a change to
  the board between plies that nobody announced falls inside the next ply's before/after pair,
  where move detection sees it as it sees a change during a ply. A recovery or resume (the
  session calls `forget`), a ply that raised, or a ply that had any fault drops it, and the next
  ply takes a fresh image.
- The next ply's robot move and plans are prepared while this one executes (lookahead.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import chess

from schemas.messages import (
    Activity,
    Actor,
    BestMoveReply,
    Color,
    GameState,
    Image,
    PlanReply,
    PlyRecord,
    PlyTiming,
)
from services.common import geometry as g
from services.common.cell import MagnetSpec
from services.common.chess_moves import color_name
from services.conductor import draws, lookahead
from services.conductor.clock import (
    MOTION_GUESS_S,
    Clocks,
    clock_text,
    flag_result,
    flag_text,
    robot_charge_s,
    think_time_s,
)
from services.conductor.game import Game, MoveInputError, board_diagram, claimable_draw
from services.conductor.human_input import human_command
from services.conductor.options import with_engine
from services.conductor.ports import (
    ActivityListener,
    GameEnd,
    GameFault,
    HandSeen,
    HumanInput,
    Ports,
)
from services.conductor.repair import BoardCheck, placement_errors_mm, ply_targets

NO_TIME = PlyTiming(vision_ms=0.0, solver_ms=0.0, plan_ms=0.0, motion_s=0.0, wall_s=0.0)
"""A ply's timing before any stage was measured."""


def rounded(timing: PlyTiming, wall_s: float) -> PlyTiming:
    """The report's figures: milliseconds to 0.01, seconds to 0.001, `wall_s` filled in."""
    values = {f.name: float(getattr(timing, f.name)) for f in fields(PlyTiming)}
    values["wall_s"] = wall_s
    return PlyTiming(
        **{name: round(v, 3 if name.endswith("_s") else 2) for name, v in values.items()}
    )


@dataclass
class Sides:
    """Who plays each colour and where robot moves come from."""

    white: Actor = "robot"
    black: Actor = "robot"
    pgn_moves: list[str] | None = None
    """UCI moves the robots play instead of asking the engine (mainline of --pgn-in)."""

    def actor(self, color: chess.Color) -> Actor:
        return self.white if color == chess.WHITE else self.black


@dataclass
class Hooks:
    """Who the loop tells what, and asks (each None: nobody)."""

    human_input: HumanInput | None = None
    """Asks the human to move."""
    human_fix: HumanInput | None = None
    """Asks the human to put a wrong board right (None: the human input asks)."""
    on_ply: Callable[[PlyRecord], None] | None = None
    """Each finished ply's row."""
    on_prompt_error: Callable[[str], None] | None = None
    """A refused human input, with the reason."""
    on_accepted: Callable[[str], None] | None = None
    """Told (in words) each human input that was taken: a move, a resignation, a claim."""
    persist: Callable[[], None] | None = None
    """Writes the state ahead of a move (a crash from there on is resumed knowing it)."""
    show: Callable[[str], None] | None = None
    """Shows the human the board and help."""
    on_activity: ActivityListener | None = None
    """What the robot side does now."""
    hand_seen: HandSeen | None = None
    """Whether the workspace monitor saw a hand in this ply: who moved a piece the ply did not."""


class Conductor:
    """Plays plies of a Game through the ports, recording report rows."""

    def __init__(
        self,
        game: Game,
        ports: Ports,
        sides: Sides,
        *,
        clocks: Clocks | None = None,
        draw_claims: bool = True,
        movetime_s: float = 0.1,
        geo: g.Geometry = g.PAPER,
        grip_radius_m: float = MagnetSpec().grip_radius_m,
        hooks: Hooks | None = None,
    ):
        self.game, self.ports, self.sides = game, ports, sides
        self.hooks = hooks or Hooks()
        self.geo = geo
        """The cell's geometry: square centres for re-placing and placement errors."""
        humans = frozenset(c for c in chess.COLORS if sides.actor(c) == "human")
        self.board_check = BoardCheck(ports, geo, humans, grip_radius_m)
        self.board_check.hand_seen = self.hooks.hand_seen
        self.board_check.ask_human = self.hooks.human_fix or self.hooks.human_input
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
        self._motion_s: dict[Color, float] = {}
        """Colour -> its robot's last arm motion (sim s): the motion its next move expects."""
        self._turn_started = time.perf_counter()
        """When the side to move's clock started (the ply's start)."""
        self.carried_faults: list[str] = []
        """Faults seen since the last ply (a recovery), reported with the next ply."""
        self.last_ply: int | None = None
        """The game stops after this ply (--max-plies): nothing is prepared beyond it."""
        self._last_image: Image | None = None
        """The latest image of a clean ply: the next ply's before-image."""
        self._ahead: lookahead.Ahead | None = None
        self._timing = NO_TIME
        """Where the ply under way spent its time so far."""
        self.draw_offer: Color | None = None
        """The colour whose draw offer stands (made with its move); the robot answers it
        before its reply move."""
        self.offer_answer = ""
        """The robot's answer to the last offer, in words (for a page)."""

    def activity(self, what: Activity, detail: str = "") -> None:
        """Say what the robot side does now (no-op without a listener)."""
        if self.hooks.on_activity:
            self.hooks.on_activity(what, detail)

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
                raise GameFault(
                    f"the PGN has only {len(moves)} plies; ply {game.ply + 1} has no move"
                )
            move = chess.Move.from_uci(moves[game.ply])
            if move not in board.legal_moves:
                raise GameFault(f"PGN move {moves[game.ply]} is illegal at ply {game.ply + 1}")
            return move, None
        color = color_name(board.turn)
        if self.clocks is not None and self.clocks.runs(color):
            control = self.clocks.controls[color]
            assert control is not None
            think = think_time_s(
                self.clocks.left_s(color),
                control.increment_s,
                self._motion_s.get(color, MOTION_GUESS_S),
                self.movetime_s,
            )
            reply = self.ports.best_move(board, color, movetime_s=think)
        else:
            reply = self.ports.best_move(board, color)
        return chess.Move.from_uci(reply.move.uci), reply

    def _note_engine(self, reply: BestMoveReply | None) -> None:
        """Which engine played the side to move, for the PGN tags."""
        if reply is None:
            return
        rec = self.game.record
        rec.options = with_engine(
            rec.options, color_name(self.game.board.turn), reply.engine_name, reply.skill_emulated
        )

    def read_human_move(self) -> chess.Move:
        """Show the board, then ask until the human types a legal move (SAN or UCI) or a
        command (human_input.py); refused input says why. GameEnd on resign or a granted
        draw claim."""
        hooks = self.hooks
        if hooks.human_input is None:
            raise GameFault("a human side needs standard input")
        board = self.game.board
        color = "White" if board.turn == chess.WHITE else "Black"
        if hooks.show:
            hooks.show(board_diagram(board, board.turn))
        self.activity("waiting_for_you", f"{color} to move")
        for _ in range(1000):
            try:
                text = hooks.human_input(
                    board, f"{color} to move (SAN or UCI, or help){self._clocks_shown()}: "
                )
            except EOFError:
                raise GameFault("standard input ended while waiting for a human move") from None
            self._flag_before_move()
            move = self._take_human_line(board, text)
            if move is not None:
                if hooks.on_accepted:
                    hooks.on_accepted(
                        f"{board.san(move)}: the hand makes it, then the camera confirms it"
                    )
                return move
        raise GameFault("no legal move after 1000 tries")

    def _take_human_line(self, board: chess.Board, text: str) -> chess.Move | None:
        """The move a typed line plays (None: help shown, or refused with the reason); a draw
        claimed or offered with it is noted; GameEnd on resign or a granted claim."""
        hooks = self.hooks
        try:
            choice = human_command(
                board, text, robot_opponent=self.sides.actor(not board.turn) == "robot"
            )
        except MoveInputError as exc:
            if hooks.on_prompt_error:
                hooks.on_prompt_error(f"refused: {exc}")
            return None
        except GameEnd as end:
            if hooks.on_accepted:
                hooks.on_accepted(end.text)
            raise
        if choice.move is None:
            if hooks.show:
                hooks.show(choice.shown)
            return None
        if choice.claim_after is not None:
            self.claim_after = choice.claim_after
        if choice.offers_draw:
            self.draw_offer = color_name(board.turn)
        return choice.move

    def _clocks_shown(self) -> str:
        """Both clocks as they stand now, the side to move's running (for the prompt)."""
        if self.clocks is None or not self.clocks.remaining_s:
            return ""
        mover = color_name(self.game.board.turn)
        elapsed = time.perf_counter() - self._turn_started
        shown = ", ".join(
            f"{c.capitalize()} {clock_text(self.clocks.left_s(c, elapsed if c == mover else 0))}"
            for c in self.clocks.remaining_s
        )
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
        raise GameEnd(*flag_result(board, board.turn), flag_text(board, board.turn))

    def _robot_claims(self, board: chess.Board, reply: BestMoveReply | None) -> bool:
        """Whether the robot to move in `board` claims an available draw (draws.robot_claims),
        unless it does not claim at all (--no-draw-claims, or replaying --pgn-in to its end)."""
        if not self.draw_claims or self.sides.pgn_moves is not None:
            return False
        return draws.robot_claims(reply, opponent=self.sides.actor(not board.turn))

    def _answer_offer(self, board: chess.Board, reply: BestMoveReply | None) -> None:
        """The robot to move answers a draw offer made with the last move: it accepts
        (GameEnd) when it would claim a draw now (`_robot_claims`: its engine sees no more than
        +0.5 for it), otherwise declines and plays on."""
        offered, self.draw_offer = self.draw_offer, None
        if offered is None:
            return
        robot = color_name(board.turn).capitalize()
        if self.sides.pgn_moves is None and reply is not None and self._robot_claims(board, reply):
            raise GameEnd(
                "1/2-1/2",
                "draw_agreed",
                f"draw agreed: {offered.capitalize()} offered, {robot} accepted",
            )
        self.offer_answer = f"{robot} declined the draw offer"

    def play_ply(self) -> PlyRecord:
        """One whole ply: the robot's or the human's turn, verify (move detection), repair (a
        full read, re-placing, re-centring); returns its report row (also appended to the
        record)."""
        started = self._turn_started = time.perf_counter()
        before, self._last_image = self._last_image, None
        self._timing = NO_TIME
        try:
            return self._play(started, before)
        except BaseException:
            self._ahead = None
            raise

    def _play(self, started: float, before: Image | None) -> PlyRecord:
        game = self.game
        board = game.board
        color = color_name(board.turn)
        actor = self.sides.actor(board.turn)
        if before is None:
            before = self._image()
        move = self.robot_turn(started) if actor == "robot" else self.human_turn()
        targets = ply_targets(game, move, by_robot=actor == "robot", geo=self.geo)
        after = self._image()
        san = board.san(move)
        self.activity("verifying", f"vision reads {san} from the camera")
        expected = board.copy()
        expected.push(move)
        detection, reread, faults, vision_ms = self.board_check.verify(
            game, move, expected, before, after
        )
        self._timing = replace(self._timing, vision_ms=vision_ms)
        faults, self.carried_faults = [*self.carried_faults, *faults], []
        if faults:
            self._ahead = None  # when in doubt: the next ply starts afresh
        after = self.board_check.repair(
            game, move, expected, detection, reread, after, actor, faults
        )
        clock_s, used_s = self._charge_clock(color, actor, started, expected, san)
        t = time.perf_counter()
        errors = placement_errors_mm(self.ports.truth(), targets)
        self._timing = replace(self._timing, truth_ms=(time.perf_counter() - t) * 1000.0)
        game.advance(move, by_robot=actor == "robot")
        read_right = detection.move_uci == move.uci()
        row = PlyRecord(
            ply=game.ply,
            color=color,
            actor=actor,
            move_uci=move.uci(),
            san=san,
            detected_uci=detection.move_uci,
            detection_ok=read_right,
            detection_confidence=detection.confidence,
            confirmed_by="detection" if read_right else "board_read",
            fen_after=game.fen,
            timing=rounded(self._timing, time.perf_counter() - started),
            placement_error_mm=errors,
            faults=tuple(faults),
            clock_s=clock_s,
            clock_used_s=used_s,
        )
        self._confirmed(row, after, faults)
        return row

    def _confirmed(self, row: PlyRecord, after: Image, faults: list[str]) -> None:
        """A ply's row is in: record it, publish the position, tell the listener."""
        game = self.game
        game.record.plies.append(row)
        self.ports.publish(
            GameState(
                fen=game.fen,
                ply=game.ply,
                last_move_uci=row.move_uci,
                last_move_san=row.san,
                result=game.record.result,
                stamp_s=after.stamp_s,
            ),
            after,
        )
        if not faults:
            self._last_image = after
        if self.hooks.on_ply:
            self.hooks.on_ply(row)

    def _charge_clock(
        self, color: Color, actor: Actor, started: float, after: chess.Board, san: str
    ) -> tuple[float | None, float | None]:
        """The mover's clock once its move is confirmed: (clock after the move, time used),
        (None, None) without a clock. A robot is charged its motion in robot time
        (clock.robot_charge_s), a human wall time. A flag that fell during the move ends the
        game after this ply: the arm is at rest and the board confirmed (flag_fell)."""
        if actor == "robot":
            self._motion_s[color] = self._timing.motion_s
        if self.clocks is None or not self.clocks.runs(color):
            return None, None
        wall = time.perf_counter() - started
        used = (
            robot_charge_s(wall, self._timing.execute_wall_s, self._timing.motion_s)
            if actor == "robot"
            else wall
        )
        flagged = not after.turn
        if self.clocks.charge(color, used):
            self.flag_fell = GameEnd(*flag_result(after, flagged), flag_text(after, flagged, san))
        self.game.record.clocks_s = dict(self.clocks.remaining_s)
        return self.clocks.remaining_s[color], round(used, 3)

    def _image(self) -> Image:
        t = time.perf_counter()
        image = self.ports.image()
        self._timing = replace(
            self._timing, image_ms=self._timing.image_ms + (time.perf_counter() - t) * 1000.0
        )
        return image

    def robot_turn(self, started: float | None = None) -> chess.Move:
        """The robot's move: chosen (solver or PGN) and planned, or taken as prepared during
        the last ply; then the next ply's preparation starts, and this move is written ahead
        and executed. `started`: when the ply began (for the time it waited on the engine)."""
        game, ports = self.game, self.ports
        board = game.board
        rule = claimable_draw(board)
        if (
            rule is not None
            and self._robot_claims(board, None)
            and self.sides.actor(not board.turn) == "robot"
        ):
            raise draws.claimed(rule, color_name(board.turn).capitalize())
        self.activity("thinking")
        ahead, self._ahead = self._ahead, None
        ready, self._timing = lookahead.take(
            ahead, game, started or time.perf_counter(), self._timing
        )
        if ready is not None:
            move, plans, reply = ready.move, ready.plans, ready.reply
            self._note_engine(ready.reply)
        else:
            move, reply = self.choose_robot_move()
            solver_ms = reply.engine_ms if reply else 0.0
            t = time.perf_counter()
            plans = tuple(ports.plan(request) for request in game.plan_requests(move))
            self._timing = replace(
                self._timing,
                solver_ms=solver_ms,
                solver_wait_ms=solver_ms,
                plan_ms=(time.perf_counter() - t) * 1000.0,
            )
        self._timing = replace(self._timing, plan_compute_ms=sum(p.plan_ms for p in plans))
        self._answer_offer(board, reply)
        self._robot_claim(board, move, reply)
        self._flag_before_move()
        self._prepare_next(move)
        self._write_ahead(move)
        self.activity("moving", f"the arm plays {board.san(move)}")
        self._execute(move, plans)
        return move

    def _execute(self, move: chess.Move, plans: tuple[PlanReply, ...]) -> None:
        """Run the move's plans; between a capture's two, the camera's check that its victim
        left its square (BoardCheck.lift_victim, which seeks one the magnet missed)."""
        t = time.perf_counter()
        motion_s = self.ports.execute(plans[0].trajectory)
        check_ms = 0.0
        if len(plans) > 1:
            c = time.perf_counter()
            seek_s, seek_wall_s = self.board_check.lift_victim(
                self.game, move, self.game.plan_requests(move)[0], self.carried_faults
            )
            check_ms = (time.perf_counter() - c - seek_wall_s) * 1000.0
            motion_s += seek_s
            for plan in plans[1:]:
                motion_s += self.ports.execute(plan.trajectory)
        self._timing = replace(
            self._timing,
            motion_s=motion_s,
            execute_wall_s=time.perf_counter() - t - check_ms / 1000.0,
            victim_check_ms=check_ms,
        )

    def _robot_claim(
        self, board: chess.Board, move: chess.Move, reply: BestMoveReply | None
    ) -> None:
        """The robot's draw claim once its move is known: GameEnd (no move) when the position
        allows one now, else a claim made with `move` when the position after it allows one
        (claim_after); nothing when it does not claim (`_robot_claims`)."""
        color = color_name(board.turn).capitalize()
        rule = claimable_draw(board)
        if rule is not None and self._robot_claims(board, reply):
            raise draws.claimed(rule, color)
        rule = claimable_draw(draws.after(board, move))
        if rule is not None and self._robot_claims(board, reply):
            self.claim_after = draws.claimed(rule, color, board.san(move))

    def _prepare_next(self, move: chess.Move) -> None:
        """Start preparing the next ply's robot move and plan, assuming `move` goes through;
        nothing when the next side is a human, or the game ends with this move or this ply."""
        game = self.game
        if (
            self.sides.actor(not game.board.turn) != "robot"
            or self.claim_after is not None
            or (self.last_ply is not None and game.ply + 1 >= self.last_ply)
            or (self.sides.pgn_moves is not None and game.ply + 1 >= len(self.sides.pgn_moves))
        ):
            return
        self._ahead = lookahead.start(game, move, self._pick_move, self.ports.plan)

    def human_turn(self) -> chess.Move:
        """The human's typed move, written ahead, then made by hand (the sim's teleports)."""
        move = self.read_human_move()
        self._write_ahead(move)
        self.activity("moving", f"the hand makes {self.game.board.san(move)}")
        for tp in self.game.hand_teleports(move):
            self.ports.teleport(tp.piece, tp.space)
        return move

    def _write_ahead(self, move: chess.Move) -> None:
        self.game.record.pending_uci = move.uci()
        t = time.perf_counter()
        if self.hooks.persist:
            self.hooks.persist()  # write-ahead: a crash from here on is resumed knowing the move
        self._timing = replace(self._timing, persist_ms=(time.perf_counter() - t) * 1000.0)
