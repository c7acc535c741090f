"""A match's layout, pure: which cells, seeds and directories the boards get, which processes
each supervisor starts, and each conductor's command line. No processes are started here, so the
layout is unit-tested on its own; `services.match.runner` starts what this describes.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

MAX_BOARDS = 32
MAX_REPLICAS = 8
MAX_RESUMES = 5
"""A board's conductor killed by a signal is resumed this many times, then the board stops."""
RESTARTS_FILE = "restarts.jsonl"
POOLED = ("vision", "planner", "solver")
"""The services a match shares between its boards (each started K times with --replica)."""

BOARD_OWNED = ("--out", "--resume", "--seed", "--cell", "--bus", "--restarts-log",
               "--ready-timeout")
"""Conductor options the match sets per board (the ones the caller gave are replaced)."""
REFUSED_SIDES = ("--white", "--black")


class MatchError(ValueError):
    """A match option that cannot work; the text is the one line that says why."""


@dataclass(frozen=True, kw_only=True)
class Board:
    """One board of the match: a cell with its own sim, conductor and game directory."""

    number: int
    """1-based board number (PGN `Board` tag)."""
    cell: str
    """Cell id on the bus: `board<number>`."""
    seed: int
    """The match seed + number - 1: sim noise and engine draws differ from board to board."""
    game_dir: Path
    """`<match dir>/board<number>/`, holding what a single game's directory holds."""

    @property
    def logs(self) -> Path:
        return self.game_dir / "logs"

    @property
    def restarts_log(self) -> Path:
        return self.logs / RESTARTS_FILE


@dataclass(frozen=True, kw_only=True)
class MatchPlan:
    """Everything the runner needs to start a match."""

    match_dir: Path
    bus: str
    boards: tuple[Board, ...]
    replicas: int
    seed: int
    conductor_args: tuple[str, ...]
    """The caller's conductor options, less those the match sets per board."""
    ready_timeout_s: float
    """How long a conductor waits for the services (the caller's --ready-timeout, or one
    that grows with the boards: every sim starts at once and they queue for the CPU)."""

    @property
    def logs(self) -> Path:
        return self.match_dir / "logs"


def check_count(option: str, value: str, most: int) -> int:
    """An integer in 1..most, or MatchError naming the option."""
    if not re.fullmatch(r"[0-9]+", value) or not 1 <= int(value) <= most:
        raise MatchError(f"{option} {value!r} must be a whole number in 1..{most}")
    return int(value)


def _option_value(args: Sequence[str], option: str) -> list[str]:
    """Every value given to `option` in `args` (as `--opt V` or `--opt=V`)."""
    values = []
    for i, arg in enumerate(args):
        if arg == option and i + 1 < len(args):
            values.append(args[i + 1])
        elif arg.startswith(option + "="):
            values.append(arg.split("=", 1)[1])
    return values


def strip_board_owned(args: Sequence[str]) -> tuple[str, ...]:
    """The conductor options less those the match sets per board (each takes one value)."""
    out: list[str] = []
    skip = False
    for arg in args:
        if skip:
            skip = False
            continue
        name = arg.split("=", 1)[0]
        if name in BOARD_OWNED:
            skip = "=" not in arg
            continue
        out.append(arg)
    return tuple(out)


def check_conductor_args(args: Sequence[str]) -> None:
    """MatchError for a conductor option a match cannot honour: a human side (one terminal
    cannot type the moves of several boards) or a --resume (a match starts fresh)."""
    for side in REFUSED_SIDES:
        if "human" in _option_value(args, side):
            raise MatchError(f"{side} human: a match is robots only (one terminal cannot play "
                             "several boards); play a human game without --boards")
    if _option_value(args, "--resume"):
        raise MatchError("--resume: a match is not resumed as a whole; resume one board's game "
                         "with run_all.sh --resume <match dir>/board<i>")


def plan_match(*, match_dir: Path, bus: str, boards: int, replicas: int, seed: int,
               conductor_args: Sequence[str]) -> MatchPlan:
    """The match's layout; MatchError for a refused option."""
    check_conductor_args(conductor_args)
    timeouts = _option_value(conductor_args, "--ready-timeout")
    return MatchPlan(
        match_dir=match_dir, bus=bus, replicas=replicas, seed=seed,
        conductor_args=strip_board_owned(conductor_args),
        ready_timeout_s=float(timeouts[-1]) if timeouts else 120.0 + 30.0 * boards,
        boards=tuple(Board(number=i, cell=f"board{i}", seed=seed + i - 1,
                           game_dir=match_dir / f"board{i}") for i in range(1, boards + 1)))


def conductor_argv(plan: MatchPlan, board: Board, python: str, *, resume: bool) -> list[str]:
    """A board's conductor command: its cell, directory and seed; a resumed one keeps only
    what resume needs (the saved game keeps the options it was started with)."""
    head = [python, "-m", "services.conductor", "--bus", plan.bus, "--cell", board.cell,
            "--restarts-log", str(board.restarts_log),
            "--ready-timeout", f"{plan.ready_timeout_s:g}"]
    if resume:
        configs = _option_value(plan.conductor_args, "--zenoh-config")
        return [*head, "--resume", str(board.game_dir),
                *(["--zenoh-config", configs[-1]] if configs else [])]
    return [*head, "--out", str(board.game_dir), "--seed", str(board.seed),
            *plan.conductor_args]


@dataclass(frozen=True, kw_only=True)
class ServiceSpec:
    """One process for a supervisor (its spec file: services.supervisor)."""

    name: str
    argv: tuple[str, ...]
    log: Path
    stop_last: bool = False

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "argv": list(self.argv), "log": str(self.log),
                "stop_last": self.stop_last}


@dataclass(frozen=True, kw_only=True)
class ServiceOptions:
    """What the sims and the solver are started with (from run_all's options)."""

    realtime: float = 0.0
    clean_camera: bool = False
    engine: str | None = None
    engine_white: str | None = None
    engine_black: str | None = None

    def solver_args(self) -> list[str]:
        out = []
        for flag, value in (("--engine", self.engine), ("--engine-white", self.engine_white),
                            ("--engine-black", self.engine_black)):
            if value:
                out += [flag, value]
        return out

    def sim_args(self) -> list[str]:
        camera = ["--noise-std", "0", "--lighting-jitter", "0"] if self.clean_camera else []
        return ["--realtime", f"{self.realtime:g}", *camera]


def supervisor_spec(services: Sequence[ServiceSpec], max_restarts: int = 5) -> dict[str, object]:
    """A supervisor's spec file contents."""
    return {"services": [s.to_dict() for s in services], "max_restarts": max_restarts}


def board_services(plan: MatchPlan, board: Board, python: str, options: ServiceOptions, *,
                   sink_port: int) -> list[ServiceSpec]:
    """A board's own processes: its recording sink (stopped last, so it receives what the
    others flush on their way out) and its sim."""
    return [
        ServiceSpec(name="recorder", log=board.logs / "recorder.log", stop_last=True,
                    argv=(python, "-m", "services.recorder", "sink", "--port", str(sink_port),
                          "--save", str(board.game_dir / "recording.rrd"))),
        ServiceSpec(name="sim", log=board.logs / "sim.log",
                    argv=(python, "-m", "services.sim", "--bus", plan.bus, "--cell", board.cell,
                          "--seed", str(board.seed), *options.sim_args())),
    ]


def pool_services(plan: MatchPlan, python: str, options: ServiceOptions) -> list[ServiceSpec]:
    """The shared processes: the bus's router, and K replicas each of vision, planner and
    solver (`<service>-<replica>`, replica ids r1..rK), which answer every board."""
    out = [ServiceSpec(name="router", log=plan.logs / "router.log",
                       argv=(python, "-m", "services.router", "--listen", plan.bus))]
    for replica in replica_ids(plan.replicas):
        for service in POOLED:
            extra = options.solver_args() if service == "solver" else []
            out.append(ServiceSpec(
                name=f"{service}-{replica}", log=plan.logs / f"{service}-{replica}.log",
                argv=(python, "-m", f"services.{service}", "--bus", plan.bus, "--replica",
                      replica, *extra)))
    return out


def replica_ids(count: int) -> list[str]:
    """The pool's replica ids: r1, r2, ..."""
    return [f"r{i}" for i in range(1, count + 1)]
