"""One game session on the bus: set up or resume, play plies until the game ends, recover a
restarted robot, persist after every ply. `__main__` checks the options and calls `run`.

Prints one line per ply; writes game.pgn, state.json and report.json into the game directory
after every ply.
"""

from __future__ import annotations

import datetime
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import chess

from schemas.messages import (
    COLORS,
    Activity,
    Actor,
    ArmId,
    Color,
    GameOptions,
    GameView,
    Image,
    PlyRecord,
    PlySafety,
    SafetyEvent,
)
from services.common import bus, recording, run_options
from services.common.cell import PAPER_CELL, Cell
from services.conductor import persistence
from services.conductor.adapter import (
    SERVICE_NAME,
    BusPorts,
    EngineSettings,
    log_board,
    log_ply_row,
)
from services.conductor.clock import Clocks, TimeControl, clock_text, parse_time_control
from services.conductor.console import printed, progress_line, stdin_input
from services.conductor.game import Game, board_diagram
from services.conductor.human_desk import BusHumanDesk
from services.conductor.loop import Conductor, Hooks, Sides
from services.conductor.options import time_control_of
from services.conductor.pgn_tags import engines_of, finish, headers_for
from services.conductor.ports import GameEnd, GameFault, ServiceLost
from services.conductor.recovery import resume, verify_board
from services.conductor.safety import SafetyDriver
from services.conductor.safety import summary as safety_summary
from services.conductor.safety import summary_line as safety_line
from services.conductor.view import game_view

MAX_RECOVERIES = 5
"""Re-synchronisations with a restarted robot before the game gives up."""


@dataclass(frozen=True)
class SourceGame:
    """The mainline of a --pgn-in game."""

    moves_uci: list[str]
    start_fen: str
    result: str
    termination: str


@dataclass(frozen=True, kw_only=True)
class Settings:
    """What a session needs from the command line (checked there)."""

    bus: bus.BusOptions
    out: Path | None
    """Game directory of a new game (None: run_options.default_game_dir())."""
    resume: Path | None
    """Game directory to continue (its saved options win over these)."""
    start_fen: str | None
    white: Actor
    black: Actor
    movetime: float
    skill_white: int | None
    skill_black: int | None
    seed: int
    max_plies: int | None
    robot_url: str | None
    ready_timeout: float
    restarts_log: Path | None = None
    """The supervisor's restarts.jsonl: report.json lists its entries as service_restarts."""
    time_control_white: str | None = None
    """White's clock, `BASE+INC` seconds (checked); None: no clock."""
    time_control_black: str | None = None
    draw_claims: bool = True
    """Robots claim the draws they are entitled to (--no-draw-claims: False)."""
    human_input: str = "stdin"
    """Where a human's moves come from: `stdin` (typed) or `bus` (a page, services/webplay)."""
    cell: Cell = PAPER_CELL
    """The cell file (--cell-file): its name and path go into report.json and the PGN, its
    square centres into placement errors."""
    intrusions: float = 0.0
    """Probability of a spectator's hand in each robot ply (--intrusions; sim only)."""
    safety_monitor: run_options.MonitorMode = "auto"
    """The sim's workspace monitor: auto (on with a human side or intrusions), on, off."""
    human_hand: str = "sim"
    """sim: a person's hand the camera sees makes a human side's moves; teleport: teleports."""
    human_early: float = 0.0
    """Probability per robot ply that the human reaches before the robot has finished
    (--human-early; sim only: the early mover)."""


def new_options(args: Settings, source: SourceGame | None) -> GameOptions:
    """The options a new game starts with (state.json keeps them for --resume)."""
    return GameOptions(
        white=args.white,
        black=args.black,
        movetime=args.movetime,
        skill_white=args.skill_white,
        skill_black=args.skill_black,
        seed=args.seed,
        max_plies=args.max_plies,
        pgn_moves=tuple(source.moves_uci) if source else None,
        pgn_result=source.result if source else "*",
        pgn_termination=source.termination if source else "",
        site=args.robot_url or "",
        draw_claims=args.draw_claims,
        time_control_white=args.time_control_white,
        time_control_black=args.time_control_black,
        cell=args.cell.name,
        cell_file=args.cell.path or "",
        date=datetime.date.today().strftime("%Y.%m.%d"),
    )


def clocks_of(game: Game) -> Clocks | None:
    """The game's clocks from its options and what state.json holds; None without any."""
    opts = game.record.options
    controls: dict[Color, TimeControl | None] = {}
    for color in COLORS:
        text = time_control_of(opts, color)
        controls[color] = parse_time_control(text) if text else None
    if not any(controls.values()):
        return None
    return Clocks(controls, game.record.clocks_s)


def ply_safety(row: dict[str, Any]) -> PlySafety:
    """A ply's safety row (SafetyDriver.after_ply) as the report's typed record."""
    return PlySafety(
        monitor_on=row["monitor_on"],
        events=tuple(SafetyEvent(**e) for e in row["events"]),
        hand_contacts=row["hand_contacts"],
        least_distance_m=row["least_distance_m"],
        reach_least_m=tuple(row["reach_least_m"]),
        monitor_frames=row["monitor_frames"],
    )


def run(args: Settings, source: SourceGame | None) -> int:
    """Play the game to its end; 0 when it ended, GameFault when it cannot go on."""
    session = Session(args, source)
    try:
        session.start()
        session.play()
        session.report_end()
        return 0
    except GameFault as exc:
        session.show("halted", str(exc))
        raise
    finally:
        session.close()


class Session:
    """One game on the bus, from set-up (or resume) to its end; each step a method."""

    def __init__(self, args: Settings, source: SourceGame | None):
        self.args = args
        self.out: Path = args.resume or args.out or run_options.default_game_dir()
        # A resumed game keeps the options it was started with (sides, engine, PGN, plies).
        self.saved = persistence.load(args.resume) if args.resume else None
        self.start_fen = args.start_fen or (source.start_fen if source else chess.STARTING_FEN)
        self.opts = self.saved.record.options if self.saved else new_options(args, source)
        self.service = bus.Service(SERVICE_NAME, args.bus)
        self.desk: BusHumanDesk | None = None
        self.report = persistence.ReportTexts()
        self.recoveries = 0

    def show(self, activity: Activity, detail: str) -> None:
        """Tell a page what the game does now (nothing without one)."""
        if self.desk is not None:
            self.desk.show(activity, detail)

    def close(self) -> None:
        if self.desk is not None:
            self.desk.close()
        self.service.close()

    def save(self) -> None:
        """game.pgn, state.json and report.json as the game stands."""
        persistence.save(
            self.out, self.game, headers_for(self.game), self.args.restarts_log, texts=self.report
        )

    def start(self) -> None:
        """Services ready, the board set up (or the saved game resumed) and confirmed by the
        camera, the game loop made."""
        args, opts = self.args, self.opts
        self.service.announce()
        self.ports = ports = BusPorts(
            self.service,
            EngineSettings(opts.movetime, opts.skill_white, opts.skill_black, opts.seed),
        )
        needed = ["vision", "planner"] + (["solver"] if opts.pgn_moves is None else [])
        try:
            bus.wait_for_services(
                self.service.session, self.service.cell, needed, timeout_s=args.ready_timeout
            )
        except bus.BusError as exc:
            raise GameFault(str(exc)) from None
        ports.wait_ready(args.ready_timeout)
        self._start_safety()
        confirmed: Image | None = None  # the set-up's image: a page shows it before ply 1
        if self.saved:
            self.game = self.saved
            resume(ports, self.game, args.cell.geometry)
            printed(f"resuming {self.out} at ply {self.game.ply + 1}")
        else:
            self.game = Game.new(self.start_fen, opts)
            ports.reset(self.start_fen)
            confirmed = verify_board(ports, self.game.fen, what="set-up")
        recording.set_sim_time(ports.stamp_s)
        log_board(self.game.fen)
        self.clocks = clocks_of(self.game)
        if self.clocks is not None:
            self.game.record.clocks_s = dict(self.clocks.remaining_s)
        rec = self.game.record
        rec.options = replace(rec.options, game_id=rec.options.game_id or uuid.uuid4().hex)
        if args.human_input == "bus":
            self.desk = self._open_desk(rec.options.game_id, confirmed)
        self.conductor = self._conductor()
        if self.desk is not None:  # its view reads the conductor's clock and draw offer
            self.desk.out_of_time = self.conductor.out_of_time
            self.desk.show("starting", "the board is set up and confirmed by the camera")
        self.save()

    def _start_safety(self) -> None:
        """The sim's workspace monitor for this game (nothing behind a hardware robot)."""
        args, opts = self.args, self.opts
        human = "human" in (opts.white, opts.black)
        human_arm: ArmId | None = None if not human else "w" if opts.white == "human" else "b"
        self.safety = SafetyDriver(
            self.service,
            intrusions=args.intrusions,
            seed=args.seed,
            monitor=run_options.monitor_wanted(
                args.safety_monitor, human=human, intrusions=args.intrusions
            ),
            human_hand=human and args.human_hand == "sim",
            early=args.human_early,
            human_arm=human_arm,
        )
        if self.ports.has_truth:
            self.safety.start()
            self.ports.safety = self.safety
        else:
            self.safety.available = False

    def _open_desk(self, game_id: str, confirmed: Image | None) -> BusHumanDesk:
        """The human's side on the bus, for a page: the game's view and the camera."""
        game = self.game

        def view(activity: Activity, detail: str, seq: int) -> GameView:
            conductor = self.conductor
            return game_view(
                game,
                game_id=game_id,
                seq=seq,
                activity=activity,
                detail=detail,
                engines=engines_of(game),
                clocks=self.clocks,
                elapsed_s=conductor.clock_elapsed_s(),
                draw_offer=(
                    f"{conductor.draw_offer.capitalize()} offers a draw"
                    if conductor.draw_offer
                    else conductor.offer_answer
                ),
                wall_time_s=time.time(),
            )

        desk = BusHumanDesk(self.service, game_id, view=view)
        self.ports.on_confirmed_image = desk.camera
        if confirmed is not None:
            desk.camera(confirmed)
        return desk

    def _conductor(self) -> Conductor:
        """The game loop, told where the human's moves come from and where each ply goes."""
        opts, desk = self.game.record.options, self.desk

        def refused(text: str) -> None:
            printed(text)
            if desk is not None:
                desk.refused(text)

        hooks = Hooks(
            human_input=desk.human_input if desk else stdin_input,
            human_fix=desk.fix_board if desk else None,
            on_ply=self._on_ply,
            on_prompt_error=refused,
            on_accepted=desk.accepted if desk else None,
            persist=lambda: persistence.save_state(self.out, self.game),
            show=printed,
            on_activity=desk.on_activity if desk else None,
            hand_seen=self.safety.hand_seen if self.safety is not None else None,
        )
        sides = Sides(
            white=opts.white,
            black=opts.black,
            pgn_moves=list(opts.pgn_moves) if opts.pgn_moves is not None else None,
        )
        conductor = Conductor(
            self.game,
            self.ports,
            sides,
            hooks=hooks,
            clocks=self.clocks,
            geo=self.args.cell.geometry,
            grip_radius_m=self.args.cell.magnet.grip_radius_m,
            draw_claims=opts.draw_claims,
            movetime_s=opts.movetime,
        )
        conductor.last_ply = opts.max_plies
        return conductor

    def _on_ply(self, row: PlyRecord) -> None:
        """Each finished ply: its safety row, its progress line, its faults in the recording.
        The write-ahead inside a ply saves only state.json (what resume trusts); the PGN and
        report are written after each ply."""
        found = self.safety.after_ply()
        if found is not None:
            row = replace(row, safety=ply_safety(found))
            self.game.record.plies[-1] = row
        printed(progress_line(row))
        log_ply_row(row)

    def ended(self) -> bool:
        """Whether the game is over before its next ply (its end written into the record)."""
        game, conductor, opts = self.game, self.conductor, self.game.record.options
        if conductor.flag_fell is not None:  # before any rule: the move came too late
            end = conductor.flag_fell
            finish(game, end.result, end.termination, end.text)
            return True
        over = game.over()
        if over is not None:
            finish(game, *over)
            return True
        if conductor.claim_after is not None:
            end = conductor.claim_after
            finish(game, end.result, end.termination, end.text)
            return True
        if opts.max_plies is not None and game.ply >= opts.max_plies:
            finish(game, "*", "max_plies")
            return True
        if (
            opts.pgn_moves is not None
            and game.ply >= len(opts.pgn_moves)
            and conductor.sides.actor(game.board.turn) == "robot"
        ):
            finish(game, opts.pgn_result, "pgn_end")
            return True
        return False

    def play(self) -> None:
        """Plies until the game ends, saving after each; a robot that restarted is
        re-synchronised (at most MAX_RECOVERIES times)."""
        while not self.ended():
            try:
                self.ports.check_robot()
                self.conductor.play_ply()
            except GameEnd as end:
                finish(self.game, end.result, end.termination, end.text)
                break
            except ServiceLost as exc:
                self._recover(exc)
            finally:
                self.save()
        self.save()

    def _recover(self, exc: ServiceLost) -> None:
        self.recoveries += 1
        if self.recoveries > MAX_RECOVERIES:
            raise GameFault(f"gave up after {MAX_RECOVERIES} recoveries: {exc}") from None
        game = self.game
        note = f"ply {game.ply + 1}: {exc}; re-synchronised with the robot"
        printed(f"fault: {note}")
        game.record.faults.append(note)
        self.conductor.carried_faults.append(note)
        self.conductor.forget()
        self.ports.wait_ready(self.args.ready_timeout)
        resume(self.ports, game, self.args.cell.geometry)

    def report_end(self) -> None:
        """The end in words: on a page, the final board for a human, the result and figures."""
        game, opts = self.game, self.game.record.options
        rec = game.record
        self.show("over", rec.termination_text)
        if "human" in (opts.white, opts.black):
            printed(
                board_diagram(game.board, chess.WHITE if opts.white == "human" else chess.BLACK)
            )
        shown = ", ".join(
            f"{c.capitalize()} {clock_text(left)}" for c, left in rec.clocks_s.items()
        )
        printed(
            f"game over: {rec.result} ({rec.termination_text}) after {game.ply} plies"
            + (f"; clocks {shown}" if shown else "")
        )
        figures = safety_summary([persistence.report_row(p) for p in rec.plies])
        if figures is not None:
            printed(safety_line(figures))
        printed(f"outputs: {self.out / persistence.PGN_FILE}, {self.out / persistence.REPORT_FILE}")
