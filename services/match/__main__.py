"""`chessbot run [options]` (deploy/run_all.sh execs it; also `python -m services.match`): the
one orchestrator. It starts the bus and every service under supervisors, plays one game or a
match of N boards (`--boards N`, `--replicas K`), resumes a conductor that a signal killed,
stops everything and says where the outputs are. It starts processes and imports no service's
package: the options it shares with the conductor are services/common/run_options.py's, and
the options it does not know go to the conductor unchanged.

A single game is a match of one board (services/match/plan.py): its lines are the conductor's
own, on the terminal; a match's are prefixed with each board's cell, with a table at the end.
Exits 0 when every game ran to its end, 2 with one line for a wrong option (before anything
starts; --check checks and exits), 130 when interrupted; otherwise a single game's conductor's
exit status (128 + N when signal N killed it), a match's 1.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

from services.common import recording, run_options
from services.match.options import (
    ROOT,
    RUN_FILE,
    TOKEN_ENV,
    RunRequest,
    build_parser,
    check_ports,
    parse,
)
from services.match.plan import MatchError, web_viewer_url
from services.match.runner import CROSSTABLE, MATCH_JSON, MATCH_PGN, MatchRunner
from services.match.summary import summary_table


def print_help() -> None:
    """This command's options, then the conductor's (which it passes on); starts nothing but
    the conductor's --help."""
    build_parser().print_help()
    print("\nEvery other option goes to the conductor:\n", flush=True)
    subprocess.run([sys.executable, "-m", "services.conductor", "--help"], cwd=ROOT, check=False)


def check_with_services(req: RunRequest) -> bool:
    """The checks that the conductor and the gateway own (each prints its one line)."""
    plan = req.plan
    where: list[str] = []
    if plan.single:
        where = ["--resume" if plan.resume else "--out", str(plan.match_dir)]
    cell_file = req.options.cell_file_args()
    conductor = [
        sys.executable,
        "-m",
        "services.conductor",
        "--check",
        "--bus",
        plan.bus,
        *req.conductor_args,
        *cell_file,
        *where,
    ]
    if subprocess.run(conductor, cwd=ROOT, check=False).returncode != 0:
        return False
    if req.robot is None:
        return True
    gateway = [
        sys.executable,
        "-m",
        "services.gateway.check",
        req.robot,
        "--dialect",
        req.dialect or "",
        "--local-host",
        req.local_host,
        *(["--allow-remote"] if req.allow_remote else []),
    ]
    return subprocess.run(gateway, cwd=ROOT, check=False).returncode == 0


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if "-h" in args or "--help" in args:
        print_help()
        return 0
    try:
        req = parse(args)
    except MatchError as exc:
        print(f"run_all: {exc}", file=sys.stderr, flush=True)
        return 2
    if not check_with_services(req):
        return 2
    if req.check_only:
        return 0
    try:
        check_ports(req)
    except MatchError as exc:
        print(f"run_all: {exc}", file=sys.stderr, flush=True)
        return 2
    os.chdir(ROOT)
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ["RERUN_ANALYTICS"] = "0"
    os.environ.update(req.env)
    runner = MatchRunner(req.plan, req.options)
    interrupted: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        interrupted.append(signum)
        runner.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    return (
        play_game(req, runner, interrupted)
        if req.plan.single
        else play_match(req, runner, interrupted)
    )


PAGE_WAIT_S = 60.0
"""How long the player's page may take to listen before its URL is printed anyway."""


def wait_listening(port: int, timeout_s: float) -> bool:
    """Whether something listens on 127.0.0.1:`port` within `timeout_s` (the page's server:
    its URL is printed once it can be opened)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def start_notes(req: RunRequest) -> list[str]:
    """What a run says once, at start, about how it runs: a paper-dialect robot's workspace
    monitor can act only between commands."""
    robot = req.options.robot
    if robot is None or not robot.monitor or not robot.paper():
        return []
    return [run_options.PAPER_MONITOR_LINE]


def play_game(req: RunRequest, runner: MatchRunner, interrupted: list[int]) -> int:
    """One board: the conductor on the terminal (or, with --serve, nothing played)."""
    run = runner.runs[0]
    game_dir = run.board.game_dir
    url = recording.sink_url(run.sink_port)
    code = 1
    viewer: subprocess.Popen[bytes] | None = None
    try:
        runner.start()
        for line in start_notes(req):
            say(line)
        say(f"recording to {game_dir}/recording.rrd; live stream {url}")
        if req.options.web_port is not None:
            say(f"watch live at {web_viewer_url(req.options.web_port, run.sink_port)}")
        if req.options.play_web_port is not None:
            port = req.options.play_web_port
            listening = wait_listening(port, PAGE_WAIT_S)
            say(
                f"play at http://127.0.0.1:{port}/?token={req.env[TOKEN_ENV]}"
                + ("" if listening else f" (not answering yet: see {run.board.logs}/webplay.log)")
            )
        if req.viewer:
            with (run.board.logs / "viewer.log").open("ab") as log:
                viewer = subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "services.recorder",
                        "viewer",
                        "--sink",
                        str(run.sink_port),
                    ],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                )
        if req.serve:
            print(f"run_all: services up on {req.plan.bus}; Ctrl-C stops them", flush=True)
            code = runner.serve()
        else:
            say(f"playing; outputs in {game_dir}")
            runner.play()
            code = run.exit_code if run.exit_code >= 0 else 128 - run.exit_code
    finally:
        runner.shut_down()
        print()
        print(f"game directory: {game_dir}")
        for name in ("game.pgn", "report.json"):
            if (game_dir / name).is_file():
                print(f"  {name:<15}{game_dir / name}")
        for rrd in sorted(game_dir.glob("recording*.rrd")):
            print(f"  {rrd.name}  {rrd}   (open: .venv/bin/rerun {rrd})")
        if viewer is not None:
            print("  the viewer stays open with the whole game until you close it")
        print(f"  service logs   {run.board.logs}/", flush=True)
    return 130 if interrupted else code


def play_match(req: RunRequest, runner: MatchRunner, interrupted: list[int]) -> int:
    """N boards at once; the match's outputs and table at the end."""
    plan = req.plan
    started = time.monotonic()
    plan.match_dir.mkdir(parents=True, exist_ok=True)
    if not plan.resume:
        (plan.match_dir / RUN_FILE).write_text(
            json.dumps({"argv": list(req.argv)}, indent=1) + "\n"
        )
    print(
        f"match: {len(plan.boards)} boards, {plan.replicas} replicas on {plan.bus}; outputs "
        f"in {plan.match_dir}",
        file=sys.stderr,
        flush=True,
    )
    ended: float | None = None
    try:
        runner.start()
        runner.play()
        ended = time.monotonic()
    finally:
        runner.shut_down()
    summary = runner.write_outputs((ended or time.monotonic()) - started)
    print()
    print(summary_table(summary), end="")
    print(f"match directory: {plan.match_dir}")
    for name in (MATCH_PGN, CROSSTABLE, MATCH_JSON, RUN_FILE):
        print(f"  {name:<15}{plan.match_dir / name}")
    for board in plan.boards:
        print(
            f"  {board.cell + '/':<15}{board.game_dir}  (game.pgn, report.json, "
            "recording.rrd, logs/)"
        )
    if interrupted:
        return 130
    return 0 if summary.complete else 1


def say(line: str) -> None:
    print(f"run_all: {line}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
