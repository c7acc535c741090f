"""`python -m services.conductor`: play one game on the bus, to the options of run_all.sh.

Prints one line per ply; writes game.pgn, state.json and report.json into --out after every
ply; exits 0 when the game ran to its end (game over, resignation, a granted draw claim, the end
of --pgn-in's moves or --max-plies), 1 with a reason when it could not, 2 with one line when an
option is wrong (checked before anything starts; --check checks and exits).
"""

from __future__ import annotations

import argparse
import datetime
import io
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import chess
import chess.pgn
import zenoh

from services.common import bus, recording
from services.common.pieces import assign_pieces, placement_of
from services.conductor import persistence
from services.conductor.adapter import (
    SERVICE_NAME,
    BusPorts,
    EngineSettings,
    log_board,
    log_board_squares,
    log_ply_row,
)
from services.conductor.game import Game, board_diagram
from services.conductor.loop import (
    Conductor,
    GameEnd,
    GameFault,
    ServiceLost,
    Sides,
    placement_errors_mm,
    ply_targets,
)

MAX_RECOVERIES = 5
"""Re-synchronisations with a restarted robot before the game gives up."""


class UsageError(ValueError):
    """An option that cannot work; the text is the one line that says why."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose refusals are one line (and exit 2), not a usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"conductor: {message} (--help lists the options)\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m services.conductor", description=__doc__)
    bus.add_bus_arguments(p)
    p.add_argument("--white", choices=("robot", "human"), default="robot")
    p.add_argument("--black", choices=("robot", "human"), default="robot")
    p.add_argument("--max-plies", type=int, default=None, help="stop after N plies (result *)")
    p.add_argument("--pgn-in", type=Path, default=None,
                   help="robots play this PGN's mainline instead of asking the engine")
    p.add_argument("--start-fen", default=None, help="start from this position")
    p.add_argument("--engine", default=None, help="(for the solver service; recorded here)")
    p.add_argument("--engine-white", default=None,
                   help="(for the solver service) white's own UCI engine")
    p.add_argument("--engine-black", default=None,
                   help="(for the solver service) black's own UCI engine")
    p.add_argument("--robot-url", default=None,
                   help="the robot's udp://HOST:PORT when no sim plays (PGN Site)")
    p.add_argument("--movetime", type=float, default=0.1, help="engine seconds per move")
    p.add_argument("--skill-white", type=int, default=None, help="Skill Level 0..20 for white")
    p.add_argument("--skill-black", type=int, default=None, help="Skill Level 0..20 for black")
    p.add_argument("--seed", type=int, default=0,
                   help="seeds the engine's skill draws (and, in run_all.sh, the sim)")
    p.add_argument("--realtime", type=float, default=0.0, help="(for the sim; recorded here)")
    p.add_argument("--out", type=Path, default=None, help="game directory")
    p.add_argument("--resume", type=Path, default=None, help="continue the game in this dir")
    p.add_argument("--ready-timeout", type=float, default=120.0,
                   help="seconds to wait for the services")
    p.add_argument("--check", action="store_true",
                   help="check the options (one line, exit 2, when one is wrong) and exit")
    return p


PGN_RESULTS = ("1-0", "0-1", "1/2-1/2", "*")


@dataclass(frozen=True)
class SourceGame:
    """The mainline of a --pgn-in game."""

    moves_uci: list[str]
    start_fen: str
    result: str
    termination: str


def pgn_mainline(path: Path) -> SourceGame:
    """The first game of a PGN file; UsageError naming what is wrong with the file."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read --pgn-in {path}: {exc}") from None
    game = chess.pgn.read_game(io.StringIO(text))
    if game is None:
        raise UsageError(f"--pgn-in {path} holds no game")
    if game.errors:
        raise UsageError(f"--pgn-in {path}: {game.errors[0]}")
    result = game.headers.get("Result", "*")
    return SourceGame([m.uci() for m in game.mainline_moves()], game.board().fen(),
                      result if result in PGN_RESULTS else "*",
                      game.headers.get("Termination", ""))


ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:]+\]|[^/:\[\]]+):(\d+)$")


def check_endpoint(endpoint: str) -> None:
    """UsageError unless `endpoint` is a Zenoh endpoint with a host and a port."""
    match = ENDPOINT.match(endpoint)
    if match is None or not 1 <= int(match.group(3)) <= 65535:
        raise UsageError(f"--bus {endpoint!r} is not an endpoint like tcp/127.0.0.1:7447 "
                         "(protocol/host:port, port 1..65535)")
    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
    except zenoh.ZError as exc:
        raise UsageError(f"--bus {endpoint!r}: {str(exc).split(' at ')[0]}") from None


def check_zenoh_config(path: str) -> None:
    """UsageError unless `path` is a readable JSON5 object that Zenoh accepts as a config."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"--zenoh-config {path}: {exc}") from None
    body = re.sub(r"//[^\n]*|/\*.*?\*/", "", text, flags=re.S).strip()
    if not body.startswith("{"):
        raise UsageError(f"--zenoh-config {path}: not a JSON5 object ({{ ... }})")
    try:
        zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise UsageError(f"--zenoh-config {path}: {str(exc).split(' at ')[0]}") from None


def check_args(args: argparse.Namespace) -> SourceGame | None:
    """Every option that can be checked before the services start; UsageError naming the
    first wrong one. Returns the --pgn-in game."""
    check_endpoint(args.bus)
    if args.zenoh_config is not None:
        check_zenoh_config(args.zenoh_config)
    if args.max_plies is not None and args.max_plies < 0:
        raise UsageError(f"--max-plies {args.max_plies} must be 0 or more")
    if not 0 < args.movetime <= 60:
        raise UsageError(f"--movetime {args.movetime} must be in (0, 60] seconds")
    for side in ("white", "black"):
        skill = getattr(args, f"skill_{side}")
        if skill is not None and not 0 <= skill <= 20:
            raise UsageError(f"--skill-{side} {skill} must be in 0..20")
    if args.start_fen is not None:
        try:
            Game.new(args.start_fen)
        except ValueError as exc:
            raise UsageError(f"--start-fen: {exc}") from None
    if args.resume is not None:
        try:
            persistence.load(args.resume)
        except ValueError as exc:
            raise UsageError(f"--resume: {exc}") from None
    elif args.out is not None and (args.out / persistence.STATE_FILE).exists():
        raise UsageError(f"--out {args.out} already holds a game: continue it with --resume "
                         f"{args.out}, or choose another directory")
    return pgn_mainline(args.pgn_in) if args.pgn_in is not None else None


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
    return headers


def verify_board(ports: BusPorts, game: Game, *, what: str) -> None:
    """Vision reads the whole board; GameFault naming the squares unless it matches."""
    read = ports.read_board(ports.image(), game.fen)
    if not read.matches_expected:
        raise GameFault(f"{what}: the camera does not show the expected position; squares "
                        f"{', '.join(read.mismatched_squares)} differ")


def resume(ports: BusPorts, game: Game) -> None:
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
            complete_pending(ports, game)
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


def complete_pending(ports: BusPorts, game: Game) -> None:
    """The crash came after the pending move was executed: confirm it from a full read."""
    rec = game.record
    move = chess.Move.from_uci(rec.pending_uci or "")
    board = game.board
    color = "white" if board.turn == chess.WHITE else "black"
    actor = rec.options.get(color, "robot")
    san = board.san(move)
    targets = ply_targets(game, move, by_robot=actor == "robot")
    errors = placement_errors_mm(ports.truth(), targets)
    game.advance(move, by_robot=actor == "robot")
    rec.plies.append({
        "ply": game.ply, "color": color, "actor": actor, "move_uci": move.uci(), "san": san,
        "detected_uci": None, "detection_ok": True, "detection_confidence": 1.0,
        "confirmed_by": "board_read", "fen_after": game.fen,
        "timing": {"vision_ms": 0.0, "solver_ms": 0.0, "plan_ms": 0.0, "motion_s": 0.0,
                   "wall_s": 0.0},
        "placement_error_mm": errors,
        "faults": ["resume: executed before the crash; confirmed by a full board read"]})
    print(progress_line(rec.plies[-1]), flush=True)


def progress_line(row: dict[str, Any]) -> str:
    t = row["timing"]
    ok = "ok" if row["detection_ok"] else f"MISMATCH (read {row['detected_uci']})"
    if row.get("confirmed_by") == "board_read" and row["detected_uci"] is None:
        ok = "ok (board read)"
    err = max(row["placement_error_mm"].values(), default=0.0)
    return (f"ply {row['ply']:3d}  {row['color']:5s} {row['actor']:5s}  {row['san']:8s} "
            f"({row['move_uci']})  vision {ok}  solver {t['solver_ms']:.0f} ms  "
            f"plan {t['plan_ms']:.0f} ms  motion {t['motion_s']:.1f} s  "
            f"wall {t['wall_s']:.1f} s  max placement error {err:.1f} mm")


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


def run(args: argparse.Namespace, source: SourceGame | None) -> int:
    out: Path = args.resume or args.out or Path("games") / datetime.datetime.now().strftime(
        "%Y%m%d-%H%M%S")
    start_fen = args.start_fen or (source.start_fen if source else chess.STARTING_FEN)
    options = {"white": args.white, "black": args.black, "movetime": args.movetime,
               "skill_white": args.skill_white, "skill_black": args.skill_black,
               "seed": args.seed, "max_plies": args.max_plies,
               "pgn_moves": source.moves_uci if source else None,
               "pgn_result": source.result if source else "*",
               "pgn_termination": source.termination if source else "",
               "site": args.robot_url or "",
               "date": datetime.date.today().strftime("%Y.%m.%d")}
    # A resumed game keeps the options it was started with (sides, engine, PGN, max plies).
    saved = persistence.load(args.resume) if args.resume else None
    opts = saved.record.options if saved else options
    pgn_moves: list[str] | None = opts.get("pgn_moves")
    service = bus.Service(SERVICE_NAME, bus.options_from_args(args))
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
        if saved:
            game = saved
            resume(ports, game)
            print(f"resuming {out} at ply {game.ply + 1}", flush=True)
        else:
            game = Game.new(start_fen, options)
            ports.reset(start_fen)
            verify_board(ports, game, what="set-up")
        recording.set_sim_time(ports.stamp_s)
        log_board(game.fen)
        opts = game.record.options
        sides = Sides(white=opts.get("white", "robot"), black=opts.get("black", "robot"),
                      pgn_moves=pgn_moves)
        max_plies = opts.get("max_plies")

        def save() -> None:
            persistence.save(out, game, headers_for(game))

        # The write-ahead inside a ply saves only state.json (what resume trusts); the PGN
        # and report are written after each ply.
        conductor = Conductor(game, ports, sides, human_input=human_input,
                              persist=lambda: persistence.save_state(out, game),
                              on_ply=on_ply,
                              on_prompt_error=lambda text: print(text, flush=True),
                              show=lambda text: print(text, flush=True))
        save()
        recoveries = 0
        while True:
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
                ports.wait_ready(args.ready_timeout)
                resume(ports, game)
            finally:
                save()
        save()
        if "human" in (opts.get("white"), opts.get("black")):
            print(board_diagram(game.board, chess.WHITE if opts.get("white") == "human"
                                else chess.BLACK), flush=True)
        print(f"game over: {game.record.result} ({game.record.termination_text}) after "
              f"{game.ply} plies", flush=True)
        print(f"outputs: {out / persistence.PGN_FILE}, {out / persistence.REPORT_FILE}",
              flush=True)
        return 0
    finally:
        service.close()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        source = check_args(args)
    except UsageError as exc:
        print(f"conductor: {exc}", file=sys.stderr, flush=True)
        return 2
    if args.check:
        return 0
    if isinstance(sys.stdin, io.TextIOWrapper):
        sys.stdin.reconfigure(errors="replace")  # typed bytes that are not UTF-8: refused
    if recording.init_recording(SERVICE_NAME, blueprint=True):
        log_board_squares()
    try:
        return run(args, source)
    except GameFault as exc:
        print(f"conductor: {exc}", file=sys.stderr, flush=True)
        recording.note(SERVICE_NAME, f"game stopped: {exc}", level="ERROR")
        return 1
    except ValueError as exc:
        print(f"conductor: {exc}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("conductor: interrupted", file=sys.stderr, flush=True)
        return 130
    finally:
        recording.close_recording()


if __name__ == "__main__":
    sys.exit(main())
