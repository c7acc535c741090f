"""Rerun for every service: one recording per game, shared by all processes.

`run_all.sh` sets CHESSBOT_RECORDING_ID (the game's recording id) and CHESSBOT_RERUN_DIR; each
process then writes `<dir>/<service>-<pid>.rrd` and run_all.sh merges them into
`recording.rrd` when the game ends (FACTS.md, option a). Files per process survive a crash of
any one process. Without CHESSBOT_RERUN_DIR logging is disabled, so tests and tools pay nothing.

Time: every log call is placed on the `sim_time` timeline from the message stamp, never wall time.
Services log through `log()` here, which is a no-op (and silent) when recording is off.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import rerun as rr

RECORDING_ID_ENV = "CHESSBOT_RECORDING_ID"
RERUN_DIR_ENV = "CHESSBOT_RERUN_DIR"
APPLICATION_ID = "chessbot"
SIM_TIMELINE = "sim_time"
_enabled = False


def init_recording(service: str) -> bool:
    """Join the game's recording if one is configured; return True when logging is on."""
    global _enabled
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    out_dir = os.environ.get(RERUN_DIR_ENV)
    recording_id = os.environ.get(RECORDING_ID_ENV)
    if not out_dir or not recording_id:
        _enabled = False
        return False
    rr.init(APPLICATION_ID, recording_id=recording_id, spawn=False)
    path = Path(out_dir) / f"{service}-{os.getpid()}.rrd"
    path.parent.mkdir(parents=True, exist_ok=True)
    rr.save(path)
    _enabled = True
    return True


def enabled() -> bool:
    """True when this process writes to the game's recording (skip costly preparation if not)."""
    return _enabled


def set_sim_time(stamp_s: float) -> None:
    """Put the following log calls at this sim time."""
    if _enabled:
        rr.set_time(SIM_TIMELINE, duration=stamp_s)


def log(entity_path: str, *entities: Any, static: bool = False) -> None:
    """rr.log when recording is on; nothing otherwise."""
    if _enabled:
        rr.log(entity_path, *entities, static=static)


def close_recording() -> None:
    """Flush and close this process's file (call on clean shutdown)."""
    if _enabled:
        rr.disconnect()
