"""One game session on the bus: set up or resume, play plies until the game ends, recover a
restarted robot, persist after every ply. `__main__` checks the options and calls `run`.

Prints one line per ply; writes game.pgn, state.json and report.json into the game directory
after every ply.
"""

from __future__ import annotations

import datetime
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import chess

from schemas.messages import Image
from services.common import bus, recording
from services.common import geometry as g
from services.common.cell import PAPER_CELL, Cell
from services.common.chess_moves import color_name
from services.common.pieces import assign_pieces, placement_of
from services.conductor import persistence
from services.conductor.adapter import (
    SERVICE_NAME,
    BusPorts,
    EngineSettings,
    log_board,
    log_ply_row,
)
from services.conductor.clock import Clocks, clock_text, parse_time_control
from services.conductor.game import Game, board_diagram
from services.conductor.human_desk import BusHumanDesk
from services.conductor.loop import (
    Conductor,
    GameEnd,
    GameFault,
    ServiceLost,
    Sides,
    placement_errors_mm,
    ply_targets,
)
from services.conductor.safety import MonitorMode, SafetyDriver, monitor_wanted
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
    """Game directory of a new game (None: games/<date-time>)."""
    resume: Path | None
    """Game directory to continue (its saved options win over these)."""
    start_fen: str | None
    white: str
    black: str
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
    safety_monitor: MonitorMode = "auto"
    """The sim's workspace monitor: auto (on with a human side or intrusions), on, off."""
    human_hand: str = "sim"
    """sim: a person's hand the camera sees makes a human side's moves; teleport: teleports."""
    human_early: float = 0.0
    """Probability per robot ply that the human reaches before the robot has finished
    (--human-early; sim only: the early mover)."""


def robot_name(opts: dict[str, Any], color: str) -> str:
    """A robot side's PGN name: the engine and its skill, or the PGN it replays."""
    if opts.get("pgn_moves") is not None:
        return "ChessBot robot (moves of --pgn-in)"
    engine = opts.get(f"engine_{color}") or "UCI engine"
    skill = opts.get(f"skill_{color}")
    strength = "full strength" if skill is None or skill >= 20 else (
        f"skill {skill}" + (" emulated" if opts.get(f"skill_emulated_{color}") else ""))
    return f"ChessBot robot ({engine}, {strength})"


def headers_for(game: Game) -> dict[str, str]:
    """The PGN tag pairs: the Seven Tag Roster, then the program's (Result, PlyCount and
    Termination come from the game itself)."""
    opts = game.record.options
    headers = {"Event": "ChessBot game", "Site": opts.get("site") or "ChessBot MuJoCo sim",
               "Date": opts.get("date", "????.??.??"), "Round": "-"}
    for color in ("white", "black"):
        actor = opts.get(color, "robot")
        headers[color.capitalize()] = "Human" if actor == "human" else robot_name(opts, color)
    for color in ("white", "black"):
        headers[f"{color.capitalize()}Type"] = ("human" if opts.get(color, "robot") == "human"
                                                else "program")
    white, black = opts.get("time_control_white"), opts.get("time_control_black")
    if white or black:
        # One TimeControl for both sides; a per-side clock of each is its own tag.
        same = white == black
        headers["TimeControl"] = parse_time_control(white).pgn() if same and white else "?"
        if not same:
            for color, text in (("White", white), ("Black", black)):
                headers[f"{color}TimeControl"] = parse_time_control(text).pgn() if text else "-"
    headers["Cell"] = opts.get("cell") or "paper"
    if opts.get("cell_file"):
        headers["CellFile"] = opts["cell_file"]
    return headers


def clocks_of(game: Game) -> Clocks | None:
    """The game's clocks from its options and what state.json holds; None without any."""
    opts = game.record.options
    controls = {color: parse_time_control(opts[f"time_control_{color}"])
                if opts.get(f"time_control_{color}") else None for color in ("white", "black")}
    if not any(controls.values()):
        return None
    return Clocks(controls, game.record.clocks_s)


def verify_board(ports: BusPorts, game: Game, *, what: str) -> Image:
    """Vision reads the whole board; GameFault naming the squares unless it matches. Returns
    the image it read."""
    image = ports.image()
    read = ports.read_board(image, game.fen)
    if not read.matches_expected:
        raise GameFault(f"{what}: the camera does not show the expected position; squares "
                        f"{', '.join(read.mismatched_squares)} differ")
    return image


def resume(ports: BusPorts, game: Game, geo: g.Geometry = g.PAPER) -> None:
    """Bring the robot's board and the persisted game together, or stop with a reason."""
    rec = game.record
    read = ports.read_board(ports.image(), game.fen)
    if read.matches_expected:
        if rec.pending_uci:
            rec.faults.append(f"resume: pending move {rec.pending_uci} was not executed; "
                              "it is played again")
        rec.pending_uci = None
        return
    if rec.pending_uci:
        after = game.board.copy()
        after.push_uci(rec.pending_uci)
        read_after = ports.read_board(ports.image(), after.fen())
        if read_after.matches_expected:
            complete_pending(ports, game, geo)
            return
    # A fresh robot (restarted sim): set the persisted position up and check it.
    ports.reset(game.fen)
    rec.pieces = assign_pieces(placement_of(game.fen))
    fresh = Game.new(game.fen)
    rec.tray_used, rec.reserve_used = fresh.record.tray_used, fresh.record.reserve_used
    rec.pending_uci = None
    rec.faults.append(f"resume: the robot's board did not match (squares "
                      f"{', '.join(read.mismatched_squares)}); set up the persisted position")
    verify_board(ports, game, what="resume")


def complete_pending(ports: BusPorts, game: Game, geo: g.Geometry = g.PAPER) -> None:
    """The crash came after the pending move was executed: confirm it from a full read."""
    rec = game.record
    move = chess.Move.from_uci(rec.pending_uci or "")
    board = game.board
    color = color_name(board.turn)
    actor = rec.options.get(color, "robot")
    san = board.san(move)
    targets = ply_targets(game, move, by_robot=actor == "robot", geo=geo)
    errors = placement_errors_mm(ports.truth(), targets)
    game.advance(move, by_robot=actor == "robot")
    clock = rec.clocks_s.get(color)  # the time it took before the crash is not known
    rec.plies.append({
        "ply": game.ply, "color": color, "actor": actor, "move_uci": move.uci(), "san": san,
        "detected_uci": None, "detection_ok": None, "detection_confidence": None,
        "confirmed_by": "board_read", "fen_after": game.fen,
        "timing": {"vision_ms": 0.0, "solver_ms": 0.0, "plan_ms": 0.0, "motion_s": 0.0,
                   "wall_s": 0.0},
        "placement_error_mm": errors, "clock_s": clock, "clock_used_s": None,
        "faults": ["resume: executed before the crash; confirmed by a full board read"]})
    print(progress_line(rec.plies[-1]), flush=True)


def progress_line(row: dict[str, Any]) -> str:
    t = row["timing"]
    ok = "ok" if row["detection_ok"] else f"MISMATCH (read {row['detected_uci']})"
    if row.get("confirmed_by") == "board_read" and row["detected_uci"] is None:
        ok = "ok (board read)" if row["detection_ok"] is None else "unread (board read ok)"
    errors = row["placement_error_mm"].values()
    # No ground truth (a hardware robot, a failed truth request): say so, never "0.0 mm".
    placement = (f"max placement error {max(errors):.1f} mm" if errors else "placement n/a")
    clock = f"  clock {clock_text(row['clock_s'])}" if row.get("clock_s") is not None else ""
    return (f"ply {row['ply']:3d}  {row['color']:5s} {row['actor']:5s}  {row['san']:8s} "
            f"({row['move_uci']})  vision {ok}  solver {t['solver_ms']:.0f} ms  "
            f"plan {t['plan_ms']:.0f} ms  motion {t['motion_s']:.1f} s  "
            f"wall {t['wall_s']:.1f} s  {placement}{clock}")


def human_input(_board: chess.Board, prompt: str) -> str:
    print(prompt, end="", flush=True)
    line = sys.stdin.readline()
    if not line:
        raise EOFError
    if not sys.stdin.isatty():
        print(line.rstrip("\n"), flush=True)  # piped moves: the transcript shows what was read
    return line


def on_ply(row: dict[str, Any]) -> None:
    """Each finished ply: its progress line, and its faults in the recording."""
    print(progress_line(row), flush=True)
    log_ply_row(row)


def end_text(game: Game, termination: str) -> str:
    """The PGN Termination of an ending by rule or by an option."""
    opts = game.record.options
    if termination == "checkmate":
        loser = "White" if game.board.turn == chess.WHITE else "Black"
        return f"{loser} checkmated"
    if termination == "max_plies":
        return f"stopped after {game.ply} plies (--max-plies); unfinished"
    if termination == "pgn_end":
        why = opts.get("pgn_termination") or "its moves ran out"
        return f"the --pgn-in game ended here: {why} ({opts.get('pgn_result', '*')})"
    return termination.replace("_", " ")


def finish(game: Game, result: str, termination: str, text: str | None = None) -> None:
    rec = game.record
    rec.result, rec.termination = result, termination
    rec.termination_text = text or end_text(game, termination)


def engines_of(game: Game) -> dict[str, str]:
    """Each robot side's engine and strength, as the PGN names it."""
    opts = game.record.options
    return {c: robot_name(opts, c) for c in ("white", "black") if opts.get(c) != "human"}


def run(args: Settings, source: SourceGame | None) -> int:
    """Play the game to its end; 0 when it ended, GameFault when it cannot go on."""
    out: Path = args.resume or args.out or Path("games") / datetime.datetime.now().strftime(
        "%Y%m%d-%H%M%S")
    start_fen = args.start_fen or (source.start_fen if source else chess.STARTING_FEN)
    options: dict[str, Any] = {"white": args.white, "black": args.black, "movetime": args.movetime,
               "skill_white": args.skill_white, "skill_black": args.skill_black,
               "seed": args.seed, "max_plies": args.max_plies,
               "pgn_moves": source.moves_uci if source else None,
               "pgn_result": source.result if source else "*",
               "pgn_termination": source.termination if source else "",
               "site": args.robot_url or "",
               "draw_claims": args.draw_claims,
               "time_control_white": args.time_control_white,
               "time_control_black": args.time_control_black,
               "cell": args.cell.name, "cell_file": args.cell.path or "",
               "date": datetime.date.today().strftime("%Y.%m.%d")}
    # A resumed game keeps the options it was started with (sides, engine, PGN, max plies).
    saved = persistence.load(args.resume) if args.resume else None
    opts = saved.record.options if saved else options
    pgn_moves: list[str] | None = opts.get("pgn_moves")
    service = bus.Service(SERVICE_NAME, args.bus)
    desk: BusHumanDesk | None = None
    try:
        service.announce()
        ports = BusPorts(service, EngineSettings(opts.get("movetime", args.movetime),
                                                 opts.get("skill_white"), opts.get("skill_black"),
                                                 opts.get("seed", args.seed)))
        needed = ["vision", "planner"] + (["solver"] if pgn_moves is None else [])
        try:
            bus.wait_for_services(service.session, service.cell, needed,
                                  timeout_s=args.ready_timeout)
        except bus.BusError as exc:
            raise GameFault(str(exc)) from None
        ports.wait_ready(args.ready_timeout)
        confirmed: Image | None = None  # the set-up's image: a page shows it before ply 1
        seats = (opts.get("white", args.white), opts.get("black", args.black))
        human = "human" in seats
        safety = SafetyDriver(service, intrusions=args.intrusions, seed=args.seed,
                              monitor=monitor_wanted(args.safety_monitor, human=human,
                                                     intrusions=args.intrusions),
                              human_hand=human and args.human_hand == "sim",
                              early=args.human_early, human_arm=(
                                  None if not human else "w" if seats[0] == "human" else "b"))
        if ports.has_truth:
            safety.start()
            ports.safety = safety
        else:
            safety.available = False

        def on_ply_safety(row: dict[str, Any]) -> None:
            found = safety.after_ply()
            if found is not None:
                row["safety"] = found
            on_ply(row)

        if saved:
            game = saved
            resume(ports, game, args.cell.geometry)
            print(f"resuming {out} at ply {game.ply + 1}", flush=True)
        else:
            game = Game.new(start_fen, options)
            ports.reset(start_fen)
            confirmed = verify_board(ports, game, what="set-up")
        recording.set_sim_time(ports.stamp_s)
        log_board(game.fen)
        opts = game.record.options
        sides = Sides(white=opts.get("white", "robot"), black=opts.get("black", "robot"),
                      pgn_moves=pgn_moves)
        max_plies = opts.get("max_plies")

        def save() -> None:
            persistence.save(out, game, headers_for(game), args.restarts_log)

        # The write-ahead inside a ply saves only state.json (what resume trusts); the PGN
        # and report are written after each ply.
        clocks = clocks_of(game)
        if clocks is not None:
            game.record.clocks_s = dict(clocks.remaining_s)
        game_id = str(opts.get("game_id") or uuid.uuid4().hex)
        opts["game_id"] = game_id
        if args.human_input == "bus":
            desk = BusHumanDesk(service, game_id, view=lambda activity, detail, seq: game_view(
                game, game_id=game_id, seq=seq, activity=activity, detail=detail,
                engines=engines_of(game), clocks=clocks,
                elapsed_s=conductor.clock_elapsed_s(),
                draw_offer=(f"{conductor.draw_offer.capitalize()} offers a draw"
                            if conductor.draw_offer else conductor.offer_answer),
                wall_time_s=time.time()))
            ports.on_confirmed_image = desk.camera
            if confirmed is not None:
                desk.camera(confirmed)

        def printed(text: str) -> None:
            print(text, flush=True)

        def refused(text: str) -> None:
            printed(text)
            if desk is not None:
                desk.refused(text)

        conductor = Conductor(game, ports, sides,
                              human_input=desk.human_input if desk else human_input,
                              geo=args.cell.geometry,
                              persist=lambda: persistence.save_state(out, game),
                              on_ply=on_ply_safety, on_prompt_error=refused,
                              show=printed, clocks=clocks,
                              draw_claims=opts.get("draw_claims", True),
                              movetime_s=opts.get("movetime", args.movetime),
                              on_accepted=desk.accepted if desk else None,
                              on_activity=desk.on_activity if desk else None,
                              human_fix=desk.fix_board if desk else None)
        if desk is not None:
            desk.out_of_time = conductor.out_of_time
            desk.show("starting", "the board is set up and confirmed by the camera")
        conductor.last_ply = max_plies
        save()
        recoveries = 0
        while True:
            if conductor.flag_fell is not None:  # before any rule: the move came too late
                end = conductor.flag_fell
                finish(game, end.result, end.termination, end.text)
                break
            over = game.over()
            if over is not None:
                finish(game, *over)
                break
            if conductor.claim_after is not None:
                end = conductor.claim_after
                finish(game, end.result, end.termination, end.text)
                break
            if max_plies is not None and game.ply >= max_plies:
                finish(game, "*", "max_plies")
                break
            if (pgn_moves is not None and game.ply >= len(pgn_moves)
                    and sides.actor(game.board.turn) == "robot"):
                finish(game, opts.get("pgn_result", "*"), "pgn_end")
                break
            try:
                ports.check_robot()
                conductor.play_ply()
            except GameEnd as end:
                finish(game, end.result, end.termination, end.text)
                break
            except ServiceLost as exc:
                recoveries += 1
                if recoveries > MAX_RECOVERIES:
                    raise GameFault(f"gave up after {MAX_RECOVERIES} recoveries: {exc}"
                                    ) from None
                note = f"ply {game.ply + 1}: {exc}; re-synchronised with the robot"
                print(f"fault: {note}", flush=True)
                game.record.faults.append(note)
                conductor.carried_faults.append(note)
                conductor.forget()
                ports.wait_ready(args.ready_timeout)
                resume(ports, game, args.cell.geometry)
            finally:
                save()
        save()
        if desk is not None:
            desk.show("over", game.record.termination_text)
        if "human" in (opts.get("white"), opts.get("black")):
            print(board_diagram(game.board, chess.WHITE if opts.get("white") == "human"
                                else chess.BLACK), flush=True)
        shown = ", ".join(f"{c.capitalize()} {clock_text(left)}"
                          for c, left in game.record.clocks_s.items())
        print(f"game over: {game.record.result} ({game.record.termination_text}) after "
              f"{game.ply} plies" + (f"; clocks {shown}" if shown else ""), flush=True)
        figures = safety_summary(game.record.plies)
        if figures is not None:
            print(safety_line(figures), flush=True)
        print(f"outputs: {out / persistence.PGN_FILE}, {out / persistence.REPORT_FILE}",
              flush=True)
        return 0
    except GameFault as exc:
        if desk is not None:
            desk.show("halted", str(exc))
        raise
    finally:
        if desk is not None:
            desk.close()
        service.close()
