"""Physical faults injected into the sim during short games with every real process: a
nudged piece is re-centred, a piece dropped mid-carry onto a square is re-placed, a
piece dropped between two squares stops the game cleanly (and --resume goes on once the board
is fixed), and a human's piece left between two squares is reported until the human fixes it.

The faults go over the sim's `sim/fault` route (FaultCommand). Robots play a fixed PGN, so every
trajectory, and so where a dropped piece lands, is the same on every run.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import chess
import chess.pgn
import pytest

from schemas import keys
from schemas.messages import (
    Empty,
    FaultCommand,
    MoveToPointCommand,
    OkReply,
    PiecePoses,
    PlanReply,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import bus
from services.common import geometry as g
from services.conductor.game import Game
from services.conductor.persistence import RECENTRED_MARK
from services.conductor.recovery import CAPTURE_FINISHED
from services.conductor.repair import SEARCH_TURNS
from tests.conftest import ROOT, ServiceStarter
from tests.placement import PLACEMENT_BOUND_MM
from tests.vision_cellfiles import STAUNTON as STAUNTON_FILE

PGN = "1. e4 e5 2. Nf3 Nc6 *\n"
DROP_ONTO_E3_S = 0.575
"""The e2e4 carry (blended path): the pawn let go this long after the grip lands upright on
e3, ~9 mm off."""
DROP_BETWEEN_E3_E4_S = 0.695
"""... and this long after, on the e3/e4 line (vision finds it on neither square)."""


@pytest.fixture()
def services(start_service: ServiceStarter) -> None:
    for name in ("sim", "vision", "planner"):
        start_service(name)


@pytest.fixture()
def pgn(tmp_path: Path) -> Path:
    path = tmp_path / "game_in.pgn"
    path.write_text(PGN)
    return path


def send(bus_endpoint: str, route: keys.Routes, msg: object) -> object:
    with bus.client_session(bus.BusOptions(connect=(bus_endpoint,))) as session:
        reply_type = route.value.reply
        return bus.request(
            session,
            keys.build(route),
            msg,  # type: ignore[arg-type]
            reply_type,
            timeout_s=30.0,
        )


def conductor(
    bus_endpoint: str, *args: str, timeout_s: float = 300
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.conductor", "--bus", bus_endpoint, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def report(out: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((out / "report.json").read_text())  # type: ignore[no-any-return]


def faults_of(out: Path) -> list[str]:
    return [f for p in report(out)["plies"] for f in p["faults"]]


def legal_pgn(out: Path) -> list[str]:
    game = chess.pgn.read_game(io.StringIO((out / "game.pgn").read_text()))
    assert game is not None and not game.errors
    board = game.board()
    moves = []
    for move in game.mainline_moves():
        assert move in board.legal_moves
        board.push(move)
        moves.append(move.uci())
    return moves


def off_centre_mm(bus_endpoint: str, piece: str, square: str) -> float:
    truth = send(bus_endpoint, keys.Routes.SIM_TRUTH, Empty())
    assert isinstance(truth, PiecePoses)
    pose = next(p for p in truth.poses if p.piece == piece)
    x, y = g.square_center(square)
    return float(((pose.x_m - x) ** 2 + (pose.y_m - y) ** 2) ** 0.5 * 1000)


NUDGE_PGN = "1. e4 e5 2. Nf3 Nc6 3. Bc4 Bc5 4. c3 Nf6 5. d3 d6 6. O-O O-O *\n"
"""Twelve plies: the nudge goes in after the first, while many are still to come (a ply takes
well under a second now, and the four of PGN were over before a nudge could land)."""


def nudged_game(
    bus_endpoint: str, pgn: Path, out: Path, nudge: FaultCommand, square: str, *args: str
) -> subprocess.CompletedProcess[str]:
    """The conductor playing `pgn` into `out`, and `nudge` sent once its first ply is saved
    (between plies, or inside the second: the sim runs one command at a time either way);
    the nudged piece must stand on `square`."""
    command = ["--bus", bus_endpoint, "--pgn-in", str(pgn), "--out", str(out), *args]
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.conductor", *command],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        state = out / "state.json"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if state.is_file() and json.loads(state.read_text())["moves_uci"]:
                break
            time.sleep(0.05)
        ok = send(bus_endpoint, keys.Routes.SIM_FAULT, nudge)
        assert isinstance(ok, OkReply) and f"on {square}" in ok.detail
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def test_nudged_piece_is_recentred(services: None, bus_endpoint: str, tmp_path: Path) -> None:
    out = tmp_path / "game"
    pgn = tmp_path / "nudge_in.pgn"
    pgn.write_text(NUDGE_PGN)
    nudge = FaultCommand(fault="nudge", piece="whiterook1", dx_m=0.007, dy_m=0.0)
    result = nudged_game(bus_endpoint, pgn, out, nudge, "a1")
    assert result.returncode == 0, result.stderr
    assert legal_pgn(out) == [
        "e2e4",
        "e7e5",
        "g1f3",
        "b8c6",
        "f1c4",
        "f8c5",
        "c2c3",
        "g8f6",
        "d2d3",
        "d7d6",
        "e1g1",
        "e8g8",
    ]
    repaired = [f for f in faults_of(out) if f.startswith("repaired: whiterook1 on a1")]
    assert len(repaired) == 1 and "off centre; re-centred" in repaired[0], faults_of(out)
    assert report(out)["recentrings"] == sum(RECENTRED_MARK in f for f in faults_of(out))
    assert off_centre_mm(bus_endpoint, "whiterook1", "a1") < PLACEMENT_BOUND_MM


def test_piece_dropped_onto_a_square_is_replaced(
    services: None, bus_endpoint: str, pgn: Path, tmp_path: Path
) -> None:
    send(
        bus_endpoint,
        keys.Routes.SIM_FAULT,
        FaultCommand(fault="drop_next_carry", arm="w", drop_after_s=DROP_ONTO_E3_S),
    )
    out = tmp_path / "game"
    result = conductor(bus_endpoint, "--pgn-in", str(pgn), "--out", str(out), "--max-plies", "2")
    assert result.returncode == 0, result.stderr
    assert legal_pgn(out) == ["e2e4", "e7e5"]
    first = report(out)["plies"][0]
    assert not first["detection_ok"]
    assert any(
        f.startswith("repaired: whitepawn5 of e2e4 lay on e3 instead of e4")
        for f in first["faults"]
    ), first["faults"]
    assert first["placement_error_mm"]["whitepawn5"] < 3.0


def test_piece_dropped_between_squares_stops_cleanly_and_resumes(
    services: None, bus_endpoint: str, pgn: Path, tmp_path: Path
) -> None:
    send(
        bus_endpoint,
        keys.Routes.SIM_FAULT,
        FaultCommand(fault="drop_next_carry", arm="w", drop_after_s=DROP_BETWEEN_E3_E4_S),
    )
    out = tmp_path / "game"
    result = conductor(bus_endpoint, "--pgn-in", str(pgn), "--out", str(out), "--max-plies", "2")
    assert result.returncode == 1
    line = result.stderr.strip().splitlines()[-1]
    assert "ply 1 (e4): the board does not show the move; squares" in line and "e4" in line
    assert "game stopped without advancing" in line
    state = json.loads((out / "state.json").read_text())
    assert state["moves_uci"] == [] and state["pending_uci"] == "e2e4"
    assert report(out)["plies"] == [] and legal_pgn(out) == []
    # A human puts the pawn on e4; the resumed game confirms the pending move and goes on.
    send(bus_endpoint, keys.Routes.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn5", space="e4"))
    # The black arm stands lowered over d5, as a hand that stayed leaves an arm it halted
    # mid-move: the resume brings it home first (else the robot refuses ply 2's motion, which
    # starts at rest).
    with bus.client_session(bus.BusOptions(connect=(bus_endpoint,))) as session:
        bus.request(
            session,
            keys.build(keys.Routes.ARM_MOVE_TO, arm="b"),
            MoveToPointCommand(arm="b", x_m=-0.026, y_m=0.026, z_m=0.07),
            TrajectoryDone,
            timeout_s=30.0,
        )
    # (--pgn-in again: a resume waits for the solver unless the command line says PGN.)
    resumed = conductor(bus_endpoint, "--resume", str(out), "--pgn-in", str(pgn))
    assert resumed.returncode == 0, resumed.stderr
    assert legal_pgn(out) == ["e2e4", "e7e5"]
    assert [p["ply"] for p in report(out)["plies"]] == [1, 2]
    game_faults = report(out)["faults"]
    homed = [f for f in game_faults if f.startswith("resume: arm b stood at (-0.026, 0.026,")]
    assert homed and homed[0].endswith("away from rest; brought home"), game_faults


CAPTURE_PGN = "1. e4 d5 2. exd5 Qxd5 *\n"


def test_a_capture_stopped_between_its_two_plans_is_finished_on_resume(
    services: None, bus_endpoint: str, tmp_path: Path
) -> None:
    """A conductor that stopped after exd5's first plan (the d5 pawn in the tray, the e4 pawn
    not yet moved): --resume finds the board with only the victim gone, runs the rest of the
    move and confirms it by a full board read."""
    pgn = tmp_path / "capture_in.pgn"
    pgn.write_text(CAPTURE_PGN)
    out = tmp_path / "game"
    first = conductor(bus_endpoint, "--pgn-in", str(pgn), "--out", str(out), "--max-plies", "2")
    assert first.returncode == 0, first.stderr
    state_file = out / "state.json"
    state = json.loads(state_file.read_text())
    assert state["moves_uci"] == ["e2e4", "d7d5"]
    game = Game.new()
    for uci in state["moves_uci"]:
        game.advance(chess.Move.from_uci(uci), by_robot=True)
    victim_part = game.plan_requests(chess.Move.from_uci("e4d5"))[0]
    plan = send(bus_endpoint, keys.Routes.PLANNER_PLAN, victim_part)
    assert isinstance(plan, PlanReply) and victim_part.part == "victim"
    with bus.client_session(bus.BusOptions(connect=(bus_endpoint,))) as session:
        bus.request(
            session,
            keys.build(keys.Routes.ARM_TRAJECTORY, arm="w"),
            plan.trajectory,
            TrajectoryDone,
            timeout_s=60.0,
        )
    state_file.write_text(
        json.dumps(
            {**state, "pending_uci": "e4d5", "options": {**state["options"], "max_plies": 3}}
        )
    )
    resumed = conductor(bus_endpoint, "--resume", str(out), "--pgn-in", str(pgn))
    assert resumed.returncode == 0, resumed.stderr
    assert legal_pgn(out) == ["e2e4", "d7d5", "e4d5"]
    third = report(out)["plies"][2]
    assert third["confirmed_by"] == "board_read" and third["faults"] == [CAPTURE_FINISHED]
    truth = send(bus_endpoint, keys.Routes.SIM_TRUTH, Empty())
    assert isinstance(truth, PiecePoses)
    where = {p.piece: p.square for p in truth.poses}
    assert where["whitepawn5"] == "d5" and where["blackpawn4"] is None


def test_human_piece_between_squares_is_reported_until_fixed(
    services: None, bus_endpoint: str, pgn: Path, tmp_path: Path
) -> None:
    x, _ = g.square_center("e4")
    send(
        bus_endpoint,
        keys.Routes.SIM_FAULT,  # the hand leaves e2e4's pawn on the e4/e5 line
        FaultCommand(fault="place_between", piece="whitepawn5", x_m=x, y_m=0.0),
    )
    out = tmp_path / "game"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.conductor",
            "--bus",
            bus_endpoint,
            "--white",
            "human",
            "--pgn-in",
            str(pgn),
            "--max-plies",
            "2",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdin is not None and proc.stdout is not None
    seen: list[str] = []
    reader = threading.Thread(
        target=lambda: seen.extend(iter(lambda: proc.stdout.read(1), "")),  # type: ignore[union-attr]
        daemon=True,
    )
    reader.start()
    try:
        proc.stdin.write("e4\n")
        proc.stdin.flush()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if "press Enter" in "".join(seen):
                break
            time.sleep(0.05)
        prompt = "".join(seen)
        assert "ply 1 (e4): the board does not show the move; squares" in prompt
        assert "e4" in prompt.split("squares", 1)[1]
        state = json.loads((out / "state.json").read_text())
        assert state["moves_uci"] == [] and state["pending_uci"] == "e2e4"
        send(
            bus_endpoint,
            keys.Routes.ROBOT_TELEPORT,
            TeleportCommand(piece="whitepawn5", space="e4"),
        )
        proc.stdin.write("\n")
        proc.stdin.close()
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=10)
    assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""
    assert legal_pgn(out) == ["e2e4", "e7e5"]
    first = report(out)["plies"][0]
    assert first["actor"] == "human" and not first["detection_ok"]
    assert any(f.startswith("human fixed the board after e2e4") for f in first["faults"])


STAUNTON = ("--cell-file", str(STAUNTON_FILE))
NUDGE_M = (-0.0095, 0.0095)
"""A white piece's nudge on the Staunton cell: 13.4 mm off its square, beyond the magnet's 8 mm
grip radius of the centre, within it of only one direction the seeking picks in (135
degrees)."""


def staunton_nudged_game(
    start_service: ServiceStarter,
    bus_endpoint: str,
    tmp_path: Path,
    pgn_text: str,
    piece: str,
    square: str,
) -> Path:
    """`pgn_text` played on the Staunton overhead cell by every real process, the white `piece`
    on `square` nudged by NUDGE_M after the first ply (vision does not measure a white piece's
    offset there); the game's directory, once it ended well."""
    # the sim at 4x wall clock: the first plies last seconds, the nudge lands in them
    start_service("sim", "--realtime", "4", *STAUNTON)
    start_service("planner", *STAUNTON)
    start_service("vision", "--pipeline", "learned", *STAUNTON)
    pgn = tmp_path / "nudged_in.pgn"
    pgn.write_text(pgn_text)
    out = tmp_path / "game"
    nudge = FaultCommand(fault="nudge", piece=piece, dx_m=NUDGE_M[0], dy_m=NUDGE_M[1])
    result = nudged_game(bus_endpoint, pgn, out, nudge, square, *STAUNTON)
    assert result.returncode == 0, result.stdout + result.stderr
    return out


MISS_PGN = "1. e4 e5 2. d4 d5 3. Nf3 *\n"
"""The nudge goes in after the first ply; Nf3, the fifth, is the knight's first move."""


def test_a_piece_the_magnet_missed_is_sought_until_gripped_and_the_move_made(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """The Staunton set from overhead, read by the learned vision, which does not measure a
    white piece's offset: after 1. e4 the g1 knight is pushed 13 mm off, so Nf3's pick at g1's
    centre lifts nothing. The board shows the knight still on g1; the arm seeks it about the
    square until the magnet lifts it, and puts it on f3 (as far off as the grip held it: a
    white piece is not re-centred there)."""
    out = staunton_nudged_game(
        start_service, bus_endpoint, tmp_path, MISS_PGN, "whiteknight2", "g1"
    )
    assert legal_pgn(out) == ["e2e4", "e7e5", "d2d4", "d7d5", "g1f3"]
    fifth = report(out)["plies"][4]
    assert not fifth["detection_ok"]
    assert any(
        f.startswith("repaired: whiteknight2 of g1f3 lay on g1 instead of f3 (missed?)")
        and f.endswith(f"gripped at pick {2 + SEARCH_TURNS.index(3)}")  # 3/8 turn: 135 deg
        for f in fifth["faults"]
    ), fifth["faults"]
    truth = send(bus_endpoint, keys.Routes.SIM_TRUTH, Empty())
    assert isinstance(truth, PiecePoses)
    assert next(p.square for p in truth.poses if p.piece == "whiteknight2") == "f3"


MISSED_VICTIM_PGN = "1. e4 d5 2. Nc3 dxe4 *\n"
"""The e4 pawn is nudged after the first ply; dxe4, the fourth, captures it."""


def test_a_victim_the_magnet_missed_is_lifted_before_the_capturing_piece_comes_down(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """The Staunton set from overhead: after 1. e4 the e4 pawn is pushed 13 mm off (vision
    does not measure a white piece there), so dxe4's victim pick at e4's centre lifts nothing.
    The camera's check between the capture's two plans sees e4 still taken; the arm seeks the
    pawn about the square until the magnet lifts it to the tray, and only then puts the d5
    pawn down on e4 (before the check, it came down beside the pawn and pushed it away)."""
    out = staunton_nudged_game(
        start_service, bus_endpoint, tmp_path, MISSED_VICTIM_PGN, "whitepawn5", "e4"
    )
    assert legal_pgn(out) == ["e2e4", "d7d5", "b1c3", "d5e4"]
    fourth = report(out)["plies"][3]
    assert fourth["detection_ok"], fourth
    assert (
        "repaired: whitepawn5 on e4, captured by d5e4, stayed on its square (missed?); "
        f"lifted to the tray at pick {2 + SEARCH_TURNS.index(3)}"  # 3/8 turn: 135 deg
    ) in fourth["faults"], fourth["faults"]
    truth = send(bus_endpoint, keys.Routes.SIM_TRUTH, Empty())
    assert isinstance(truth, PiecePoses)
    where = {p.piece: p.square for p in truth.poses}
    assert where["blackpawn4"] == "e4" and where["whitepawn5"] is None
