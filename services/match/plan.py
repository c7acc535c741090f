"""A run's layout, pure: which cells, seeds and directories the boards get, which processes
each supervisor starts, and each conductor's command line. A single game is a match of one
board whose game directory is the run's directory and whose vision, planner and solver serve its
cell alone; it is laid out, supervised and resumed by the same code as N boards. No processes
are started here, so the layout is unit-tested on its own; `services.match.runner` starts what
this describes.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from schemas.keys import DEFAULT_CELL
from schemas.messages import Dialect
from services.common.run_options import DEFAULT_READY_TIMEOUT_S

MAX_BOARDS = 32
MAX_REPLICAS = 8
MAX_RESUMES = 5
"""A board's conductor killed by a signal is resumed this many times, then the board stops."""
RESTARTS_FILE = "restarts.jsonl"
POOLED = ("vision", "planner", "solver")
"""The services a match shares between its boards (each started K times with --replica)."""

BOARD_OWNED = (
    "--out",
    "--resume",
    "--seed",
    "--cell",
    "--bus",
    "--restarts-log",
    "--ready-timeout",
)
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
    single: bool = False
    """One game: the board's directory is the run's, and the board's cell is served by one
    vision, planner and solver (no --replica, no match outputs)."""
    resume: bool = False
    """Every board continues the game in its directory (one that holds none starts fresh)."""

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
            raise MatchError(
                f"{side} human: a match is robots only (one terminal cannot play "
                "several boards); play a human game without --boards"
            )
    if _option_value(args, "--resume"):
        raise MatchError(
            "--resume: a match is not resumed as a whole; resume one board's game "
            "with run_all.sh --resume <match dir>/board<i>"
        )


def plan_match(
    *,
    match_dir: Path,
    bus: str,
    boards: int,
    replicas: int,
    seed: int,
    conductor_args: Sequence[str],
    resume: bool = False,
) -> MatchPlan:
    """The match's layout; MatchError for a refused option."""
    check_conductor_args(conductor_args)
    timeouts = _option_value(conductor_args, "--ready-timeout")
    return MatchPlan(
        match_dir=match_dir,
        bus=bus,
        replicas=replicas,
        seed=seed,
        resume=resume,
        conductor_args=strip_board_owned(conductor_args),
        ready_timeout_s=float(timeouts[-1]) if timeouts else 120.0 + 30.0 * boards,
        boards=tuple(
            Board(number=i, cell=f"board{i}", seed=seed + i - 1, game_dir=match_dir / f"board{i}")
            for i in range(1, boards + 1)
        ),
    )


def plan_game(
    *,
    game_dir: Path,
    bus: str,
    seed: int,
    conductor_args: Sequence[str],
    cell: str = DEFAULT_CELL,
    resume: bool = False,
) -> MatchPlan:
    """A single game's layout: a match of one board in `game_dir`, on `cell`."""
    timeouts = _option_value(conductor_args, "--ready-timeout")
    return MatchPlan(
        match_dir=game_dir,
        bus=bus,
        replicas=1,
        seed=seed,
        single=True,
        resume=resume,
        conductor_args=strip_board_owned(conductor_args),
        ready_timeout_s=float(timeouts[-1]) if timeouts else DEFAULT_READY_TIMEOUT_S,
        boards=(Board(number=1, cell=cell, seed=seed, game_dir=game_dir),),
    )


def conductor_argv(
    plan: MatchPlan, board: Board, python: str, *, resume: bool, cell_file: Path | None = None
) -> list[str]:
    """A board's conductor command: its cell, directory and seed; a resumed one keeps only
    what resume needs (the saved game keeps the options it was started with)."""
    head = [
        python,
        "-m",
        "services.conductor",
        "--bus",
        plan.bus,
        "--cell",
        board.cell,
        "--restarts-log",
        str(board.restarts_log),
        "--ready-timeout",
        f"{plan.ready_timeout_s:g}",
        *(["--cell-file", str(cell_file)] if cell_file is not None else []),
    ]
    if resume:
        configs = _option_value(plan.conductor_args, "--zenoh-config")
        return [
            *head,
            "--resume",
            str(board.game_dir),
            *(["--zenoh-config", configs[-1]] if configs else []),
        ]
    return [*head, "--out", str(board.game_dir), "--seed", str(board.seed), *plan.conductor_args]


@dataclass(frozen=True, kw_only=True)
class ServiceSpec:
    """One process for a supervisor (its spec file: services.supervisor)."""

    name: str
    argv: tuple[str, ...]
    log: Path
    stop_last: bool = False

    def to_dict(self) -> dict[str, object]:
        return {
            "name": self.name,
            "argv": list(self.argv),
            "log": str(self.log),
            "stop_last": self.stop_last,
        }


@dataclass(frozen=True, kw_only=True)
class RobotLink:
    """The hardware gateway's link to a UDP robot (--robot), in place of the sim."""

    url: str
    local_host: str = "127.0.0.1"
    local_port: int = 8556
    dialect: Dialect | None = None
    allow_remote: bool = False
    extra: tuple[str, ...] = ()
    """More hardware-gateway options (CHESSBOT_GATEWAY_ARGS)."""
    monitor: bool = False
    """The gateway's workspace monitor (on when a side is human, or --safety-monitor on)."""

    def paper(self) -> bool:
        """Whether the robot speaks the paper dialect (--dialect or ?dialect= in the URL)."""
        query = self.url.partition("?")[2]
        return self.dialect == "paper" or "dialect=paper" in query.split("&")


@dataclass(frozen=True, kw_only=True)
class InboundLink:
    """The sim's inbound UDP gateway (--serve): where it listens, what it speaks."""

    listen: str = "127.0.0.1:8555"
    dialect: Dialect | None = None
    allow_remote: bool = False


@dataclass(frozen=True, kw_only=True)
class ServiceOptions:
    """What the services are started with (from run_all's options)."""

    realtime: float = 0.0
    clean_camera: bool = False
    engine: str | None = None
    engine_white: str | None = None
    engine_black: str | None = None
    zenoh_config: str | None = None
    """Every bus service's Zenoh config (the router keeps --listen: a service's config
    connects, a router's listens)."""
    cell_file: Path | None = None
    """The cell's file, passed to every service that reads it, only when given."""
    vision_pipeline: str | None = None
    """Vision's --pipeline, passed only when given."""
    robot: RobotLink | None = None
    inbound: InboundLink | None = None
    web_port: int | None = None
    """Rerun's web viewer on this port (a single game)."""
    play_web_port: int | None = None
    """The player's page (services/webplay) on this port (a single game)."""

    def zenoh_args(self) -> list[str]:
        return ["--zenoh-config", self.zenoh_config] if self.zenoh_config else []

    def cell_file_args(self) -> list[str]:
        return ["--cell-file", str(self.cell_file)] if self.cell_file is not None else []

    def solver_args(self) -> list[str]:
        out = []
        for flag, value in (
            ("--engine", self.engine),
            ("--engine-white", self.engine_white),
            ("--engine-black", self.engine_black),
        ):
            if value:
                out += [flag, value]
        return out

    def sim_args(self) -> list[str]:
        camera = ["--noise-std", "0", "--lighting-jitter", "0"] if self.clean_camera else []
        return ["--realtime", f"{self.realtime:g}", *camera]


def supervisor_spec(services: Sequence[ServiceSpec], max_restarts: int = 5) -> dict[str, object]:
    """A supervisor's spec file contents."""
    return {"services": [s.to_dict() for s in services], "max_restarts": max_restarts}


def _py(python: str, module: str, *args: str) -> tuple[str, ...]:
    return (python, "-m", module, *args)


def board_services(
    plan: MatchPlan, board: Board, python: str, options: ServiceOptions, *, sink_port: int
) -> list[ServiceSpec]:
    """A board's own processes: its recording sink (stopped last, so it receives what the
    others flush on their way out), its sim (or, with --robot, the hardware gateway in its
    place), and in a single game the web viewer and the inbound UDP gateway when asked."""
    bus_cell = ["--bus", plan.bus, *options.zenoh_args(), "--cell", board.cell]
    out = [_recorder(board, python, sink_port)]
    if options.robot is None:
        out.append(_sim(plan, board, python, options))
    else:
        out.append(_hardware_gateway(board, python, options, options.robot, bus_cell))
    if options.web_port is not None:
        out.append(_recorder_web(board, python, options.web_port, sink_port))
    if options.play_web_port is not None:
        port = options.play_web_port
        out.append(_webplay(board, python, options, port, bus_cell, sink_port))
    if options.inbound is not None:
        out.append(_inbound_gateway(board, python, options, options.inbound, bus_cell))
    return out


def _recorder(board: Board, python: str, sink_port: int) -> ServiceSpec:
    """The board's recording sink, saving to its game directory; stopped last."""
    return ServiceSpec(
        name="recorder",
        log=board.logs / "recorder.log",
        stop_last=True,
        argv=_py(
            python,
            "services.recorder",
            "sink",
            "--port",
            str(sink_port),
            "--save",
            str(board.game_dir / "recording.rrd"),
        ),
    )


def _sim(plan: MatchPlan, board: Board, python: str, options: ServiceOptions) -> ServiceSpec:
    """The board's sim, seeded with the board's seed."""
    return ServiceSpec(
        name="sim",
        log=board.logs / "sim.log",
        argv=_py(
            python,
            "services.sim",
            "--bus",
            plan.bus,
            "--cell",
            board.cell,
            "--seed",
            str(board.seed),
            *options.sim_args(),
            *options.zenoh_args(),
            *options.cell_file_args(),
        ),
    )


def _hardware_gateway(
    board: Board, python: str, options: ServiceOptions, robot: RobotLink, bus_cell: list[str]
) -> ServiceSpec:
    """The hardware gateway, in the sim's place, driving the UDP robot of --robot."""
    return ServiceSpec(
        name="gateway-hardware",
        log=board.logs / "gateway-hardware.log",
        argv=_py(
            python,
            "services.gateway",
            *bus_cell,
            *options.cell_file_args(),
            "hardware",
            "--robot",
            robot.url,
            "--local-host",
            robot.local_host,
            "--local-port",
            str(robot.local_port),
            *(["--dialect", robot.dialect] if robot.dialect else []),
            *(["--safety-monitor", "on"] if robot.monitor else []),
            *robot.extra,
            *(["--allow-remote"] if robot.allow_remote else []),
        ),
    )


def _recorder_web(board: Board, python: str, web_port: int, sink_port: int) -> ServiceSpec:
    """Rerun's web viewer of the board's sink."""
    return ServiceSpec(
        name="recorder-web",
        log=board.logs / "recorder-web.log",
        argv=_py(
            python,
            "services.recorder",
            "web",
            "--port",
            str(web_port),
            "--sink",
            str(sink_port),
        ),
    )


def _webplay(
    board: Board,
    python: str,
    options: ServiceOptions,
    port: int,
    bus_cell: list[str],
    sink_port: int,
) -> ServiceSpec:
    """The page a human plays from; it embeds Rerun's web viewer when that runs too (the
    token is in the environment)."""
    viewer = (
        []
        if options.web_port is None
        else ["--rerun-url", web_viewer_url(options.web_port, sink_port)]
    )
    return ServiceSpec(
        name="webplay",
        log=board.logs / "webplay.log",
        argv=_py(python, "services.webplay", *bus_cell, "--port", str(port), *viewer),
    )


def _inbound_gateway(
    board: Board, python: str, options: ServiceOptions, inbound: InboundLink, bus_cell: list[str]
) -> ServiceSpec:
    """The inbound UDP gateway: a UDP controller drives the sim."""
    return ServiceSpec(
        name="gateway-inbound",
        log=board.logs / "gateway-inbound.log",
        argv=_py(
            python,
            "services.gateway",
            *bus_cell,
            *options.cell_file_args(),
            "inbound",
            "--udp-listen",
            inbound.listen,
            *(["--dialect", inbound.dialect] if inbound.dialect else []),
            *(["--allow-remote"] if inbound.allow_remote else []),
        ),
    )


def web_viewer_url(web_port: int, sink_port: int) -> str:
    """Rerun's web viewer showing the board's live sink."""
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{sink_port}%2Fproxy"


def pool_services(plan: MatchPlan, python: str, options: ServiceOptions) -> list[ServiceSpec]:
    """The shared processes: the bus's router, and K replicas each of vision, planner and
    solver (`<service>-<replica>`, replica ids r1..rK), which answer every board. In a single
    game one of each serves the board's cell alone, named by its service."""
    out = [
        ServiceSpec(
            name="router",
            log=plan.logs / "router.log",
            argv=_py(python, "services.router", "--listen", plan.bus),
        )
    ]
    for replica in [None] if plan.single else replica_ids(plan.replicas):
        for service in POOLED:
            extra = options.solver_args() if service == "solver" else []
            files = options.cell_file_args() if service in ("vision", "planner") else []
            if service == "vision" and options.vision_pipeline is not None:
                extra = ["--pipeline", options.vision_pipeline]
            name = service if replica is None else f"{service}-{replica}"
            serves = ["--cell", plan.boards[0].cell] if replica is None else ["--replica", replica]
            out.append(
                ServiceSpec(
                    name=name,
                    log=plan.logs / f"{name}.log",
                    argv=_py(
                        python,
                        f"services.{service}",
                        "--bus",
                        plan.bus,
                        *serves,
                        *extra,
                        *options.zenoh_args(),
                        *files,
                    ),
                )
            )
    return out


def supervised(
    plan: MatchPlan, python: str, options: ServiceOptions, sink_ports: Sequence[int]
) -> dict[Path, list[ServiceSpec]]:
    """Every supervisor of the run, by the logs directory its spec and restarts.jsonl live in:
    the shared processes in the run's logs/, each board's own in its game directory's logs/.
    A single game's board directory is the run's, so it has one supervisor for everything."""
    out: dict[Path, list[ServiceSpec]] = {plan.logs: pool_services(plan, python, options)}
    for board, port in zip(plan.boards, sink_ports, strict=True):
        out.setdefault(board.logs, []).extend(
            board_services(plan, board, python, options, sink_port=port)
        )
    return out


def replica_ids(count: int) -> list[str]:
    """The pool's replica ids: r1, r2, ..."""
    return [f"r{i}" for i in range(1, count + 1)]
