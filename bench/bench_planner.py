"""Planner figures (not a test): motion time and planning time of today's point-to-point path
(pass-through, the baseline) and of the blended path (the default), with a lower bound, in the
same run; per example move, and as p50 over the plies of a seeded random game, planned and as
executed by the real sim World (in-process), beside main's path.

    MUJOCO_GL=egl .venv/bin/python bench/bench_planner.py [--repeat N] [--plies N] [--seed S]

Columns: `stop` stops at every waypoint; `today` passes through the "above" points (the path
before blending); `blend` is the default; `bound` is core.lower_bound_motion_s (per stretch
between stops: x/y time-optimal rest-to-rest after and before the least z time to rise
blend_min_vertical_m from a grip or release, and z up by at least the least lift and down
again, with the dwells; the speed limit ignored in the stubs and jerk on z, so it never
exceeds a time the planner's rules allow).
Game table: `main` is main's path (PlannerConfig as at 5358dca: 15 mm above the piece the
empty magnet goes down onto, 0.05 s before a grip) beside `this` path, planned; `exec` is the
motion time the sim World reports for the ply (TrajectoryDone.duration_s: the plan, then the
sim's settle: 0.1 s on main, SETTLE_S here), each arm of the game played through its own World;
with the placement error of every moved piece (ground truth) and pieces that missed (> 2 mm,
tilted or not down).
Codec: the PlanReply on the bus (binary columns, to_wire/from_wire) vs plain JSON (the old
wire form), encode + decode, in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import chess
from quantiles import percentile

from schemas.messages import PlanReply, PlanRequest
from services.common.physical_moves import space_xy
from services.conductor.game import Game
from services.planner.core import Plan, lower_bound_motion_s, plan_move
from services.planner.examples import CASES, CONFIG
from services.sim.world import SETTLE_S, SimConfig, World

TODAY = dataclasses.replace(CONFIG, blend_fractions=())
STOP = dataclasses.replace(CONFIG, blend_fractions=(), pass_through=False)
MAIN = dataclasses.replace(CONFIG, near_clearance_m=CONFIG.clearance_m, pre_grip_dwell_s=0.05)
"""main's planner (5358dca): the full clearance above the piece to grip or just released, and
0.05 s before a grip as before a release."""
MAIN_SETTLE_S = 0.1
"""main's sim settle."""


def _ms(fn: object, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def examples(repeat: int) -> None:
    print(
        f"{'move':18} {'uci':6} {'today ms':>8} {'blend ms':>8} {'stop s':>7} {'today s':>7} "
        f"{'blend s':>7} {'bound s':>7} {'JSON ms':>7} {'wire ms':>7} {'kB':>5}/{'kB':<5}"
    )
    for name, req in CASES.items():
        today_ms = statistics.median(plan_move(req, TODAY)[1] for _ in range(repeat))
        blend_ms = statistics.median(plan_move(req, CONFIG)[1] for _ in range(repeat))
        plan, ms = plan_move(req, CONFIG)
        today, _ = plan_move(req, TODAY)
        stop, _ = plan_move(req, STOP)
        bound = lower_bound_motion_s(plan.path, CONFIG)
        reply = PlanReply(actions=plan.actions, trajectory=plan.trajectory, plan_ms=ms)
        wire, text = reply.to_wire(), reply.to_json()
        json_ms = _ms(lambda: PlanReply.from_json(reply.to_json()), repeat)  # noqa: B023
        wire_ms = _ms(lambda: PlanReply.from_wire(reply.to_wire()), repeat)  # noqa: B023
        print(
            f"{name:18} {req.move_uci:6} {today_ms:8.1f} {blend_ms:8.1f} {stop.motion_s:7.2f} "
            f"{today.motion_s:7.2f} {plan.motion_s:7.2f} {bound:7.2f} {json_ms:7.1f} "
            f"{wire_ms:7.1f} {len(text) / 1000:5.0f}/{len(wire) / 1000:<5.0f}"
        )


def _execute(world: World, plan: Plan) -> tuple[float, list[float], int]:
    """Run a plan in the World: its motion time, each moved piece's placement error (mm) and
    how many missed (> 2 mm off, tilted or not down)."""
    names = world.board()
    targets = {}
    for a in plan.actions:
        piece = (
            a.pick_space.split(":", 1)[1]
            if a.pick_space.startswith("reserve:")
            else names[a.pick_space]
        )
        targets[piece] = space_xy(a.place_space)
    done = world.run_trajectory(plan.trajectory)
    poses = {p.piece: p for p in world.piece_poses()}
    errors = [
        math.hypot(poses[n].x_m - x, poses[n].y_m - y) * 1000 for n, (x, y) in targets.items()
    ]
    missed = sum(
        e > 2.0 or poses[n].tilt_rad > 0.05 or poses[n].z_m > 0.002
        for e, n in zip(errors, targets, strict=True)
    )
    return done.duration_s, errors, missed


def game(plies: int, seed: int, moves: list[str] | None = None) -> None:
    """Plan every ply of a seeded random robot game (or of the given moves) both ways and run
    both in a World each; p50/p95 per kind of move."""
    rng = random.Random(seed)
    g = Game.new()
    worlds = (World(SimConfig(settle_s=MAIN_SETTLE_S)), World())
    for w in worlds:
        w.reset(g.board.fen())
    kinds: dict[str, list[tuple[float, ...]]] = {}
    placement: tuple[list[float], list[float]] = ([], [])
    missed = [0, 0]
    for ply in range(len(moves) if moves is not None else plies):
        board = g.board
        if board.is_game_over():
            break
        move = (
            chess.Move.from_uci(moves[ply])
            if moves is not None
            else rng.choice(sorted(board.legal_moves, key=lambda m: m.uci()))
        )
        slot, reserve = g.robot_plan_inputs(move)
        req = PlanRequest(
            fen=board.fen(), move_uci=move.uci(), discard_slot=slot, reserve_piece=reserve
        )
        kind = (
            "capture"
            if board.is_capture(move)
            else "castling"
            if board.is_castling(move)
            else "promotion"
            if move.promotion
            else "quiet"
        )
        plan, ms = plan_move(req, CONFIG)
        main, main_ms = plan_move(req, MAIN)
        row = [main.motion_s, plan.motion_s, lower_bound_motion_s(plan.path, CONFIG)]
        for k, (w, p) in enumerate(zip(worlds, (main, plan), strict=True)):
            executed, errors, off = _execute(w, p)
            row.append(executed)
            placement[k].extend(errors)
            missed[k] += off
        kinds.setdefault(kind, []).append((*row, main_ms, ms))
        g.advance(move, by_robot=True)
    for w in worlds:
        w.close()
    what = "the report's game" if moves is not None else f"random game, seed {seed}"
    print(
        f"\n{what}, {sum(len(v) for v in kinds.values())} plies: p50 (p95) per kind; "
        f"planned, and executed in the sim (main settles {MAIN_SETTLE_S} s, this "
        f"{SETTLE_S} s)"
    )
    print(
        f"{'kind':10} {'n':>4} {'main s':>13} {'this s':>13} {'bound s':>7} "
        f"{'main exec s':>13} {'this exec s':>13} {'main ms':>13} {'this ms':>13}"
    )
    for kind, rows in sorted(kinds.items()):
        cols = list(zip(*rows, strict=True))
        cells = [f"{percentile(c, 0.5):6.2f} ({percentile(c, 0.95):5.2f})" for c in cols]
        print(
            f"{kind:10} {len(rows):4d} {cells[0]:>13} {cells[1]:>13} "
            f"{percentile(cols[2], 0.5):7.2f} {cells[3]:>13} {cells[4]:>13} "
            f"{cells[5]:>13} {cells[6]:>13}"
        )
    for name, errors, off in (("main", placement[0], missed[0]), ("this", placement[1], missed[1])):
        print(
            f"placement error ({name}): p50 {percentile(errors, 0.5):.3f} mm, max "
            f"{max(errors):.3f} mm over {len(errors)} pieces moved; missed {off}"
        )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--plies", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="also plan the plies of this report.json's game (e.g. an engine game)",
    )
    args = parser.parse_args()
    examples(args.repeat)
    game(args.plies, args.seed)
    if args.report is not None:
        plies = json.loads(args.report.read_text())["plies"]
        game(0, args.seed, [p["move_uci"] for p in plies])
    return 0


if __name__ == "__main__":
    sys.exit(main())
