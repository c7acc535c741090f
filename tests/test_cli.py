"""The `chessbot` console script dispatches to the services."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent / "chessbot"


def test_console_script_runs_a_service_and_refuses_unknown_ones() -> None:
    helped = subprocess.run(
        [str(BIN), "solver", "--help"], capture_output=True, text=True, timeout=60
    )
    assert helped.returncode == 0 and "--engine" in helped.stdout
    bad = subprocess.run([str(BIN), "teleporter"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "usage: chessbot" in bad.stderr


def test_replay_of_a_missing_recording_is_one_clear_line(tmp_path: Path) -> None:
    missing = tmp_path / "nothing.rrd"
    done = subprocess.run(
        [str(BIN), "replay", str(missing)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert done.stderr.strip() == f"replay: {missing}: no such file"
