"""What the sim costs while an arm moves (prints; not a test), with Rerun off and on (writing to
a file): motions executed through the sim's bus adapter (services.sim.adapter.serve, as the
trajectory route calls it: checks, physics, arm state publication, recording, ground truth).
Two workloads: the planner's capture example `--repeat` times, and the first `--plies` plies of
a seeded random game (every kind of move but promotion, captures filling the trays).

Same-run baseline: the sim at git revision `--baseline` (default: main before the faster motion
loop), on the same workloads, alternated with this tree's: each figure is one child process
(set-up and a warm-up motion untimed), baseline and this tree in turn, twice.

    MUJOCO_GL=egl .venv/bin/python bench/bench_sim_recording.py [--repeat N] [--plies N]
        [--baseline REV]   ('' = this tree only)

The adapter samples arms and moving pieces at recording.motion_hz() (30 Hz of sim time) and
sends each motion's samples as one rr.send_columns an entity; one rr.log a sample (before)
made the sim 2.5-4x slower with recording on than off.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASELINE_REV = "5358dca"
"""main before the faster motion loop."""


def child(rerun_on: bool, repeat: int, plies: int, rrd: Path) -> dict[str, float]:
    """In the tree on sys.path: (sim s, wall s) of each workload through one adapter."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import chess
    import rerun as rr

    from schemas.messages import PlanRequest
    from services.common import bus, geometry, recording
    from services.planner.core import plan_move
    from services.planner.examples import CASES, CONFIG
    from services.sim.adapter import serve
    from services.sim.world import World

    if rerun_on:
        rr.init(recording.APPLICATION_ID, recording_id="bench-sim-recording", spawn=False)
        rr.save(str(rrd))
    recording._enabled = rerun_on  # the adapter logs through services.common.recording
    world = World()
    service = bus.Service("bench_sim", bus.BusOptions(connect=()))
    adapter = serve(world, service, rerun_enabled=rerun_on)

    def execute(fen: str, move: str) -> tuple[float, float, float]:
        arm = geometry.ARM_OF_COLOR["white" if " w " in fen else "black"]
        plan, _ = plan_move(
            PlanRequest(fen=fen, move_uci=move, discard_slot=world.free_tray_slot(arm)), CONFIG
        )
        sim0, wall0, cpu0 = world.time_s, time.perf_counter(), time.process_time()
        adapter.on_trajectory(arm, plan.trajectory)
        return (world.time_s - sim0, time.perf_counter() - wall0, time.process_time() - cpu0)

    out: dict[str, float] = {}
    try:
        capture = CASES["capture"]
        world.reset(capture.fen)
        execute(capture.fen, capture.move_uci)  # warm-up: a process's first motion is slower
        sim_s = wall_s = cpu_s = 0.0
        for _ in range(repeat):
            world.reset(capture.fen)
            s, w, c = execute(capture.fen, capture.move_uci)
            sim_s, wall_s, cpu_s = sim_s + s, wall_s + w, cpu_s + c
        out.update(capture_sim_s=sim_s, capture_wall_s=wall_s, capture_cpu_s=cpu_s)
        board, rng = chess.Board(), random.Random(1)
        world.reset(board.fen())
        sim_s = wall_s = cpu_s = 0.0
        for _ in range(plies):
            moves = [m for m in board.legal_moves if m.promotion is None]
            captures = [m for m in moves if board.is_capture(m)]
            move = rng.choice(captures if captures and rng.random() < 0.5 else moves)
            s, w, c = execute(board.fen(), move.uci())
            sim_s, wall_s, cpu_s = sim_s + s, wall_s + w, cpu_s + c
            board.push(move)
            if board.is_game_over():
                break
        out.update(game_sim_s=sim_s, game_wall_s=wall_s, game_cpu_s=cpu_s)
    finally:
        service.close()
        world.close()
        if rerun_on:
            rr.disconnect()
    return out


def run_child(code: Path, rerun_on: bool, args: argparse.Namespace, tmp: Path) -> dict[str, float]:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        str(code),
        "--repeat",
        str(args.repeat),
        "--plies",
        str(args.plies),
        *(["--rerun"] if rerun_on else []),
        "--rrd",
        str(tmp / "bench.rrd"),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    figures: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=4)
    parser.add_argument("--plies", type=int, default=30)
    parser.add_argument("--baseline", default=BASELINE_REV, help="git revision ('' = none)")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--rerun", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--rrd", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        sys.path.insert(0, str(args.child))
        print(json.dumps(child(args.rerun, args.repeat, args.plies, args.rrd)))
        return 0
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        trees = [("this tree", ROOT)]
        if args.baseline:
            base = tmp / "baseline"
            base.mkdir()
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", args.baseline], capture_output=True, check=True
            ).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
            trees.insert(0, (f"baseline {args.baseline}", base))
        print(
            f"load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
            f"capture: the planner's capture example x{args.repeat}; game: {args.plies} "
            "plies of a seeded random game"
        )
        for _ in range(2):
            for label, code in trees:
                for rerun_on in (False, True):
                    f = run_child(code, rerun_on, args, tmp)
                    what = "recording on " if rerun_on else "recording off"
                    figures = "   ".join(
                        f"{name} {f[name + '_sim_s'] / f[name + '_wall_s']:5.1f}x "
                        f"({f[name + '_sim_s'] / f[name + '_cpu_s']:5.1f}x of CPU)"
                        for name in ("capture", "game")
                    )
                    print(f"{label:17} {what}  {figures}   (load {os.getloadavg()[0]:.2f})")
        print(
            "x: sim seconds per wall second; of CPU: per second of the process's CPU time "
            "(less sensitive to other work on the machine)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
