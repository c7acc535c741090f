"""`python -m services.conductor`: play one game on the bus, to the options of run_all.sh.

Prints one line per ply; writes game.pgn, state.json and report.json into --out after every
ply; exits 0 when the game ran to its end (game over or --max-plies), else 1 with a reason.
"""

from __future__ import annotations

import argparse
import datetime
import io
import sys
from pathlib import Path
from typing import Any

import chess
import chess.pgn

from services.common import bus, recording
from services.common.pieces import assign_pieces, placement_of
from services.conductor import persistence
from services.conductor.adapter import SERVICE_NAME, BusPorts, EngineSettings
from services.conductor.game import Game
from services.conductor.loop import (
    Conductor,
    GameFault,
    ServiceLost,
    Sides,
    placement_errors_mm,
    ply_targets,
)

MAX_RECOVERIES = 5
"""Re-synchronisations with a restarted robot before the game gives up."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.conductor", description=__doc__)
    bus.add_bus_arguments(p)
    p.add_argument("--white", choices=("robot", "human"), default="robot")
    p.add_argument("--black", choices=("robot", "human"), default="robot")
    p.add_argument("--max-plies", type=int, default=None, help="stop after N plies (result *)")
    p.add_argument("--pgn-in", type=Path, default=None,
                   help="robots play this PGN's mainline instead of asking the engine")
    p.add_argument("--start-fen", default=None, help="start from this position")
    p.add_argument("--engine", default=None, help="(for the solver service; recorded here)")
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
    return p


def pgn_mainline(path: Path) -> tuple[list[str], str]:
    """(UCI moves, start FEN) of a PGN file's first game."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise GameFault(f"cannot read --pgn-in {path}: {exc}") from None
    game = chess.pgn.read_game(io.StringIO(text))
    if game is None:
        raise GameFault(f"--pgn-in {path} holds no game")
    if game.errors:
        raise GameFault(f"--pgn-in {path}: {game.errors[0]}")
    return [m.uci() for m in game.mainline_moves()], game.board().fen()


def headers_for(args: argparse.Namespace, game: Game) -> dict[str, str]:
    opts = game.record.options
    return {"Event": "ChessBot game", "Site": "ChessBot sim cell",
            "Date": opts.get("date", "????.??.??"),
            "White": f"{opts.get('white', 'robot')}", "Black": f"{opts.get('black', 'robot')}"}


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
        "detected_uci": move.uci(), "detection_ok": True, "detection_confidence": 1.0,
        "fen_after": game.fen,
        "timing": {"vision_ms": 0.0, "solver_ms": 0.0, "plan_ms": 0.0, "motion_s": 0.0,
                   "wall_s": 0.0},
        "placement_error_mm": errors,
        "faults": ["resume: executed before the crash; confirmed by a full board read"]})


def progress_line(row: dict[str, Any]) -> str:
    t = row["timing"]
    ok = "ok" if row["detection_ok"] else f"MISMATCH (read {row['detected_uci']})"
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
    return line


def run(args: argparse.Namespace) -> int:
    out: Path = args.resume or args.out or Path("games") / datetime.datetime.now().strftime(
        "%Y%m%d-%H%M%S")
    pgn_moves: list[str] | None = None
    start_fen = args.start_fen or chess.STARTING_FEN
    if args.pgn_in is not None:
        pgn_moves, pgn_start = pgn_mainline(args.pgn_in)
        start_fen = args.start_fen or pgn_start
    options = {"white": args.white, "black": args.black, "movetime": args.movetime,
               "skill_white": args.skill_white, "skill_black": args.skill_black,
               "seed": args.seed, "max_plies": args.max_plies, "pgn_moves": pgn_moves,
               "date": datetime.date.today().strftime("%Y.%m.%d")}
    # A resumed game keeps the options it was started with (sides, engine, PGN, max plies).
    saved = persistence.load(args.resume) if args.resume else None
    opts = saved.record.options if saved else options
    if saved:
        pgn_moves = opts.get("pgn_moves")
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
        opts = game.record.options
        sides = Sides(white=opts.get("white", "robot"), black=opts.get("black", "robot"),
                      pgn_moves=pgn_moves)
        max_plies = opts.get("max_plies")
        headers = headers_for(args, game)
        conductor = Conductor(game, ports, sides, human_input=human_input,
                              persist=lambda: persistence.save_state(out, game),
                              on_ply=lambda row: print(progress_line(row), flush=True),
                              on_prompt_error=lambda text: print(text, flush=True))
        persistence.save(out, game, headers)
        recoveries = 0
        while True:
            over = game.over()
            if over is not None:
                game.record.result, game.record.termination = over
                break
            if max_plies is not None and game.ply >= max_plies:
                game.record.result, game.record.termination = "*", "max_plies"
                break
            if pgn_moves is not None and game.ply >= len(pgn_moves):
                game.record.result, game.record.termination = "*", "pgn_end"
                break
            try:
                ports.check_robot()
                conductor.play_ply()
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
                persistence.save(out, game, headers)
        persistence.save(out, game, headers)
        print(f"game over: {game.record.result} ({game.record.termination}) after "
              f"{game.ply} plies", flush=True)
        print(f"outputs: {out / persistence.PGN_FILE}, {out / persistence.REPORT_FILE}",
              flush=True)
        return 0
    finally:
        service.close()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    recording.init_recording(SERVICE_NAME)
    try:
        return run(args)
    except GameFault as exc:
        print(f"conductor: {exc}", file=sys.stderr, flush=True)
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
