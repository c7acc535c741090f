"""The options that the orchestrator (`chessbot run`, services/match) and the conductor both
read, defined once: the orchestrator uses them to lay out the run (directories, seeds, engines,
the bus), the conductor to play the game. Standard library only, so that the orchestrator's
`--help` needs nothing else."""

from __future__ import annotations

import argparse
import datetime
import os
from pathlib import Path
from typing import Literal

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""The rendezvous router's endpoint when --bus is not given."""
DEFAULT_READY_TIMEOUT_S = 120.0
"""How long a conductor waits for the services it needs."""
PAPER_MONITOR_LINE = (
    "the robot speaks the paper dialect: Table 3 has no halt, so the "
    "workspace monitor can act only between commands (an arm in a move is "
    "not stopped)"
)
"""What a run whose hardware gateway watches the workspace says once, at start, when the robot
speaks the paper dialect (the orchestrator prints it, the gateway logs it)."""
GAMES_DIR = Path(__file__).resolve().parents[2] / "games"
"""Where runs go without --out."""
VISION_PIPELINES = ("learned",)
"""Vision's pipelines (docs/VISION.md), the default first: learned learns the board from the
first image of a known position. (The classic one, which knew the sim's look by heart, left
services/vision; `--vision-pipeline classic` is refused saying so.)"""
MonitorMode = Literal["auto", "on", "off"]
"""--safety-monitor: on with a human side or simulated intrusions (auto), or forced."""


def monitor_wanted(mode: MonitorMode, *, human: bool, intrusions: float) -> bool:
    """On by default whenever a side is human or intrusions are simulated; forced by mode
    (the conductor's sim monitor and the orchestrator's hardware gateway decide alike)."""
    if mode != "auto":
        return mode == "on"
    return human or intrusions > 0


REQUESTS_DIR_ENV = "CHESSBOT_REQUESTS_DIR"
"""Where a pool replica keeps its count of answered requests (services.common.bus): the
orchestrator sets it for a match's replicas and reads the counts into match.json."""


def default_game_dir() -> Path:
    """A new run's directory without --out: date-time and pid, so runs started in the same
    second differ."""
    return GAMES_DIR / f"{datetime.datetime.now():%Y%m%d-%H%M%S}-{os.getpid()}"


def add_bus_target_arguments(group: argparse._ActionsContainer, default_cell: str) -> None:
    """Which bus and which cell on it: --bus, --cell, --zenoh-config."""
    group.add_argument(
        "--bus",
        default=DEFAULT_ENDPOINT,
        metavar="ENDPOINT",
        help="Zenoh endpoint of the rendezvous router (default %(default)s)",
    )
    group.add_argument(
        "--cell", default=default_cell, metavar="ID", help="cell id on the bus (board + arm pair)"
    )
    group.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="Zenoh JSON5 config file; replaces the loopback defaults",
    )


def add_game_arguments(p: argparse._ActionsContainer) -> None:
    """The game options the orchestrator also reads: sides, engines, seed, sim speed, the game
    directory and resume, the PGN to replay, the services' ready timeout."""
    _add_side_arguments(p)
    _add_run_arguments(p)


def _add_side_arguments(p: argparse._ActionsContainer) -> None:
    """Who plays each side, and the moves or engines the robots play."""
    p.add_argument(
        "--white",
        choices=("robot", "human"),
        default="robot",
        help="who plays white (default robot)",
    )
    p.add_argument(
        "--black",
        choices=("robot", "human"),
        default="robot",
        help="who plays black (default robot)",
    )
    p.add_argument(
        "--pgn-in",
        type=Path,
        default=None,
        metavar="FILE",
        help="robots play this PGN's mainline instead of asking the engine",
    )
    p.add_argument(
        "--engine",
        default=None,
        metavar="PATH",
        help="the solver's UCI engine (default Stockfish; recorded in the PGN)",
    )
    p.add_argument(
        "--engine-white", default=None, metavar="PATH", help="white's own UCI engine (the solver's)"
    )
    p.add_argument(
        "--engine-black", default=None, metavar="PATH", help="black's own UCI engine (the solver's)"
    )


def _add_run_arguments(p: argparse._ActionsContainer) -> None:
    """The run itself: its seed and speed, its directory, resume, and the ready timeout."""
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="seeds the engine's skill draws and the sim's noise and lighting",
    )
    p.add_argument(
        "--realtime",
        type=float,
        default=0.0,
        metavar="F",
        help="sim speed: 0 as fast as possible (default), 1 wall clock",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="game directory (a match's: the match directory)",
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="DIR",
        help="continue the game (or the match) in DIR",
    )
    p.add_argument(
        "--ready-timeout",
        type=float,
        default=DEFAULT_READY_TIMEOUT_S,
        metavar="S",
        help="seconds a conductor waits for the services",
    )
