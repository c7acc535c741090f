"""Whole games with every real process on a real bus: sim, vision, planner, solver, conductor."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import chess
import chess.pgn
import pytest

from tests.conftest import ROOT, ServiceStarter


@pytest.fixture()
def services(start_service: ServiceStarter) -> None:
    for name in ("sim", "vision", "planner", "solver"):
        start_service(name)


def conductor(bus_endpoint: str, *args: str, stdin: str | None = None,
              timeout_s: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "services.conductor", "--bus", bus_endpoint,
                           *args], cwd=ROOT, input=stdin, capture_output=True, text=True,
                          timeout=timeout_s)


def read_pgn(path: Path) -> chess.pgn.Game:
    game = chess.pgn.read_game(io.StringIO(path.read_text()))
    assert game is not None and not game.errors
    return game


def test_robot_vs_robot_plays_to_checkmate(services: None, bus_endpoint: str,
                                           tmp_path: Path) -> None:
    result = conductor(bus_endpoint, "--start-fen", "7k/8/6K1/8/8/8/Q7/8 w - - 0 1",
                       "--movetime", "0.2", "--out", str(tmp_path), "--max-plies", "20")
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert (report["result"], report["termination"]) == ("1-0", "checkmate")
    assert all(p["detection_ok"] for p in report["plies"])
    assert all(err <= 3.0 for p in report["plies"] for err in p["placement_error_mm"].values())
    board = read_pgn(tmp_path / "game.pgn").end().board()
    assert board.is_checkmate()
    assert result.stdout.count("\nply ") + result.stdout.startswith("ply ") == len(report["plies"])


def test_human_vs_robot_through_standard_input(services: None, bus_endpoint: str,
                                               tmp_path: Path) -> None:
    # White is human: an illegal move first (refused), then legal moves; black is the robot.
    typed = "e2e5\ne4\nNf3\n"
    result = conductor(bus_endpoint, "--white", "human", "--max-plies", "4", "--movetime",
                       "0.05", "--out", str(tmp_path), stdin=typed)
    assert result.returncode == 0, result.stderr
    assert "refused: e2e5 is not legal here" in result.stdout
    report = json.loads((tmp_path / "report.json").read_text())
    plies = report["plies"]
    assert [p["actor"] for p in plies] == ["human", "robot", "human", "robot"]
    assert [plies[0]["move_uci"], plies[2]["move_uci"]] == ["e2e4", "g1f3"]
    assert all(p["detection_ok"] for p in plies)
    assert report["termination"] == "max_plies" and report["result"] == "*"


def test_pgn_with_every_special_move(services: None, bus_endpoint: str, tmp_path: Path) -> None:
    """En passant, capture-promotion, capture-underpromotion, both castlings, all by the arms."""
    pgn = ROOT / "tests" / "data" / "special_moves.pgn"
    result = conductor(bus_endpoint, "--pgn-in", str(pgn), "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    expected = [m.uci() for m in read_pgn(pgn).mainline_moves()]
    assert [p["move_uci"] for p in report["plies"]] == expected
    bad = [(p["ply"], p["detected_uci"]) for p in report["plies"] if not p["detection_ok"]]
    assert bad == []
    worst = max(err for p in report["plies"] for err in p["placement_error_mm"].values())
    assert worst <= 3.0
    assert [m.uci() for m in read_pgn(tmp_path / "game.pgn").mainline_moves()] == expected


def test_killed_conductor_resumes_without_losing_or_repeating_a_ply(
        services: None, bus_endpoint: str, tmp_path: Path) -> None:
    args = [sys.executable, "-m", "services.conductor", "--bus", bus_endpoint, "--out",
            str(tmp_path), "--max-plies", "6", "--movetime", "0.05"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    state = tmp_path / "state.json"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if state.is_file() and len(json.loads(state.read_text())["moves_uci"]) >= 2:
            break
        time.sleep(0.05)
    time.sleep(0.2)  # inside the next ply (a ply takes well over 0.2 s, the game six plies)
    assert proc.poll() is None, "the conductor ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    played_before = len(json.loads(state.read_text())["moves_uci"])
    assert played_before < 6
    resumed = conductor(bus_endpoint, "--resume", str(tmp_path))
    assert resumed.returncode == 0, resumed.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert [p["ply"] for p in report["plies"]] == [1, 2, 3, 4, 5, 6]
    board = chess.Board()
    for move in read_pgn(tmp_path / "game.pgn").mainline_moves():
        assert move in board.legal_moves
        board.push(move)
    assert [p["fen_after"] for p in report["plies"]][-1] == board.fen()
    assert report["termination"] == "max_plies"
