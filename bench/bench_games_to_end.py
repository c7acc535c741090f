"""How far whole robot games get on a cell: each game's moves are fixed first (Stockfish against
itself from a seeded random opening), then played through deploy/run_all.sh `--pgn-in` on this
tree and, with `--baseline REV`, on the tree at git revision REV, on the very same plies.

    .venv/bin/python bench/bench_games_to_end.py --cell-file tests/data/staunton_overhead.toml \
        --vision-pipeline learned --games 4 --baseline 9ca22f5

Per game and tree: the plies played of the game's, those whose detection vision confirmed at
once, those that left a moved piece astray by the sim's ground truth (half a square from its
target: a wrong board the game went on on), how it ended (the game's end, or the line the
conductor stopped on), and the repairs its report.json lists (re-centrings, pieces re-placed,
picks that sought a piece the magnet missed). A game that stops has stopped on a board vision
did not confirm: the figures say how often a cell lets a game through, not how fast.
"""

from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
from pathlib import Path

import chess
import chess.engine
import chess.pgn

from services.solver.core import find_engine

ROOT = Path(__file__).resolve().parent.parent
ASTRAY_MM = 26.0
"""A moved piece farther than this from where the ply put it (half the paper cell's square, by
the sim's ground truth) went astray unseen: the game went on on a wrong board."""


def game_moves(seed: int, plies: int, opening: int, movetime_s: float) -> chess.pgn.Game:
    """A game of at most `plies`: `opening` random legal plies (seeded), then Stockfish."""
    rng = random.Random(seed)
    board = chess.Board()
    with chess.engine.SimpleEngine.popen_uci(find_engine()) as engine:
        while len(board.move_stack) < plies and not board.is_game_over(claim_draw=True):
            if len(board.move_stack) < opening:
                move = rng.choice(sorted(board.legal_moves, key=lambda m: m.uci()))
            else:
                found = engine.play(board, chess.engine.Limit(time=movetime_s)).move
                assert found is not None
                move = found
            board.push(move)
    game = chess.pgn.Game.from_board(board)
    game.headers["Result"] = board.result(claim_draw=True)  # a robot claims the draw too
    return game


def tree_at(rev: str, into: Path) -> Path:
    """The project's files at `rev` in `into`, sharing this tree's virtual environment."""
    into.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "archive", rev], cwd=ROOT, check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    (into / ".venv").symlink_to(ROOT / ".venv")
    return into


def play(tree: Path, pgn: Path, out: Path, args: argparse.Namespace, seed: int) -> tuple[int, str]:
    """One game through `tree`'s run_all.sh: the plies it played, and a line with them, the
    end and the repairs."""
    extra = ["--vision-pipeline", args.vision_pipeline] if args.vision_pipeline else []
    run = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--pgn-in",
            str(pgn),
            "--cell-file",
            str(args.cell_file.resolve()),
            "--seed",
            str(seed),
            "--out",
            str(out),
            "--bus",
            args.bus,
            *extra,
        ],
        cwd=tree,
        capture_output=True,
        text=True,
    )
    report_file = out / "report.json"
    if not report_file.is_file():
        return 0, f"no report (run_all.sh exit {run.returncode}): {run.stderr.strip()[-200:]}"
    report = json.loads(report_file.read_text())
    faults = [f for p in report["plies"] for f in p["faults"]]
    said = (run.stdout + run.stderr).splitlines()
    stopped = [ln for ln in said if ln.startswith("conductor: ")]
    end = stopped[-1] if stopped else f"ended: {report['result']} ({report['termination']})"
    sought = sum(", gripped at pick" in f for f in faults)
    replaced = sum(" re-placed on " in f for f in faults)
    victims = sum("; lifted to the tray at pick" in f for f in faults)
    plies = len(report["plies"])
    read = sum(p["detection_ok"] for p in report["plies"])
    astray = sum(
        max(p["placement_error_mm"].values(), default=0.0) > ASTRAY_MM for p in report["plies"]
    )
    return plies, (
        f"{plies} plies, {read} read right at once, {astray} with a piece astray; "
        f"{report['recentrings']} re-centrings, {replaced} re-placed ({sought} sought about "
        f"the square), {victims} missed victims sought; {end}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cell-file", type=Path, required=True)
    parser.add_argument("--vision-pipeline", default=None, help="run_all's --vision-pipeline")
    parser.add_argument("--games", type=int, default=4)
    parser.add_argument("--seed", type=int, default=1, help="the first game's seed")
    parser.add_argument("--plies", type=int, default=150, help="each game's plies at most")
    parser.add_argument("--opening", type=int, default=4, help="random plies to open with")
    parser.add_argument("--movetime", type=float, default=0.05, help="engine s per move")
    parser.add_argument("--baseline", default=None, help="also play on this git revision")
    parser.add_argument("--bus", default="tcp/127.0.0.1:7493")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-games-"))
    trees = {"this tree": ROOT}
    if args.baseline:
        trees[args.baseline] = tree_at(args.baseline, work / "baseline")
    print(f"cell {args.cell_file}, vision {args.vision_pipeline or 'default'}; outputs in {work}")
    made = {label: [0, 0, 0] for label in trees}  # plies played, of, games played to the end
    for seed in range(args.seed, args.seed + args.games):
        game = game_moves(seed, args.plies, args.opening, args.movetime)
        pgn = work / f"game-{seed}.pgn"
        pgn.write_text(str(game) + "\n")
        n = len(list(game.mainline_moves()))
        print(f"game {seed}: {n} plies ({game.headers['Result']})")
        for i, (label, tree) in enumerate(trees.items()):
            plies, line = play(tree, pgn, work / f"tree{i}-game-{seed}", args, seed)
            print(f"  {label:10} {line}")
            made[label][0] += plies
            made[label][1] += n
            made[label][2] += plies == n
    for label, (plies, of, ended) in made.items():
        print(f"{label}: {plies} of {of} plies played; {ended} of {args.games} games to their end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
