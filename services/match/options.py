"""`chessbot run`'s options (the same as deploy/run_all.sh's): parsed, checked and turned into a
plan. Every refusal is a RunError whose text is the one line the user sees (exit 2, before
anything starts). Paths are the caller's: relative ones are taken from the directory the command
was run in. Options this module does not know go to the conductor unchanged, so a new conductor
option needs nothing here.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import secrets
import shlex
import shutil
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from schemas.keys import DEFAULT_CELL
from schemas.messages import DIALECTS
from services.common import run_options
from services.match.plan import (
    MAX_BOARDS,
    MAX_REPLICAS,
    InboundLink,
    MatchError,
    MatchPlan,
    RobotLink,
    ServiceOptions,
    check_count,
    plan_game,
    plan_match,
)

ROOT = Path(__file__).resolve().parents[2]
"""The project: the processes of a run start there."""
RUN_FILE = "run.json"
"""A match directory's record of the options it was started with (what --resume reads)."""
WEB_PORT = 9090
PLAY_WEB_PORT = 8080
TOKEN_ENV = "CHESSBOT_WEBPLAY_TOKEN"
"""The player's page's token goes to services/webplay in the environment (a command line is
visible to every user of the machine)."""
ENGINE_DIRS = "/usr/games"
"""Debian installs its chess engines here, off the default PATH."""
VALUED = (
    "--bus",
    "--out",
    "--resume",
    "--seed",
    "--realtime",
    "--engine",
    "--engine-white",
    "--engine-black",
    "--robot",
    "--pgn-in",
    "--zenoh-config",
    "--dialect",
    "--local-host",
    "--record-motion-hz",
    "--record-camera-hz",
    "--record-batch-s",
    "--boards",
    "--replicas",
    "--cell-file",
    "--cell",
)
"""Options that take a value: given last, or with an empty value, each is one line."""
PATHS = ("--out", "--resume", "--pgn-in", "--zenoh-config", "--cell-file")
ENGINES = ("--engine", "--engine-white", "--engine-black")
RECORD_ENV = {
    "record_motion_hz": "CHESSBOT_RECORD_MOTION_HZ",
    "record_camera_hz": "CHESSBOT_RECORD_CAMERA_HZ",
    "record_batch_s": "RERUN_FLUSH_TICK_SECS",
}
PORT_PROBES, PORT_PROBE_GAP_S = 5, 0.2
"""A port is taken when it is held at each of these probes, this far apart."""
ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:]+\]|[^/:\[\]]+):(\d+)$")


DESCRIPTION = """\
Set up on first use, start the bus and every service, play one game (or a match), stop
everything, and say where the outputs are. Also `.venv/bin/chessbot run [options]`.
  deploy/run_all.sh                      robot vs robot, default engine settings
  deploy/run_all.sh --white human        you play white (moves on standard input)
  deploy/run_all.sh --white human --play-web   you play white from a page (URL printed)
  deploy/run_all.sh --serve              services + the sim's UDP gateway on 8555, until Ctrl-C
  deploy/run_all.sh --robot udp://H:P    no sim: the hardware gateway drives a UDP robot
  deploy/run_all.sh --boards 4 --replicas 2 --max-plies 40    a match of 4 boards
Paths are relative to the directory you run it from. A wrong option is one line and exit 2
before anything starts. Every option: docs/ARCHITECTURE.md."""


class RunError(MatchError):
    """An option that cannot work; the text is the one line that says why."""


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise RunError(f"{message} (--help lists the options)")


def build_parser() -> argparse.ArgumentParser:
    """The orchestrator's own options and those it shares with the conductor; the rest of the
    conductor's (python -m services.conductor --help) are passed on to it."""
    p = OneLineParser(
        prog="deploy/run_all.sh",
        allow_abbrev=False,
        add_help=False,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=DESCRIPTION,
    )
    p.add_argument("-h", "--help", action="store_true", help="this help, then the conductor's")
    p.add_argument(
        "--check",
        action="store_true",
        help="check every option (one line, exit 2, when one is wrong) and exit",
    )
    run_options.add_bus_target_arguments(p, DEFAULT_CELL)
    run_options.add_game_arguments(p)
    _add_robot_arguments(p)
    _add_view_arguments(p)
    _add_recording_arguments(p)
    _add_match_arguments(p)
    return p


def _add_robot_arguments(p: argparse.ArgumentParser) -> None:
    """What plays the moves: the sim, or a UDP robot through the hardware gateway."""
    p.add_argument(
        "--serve",
        action="store_true",
        help="the services and the sim's UDP gateway on 8555; play nothing",
    )
    p.add_argument(
        "--robot",
        default=None,
        metavar="udp://HOST:PORT",
        help="no sim: the hardware gateway drives a UDP robot",
    )
    p.add_argument(
        "--dialect",
        default=None,
        metavar="|".join(sorted(DIALECTS)),
        help="the UDP link's dialect (default tagged; docs/PROTOCOL.md)",
    )
    p.add_argument("--allow-remote", action="store_true", help="a --robot off loopback")
    p.add_argument(
        "--local-host",
        default="127.0.0.1",
        metavar="ADDR",
        help="the address the hardware gateway sends from (default %(default)s)",
    )


def _add_view_arguments(p: argparse.ArgumentParser) -> None:
    """The camera and vision, and who watches or plays from a page."""
    p.add_argument(
        "--clean-camera",
        action="store_true",
        help="sim images without sensor noise and lighting change",
    )
    p.add_argument(
        "--vision-pipeline",
        default=None,
        metavar="|".join(run_options.VISION_PIPELINES),
        help=f"vision's pipeline (default {run_options.VISION_PIPELINES[0]}; docs/VISION.md)",
    )
    p.add_argument("--viewer", action="store_true", help="Rerun's viewer on the live game")
    p.add_argument(
        "--web",
        type=int,
        default=None,
        metavar="PORT",
        help=f"Rerun's web viewer on 127.0.0.1:PORT (default {WEB_PORT})",
    )
    p.add_argument(
        "--play-web",
        type=int,
        default=None,
        metavar="PORT",
        help=f"a human side plays from a page on 127.0.0.1:PORT (default "
        f"{PLAY_WEB_PORT}); the URL with its token is printed",
    )


def _add_recording_arguments(p: argparse.ArgumentParser) -> None:
    """How densely the Rerun recording samples the game (docs/RECORDING.md)."""
    p.add_argument(
        "--record-motion-hz",
        default=None,
        metavar="N",
        help="arm and piece updates per second of sim time (docs/RECORDING.md)",
    )
    p.add_argument(
        "--record-camera-hz",
        default=None,
        metavar="N",
        help="extra camera frames per second while an arm moves",
    )
    p.add_argument(
        "--record-batch-s",
        default=None,
        metavar="S",
        help="seconds between each service's sends to the recording",
    )


def _add_match_arguments(p: argparse.ArgumentParser) -> None:
    """A match of several boards, its replicas, and the cell's file."""
    p.add_argument(
        "--boards",
        default=None,
        metavar="N",
        help=f"a match of N boards at once, 1..{MAX_BOARDS} (docs/MATCH.md)",
    )
    p.add_argument(
        "--replicas",
        default=None,
        metavar="K",
        help=f"a match's replicas of vision, planner and solver, 1..{MAX_REPLICAS}",
    )
    p.add_argument(
        "--cell-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="the cell's file, passed to the sim, vision, planner, gateway and conductor",
    )


@dataclass(frozen=True, kw_only=True)
class RunRequest:
    """What the orchestrator will start: the plan, the services' options, and the rest."""

    plan: MatchPlan
    options: ServiceOptions
    conductor_args: tuple[str, ...]
    """For `python -m services.conductor --check` (every board's options)."""
    serve: bool
    viewer: bool
    env: dict[str, str]
    """Set for the services (recording detail, the page's token)."""
    check_only: bool
    argv: tuple[str, ...]
    """The options with the caller's paths made absolute (a match saves them: RUN_FILE)."""
    robot: str | None
    dialect: str | None
    local_host: str
    allow_remote: bool


def caller_dir() -> Path:
    """The caller's directory as the shell names it ($PWD), else the process's."""
    pwd = os.environ.get("PWD")
    cwd = Path.cwd()
    if pwd and os.path.isabs(pwd):
        try:
            if os.path.samefile(pwd, cwd):
                return Path(pwd)
        except OSError:
            pass
    return cwd


def from_caller(value: str, caller: Path) -> str:
    return value if os.path.isabs(value) else f"{caller}/{value}"


def engine_path(value: str, caller: Path) -> str:
    """A path, or a name looked up in the caller's directory, on PATH and in /usr/games."""
    if "/" in value or (caller / value).exists():
        return from_caller(value, caller)
    found = shutil.which(value, path=f"{os.environ.get('PATH', '')}:{ENGINE_DIRS}")
    if found is None:
        raise RunError(f"engine {value}: not found on PATH or in {ENGINE_DIRS}")
    return found


def normalise(argv: Sequence[str], caller: Path) -> list[str]:
    """`argv` with every value checked for presence, the caller's paths made absolute, engines
    looked up, and `--web` and `--play-web` given their ports."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        name, eq, inline = arg.partition("=")
        if name in VALUED and not eq:
            if i + 1 >= len(args) or not args[i + 1]:
                raise RunError(f"{arg} needs a value")
            value, i = args[i + 1], i + 2
        elif name in VALUED:
            if not inline:
                raise RunError(f"{name} needs a value")
            value, i = inline, i + 1
        elif arg in ("--web", "--play-web"):
            port = args[i + 1] if i + 1 < len(args) else ""
            has_port = re.fullmatch(r"[0-9]+", port) is not None
            default = WEB_PORT if arg == "--web" else PLAY_WEB_PORT
            out.append(f"{arg}={port if has_port else default}")
            i += 2 if has_port else 1
            continue
        else:
            out.append(arg)
            i += 1
            continue
        if name in PATHS:
            value = from_caller(value, caller)
        elif name in ENGINES:
            value = engine_path(value, caller)
        out += [name, value]
    return out


def _without(argv: Sequence[str], names: Sequence[str]) -> list[str]:
    """`argv` (normalised: every valued option as two items) less `names` and their values."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in names:
            skip = True
        else:
            out.append(arg)
    return out


def _port_taken(kind: int, host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, kind) as sock:
        if kind == socket.SOCK_STREAM:  # a closed connection's TIME_WAIT does not count
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host.strip("[]"), port))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def check_port_free(kind: int, host: str, port: int, what: str) -> None:
    """RunError naming the port when something on this machine holds it: a listener, or a
    socket that still holds it after PORT_PROBES probes (one that only probed it too, as a
    free-port search does, lets go at once)."""
    for probe in range(PORT_PROBES):
        if not _port_taken(kind, host, port):
            return
        if probe + 1 < PORT_PROBES:
            time.sleep(PORT_PROBE_GAP_S)
    raise RunError(
        f"{what}: port {port} on {host} is taken (another run, or another program, holds it)"
    )


def check_bus_port(endpoint: str) -> None:
    """The router listens on the bus endpoint: refuse it when that port is taken here."""
    match = ENDPOINT.match(endpoint)
    if match is None or not 1 <= int(match.group(3)) <= 65535:
        return  # the conductor's check names what is wrong with it
    kind = socket.SOCK_DGRAM if match.group(1) == "udp" else socket.SOCK_STREAM
    check_port_free(kind, match.group(2), int(match.group(3)), f"--bus {endpoint}")


def check_ports(req: RunRequest) -> None:
    """RunError when a port the run would listen on is taken here: the router's (--bus), the
    player's page's (--play-web) and, with --serve, the inbound gateway's UDP port. Checked
    just before anything starts."""
    check_bus_port(req.plan.bus)
    if req.options.play_web_port is not None:
        check_port_free(socket.SOCK_STREAM, "127.0.0.1", req.options.play_web_port, "--play-web")
    if req.options.inbound is not None:
        host, _, port = req.options.inbound.listen.rpartition(":")
        if port.isdigit():
            check_port_free(socket.SOCK_DGRAM, host, int(port), "--serve")


def parse(argv: Sequence[str], caller: Path | None = None) -> RunRequest:
    """The run that `argv` asks for; RunError for the first option that cannot work."""
    caller = caller or caller_dir()
    given = normalise(argv, caller)
    args, rest = build_parser().parse_known_args(given)
    if args.resume is not None and (args.resume / RUN_FILE).is_file():
        given = resumed_match_argv(args.resume, given)
        args, rest = build_parser().parse_known_args(given)
    return request(args, rest, given)


def resumed_match_argv(match_dir: Path, given: list[str]) -> list[str]:
    """A match continued: the options it was started with, then those given now."""
    try:
        saved = json.loads((match_dir / RUN_FILE).read_text()).get("argv")
    except (OSError, ValueError, AttributeError):
        saved = None
    if not (isinstance(saved, list) and all(isinstance(a, str) for a in saved)):
        raise RunError(f"--resume {match_dir}: {RUN_FILE} there does not hold a match's options")
    now = _without(given, ("--resume", "--out"))
    boards = [_option(saved, "--boards"), _option(now, "--boards")]
    if boards[1] is not None and boards[1] != boards[0]:
        raise RunError(f"--boards {boards[1]}: the match in {match_dir} has {boards[0]} boards")
    return [*saved, *now, "--out", str(match_dir), "--resume", str(match_dir)]


def _option(argv: Sequence[str], name: str) -> str | None:
    values = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == name]
    return values[-1] if values else None


def request(args: argparse.Namespace, rest: list[str], given: list[str]) -> RunRequest:
    """The checked run: `args` parsed from `given`, `rest` the conductor's own options."""
    match = args.replicas is not None or (args.boards is not None and args.boards != "1")
    resume: Path | None = args.resume
    out: Path | None = args.out
    match_resume = resume is not None and (resume / RUN_FILE).is_file()
    if match:
        _refuse_in_match(args, match_resume)
    _refuse_front_ends(args)
    _check_directories(resume, out, match=match, match_resume=match_resume)
    _refuse_bad_values(args)
    conductor = _conductor_args(args, rest)
    run_dir = resume or out or run_options.default_game_dir()
    if match:
        boards = check_count("--boards", args.boards or "1", MAX_BOARDS)
        replicas = check_count("--replicas", args.replicas or "1", MAX_REPLICAS)
        plan = plan_match(
            match_dir=run_dir,
            bus=args.bus,
            boards=boards,
            replicas=replicas,
            seed=args.seed,
            conductor_args=conductor,
            resume=match_resume,
        )
    else:
        plan = plan_game(
            game_dir=run_dir,
            bus=args.bus,
            seed=args.seed,
            conductor_args=conductor,
            cell=args.cell,
            resume=resume is not None,
        )
    return RunRequest(
        plan=plan,
        options=_service_options(args, rest),
        conductor_args=tuple(conductor),
        serve=args.serve,
        viewer=args.viewer,
        env=_environment(args),
        check_only=args.check,
        argv=tuple(_without(given, ("--out", "--resume"))),
        robot=args.robot,
        dialect=args.dialect,
        local_host=args.local_host,
        allow_remote=args.allow_remote,
    )


def _refuse_bad_values(args: argparse.Namespace) -> None:
    """A --cell-file that is not there, an unknown --vision-pipeline or --dialect."""
    if args.cell_file is not None and not args.cell_file.is_file():
        raise RunError(f"--cell-file {args.cell_file}: no such file")
    if (
        args.vision_pipeline is not None
        and args.vision_pipeline not in run_options.VISION_PIPELINES
    ):
        gone = (
            " (the classic pipeline, which knew the sim's look, was removed: vision "
            "learns the board it is shown)"
            if args.vision_pipeline == "classic"
            else ""
        )
        raise RunError(
            f"--vision-pipeline {args.vision_pipeline}: want "
            f"{' or '.join(run_options.VISION_PIPELINES)}{gone}"
        )
    if args.dialect is not None and args.dialect not in DIALECTS:
        raise RunError(f"--dialect {args.dialect}: want {' or '.join(sorted(DIALECTS))}")


def _environment(args: argparse.Namespace) -> dict[str, str]:
    """The services' environment: the recording's rates, and a page's token."""
    env = {
        name: getattr(args, key)
        for key, name in RECORD_ENV.items()
        if getattr(args, key) is not None
    }
    if args.play_web is not None:
        env[TOKEN_ENV] = secrets.token_urlsafe(16)
    return env


def _refuse_front_ends(args: argparse.Namespace) -> None:
    """What --play-web, --serve and --robot cannot be, alone or together."""
    if args.play_web is not None and args.serve:
        raise RunError(
            "--play-web plays from a page, --serve plays nothing: they exclude each other"
        )
    if args.play_web is not None and not 1 <= args.play_web <= 65535:
        raise RunError(f"--play-web {args.play_web}: the port must be in 1..65535")
    if args.robot is not None and args.serve:
        raise RunError("--robot and --serve exclude each other (--serve is the robot side)")
    if args.robot is not None and not re.fullmatch(r"udp://.*:.*", args.robot):
        raise RunError(
            f"--robot {args.robot}: want udp://HOST:PORT[?dialect={'|'.join(sorted(DIALECTS))}]"
        )


def _check_directories(
    resume: Path | None, out: Path | None, *, match: bool, match_resume: bool
) -> None:
    """--resume names a game (or match) to continue; --out, when new, names an empty place."""
    if resume is not None:
        if out is not None and out != resume:
            raise RunError("--out and --resume name different directories")
        if not resume.is_dir():
            raise RunError(f"--resume {resume}: no such directory")
        if not match_resume and not (resume / "state.json").is_file():
            raise RunError(f"--resume {resume}: no state.json there, nothing to resume")
    elif out is not None and out.exists() and (not out.is_dir() or any(out.iterdir())):
        what = "match" if match else "game"
        raise RunError(
            f"--out {out} already exists: continue that {what} with --resume "
            f"{out}, or choose another directory"
        )


def _service_options(args: argparse.Namespace, rest: list[str]) -> ServiceOptions:
    """How the services are started: the sim's or a robot's link, engines, web front ends."""
    robot = None if args.robot is None else _robot_link(args, rest)
    serve_at = os.environ.get("CHESSBOT_GATEWAY_LISTEN", "127.0.0.1:8555")
    return ServiceOptions(
        realtime=args.realtime,
        clean_camera=args.clean_camera,
        engine=args.engine,
        engine_white=args.engine_white,
        engine_black=args.engine_black,
        zenoh_config=args.zenoh_config,
        cell_file=args.cell_file,
        vision_pipeline=args.vision_pipeline,
        robot=robot,
        inbound=(
            InboundLink(listen=serve_at, dialect=args.dialect, allow_remote=args.allow_remote)
            if args.serve
            else None
        ),
        web_port=args.web,
        play_web_port=args.play_web,
    )


def _refuse_in_match(args: argparse.Namespace, match_resume: bool) -> None:
    """What a match (--boards N > 1, or --replicas) cannot do."""
    if args.serve:
        raise RunError("--serve plays nothing: it does not go with --boards or --replicas")
    if args.robot is not None:
        raise RunError("--robot drives one robot: a match's boards are sims")
    if args.resume is not None and not match_resume:
        raise RunError(
            f"--resume {args.resume} holds one game, not a match: continue it "
            "without --boards and --replicas"
        )
    if args.viewer or args.web is not None:
        raise RunError(
            "--viewer and --web watch one game: open a board's recording.rrd (or "
            "its live sink) instead"
        )
    if args.play_web is not None:
        raise RunError(
            "--play-web plays one game from a page: it does not go with --boards or --replicas"
        )
    if args.dialect is not None or args.allow_remote or args.local_host != "127.0.0.1":
        raise RunError(
            "--dialect, --allow-remote and --local-host are for --robot, which a "
            "match does not take"
        )


def _robot_link(args: argparse.Namespace, rest: list[str]) -> RobotLink:
    """The hardware gateway's link to --robot."""
    return RobotLink(
        url=args.robot,
        local_host=args.local_host,
        local_port=int(os.environ.get("CHESSBOT_GATEWAY_LOCAL_PORT", "8556")),
        dialect=args.dialect,
        allow_remote=args.allow_remote,
        extra=tuple(shlex.split(os.environ.get("CHESSBOT_GATEWAY_ARGS", ""))),
        monitor=_monitor_wanted(args, rest),
    )


def _monitor_wanted(args: argparse.Namespace, rest: list[str]) -> bool:
    """The workspace monitor behind a hardware gateway, by the conductor's rule
    (run_options.monitor_wanted): `--safety-monitor` among its options, a human side (a
    hardware robot has no simulated intrusions)."""
    given = "auto"
    for i, arg in enumerate(rest):
        if arg == "--safety-monitor" and i + 1 < len(rest):
            given = rest[i + 1]
        elif arg.startswith("--safety-monitor="):
            given = arg.partition("=")[2]
    mode: run_options.MonitorMode = "on" if given == "on" else "off" if given == "off" else "auto"
    return run_options.monitor_wanted(
        mode, human="human" in (args.white, args.black), intrusions=0.0
    )


def _conductor_args(args: argparse.Namespace, rest: list[str]) -> list[str]:
    """The conductor's options: those this module shares with it, then the ones it passed on.
    The bus, cell, directories and seed are the plan's, per board."""
    out = [
        *rest,
        "--white",
        args.white,
        "--black",
        args.black,
        "--realtime",
        f"{args.realtime:g}",
        "--seed",
        str(args.seed),
    ]
    for flag, value in (
        ("--pgn-in", args.pgn_in),
        ("--engine", args.engine),
        ("--engine-white", args.engine_white),
        ("--engine-black", args.engine_black),
        ("--zenoh-config", args.zenoh_config),
        ("--robot-url", args.robot),
    ):
        if value is not None:
            out += [flag, str(value)]
    if args.play_web is not None:
        out += ["--play-web", str(args.play_web)]
    if args.ready_timeout != run_options.DEFAULT_READY_TIMEOUT_S:
        out += ["--ready-timeout", f"{args.ready_timeout:g}"]
    return out
