"""`chessbot <service> [options]`: the console-script form of `python -m services.<service>`;
`chessbot run [options]` is the orchestrator that deploy/run_all.sh execs (services/match);
`chessbot replay recording.rrd ...` plays a recording back (services/replay/)."""

from __future__ import annotations

import runpy
import sys

SERVICES = (
    "sim",
    "vision",
    "solver",
    "planner",
    "conductor",
    "gateway",
    "router",
    "supervisor",
    "recorder",
    "replay",
    "match",
    "run",
    "webplay",
)
MODULES = {"replay": "services.replay", "run": "services.match"}
"""Commands whose module is not services.<name>."""


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] not in SERVICES:
        print(f"usage: chessbot {{{','.join(SERVICES)}}} [options]", file=sys.stderr)
        return 2
    name, rest = args[0], args[1:]
    sys.argv = [f"chessbot {name}", *rest]
    try:
        runpy.run_module(MODULES.get(name, f"services.{name}"), run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
