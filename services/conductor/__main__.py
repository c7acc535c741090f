"""`python -m services.conductor`: play one game on the bus, to the options of run_all.sh.

The options are checked here; the game itself is services.conductor.session's. It prints one
line per ply and writes game.pgn, state.json and report.json into --out after every ply; exits
0 when the game ran to its end (game over, resignation, a granted draw claim, the end of
--pgn-in's moves or --max-plies), 1 with a reason when it could not, 2 with one line when an
option is wrong (checked before anything starts; --check checks and exits).
"""

from __future__ import annotations

import argparse
import io
import json
import re
import sys
from pathlib import Path
from typing import NoReturn

import chess.pgn
import zenoh

from services.common import bus, recording, run_options
from services.common.cell import Cell, CellError, add_cell_argument, load_cell
from services.conductor import persistence
from services.conductor.adapter import SERVICE_NAME, log_board_squares
from services.conductor.clock import parse_time_control
from services.conductor.game import Game
from services.conductor.ports import GameFault
from services.conductor.session import Settings, SourceGame, run


class UsageError(ValueError):
    """An option that cannot work; the text is the one line that says why."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose refusals are one line (and exit 2), not a usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"conductor: {message} (--help lists the options)\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m services.conductor", description=__doc__)
    bus.add_bus_arguments(p)
    run_options.add_game_arguments(p)
    _add_game_arguments(p)
    _add_clock_arguments(p)
    _add_human_arguments(p)
    add_cell_argument(p)
    p.add_argument(
        "--check",
        action="store_true",
        help="check the options (one line, exit 2, when one is wrong) and exit",
    )
    return p


def _add_game_arguments(p: argparse.ArgumentParser) -> None:
    """Where the game starts and stops, and how its engines play."""
    p.add_argument("--max-plies", type=int, default=None, help="stop after N plies (result *)")
    p.add_argument("--start-fen", default=None, help="start from this position")
    p.add_argument(
        "--robot-url", default=None, help="the robot's udp://HOST:PORT when no sim plays (PGN Site)"
    )
    p.add_argument("--movetime", type=float, default=0.1, help="engine seconds per move")
    p.add_argument("--skill-white", type=int, default=None, help="Skill Level 0..20 for white")
    p.add_argument("--skill-black", type=int, default=None, help="Skill Level 0..20 for black")


def _add_clock_arguments(p: argparse.ArgumentParser) -> None:
    """The sides' clocks and the robots' draw claims."""
    p.add_argument(
        "--time-control",
        default=None,
        metavar="BASE+INC",
        help="a clock for both sides: BASE seconds, INC added after each move",
    )
    p.add_argument(
        "--time-control-white",
        default=None,
        metavar="BASE+INC",
        help="white's own clock (wins over --time-control)",
    )
    p.add_argument(
        "--time-control-black",
        default=None,
        metavar="BASE+INC",
        help="black's own clock (wins over --time-control)",
    )
    p.add_argument(
        "--no-draw-claims",
        action="store_true",
        help="robots never claim a draw: play on to fivefold repetition or the 75-move rule",
    )


def _add_human_arguments(p: argparse.ArgumentParser) -> None:
    """People near the board: spectators' hands, the monitor, a human side and its input."""
    p.add_argument(
        "--intrusions",
        type=float,
        default=0.0,
        metavar="P",
        help="a spectator's hand reaches into the workspace during a robot ply "
        "with probability P (seeded; sim only), moving nothing",
    )
    p.add_argument(
        "--safety-monitor",
        choices=("auto", "on", "off"),
        default="auto",
        help="the sim's workspace monitor: on by default when a side is human or "
        "--intrusions is above 0; on/off forces it",
    )
    p.add_argument(
        "--human-early",
        type=float,
        default=0.0,
        metavar="P",
        help="the early mover: with probability P per robot ply (seeded; sim "
        "only) the human's hand reaches for their next move before the robot "
        "has finished (while a captured piece goes to the tray, or the arm "
        "goes home); needs a human side",
    )
    p.add_argument(
        "--human-hand",
        choices=("sim", "teleport"),
        default="sim",
        help="a human side's moves on the board: sim (default) a person's hand, "
        "which the camera sees, at human speed; teleport: pieces jump there",
    )
    p.add_argument(
        "--restarts-log",
        type=Path,
        default=None,
        help="the supervisor's restarts.jsonl: report.json lists its entries as "
        "service_restarts (run_all.sh passes it)",
    )
    p.add_argument(
        "--human-input",
        choices=("stdin", "bus"),
        default=None,
        help="where a human side's moves come from: typed on standard input "
        "(default), or from the bus (game/human_action: a page, services/webplay)",
    )
    p.add_argument(
        "--play-web",
        type=int,
        nargs="?",
        const=8080,
        default=None,
        metavar="PORT",
        help="the human plays from a page (services/webplay on 127.0.0.1:PORT, "
        "default 8080, started beside it): implies --human-input bus",
    )


PGN_RESULTS = ("1-0", "0-1", "1/2-1/2", "*")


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
    return SourceGame(
        [m.uci() for m in game.mainline_moves()],
        game.board().fen(),
        result if result in PGN_RESULTS else "*",
        game.headers.get("Termination", ""),
    )


ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:]+\]|[^/:\[\]]+):(\d+)$")


def check_endpoint(endpoint: str) -> None:
    """UsageError unless `endpoint` is a Zenoh endpoint with a host and a port."""
    match = ENDPOINT.match(endpoint)
    if match is None or not 1 <= int(match.group(3)) <= 65535:
        raise UsageError(
            f"--bus {endpoint!r} is not an endpoint like tcp/127.0.0.1:7447 "
            "(protocol/host:port, port 1..65535)"
        )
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


def check_hands(args: argparse.Namespace) -> None:
    """--intrusions and --human-early: probabilities; the early mover needs a human side."""
    if not 0 <= args.intrusions <= 1:
        raise UsageError(f"--intrusions {args.intrusions} must be a probability in 0..1")
    if not 0 <= args.human_early <= 1:
        raise UsageError(f"--human-early {args.human_early} must be a probability in 0..1")
    if args.human_early > 0 and "human" not in (args.white, args.black) and args.resume is None:
        raise UsageError(
            f"--human-early {args.human_early:g} needs a human side (--white "
            "human or --black human): it is the human who reaches early"
        )


def check_game_dir(args: argparse.Namespace, cell: Cell) -> None:
    """UsageError unless --resume names a saved game played in `cell`'s geometry, or --out a
    directory that holds no game yet."""
    if args.resume is not None:
        try:
            saved = persistence.load(args.resume)
        except ValueError as exc:
            raise UsageError(f"--resume: {exc}") from None
        played_in = saved.record.options.cell_file or None
        try:
            same = load_cell(played_in).geometry == cell.geometry
        except CellError as exc:
            raise UsageError(f"--resume {args.resume}: its cell file: {exc}") from None
        if not same:
            raise UsageError(
                f"--resume {args.resume} was played in the cell "
                f"{played_in or 'paper (built in)'}, whose geometry differs from "
                "--cell-file's: pass that --cell-file"
            )
    elif args.out is not None and (args.out / persistence.STATE_FILE).exists():
        raise UsageError(
            f"--out {args.out} already holds a game: continue it with --resume "
            f"{args.out}, or choose another directory"
        )


def check_engine_options(args: argparse.Namespace) -> None:
    """--movetime, the skills and the time controls."""
    if not 0 < args.movetime <= 60:
        raise UsageError(f"--movetime {args.movetime} must be in (0, 60] seconds")
    for side in ("white", "black"):
        skill = getattr(args, f"skill_{side}")
        if skill is not None and not 0 <= skill <= 20:
            raise UsageError(f"--skill-{side} {skill} must be in 0..20")
    for option, text in (
        ("--time-control", args.time_control),
        ("--time-control-white", args.time_control_white),
        ("--time-control-black", args.time_control_black),
    ):
        if text is not None:
            try:
                parse_time_control(text)
            except ValueError as exc:
                raise UsageError(f"{option} {exc}") from None


def check_human_input(args: argparse.Namespace) -> None:
    """--play-web and --human-input: where a human side's moves come from."""
    if args.play_web is not None:
        if args.human_input == "stdin":
            raise UsageError(
                "--play-web takes the human's moves from the page: it cannot go "
                "with --human-input stdin"
            )
        if not 1 <= args.play_web <= 65535:
            raise UsageError(f"--play-web {args.play_web}: the port must be in 1..65535")
    if (
        (args.play_web is not None or args.human_input == "bus")
        and "human" not in (args.white, args.black)
        and args.resume is None
    ):
        raise UsageError(
            "--play-web and --human-input bus need a human side (--white human or --black human)"
        )


def check_args(args: argparse.Namespace) -> SourceGame | None:
    """Every option that can be checked before the services start; UsageError naming the
    first wrong one. Returns the --pgn-in game."""
    check_endpoint(args.bus)
    if args.zenoh_config is not None:
        check_zenoh_config(args.zenoh_config)
    try:
        cell = load_cell(args.cell_file)
    except CellError as exc:
        raise UsageError(f"--cell-file: {exc}") from None
    if args.max_plies is not None and args.max_plies < 0:
        raise UsageError(f"--max-plies {args.max_plies} must be 0 or more")
    check_hands(args)
    check_engine_options(args)
    check_human_input(args)
    if args.start_fen is not None:
        try:
            Game.new(args.start_fen)
        except ValueError as exc:
            raise UsageError(f"--start-fen: {exc}") from None
    check_game_dir(args, cell)
    return pgn_mainline(args.pgn_in) if args.pgn_in is not None else None


def settings(args: argparse.Namespace) -> Settings:
    """The session's settings from the parsed (and checked) options."""
    return Settings(
        bus=bus.options_from_args(args),
        out=args.out,
        resume=args.resume,
        start_fen=args.start_fen,
        white=args.white,
        black=args.black,
        movetime=args.movetime,
        skill_white=args.skill_white,
        skill_black=args.skill_black,
        seed=args.seed,
        max_plies=args.max_plies,
        robot_url=args.robot_url,
        ready_timeout=args.ready_timeout,
        restarts_log=args.restarts_log,
        cell=load_cell(args.cell_file),
        time_control_white=args.time_control_white or args.time_control,
        time_control_black=args.time_control_black or args.time_control,
        draw_claims=not args.no_draw_claims,
        human_input="bus" if args.play_web is not None or args.human_input == "bus" else "stdin",
        intrusions=args.intrusions,
        safety_monitor=args.safety_monitor,
        human_hand=args.human_hand,
        human_early=args.human_early,
    )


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
        return run(settings(args), source)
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
