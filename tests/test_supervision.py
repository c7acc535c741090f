"""Any service can die: kill -9 each one in turn at a seeded random ply of a run_all.sh game.

The supervisor restarts the service, the conductor retries or re-synchronises (a restarted sim
has lost its board: the conductor sets the persisted position up again and re-plays the ply), a
killed conductor is resumed by run_all.sh, and the game completes with a legal PGN, every ply
exactly once, and the faults in the report.
"""

from __future__ import annotations

import io
import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import chess
import chess.pgn

from tests.conftest import ROOT, free_port

VICTIMS = ("sim", "vision", "planner", "solver", "conductor")
PLIES = 12


def _pids(module: str, bus: str) -> list[int]:
    """PIDs of `python -m services.<module> --bus <bus>` processes (not their children)."""
    found = subprocess.run(
        ["pgrep", "-f", f"services.{module} --bus {bus}"], capture_output=True, text=True
    ).stdout.split()
    return [int(p) for p in found if int(p) != os.getpid()]


def _plies_done(state: Path) -> int:
    try:
        return len(json.loads(state.read_text())["moves_uci"])
    except (OSError, ValueError, KeyError):
        return 0


def test_kill_each_service_in_turn_and_the_game_completes(tmp_path: Path) -> None:
    rng = random.Random(8)
    kill_at = dict(zip(VICTIMS, sorted(rng.sample(range(1, PLIES - 1), len(VICTIMS))), strict=True))
    bus = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "game"
    run = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            bus,
            "--out",
            str(out),
            "--max-plies",
            str(PLIES),
            "--movetime",
            "0.05",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    killed: dict[str, int] = {}
    deadline = time.monotonic() + 900
    try:
        while run.poll() is None and len(killed) < len(VICTIMS) and time.monotonic() < deadline:
            done = _plies_done(out / "state.json")
            for name, ply in kill_at.items():
                if name in killed or done < ply:
                    continue
                pids = _pids(name, bus)
                if pids:
                    for pid in pids:
                        os.kill(pid, signal.SIGKILL)
                    killed[name] = done
            time.sleep(0.1)
        output = run.communicate(timeout=max(1.0, deadline - time.monotonic()))[0]
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
            run.wait(timeout=60)
    assert set(killed) == set(VICTIMS), f"not all killed: {killed}\n{output}"
    assert run.returncode == 0, output

    report = json.loads((out / "report.json").read_text())
    assert [p["ply"] for p in report["plies"]] == list(range(1, PLIES + 1))
    pgn = chess.pgn.read_game(io.StringIO((out / "game.pgn").read_text()))
    assert pgn is not None and not pgn.errors
    board = chess.Board()
    for move, row in zip(pgn.mainline_moves(), report["plies"], strict=True):
        assert move in board.legal_moves and move.uci() == row["move_uci"]
        board.push(move)
        assert board.fen() == row["fen_after"]
    restarted = {r["service"] for r in report.get("service_restarts", [])}
    assert restarted >= {"sim", "vision", "planner", "solver"}
    assert "resuming from" in output  # the conductor was resumed by run_all.sh
    assert any("re-synchronised" in f for f in report["faults"])  # the lost board was noticed
