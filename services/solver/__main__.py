"""`python -m services.solver`: best moves of a UCI engine on the bus.

Engine from --engine, else `stockfish` on PATH, else /usr/games/stockfish (Debian).
--engine-white / --engine-black give a side its own engine (requests name the side).
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import fields

from services.common import bus
from services.common.recording import close_recording, init_recording
from services.common.refusal import Refused
from services.solver.adapter import SERVICE_NAME, SolverService
from services.solver.core import Solver, SolverConfig, find_engine


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.solver", description=__doc__)
    bus.add_bus_arguments(parser)
    bus.add_replica_argument(parser)
    parser.add_argument("--engine", default=None, help="UCI engine binary (default: Stockfish)")
    parser.add_argument("--engine-white", default=None, help="UCI engine for white's moves")
    parser.add_argument("--engine-black", default=None, help="UCI engine for black's moves")
    d = {f.name: f.default for f in fields(SolverConfig)}
    parser.add_argument("--threads", type=int, default=d["threads"], help="engine threads")
    parser.add_argument("--hash-mb", type=int, default=d["hash_mb"], help="engine hash table size")
    parser.add_argument(
        "--movetime",
        type=float,
        default=d["default_movetime_s"],
        help="seconds per move when a request sets no limit",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="solver: %(message)s")
    try:
        engine_path = find_engine(args.engine)
        sides = {
            side: find_engine(path)
            for side, path in (("white", args.engine_white), ("black", args.engine_black))
            if path
        }
    except Refused as exc:
        print(f"solver: {exc.message}", file=sys.stderr)
        return 2

    def config(path: str) -> SolverConfig:
        return SolverConfig(
            engine_path=path,
            threads=args.threads,
            hash_mb=args.hash_mb,
            default_movetime_s=args.movetime,
        )

    init_recording(SERVICE_NAME)
    service = SolverService(
        Solver(config(engine_path)),
        bus.options_from_args(args),
        side_solvers={side: Solver(config(p)) for side, p in sides.items()},
    )
    logging.info(
        "serving best moves with %s%s",
        engine_path,
        "".join(f", {side}: {p}" for side, p in sides.items()),
    )
    service.run()
    close_recording()
    return 0


if __name__ == "__main__":
    sys.exit(main())
