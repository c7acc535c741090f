"""`python -m services.match --boards N --replicas K --bus ENDPOINT [--clean-camera] -- <conductor
options>`: N boards play at once on one bus, sharing K replicas of vision, planner and solver.

`deploy/run_all.sh --boards N [--replicas K]` calls this after its own checks. Each board i
(cell `board<i>`, seed = --seed + i - 1) has its own sim, recording sink and conductor, and its
game directory `<--out>/board<i>/`; the match directory gets match.pgn, crosstable.txt and
match.json. Prints each board's lines prefixed with its cell, and a table at the end. Exits 0
when every game ran to its end, 1 when one did not, 2 with one line for a wrong option (before
anything starts; --check checks and exits), 130 when interrupted.
"""

from __future__ import annotations

import argparse
import datetime
import os
import signal
import sys
import time
from pathlib import Path
from typing import NoReturn

from services.conductor.__main__ import build_parser as conductor_parser
from services.match.plan import (
    MAX_BOARDS,
    MAX_REPLICAS,
    MatchError,
    MatchPlan,
    ServiceOptions,
    check_count,
    plan_match,
)
from services.match.runner import CROSSTABLE, MATCH_JSON, MATCH_PGN, MatchRunner
from services.match.summary import summary_table


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"match: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m services.match", description=__doc__)
    p.add_argument("--boards", default="1", help=f"boards at once, 1..{MAX_BOARDS}")
    p.add_argument("--replicas", default="1",
                   help=f"replicas of vision, planner and solver, 1..{MAX_REPLICAS}")
    p.add_argument("--bus", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    p.add_argument("--clean-camera", action="store_true", help="sims without sensor noise")
    p.add_argument("--check", action="store_true", help="check the options and exit")
    p.add_argument("conductor_args", nargs=argparse.REMAINDER,
                   help="after --: the conductor's options, as run_all.sh takes them")
    return p


def parse(argv: list[str] | None) -> tuple[MatchPlan, ServiceOptions, bool]:
    """The plan, the services' options and --check; MatchError for a wrong option."""
    args = build_parser().parse_args(argv)
    rest = list(args.conductor_args)
    if rest[:1] == ["--"]:
        rest = rest[1:]
    boards = check_count("--boards", args.boards, MAX_BOARDS)
    replicas = check_count("--replicas", args.replicas, MAX_REPLICAS)
    game = conductor_parser().parse_args([*rest, "--bus", args.bus])
    match_dir = game.out or Path("games") / (
        f"{datetime.datetime.now():%Y%m%d-%H%M%S}-{os.getpid()}")
    match_dir = match_dir.resolve()
    if match_dir.exists() and any(match_dir.iterdir()):
        raise MatchError(f"--out {match_dir} already exists and is not empty: choose another "
                         "match directory")
    plan = plan_match(match_dir=match_dir, bus=args.bus, boards=boards, replicas=replicas,
                      seed=game.seed, conductor_args=rest)
    options = ServiceOptions(realtime=game.realtime, clean_camera=args.clean_camera,
                             engine=game.engine, engine_white=game.engine_white,
                             engine_black=game.engine_black)
    return plan, options, bool(args.check)


def main(argv: list[str] | None = None) -> int:
    try:
        plan, options, check_only = parse(argv)
    except MatchError as exc:
        print(f"match: {exc}", file=sys.stderr, flush=True)
        return 2
    if check_only:
        return 0
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ["RERUN_ANALYTICS"] = "0"
    runner = MatchRunner(plan, options)
    interrupted: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        interrupted.append(signum)
        runner.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    started = time.monotonic()
    plan.match_dir.mkdir(parents=True, exist_ok=True)
    print(f"match: {len(plan.boards)} boards, {plan.replicas} replicas on {plan.bus}; outputs "
          f"in {plan.match_dir}", file=sys.stderr, flush=True)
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
    for name in (MATCH_PGN, CROSSTABLE, MATCH_JSON):
        print(f"  {name:<15}{plan.match_dir / name}")
    for board in plan.boards:
        print(f"  {board.cell + '/':<15}{board.game_dir}  (game.pgn, report.json, "
              "recording.rrd, logs/)")
    if interrupted:
        return 130
    return 0 if summary.complete else 1


if __name__ == "__main__":
    sys.exit(main())
