"""What the sim's point move (UDP `a`) pays for asking the planner over the bus (prints; not a
test): the planner's straight move computed in this process, as the sim did when it imported
the planner (baseline), against the same request on PLANNER_STRAIGHT_MOVE to a real planner
process through a real router, in the same run.

    .venv/bin/python bench/bench_point_move.py [--n N]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from schemas import keys
from schemas.messages import ArmTrajectory, StraightMoveRequest
from services.common import bus
from services.common import geometry as g
from services.common.loopback import free_port as _free_port
from services.planner.adapter import straight_move_reply
from services.planner.config import PlannerConfig


def _cases() -> dict[str, StraightMoveRequest]:
    rx, ry, rz = g.ARMS["w"].rest_xyz_m
    e2, e4 = g.square_center("e2"), g.square_center("e4")

    def line(a: tuple[float, float, float], b: tuple[float, float, float]) -> StraightMoveRequest:
        return StraightMoveRequest(
            arm="w",
            start_x_m=a[0],
            start_y_m=a[1],
            start_z_m=a[2],
            end_x_m=b[0],
            end_y_m=b[1],
            end_z_m=b[2],
        )

    return {
        "lift 10 cm": line((*e2, 0.05), (*e2, 0.15)),
        "e2 -> e4 at 15 cm": line((*e2, 0.15), (*e4, 0.15)),
        "rest -> h8 corner": line((rx, ry, rz), (0.18, 0.18, 0.15)),
    }


def _ms(call: Callable[[], ArmTrajectory], n: int) -> tuple[list[float], int]:
    times, points = [], 0
    for _ in range(n):
        t0 = time.perf_counter()
        points = len(call().points)
        times.append((time.perf_counter() - t0) * 1e3)
    return times, points


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--n", type=int, default=50, help="requests per figure")
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "services.router", "--listen", endpoint],
            stdout=subprocess.DEVNULL,
        )
    ]
    try:
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "services.planner", "--bus", endpoint],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        with bus.Service("bench_point_move", bus.BusOptions(connect=(endpoint,))) as client:
            bus.wait_for_services(client.session, client.cell, ["planner"], timeout_s=60)
            config = PlannerConfig()
            print(f"point move timing, {args.n} requests each, ms (median / p90); one run")
            for name, request in _cases().items():
                local, points = _ms(functools.partial(straight_move_reply, request, config), args.n)
                remote, _ = _ms(
                    functools.partial(
                        client.request,
                        keys.Routes.PLANNER_STRAIGHT_MOVE,
                        request,
                        ArmTrajectory,
                        timeout_s=30.0,
                    ),
                    args.n,
                )
                print(
                    f"  {name:20s} {points:4d} samples   in process (baseline) "
                    f"{statistics.median(local):6.2f} / {sorted(local)[int(0.9 * args.n)]:6.2f}"
                    f"   over the bus {statistics.median(remote):6.2f} / "
                    f"{sorted(remote)[int(0.9 * args.n)]:6.2f}"
                )
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=20)
    return 0


if __name__ == "__main__":
    sys.exit(main())
