"""Where the spectator's reach starts (issue 23, not a test): the safety bench's hand starts at
rest 0.45 m from the board centre, inside the monitor's wide view, so the monitor sees it from
the reach's first frame. A person's hand comes from farther and crosses the view's edge at
speed. This runs both in process (the sim's World and WorkspaceSafety, no bus): the same
seeded reaches from 0.45 m and from 0.80 m (beyond the view's edge, at the same mean speed:
the reach time scaled by the path's length), the monitor on, and the 0.80 m reaches with it
off as the same-run baseline.

    .venv/bin/python bench/bench_reach_start.py [--reaches-per-move 6]

Five white moves (e2e4, a2a4, h2h4, g1f3, exd5 with its capture to the tray), each reach
toward the move's destination at a moment drawn over its trajectory, from the west (away from
white's tray). Prints per start: reaches, reaches touching an arm, least hand-arm distance
min / p5, halts.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

MOVES = (
    ("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1", "e2e4"),
    ("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1", "a2a4"),
    ("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1", "h2h4"),
    ("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1", "g1f3"),
    ("rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 2", "e4d5"),
)
FAR_START_M = 0.80
"""Beyond the paper monitor's view edge at the hand's height (0.73 m at 18 cm)."""


def run(fen: str, traj, reach, monitor_on: bool) -> tuple[float, int, int]:  # type: ignore[no-untyped-def]
    """One motion with one reach: least distance (m), contact steps, halts."""
    from services.sim.safety import WorkspaceSafety
    from services.sim.world import World
    from tests.safety_motion import follow

    world = World()
    world.reset(fen)
    report, _ = follow(world, WorkspaceSafety(world, monitor_on=monitor_on), traj, reach=reach)
    world.close()
    least = report.least_distance_m if report.least_distance_m is not None else 0.5
    halts = sum(e.kind == "halt" for e in report.events)
    return least, report.hand_contacts, halts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reaches-per-move", type=int, default=6)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.common import geometry as g
    from services.sim.hand import HOVER_Z_M, START_R_M, Reach
    from tests.safety_motion import move_trajectory

    rows: dict[tuple[float, bool], list[tuple[float, int, int]]] = {}
    for mi, (fen, uci) in enumerate(MOVES):
        traj = move_trajectory(fen, uci)
        x, y = g.square_center(uci[2:4])
        for k in range(args.reaches_per_move):
            rng = np.random.default_rng([k, mi, 23])
            delay, dy = float(rng.uniform(0, traj.points[-1].t_s)), float(rng.uniform(-0.05, 0.05))
            reach_s, dwell = float(rng.uniform(0.5, 0.9)), float(rng.uniform(0.3, 1.2))
            for r0, on in ((START_R_M, True), (FAR_START_M, True), (FAR_START_M, False)):
                scale = abs(-r0 - x) / abs(-START_R_M - x)
                reach = Reach(
                    start_s=delay,
                    start_xyz_m=(-r0, y + dy, HOVER_Z_M + 0.03),
                    stop_xyz_m=(x, y, HOVER_Z_M),
                    reach_s=reach_s * scale,
                    dwell_s=dwell,
                )
                rows.setdefault((r0, on), []).append(run(fen, traj, reach, on))
    for (r0, on), v in rows.items():
        least = np.array([d for d, _, _ in v])
        print(
            f"start {r0:.2f} m, monitor {'on ' if on else 'off'}: reaches {len(v)}  touching "
            f"{sum(1 for _, c, _ in v if c > 0)}  least min {least.min() * 1000:.1f} mm  p5 "
            f"{np.percentile(least, 5) * 1000:.1f} mm  halts {sum(h for *_, h in v)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
