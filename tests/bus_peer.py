"""A minimal service for the bus tests: answers ROBOT_READY and publishes GAME_STATE ticks.

Run as `python tests/bus_peer.py --bus ENDPOINT`; exits 0 on SIGTERM after leaving the bus.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from schemas.keys import Routes
from schemas.messages import Empty, GameState, ReadyReply
from services.common import bus


def main() -> int:
    parser = argparse.ArgumentParser()
    bus.add_bus_arguments(parser)
    args = parser.parse_args()
    counter = itertools.count(1)
    with bus.Service("peer", bus.options_from_args(args)) as service:
        service.install_signal_handlers()

        def ready(_: Empty) -> ReadyReply:
            return ReadyReply(ready=True, backend="sim", stamp_s=1.5)

        def tick() -> None:
            service.publish(
                Routes.GAME_STATE, GameState(fen="8/8/8/8/8/8/8/8 w - - 0 1", ply=next(counter))
            )

        service.serve_route(Routes.ROBOT_READY, ready)
        service.serve(tick=tick, tick_period_s=0.05)
    return 0


if __name__ == "__main__":
    sys.exit(main())
