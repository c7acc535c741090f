"""Whole games with every real process on a real bus: sim, vision, planner, solver, conductor."""

from __future__ import annotations

import io
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import chess
import chess.pgn
import pytest

from tests.conftest import ROOT, ServiceStarter
from tests.placement import PLACEMENT_BOUND_MM

PGN_EXTRACT = shutil.which("pgn-extract") or "/usr/games/pgn-extract"


@pytest.fixture()
def services(start_service: ServiceStarter) -> None:
    for name in ("sim", "vision", "planner", "solver"):
        start_service(name)


def conductor(
    bus_endpoint: str, *args: str, stdin: str | None = None, timeout_s: float = 600
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.conductor", "--bus", bus_endpoint, *args],
        cwd=ROOT,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def read_pgn(path: Path) -> chess.pgn.Game:
    game = chess.pgn.read_game(io.StringIO(path.read_text()))
    assert game is not None and not game.errors
    return game


def test_robot_vs_robot_plays_to_checkmate(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    result = conductor(
        bus_endpoint,
        "--start-fen",
        "7k/8/6K1/8/8/8/Q7/8 w - - 0 1",
        "--movetime",
        "0.2",
        "--out",
        str(tmp_path),
        "--max-plies",
        "20",
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert (report["result"], report["termination"]) == ("1-0", "checkmate")
    assert all(p["detection_ok"] for p in report["plies"])
    assert all(
        err <= PLACEMENT_BOUND_MM
        for p in report["plies"]
        for err in p["placement_error_mm"].values()
    )
    board = read_pgn(tmp_path / "game.pgn").end().board()
    assert board.is_checkmate()
    assert result.stdout.count("\nply ") + result.stdout.startswith("ply ") == len(report["plies"])


def test_human_vs_robot_through_standard_input(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    # White is human: an illegal move first (refused), then legal moves; black is the robot.
    typed = "e2e5\ne4\nNf3\n"
    result = conductor(
        bus_endpoint,
        "--white",
        "human",
        "--max-plies",
        "4",
        "--movetime",
        "0.05",
        "--out",
        str(tmp_path),
        stdin=typed,
    )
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
    assert worst <= PLACEMENT_BOUND_MM
    assert [m.uci() for m in read_pgn(tmp_path / "game.pgn").mainline_moves()] == expected


def test_killed_conductor_resumes_without_losing_or_repeating_a_ply(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    args = [
        sys.executable,
        "-m",
        "services.conductor",
        "--bus",
        bus_endpoint,
        "--out",
        str(tmp_path),
        "--max-plies",
        "6",
        "--movetime",
        "0.05",
    ]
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


def test_a_locked_fortress_ends_by_a_draw_claim_long_before_move_75(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    """Kings behind four locked pawn pairs, where no king can reach a pawn and nothing can be
    taken: robots claim the threefold repetition or the fifty moves as an arbiter would,
    instead of shuffling on to the automatic fivefold or 75-move endings. (Bare knights, as
    before, could be traded when a loaded engine saw less, ending the game by insufficient
    material instead.)"""
    result = conductor(
        bus_endpoint,
        "--start-fen",
        "8/8/1k6/p1p1p1p1/P1P1P1P1/8/8/1K6 w - - 0 1",
        "--movetime",
        "0.05",
        "--out",
        str(tmp_path),
        "--max-plies",
        "140",
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["result"] == "1/2-1/2"
    assert report["termination"] in ("threefold_repetition", "fifty_moves")
    assert report["termination_text"].startswith("draw claimed by ")
    assert report["pgn_termination"] == "normal"
    assert len(report["plies"]) < 140 and all(p["detection_ok"] for p in report["plies"])
    game = read_pgn(tmp_path / "game.pgn")
    assert game.headers["Termination"] == "normal" and game.headers["Result"] == "1/2-1/2"
    assert game.end().comments[-1] == report["termination_text"]
    board = game.end().board()
    assert board.can_claim_draw() and not board.is_fivefold_repetition()


def test_the_arm_motion_counts_on_the_robot_clock(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    """Three seconds is less than one move's arm motion: white loses on time, once the arm is at
    rest and the move confirmed. With ten minutes the same game is played in time."""
    moves = tmp_path / "moves.pgn"
    moves.write_text("1. e4 e5 2. Nf3 *\n")
    short = conductor(
        bus_endpoint,
        "--pgn-in",
        str(moves),
        "--time-control",
        "3+0",
        "--out",
        str(tmp_path / "short"),
    )
    assert short.returncode == 0, short.stderr
    report = json.loads((tmp_path / "short" / "report.json").read_text())
    assert (report["result"], report["termination"]) == ("0-1", "time_forfeit")
    assert report["pgn_termination"] == "time forfeit"
    first = report["plies"][0]
    assert len(report["plies"]) == 1 and first["detection_ok"]  # the board stays true
    assert first["timing"]["motion_s"] > 3.0 and first["clock_s"] == 0.0
    assert first["clock_used_s"] >= first["timing"]["motion_s"]
    assert report["clocks_s"] == {"white": 0.0, "black": 3.0}
    pgn = read_pgn(tmp_path / "short" / "game.pgn")
    assert pgn.headers["Termination"] == "time forfeit" and pgn.headers["TimeControl"] == "3"
    assert pgn.end().comments[-1] == report["termination_text"]
    assert report["termination_text"] == "White lost on time (its flag fell during its move e4)"

    long = conductor(
        bus_endpoint,
        "--pgn-in",
        str(moves),
        "--time-control",
        "600+0",
        "--out",
        str(tmp_path / "long"),
    )
    assert long.returncode == 0, long.stderr
    report = json.loads((tmp_path / "long" / "report.json").read_text())
    assert (report["result"], report["termination"]) == ("*", "pgn_end")
    assert [p["move_uci"] for p in report["plies"]] == ["e2e4", "e7e5", "g1f3"]
    assert all(0 < p["clock_s"] < 600 for p in report["plies"])


def test_a_human_game_on_the_clock_writes_time_control_and_clk(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    """A human against the robot at 300+3: the prompt shows both clocks; the PGN's TimeControl
    and every move's [%clk] read back the same in python-chess and pgn-extract."""
    result = conductor(
        bus_endpoint,
        "--white",
        "human",
        "--time-control",
        "300+3",
        "--max-plies",
        "4",
        "--movetime",
        "0.05",
        "--out",
        str(tmp_path),
        stdin="e4\nNf3\n",
    )
    assert result.returncode == 0, result.stderr
    assert "[clocks: White 0:0" in result.stdout and ", Black 0:05:00]: " in result.stdout
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["time_control"] == {"white": "300+3", "black": "300+3"}
    clocks = [p["clock_s"] for p in report["plies"]]
    assert len(clocks) == 4 and all(0 < c < 300 + 3 * 2 for c in clocks)  # two increments
    game = read_pgn(tmp_path / "game.pgn")
    assert game.headers["TimeControl"] == "300+3"
    read_back = [node.clock() for node in game.mainline()]
    assert read_back == [float(int(c)) for c in clocks]

    def extract(*args: str) -> str:
        done = subprocess.run(
            [PGN_EXTRACT, *args, str(tmp_path / "game.pgn")],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert done.returncode == 0 and "1 game matched out of 1" in done.stderr, done
        return done.stdout

    kept = extract()  # pgn-extract's own export keeps the tags and comments it read
    assert '[TimeControl "300+3"]' in kept
    clk = re.findall(r"\[%clk (\d+):(\d\d):(\d\d)\]", kept)
    assert [int(h) * 3600 + int(m) * 60 + int(s) for h, m, s in clk] == [int(c) for c in clocks]
    uci = extract("-Wuci").split("\n\n", 1)[1].split()[:-1]
    assert uci == [p["move_uci"] for p in report["plies"]]
