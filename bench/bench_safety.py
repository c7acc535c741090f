"""Safety figures (issue 23, not a test): spectator intrusions during robot motion with the
workspace monitor on, and the same with it off as the baseline, in one run; the early mover
(the human reaches for their move while the robot finishes its own), on and off; and what the
monitor costs when nothing intrudes.

    .venv/bin/python bench/bench_safety.py [--intrusions 200] [--early-plies 40]
        [--bus tcp/127.0.0.1:7493]

The early-mover games: the human (white, its moves typed) and the robot (black) play a seeded
random game that takes what it can half the time (so that captured pieces go to the tray),
`--human-early 1`: in every robot ply the human's hand reaches toward the robot's destination
square while the arm carries a captured piece to the tray or goes home.

Each configuration is a robot-vs-robot game through deploy/run_all.sh with the same seed and
a fixed engine depth-like budget: `--intrusions 1` sends a hand toward the destination
square of every robot trajectory at a random moment of its motion, so N intrusions are N
plies (a ply's capture adds a second trajectory only when the arm makes two; one reach a
ply). From report.json:

- contacts: physics steps of robot plies in which MuJoCo's contact list holds a hand-arm
  contact (a human's own moves are counted apart: their hand meets an arm at rest);
- least hand-arm distance per reach: minimum and p5 (MuJoCo's geom distance, capped 0.5 m);
- halts and slows: the monitor's controlled stops, and its slow-downs for a hand seen beyond
  the protective separation of the moving arms' path (speed and separation monitoring);
- halt latency: from the monitor frame that called the halt to the arms standing, p50/p95;
- pieces dropped: plies with a fault row other than a re-centring (the board did not show the
  move: a piece fell off the magnet or stands between squares, re-placed or resynchronised);
  re-centred: the conductor's re-centrings of pieces vision saw over 4 mm off their square's
  centre (the magnet's release scatter, 1.5 mm sigma, and an offset a piece was picked at add
  up over its moves; with the monitor on, a halt's brake slides a carried piece a millimetre
  or so too), counted apart, as off > 5 mm: plies with a piece (a tray's included) ending more
  than 5 mm from its target after the ply's repairs;
- plies read right: vision's move detection read the executed move;
- sim speed: sim seconds of motion per wall second of execution (the monitor's cost), with
  the monitor on and off in games without intrusions (monitor off: today's speed);
- frame cost: in process, before the games, one monitor frame (depth render, the arms' mask,
  the scene check) with the cell's own monitor sensor and with the old view (the vision
  camera's, 64x64) in the same run, median over `--cost-frames` frames each.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

from quantiles import percentile  # noqa: E402

from services.conductor.persistence import RECENTRED_MARK  # noqa: E402


def random_game(plies: int, seed: int) -> tuple[str, str]:
    """A seeded random game that captures half the time it can: its PGN (the robot's moves)
    and white's moves typed, one a line (the human's)."""
    import chess

    rng = random.Random(seed)
    board = chess.Board()
    sans: list[str] = []
    while len(sans) < plies:
        moves = list(board.legal_moves)
        captures = [m for m in moves if board.is_capture(m)]
        move = rng.choice(captures if captures and rng.random() < 0.5 else moves)
        after = board.copy()
        after.push(move)
        if after.is_game_over():
            continue
        sans.append(board.san(move))
        board.push(move)
    pgn = " ".join(f"{i // 2 + 1}. {s}" if i % 2 == 0 else s for i, s in enumerate(sans))
    return pgn + " *\n", "".join(f"{s}\n" for s in sans[0::2])


START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"


def frame_cost(cell: Any, frames: int) -> dict[str, float]:
    """Median ms per monitor frame part (render, mask, check) for this cell's sensor, the
    arms moving through e2e4 (in process: the sim's own WorkspaceSafety)."""
    import chess

    from services.planner.actions import parse_position, plan_actions, standing_pieces
    from services.planner.config import PlannerConfig
    from services.planner.core import build_plan
    from services.sim.monitor import SceneWatch, capsule_mask
    from services.sim.safety import WorkspaceSafety, arm_capsules
    from services.sim.world import SimConfig, World

    planner = PlannerConfig()
    board, _, facts = parse_position(chess.STARTING_FEN, "e2e4")
    actions = plan_actions(board, facts, discard_slot=0, reserve_piece=None, config=planner)
    traj = build_plan(actions, "w", standing_pieces(board, "w", 0), planner).trajectory
    world = World(SimConfig(cell=cell))
    world.reset(START_FEN)
    safety = WorkspaceSafety(world, monitor_on=False)
    watch = SceneWatch(safety.config, safety.pinhole)
    parts: dict[str, list[float]] = {"render": [], "mask": [], "check": []}
    world.start_trajectory(traj)
    step = max(1, int(traj.points[-1].t_s / frames / world.model.opt.timestep))
    for _ in range(frames):
        world.step(step)
        t0 = time.perf_counter()
        depth = safety._depth()
        t1 = time.perf_counter()
        mask = capsule_mask(depth.shape, arm_capsules(world, safety.cam, 1.5))
        t2 = time.perf_counter()
        watch.check(depth, mask)
        t3 = time.perf_counter()
        for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2), strict=True):
            parts[k].append(v * 1000)
    safety.close()
    out = {k: statistics.median(v) for k, v in parts.items()}
    out["frame"] = sum(out.values())
    return out


def show_frame_cost(frames: int) -> None:
    """The monitor's per-frame cost, its own sensor against the old narrow view."""
    import dataclasses
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.common import cell as cellfile

    paper = cellfile.PAPER_CELL
    narrow = dataclasses.replace(
        paper,
        monitor=cellfile.MonitorSpec(fovy_deg=cellfile.PAPER_FOVY_DEG, width_px=64, height_px=64),
    )
    m = paper.monitor
    for name, cell in (
        (f"own sensor {m.width_px}x{m.height_px} {m.fovy_deg:g} deg", paper),
        ("old view (vision camera) 64x64", narrow),
    ):
        f = frame_cost(cell, frames)
        print(
            f"frame cost, {name:34s} render {f['render']:.2f} ms  mask {f['mask']:.2f} ms  "
            f"check {f['check']:.2f} ms  frame {f['frame']:.2f} ms"
        )


def play(
    out: Path, plies: int, bus: str, seed: int, extra: list[str], typed: str | None = None
) -> tuple[dict[str, Any], float]:
    """One game (`typed`: a human side's moves on its standard input); its report and its
    wall time."""
    started = time.perf_counter()
    run = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--out",
            str(out),
            "--max-plies",
            str(plies),
            "--seed",
            str(seed),
            "--movetime",
            "0.05",
            "--bus",
            bus,
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        input=typed,
        text=True,
    )
    wall = time.perf_counter() - started
    report = json.loads((out / "report.json").read_text())
    if run.returncode != 0:
        print(
            f"bench_safety: run_all.sh {' '.join(extra)} exited {run.returncode} after "
            f"{len(report['plies'])} plies: {report.get('termination_text')}",
            file=sys.stderr,
        )
    return report, wall


def figures(report: dict[str, Any]) -> dict[str, Any]:
    """The bench's figures of one game."""
    plies = report["plies"]
    rows = [p["safety"] for p in plies if p.get("safety")]
    least = [d for r in rows for d in r["reach_least_m"]]
    stops = [e["latency_s"] for r in rows for e in r["events"] if e["kind"] == "stopped"]
    dropped = sum(1 for p in plies if any(RECENTRED_MARK not in f for f in p["faults"]))
    recentred = sum(1 for p in plies for f in p["faults"] if RECENTRED_MARK in f)
    off = sum(1 for p in plies if any(v > 5.0 for v in p["placement_error_mm"].values()))
    motion = sum(p["timing"]["motion_s"] for p in plies)
    execute = sum(p["timing"]["execute_wall_s"] for p in plies)
    return {
        "plies": len(plies),
        "reaches": len(least),
        "intrusions_seen": sum(e["kind"] == "intrusion" for r in rows for e in r["events"]),
        "halts": sum(e["kind"] == "halt" for r in rows for e in r["events"]),
        "slows": sum(e["kind"] == "slow" for r in rows for e in r["events"]),
        "contacts": sum(
            p["safety"]["hand_contacts"] for p in plies if p.get("safety") and p["actor"] == "robot"
        ),
        "human_ply_contacts": sum(
            p["safety"]["hand_contacts"] for p in plies if p.get("safety") and p["actor"] == "human"
        ),
        "reaches_touching": sum(1 for d in least if d <= 0.0),
        "least_min_mm": min(least) * 1000 if least else None,
        "least_p5_mm": percentile(least, 0.05) * 1000 if least else None,
        "halt_p50_ms": percentile(stops, 0.5) * 1000 if stops else None,
        "halt_p95_ms": percentile(stops, 0.95) * 1000 if stops else None,
        "dropped": dropped,
        "recentred": recentred,
        "off_5mm": off,
        "read_right": sum(1 for p in plies if p["detection_ok"]),
        "sim_speed": motion / execute if execute else None,
        "execute_wall_s": execute,
        "frames": sum(r["monitor_frames"] for r in rows),
    }


def show(name: str, f: dict[str, Any], wall: float) -> None:
    def num(v: float | None, unit: str) -> str:
        return "n/a" if v is None else f"{v:.1f}{unit}"

    print(
        f"{name:34s} plies {f['plies']:4d}  reaches {f['reaches']:4d}  seen "
        f"{f['intrusions_seen']:4d}  halts {f['halts']:4d}  slows {f['slows']:4d}  "
        f"contacts {f['contacts']:5d} "
        f"({f['reaches_touching']} reaches)  least min {num(f['least_min_mm'], ' mm')} "
        f"p5 {num(f['least_p5_mm'], ' mm')}  halt p50 {num(f['halt_p50_ms'], ' ms')} "
        f"p95 {num(f['halt_p95_ms'], ' ms')}  dropped {f['dropped']}  re-centred "
        f"{f['recentred']}  off > 5 mm {f['off_5mm']}  read right "
        f"{f['read_right']}/{f['plies']}  sim speed {num(f['sim_speed'], 'x')}  "
        f"frames {f['frames']}  wall {wall:.0f} s"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--intrusions",
        type=int,
        default=200,
        help="intrusions (robot plies) per configuration (default 200)",
    )
    parser.add_argument(
        "--cost-plies",
        type=int,
        default=40,
        help="plies of each game without intrusions (the monitor's cost)",
    )
    parser.add_argument(
        "--early-plies",
        type=int,
        default=40,
        help="plies of each early-mover game (half of them the robot's)",
    )
    parser.add_argument(
        "--cost-frames",
        type=int,
        default=200,
        help="monitor frames timed in process for the frame cost (0: none)",
    )
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--bus", default="tcp/127.0.0.1:7493")
    args = parser.parse_args()
    if args.cost_frames > 0:
        show_frame_cost(args.cost_frames)
    configs = [
        (
            "intrusions, monitor on",
            args.intrusions,
            ["--intrusions", "1", "--safety-monitor", "on"],
        ),
        (
            "intrusions, monitor off (baseline)",
            args.intrusions,
            ["--intrusions", "1", "--safety-monitor", "off"],
        ),
        ("no intrusions, monitor on", args.cost_plies, ["--safety-monitor", "on"]),
        ("no intrusions, monitor off", args.cost_plies, ["--safety-monitor", "off"]),
    ]
    pgn, typed = random_game(args.early_plies, args.seed)
    early = ["--white", "human", "--human-early", "1"]
    results: list[tuple[str, dict[str, Any], float]] = []
    with tempfile.TemporaryDirectory(prefix="bench_safety_") as tmp:
        (Path(tmp) / "early.pgn").write_text(pgn)
        early += ["--pgn-in", str(Path(tmp) / "early.pgn")]
        configs += [
            ("early mover, monitor on", args.early_plies, [*early, "--safety-monitor", "on"]),
            (
                "early mover, monitor off (baseline)",
                args.early_plies,
                [*early, "--safety-monitor", "off"],
            ),
        ]
        for i, (name, plies, extra) in enumerate(configs):
            report, wall = play(
                Path(tmp) / f"game{i}",
                plies,
                args.bus,
                args.seed,
                extra,
                typed if "--human-early" in extra else None,
            )
            results.append((name, figures(report), wall))
            show(name, results[-1][1], wall)
    on, off = results[0][1], results[1][1]
    print()
    print(
        f"targets with the monitor on: contacts 0 (got {on['contacts']}), least distance >= "
        f"30 mm (got {on['least_min_mm']:.1f} mm), 0 dropped (got {on['dropped']}), every "
        f"ply read right ({on['read_right']}/{on['plies']})"
        if on["least_min_mm"] is not None
        else "no reach came with the monitor on"
    )
    print(
        f"baseline live (monitor off has contacts > 0): {off['contacts'] > 0} "
        f"({off['contacts']} contact steps in {off['reaches_touching']} reaches)"
    )
    early_on, early_off = results[4][1], results[5][1]
    print(
        f"early mover: monitor on {early_on['contacts']} contact steps in robot plies "
        f"({early_on['human_ply_contacts']} in the human's own moves), least "
        f"{early_on['least_min_mm']} mm, {early_on['halts']} halts in {early_on['reaches']} "
        f"reaches; off {early_off['contacts']} contact steps, least "
        f"{early_off['least_min_mm']} mm; plies read right {early_on['read_right']}/"
        f"{early_on['plies']} on, {early_off['read_right']}/{early_off['plies']} off"
    )
    cost_on, cost_off = results[2][1], results[3][1]
    if cost_on["sim_speed"] and cost_off["sim_speed"]:
        print(
            f"monitor cost: sim speed {cost_on['sim_speed']:.1f}x with it on, "
            f"{cost_off['sim_speed']:.1f}x off "
            f"({statistics.fmean([cost_on['frames'] / max(cost_on['plies'], 1)]):.0f} "
            f"frames a ply)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
