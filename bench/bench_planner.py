"""Planner figures (not a test): planning wall time per move, and motion time per move type
stopping at every point vs passing through vs a lower bound the limits allow.

    .venv/bin/python bench/bench_planner.py [--repeat N]

Lower bound: per stretch between full stops (rest, grip, release), the time-optimal single
ruckig segment from its start to its end ignoring the waypoints between, plus the dwells.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.planner.core import lower_bound_motion_s, plan_move
from services.planner.examples import CASES, CONFIG


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    stop_cfg = dataclasses.replace(CONFIG, pass_through=False)
    print(f"{'move':18} {'uci':6} {'plan ms':>8} {'stop s':>7} {'pass s':>7} {'bound s':>8} "
          f"{'samples':>7} {'JSON kB':>8} {'slowed':>6}")
    for name, req in CASES.items():
        times = []
        plan = None
        for _ in range(args.repeat):
            plan, ms = plan_move(req, CONFIG)
            times.append(ms)
        assert plan is not None
        slow, _ = plan_move(req, stop_cfg)
        bound = lower_bound_motion_s(plan.path, CONFIG)
        size_kb = len(plan.trajectory.to_json()) / 1000
        print(f"{name:18} {req.move_uci:6} {statistics.median(times):8.1f} {slow.motion_s:7.2f} "
              f"{plan.motion_s:7.2f} {bound:8.2f} {len(plan.trajectory.points):7d} "
              f"{size_kb:8.0f} {len(plan.slowdowns):6d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
