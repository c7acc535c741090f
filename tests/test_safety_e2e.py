"""The workspace monitor end to end (issue 23): run_all.sh with a spectator's hand in every
robot ply; the conductor switches the sim's monitor on for it, every hand is seen and halts
the arm, no hand is touched, vision reads every ply, and report.json holds each ply's events
and the game's sum, which run_all.sh prints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from schemas import keys
from schemas.messages import FaultCommand
from tests.conftest import ROOT, ServiceStarter, free_port
from tests.test_faults_e2e import PGN, conductor, legal_pgn, send


def test_intrusions_halt_the_arms_and_are_reported(tmp_path: Path) -> None:
    out = tmp_path / "game"
    run = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out),
            "--max-plies",
            "3",
            "--movetime",
            "0.05",
            "--seed",
            "3",
            "--intrusions",
            "1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    report = json.loads((out / "report.json").read_text())
    plies = report["plies"]
    assert len(plies) == 3 and all(p["detection_ok"] for p in plies)
    for p in plies:
        safety = p["safety"]
        assert safety["monitor_on"] and safety["monitor_frames"] > 0
        assert safety["hand_contacts"] == 0
        assert len(safety["reach_least_m"]) == 1
    kinds = [e["kind"] for p in plies for e in p["safety"]["events"]]
    assert kinds.count("halt") >= 1 and kinds.count("halt") == kinds.count("resume")
    summary = report["safety"]
    assert summary["hand_reaches"] == 3 and summary["hand_contacts"] == 0
    assert summary["halts"] == kinds.count("halt")
    assert "safety: monitor on, 3 hand reaches" in run.stdout
    # The recording's workspace monitor view: the sensor's depth with the mask over it.
    from tests.test_recording import _entities

    assert {"/monitor/depth", "/monitor/mask"} <= _entities(out / "recording.rrd")


def test_a_wrong_intrusion_probability_is_one_line_and_exit_2() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "services.conductor", "--intrusions", "1.5", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert run.stderr.strip() == ("conductor: --intrusions 1.5 must be a probability in 0..1")


def test_a_human_side_moves_by_hand_and_vision_reads_it(tmp_path: Path) -> None:
    out = tmp_path / "game"
    run = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out),
            "--max-plies",
            "3",
            "--movetime",
            "0.05",
            "--seed",
            "3",
            "--white",
            "human",
        ],
        cwd=ROOT,
        input="e4\nNf3\n",
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    plies = json.loads((out / "report.json").read_text())["plies"]
    assert [p["actor"] for p in plies] == ["human", "robot", "human"]
    assert all(p["detection_ok"] for p in plies)
    # A person's scatter, not a teleport's exact centre; within what vision reads as placed.
    human = [e for p in plies if p["actor"] == "human" for e in p["placement_error_mm"].values()]
    assert human and all(e < 6.5 for e in human) and any(e > 0.05 for e in human)
    # The recording draws the hand while it makes the human's moves (sample by sample at the
    # recording's motion rate; without a reach out no robot motion draws it).
    from tests.test_recording import _rows

    strips = _rows(out / "recording.rrd", "/scene/hand", "LineStrips3D:strips")
    assert len(strips) > 20, len(strips)


def test_a_ply_safety_row_survives_state_json_for_resume() -> None:
    import chess

    from schemas.messages import PlyRecord
    from services.conductor.game import Game, GameRecord
    from services.conductor.loop import NO_TIME
    from services.conductor.session import ply_safety

    game = Game.new(chess.STARTING_FEN)
    game.advance(chess.Move.from_uci("e2e4"), by_robot=True)
    safety = ply_safety(
        {
            "monitor_on": True,
            "hand_contacts": 0,
            "least_distance_m": 0.06,
            "reach_least_m": [0.06],
            "monitor_frames": 80,
            "events": [{"kind": "halt", "t_s": 1.0, "latency_s": 0.0, "least_distance_m": None}],
        }
    )
    game.record.plies.append(
        PlyRecord(
            ply=1,
            color="white",
            actor="robot",
            move_uci="e2e4",
            san="e4",
            detected_uci="e2e4",
            detection_ok=True,
            detection_confidence=0.9,
            fen_after=game.fen,
            timing=NO_TIME,
            placement_error_mm={},
            faults=(),
            safety=safety,
        )
    )
    text = game.record.to_json()
    again = GameRecord.from_json(text)
    assert again.plies[0].safety is not None and again.plies[0].safety.events[0].kind == "halt"
    assert again.to_json() == text


def test_the_early_mover_halts_the_robot_which_finishes_before_the_human_moves(
    tmp_path: Path,
) -> None:
    """The Moscow case through run_all.sh: the human (white) reaches for their next move
    while the robot's arm is still finishing; the arm slows or halts for the hand (halted, it
    waits and finishes its own move once the workspace is clear), and vision reads the
    human's move after that."""
    out = tmp_path / "game"
    run = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out),
            "--max-plies",
            "3",
            "--movetime",
            "0.05",
            "--seed",
            "3",
            "--white",
            "human",
            "--human-early",
            "1",
        ],
        cwd=ROOT,
        input="e4\nNf3\n",
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    plies = json.loads((out / "report.json").read_text())["plies"]
    assert [p["actor"] for p in plies] == ["human", "robot", "human"]
    assert all(p["detection_ok"] for p in plies)
    robot = plies[1]["safety"]
    kinds = [e["kind"] for e in robot["events"]]
    # Seen, and slowed for (speed and separation monitoring: the hand stayed beyond the
    # protective separation of the arm's way home) or halted for; never touched.
    assert kinds[0] == "intrusion" and ("halt" in kinds or "slow" in kinds)
    assert kinds.count("halt") == kinds.count("resume")
    assert robot["hand_contacts"] == 0 and len(robot["reach_least_m"]) == 1
    # The human's own plies had no early hand (it comes in robot plies only).
    assert not [
        e for p in (plies[0], plies[2]) for e in p["safety"]["events"] if e["kind"] == "intrusion"
    ]


def test_an_early_mover_without_a_human_side_is_one_line_and_exit_2() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "services.conductor", "--human-early", "0.5", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert run.stderr.strip() == (
        "conductor: --human-early 0.5 needs a human side (--white "
        "human or --black human): it is the human who reaches early"
    )


def test_a_hand_that_stays_ends_the_game_in_one_line_and_resume_goes_on(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """Issue 23's hold timeout end to end: a hand that stays past the sim's --hold-timeout
    refuses the robot's motion; the conductor ends the game with that one line, resumably, and
    --resume (the hand gone) sets the position up again and plays on."""
    start_service("sim", "--safety-monitor", "on", "--hold-timeout", "2")
    for name in ("vision", "planner"):
        start_service(name)
    pgn = tmp_path / "game_in.pgn"
    pgn.write_text(PGN)
    send(
        bus_endpoint,
        keys.Routes.SIM_FAULT,
        FaultCommand(fault="intrusion", square="e4", delay_s=1.4, duration_s=30.0),
    )
    out = tmp_path / "game"
    ended = conductor(
        bus_endpoint,
        "--pgn-in",
        str(pgn),
        "--out",
        str(out),
        "--max-plies",
        "2",
        "--safety-monitor",
        "on",
    )
    assert ended.returncode == 1, ended.stdout + ended.stderr
    line = ended.stderr.strip().splitlines()[-1]
    assert "the workspace stayed occupied for more than 2 s" in line, ended.stderr
    assert "--resume" in line and legal_pgn(out) == []
    resumed = conductor(bus_endpoint, "--resume", str(out), "--pgn-in", str(pgn))
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert legal_pgn(out) == ["e2e4", "e7e5"]


# --- the early mover who moves a piece before the robot has finished ------------------------------


def test_a_piece_of_the_other_side_off_its_square_after_the_robot_s_ply_is_named_to_put_back() -> (
    None
):
    import chess

    from services.conductor.safety import moved_before_finished

    expected = chess.Board()
    expected.push_uci("e2e4")  # the robot's (white's) ply
    early = expected.copy()
    early.push_uci("g8f6")  # black's knight moved meanwhile
    line = moved_before_finished(early.board_fen(), expected, chess.WHITE)
    assert line is not None and "\n" not in line
    assert line.startswith("the black knight left g8 (seen on f6): put it back on g8")
    assert "--resume" in line
    # Their piece taken away (not seen anywhere) is named too.
    gone = expected.copy()
    gone.remove_piece_at(chess.G8)
    assert "left g8 (gone)" in (
        moved_before_finished(gone.board_fen(), expected, chess.WHITE) or ""
    )
    # The robot's own pieces wrong (its drop, its repair) are not the other side's move ...
    dropped = expected.copy()
    dropped.remove_piece_at(chess.E4)
    dropped.set_piece_at(chess.E3, chess.Piece(chess.PAWN, chess.WHITE))
    assert moved_before_finished(dropped.board_fen(), expected, chess.WHITE) is None
    # ... nor is a board that shows what it should, or one that cannot be read.
    assert moved_before_finished(expected.board_fen(), expected, chess.WHITE) is None
    assert moved_before_finished("not a board", expected, chess.WHITE) is None


def test_a_piece_moved_by_hand_while_the_robot_moves_stops_the_game_to_put_it_back(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """The early mover who does not wait: during the robot's e2e4 a person's hand carries
    black's g8 knight to f6. The monitor halts the arm; the knight, put down and still, becomes
    part of the scene, so the arm finishes; vision's check of e2e4 sees the extra change and
    the game stops in one line that names g8 and asks for the knight back, rather than taking
    the move or repairing it as the robot's drop. --resume sets the board up and goes on."""
    start_service("sim")
    for name in ("vision", "planner"):
        start_service(name)
    pgn = tmp_path / "game_in.pgn"
    pgn.write_text(PGN)
    send(
        bus_endpoint,
        keys.Routes.SIM_FAULT,
        FaultCommand(fault="early_move", piece="blackknight2", square="f6", delay_s=0.5),
    )
    out = tmp_path / "game"
    ended = conductor(
        bus_endpoint,
        "--pgn-in",
        str(pgn),
        "--out",
        str(out),
        "--max-plies",
        "2",
        "--safety-monitor",
        "on",
    )
    assert ended.returncode == 1, ended.stdout + ended.stderr
    line = ended.stderr.strip().splitlines()[-1]
    assert "the black knight left g8 (seen on f6): put it back on g8" in line, ended.stderr
    assert "--resume" in line and legal_pgn(out) == []
    resumed = conductor(bus_endpoint, "--resume", str(out), "--pgn-in", str(pgn))
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert legal_pgn(out) == ["e2e4", "e7e5"]
