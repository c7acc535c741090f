"""deploy/run_all.sh itself: two games side by side on different buses, each with its recording."""

from __future__ import annotations

import io
import json
import subprocess
from pathlib import Path

import chess.pgn

from services.replay.recording_file import entity_roots, moves_in_recording
from tests.conftest import ROOT, free_port


def _run_all(out: Path, bus: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        ["bash", "deploy/run_all.sh", "--bus", bus, "--out", str(out), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_two_runs_side_by_side_each_with_a_replayable_recording(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    buses = [f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"]
    runs = [
        _run_all(a, buses[0], "--max-plies", "2", "--movetime", "0.05"),
        _run_all(
            b,
            buses[1],
            "--max-plies",
            "2",
            "--start-fen",
            "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1",
            "--movetime",
            "0.05",
        ),
    ]
    outputs = [run.communicate(timeout=600)[0] for run in runs]
    for run, output in zip(runs, outputs, strict=True):
        assert run.returncode == 0, output
        assert "recording.rrd" in output and "rerun" in output
    for game_dir, first_turn in ((a, "white"), (b, "black")):
        report = json.loads((game_dir / "report.json").read_text())
        assert report["plies"][0]["color"] == first_turn
        assert all(p["detection_ok"] for p in report["plies"])
        pgn = chess.pgn.read_game(io.StringIO((game_dir / "game.pgn").read_text()))
        assert pgn is not None
        moves = [m.uci() for m in pgn.mainline_moves()]
        assert len(moves) == 2
        recording = game_dir / "recording.rrd"
        assert moves_in_recording(recording) == moves
        assert {"scene", "camera", "motion", "board", "game", "log", "vision"} <= entity_roots(
            recording
        )
    for bus in buses:  # run_all.sh leaves no process behind
        leftovers = subprocess.run(["pgrep", "-f", bus], capture_output=True, text=True)
        assert leftovers.stdout.strip() == ""
