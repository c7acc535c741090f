"""Soak: N seeded robot-vs-robot games through run_all.sh with random faults; prints the tally.

    .venv/bin/python bench/bench_soak.py [--games 2] [--plies 16] [--faults 3] [--seed 1]

Faults per game, at seeded random plies: kill -9 of a random service (sim, vision, planner,
solver, conductor), or a physical fault over the sim's fault route (a piece on the board nudged
6 mm, the next carry dropped early). A fault counts as recovered when the game still reaches
its last ply. A dropped piece that vision cannot place stops the game cleanly (a desync naming
the squares, the move left pending for --resume): counted as stopped, its remaining plies as
not played. Plies lost counts confirmed plies missing from report.json or game.pgn (data loss:
should be 0). Every loop is bounded; traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import chess.pgn

from schemas import keys
from schemas.messages import FaultCommand, OkReply
from services.common import bus
from services.common.loopback import free_port

ROOT = Path(__file__).resolve().parent.parent
SERVICES = ("sim", "vision", "planner", "solver", "conductor")


def plies_done(state: Path) -> tuple[int, dict[str, str]]:
    try:
        raw = json.loads(state.read_text())
        return len(raw["moves_uci"]), dict(raw["pieces"])
    except (OSError, ValueError, KeyError):
        return 0, {}


def pgn_length(path: Path) -> int:
    """Moves in a PGN file's mainline (0 when unreadable)."""
    try:
        game = chess.pgn.read_game(io.StringIO(path.read_text()))
    except OSError:
        return 0
    return len(list(game.mainline_moves())) if game is not None else 0


def inject(kind: str, endpoint: str, pieces: dict[str, str], rng: random.Random) -> str:
    """Carry out one fault; returns a line describing it."""
    if kind in SERVICES:
        pids = subprocess.run(
            ["pgrep", "-f", f"services.{kind} --bus {endpoint}"], capture_output=True, text=True
        ).stdout.split()
        for pid in pids:
            os.kill(int(pid), signal.SIGKILL)
        return f"kill -9 {kind} ({len(pids)} process)"
    if kind == "nudge" and pieces:
        square, piece = rng.choice(sorted(pieces.items()))
        angle = rng.uniform(0, 6.283)
        msg = FaultCommand(
            fault="nudge", piece=piece, dx_m=0.006 * math.cos(angle), dy_m=0.006 * math.sin(angle)
        )
        desc = f"nudge {piece} on {square} by 6 mm"
    else:
        msg = FaultCommand(fault="drop_next_carry", drop_after_s=rng.uniform(0.6, 1.4))
        desc = f"drop the next carry after {msg.drop_after_s:.2f} s"
    with bus.client_session(bus.BusOptions(connect=(endpoint,))) as session:
        try:
            reply = bus.request(
                session, keys.build(keys.Routes.SIM_FAULT), msg, OkReply, timeout_s=30.0
            )
            return f"{desc}: {reply.detail}"
        except bus.BusError as exc:
            return f"{desc}: not injected ({exc})"


def play(index: int, args: argparse.Namespace, rng: random.Random, root: Path) -> dict[str, int]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = root / f"game{index}"
    kinds = [*SERVICES, "nudge", "drop"]
    plan = sorted(
        zip(
            rng.sample(range(1, args.plies - 1), args.faults),
            (rng.choice(kinds) for _ in range(args.faults)),
            strict=True,
        )
    )
    out.mkdir(parents=True)
    console = (out / "run_all.out").open("w")
    run = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            endpoint,
            "--out",
            str(out),
            "--max-plies",
            str(args.plies),
            "--movetime",
            "0.05",
            "--seed",
            str(args.seed + index),
        ],
        cwd=ROOT,
        stdout=console,
        stderr=subprocess.STDOUT,
    )
    injected = 0
    deadline = time.monotonic() + args.game_timeout
    pending = list(plan)
    while run.poll() is None and time.monotonic() < deadline:
        done, pieces = plies_done(out / "state.json")
        while pending and done >= pending[0][0]:
            _, kind = pending.pop(0)
            print(f"  game {index} ply {done}: {inject(kind, endpoint, pieces, rng)}", flush=True)
            injected += 1
        time.sleep(0.1)
    if run.poll() is None:
        run.send_signal(signal.SIGINT)
        run.wait(timeout=60)
    try:
        report = json.loads((out / "report.json").read_text())
        confirmed = len(report["plies"])
    except (OSError, ValueError, KeyError):
        confirmed = 0
    console.close()
    state_moves, _ = plies_done(out / "state.json")
    pgn_moves = pgn_length(out / "game.pgn")
    completed = int(run.returncode == 0 and confirmed == args.plies)
    stops = [
        line
        for line in (out / "run_all.out").read_text().splitlines()
        if line.startswith("conductor:")
    ]
    if not completed:
        print(f"  game {index} stopped: {stops[-1] if stops else 'see ' + str(out)}", flush=True)
    return {
        "completed": completed,
        "injected": injected,
        "recovered": injected if completed else 0,
        "stopped_cleanly": int(not completed and bool(stops)),
        "plies_not_played": args.plies - confirmed,
        "plies_lost": max(state_moves, confirmed) - min(state_moves, confirmed, pgn_moves),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--games", type=int, default=2)
    parser.add_argument("--plies", type=int, default=16)
    parser.add_argument("--faults", type=int, default=3, help="faults per game")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--game-timeout", type=float, default=900.0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    root = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    totals = {
        "completed": 0,
        "injected": 0,
        "recovered": 0,
        "stopped_cleanly": 0,
        "plies_not_played": 0,
        "plies_lost": 0,
    }
    started = time.perf_counter()
    for i in range(args.games):
        result = play(i, args, rng, root)
        print(f"game {i}: {result}", flush=True)
        for k, v in result.items():
            totals[k] += v
    print(f"soak: {args.games} games x {args.plies} plies, {time.perf_counter() - started:.0f} s")
    print(
        f"games completed {totals['completed']}/{args.games}, stopped cleanly with a desync "
        f"{totals['stopped_cleanly']}; faults injected {totals['injected']}, recovered "
        f"{totals['recovered']}; plies not played {totals['plies_not_played']}; plies lost "
        f"(confirmed, then missing from report or PGN) {totals['plies_lost']}"
    )
    print(f"game directories in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
