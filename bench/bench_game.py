"""A robot-vs-robot game through deploy/run_all.sh; prints per-stage figures and its wall time.

    .venv/bin/python bench/bench_game.py [--movetime 0.05] [--max-plies 100] [--out DIR]
    .venv/bin/python bench/bench_game.py --report OLD/report.json   # figures of a past game
    .venv/bin/python bench/bench_game.py --pgn-in OLD/game.pgn      # the same moves again
    .venv/bin/python bench/bench_game.py --cell-file deploy/cells/paper.toml \
        --cell-file tests/data/staunton_overhead.toml --vision-pipeline learned

`--pgn-in` replays a game's moves (no engine: engine ms is 0), so that two trees, or two
settings, are compared on the very same plies and motions. Several `--cell-file`s: an engine
game on the first gives the moves, then each cell replays them (the same plies on every look),
so that a look's cost is read against the first's in the same run.

Per ply, p50 and p95 of every stage the report times: engine (solver_ms), plan round trip
(plan_ms), arm execution wall time and its sim time (motion_s), vision (move inference), the
whole ply, and the pipeline overhead: wall_s - solver_wait_ms - execute_wall_s (images, vision,
planning, bus, persistence). When the engine searched for a ply ahead, during the previous ply,
only the part of the search the ply still waited for (solver_wait_ms) is taken out, so the
overhead is the time the ply's wall spent outside the engine and the arm. `done ahead` is the
engine and planning time of a ply that ran before it began. Also the real-time factor of
execution (sim s per wall s) and the machine's load average before and after, since the two
cores are shared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from quantiles import percentile

ROOT = Path(__file__).resolve().parent.parent


def summarize(report: dict[str, Any]) -> None:
    """Print the per-stage p50/p95 table of a report.json."""
    plies = report["plies"]
    timing = [p["timing"] for p in plies]
    stages: dict[str, list[float]] = {
        "engine ms": [t["solver_ms"] for t in timing],
        "plan round trip ms": [t["plan_ms"] for t in timing],
        "plan compute ms": [t.get("plan_compute_ms", math.nan) for t in timing],
        "round trip-compute ms": [
            t["plan_ms"] - t.get("plan_compute_ms", math.nan) for t in timing
        ],
        "execution wall ms": [t.get("execute_wall_s", 0.0) * 1000 for t in timing],
        "motion (sim) s": [t["motion_s"] for t in timing],
        "vision ms": [t["vision_ms"] for t in timing],
        "images (2) ms": [t.get("image_ms", math.nan) for t in timing],
        "truth ms": [t.get("truth_ms", math.nan) for t in timing],
        "write-ahead ms": [t.get("persist_ms", math.nan) for t in timing],
        "engine waited ms": [t.get("solver_wait_ms", t["solver_ms"]) for t in timing],
        "done ahead ms": [t.get("ahead_ms", 0.0) for t in timing],
        "overhead ms": [
            (
                t["wall_s"]
                - t.get("solver_wait_ms", t["solver_ms"]) / 1000
                - t.get("execute_wall_s", 0.0)
            )
            * 1000
            for t in timing
        ],
        "ply wall ms": [t["wall_s"] * 1000 for t in timing],
    }
    print(
        f"game: {report['result']} ({report['termination']}) in {len(plies)} plies; "
        f"detection ok {sum(p['detection_ok'] for p in plies)}/{len(plies)}"
    )
    print(f"{'stage':22} {'p50':>9} {'p95':>9} {'sum':>9}")
    for name, values in stages.items():
        print(
            f"{name:22} {statistics.median(values):9.1f} {percentile(values, 0.95):9.1f} "
            f"{sum(values):9.1f}"
        )
    motion = sum(stages["motion (sim) s"])
    execute = sum(stages["execution wall ms"]) / 1000
    plies_s = sum(stages["ply wall ms"]) / 1000
    print(
        f"execution: {motion:.1f} s of sim motion in {execute:.1f} s wall = "
        f"{motion / max(execute, 1e-9):.1f}x real time; all plies {plies_s:.1f} s"
    )


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--movetime", type=float, default=0.05)
    parser.add_argument("--max-plies", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--bus",
        default="tcp/127.0.0.1:7491",
        help="Zenoh endpoint for this run (default %(default)s)",
    )
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="only print the figures of an existing report.json",
    )
    parser.add_argument(
        "--pgn-in",
        type=Path,
        default=None,
        help="play this PGN's moves instead of asking the engine",
    )
    parser.add_argument(
        "--cell-file",
        type=Path,
        action="append",
        default=None,
        help="the cell file of a game (repeat: one game each, the same moves)",
    )
    parser.add_argument("--vision-pipeline", default=None, help="run_all's --vision-pipeline")
    args = parser.parse_args()
    if args.report is not None:
        summarize(json.loads(args.report.read_text()))
        return 0
    root = args.out or Path(tempfile.mkdtemp(prefix="bench-game-"))
    pgn_in: Path | None = args.pgn_in
    if args.cell_file is not None and len(args.cell_file) > 1 and pgn_in is None:
        print(f"== the moves: an engine game on {args.cell_file[0]}")
        if _game(args, root / "moves", args.cell_file[0], None) is None:
            return 1
        pgn_in = (root / "moves" / "game.pgn").resolve()
    walls = []
    for i, cell in enumerate(args.cell_file or [None]):
        out = root if args.cell_file is None else root / f"game-{i}"
        print(f"== {cell or 'the default cell'}")
        wall = _game(args, out, cell, pgn_in)
        if wall is None:
            return 1
        walls.append((cell, wall))
    if len(walls) > 1:
        first = walls[0][1]
        for cell, wall in walls:
            print(f"{cell}: {wall:.1f} s wall, {wall / first:.2f}x the first's")
    return 0


def _game(
    args: argparse.Namespace, out: Path, cell: Path | None, pgn_in: Path | None
) -> float | None:
    """One game through run_all.sh; its figures printed, its wall time (None: it failed)."""
    load_before = os.getloadavg()
    started = time.perf_counter()
    extra = ["--pgn-in", str(pgn_in.resolve())] if pgn_in else []
    if cell is not None:
        extra += ["--cell-file", str(cell.resolve())]
    if args.vision_pipeline is not None:
        extra += ["--vision-pipeline", args.vision_pipeline]
    run = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--out",
            str(out),
            "--movetime",
            str(args.movetime),
            "--max-plies",
            str(args.max_plies),
            "--bus",
            args.bus,
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - started
    load_after = os.getloadavg()
    if run.returncode != 0:
        print(f"bench_game: run_all.sh failed ({run.returncode})", file=sys.stderr)
        return None
    summarize(json.loads((out / "report.json").read_text()))
    what = f"the moves of {pgn_in}" if pgn_in else f"--movetime {args.movetime}"
    print(
        f"wall time of run_all.sh (set-up, start, {args.max_plies} plies at most, {what}, "
        f"stop): {wall:.1f} s"
    )
    print(
        f"load average (1 min) before {load_before[0]:.2f}, after {load_after[0]:.2f} "
        f"(5 min {load_after[1]:.2f}) on {os.cpu_count()} cores; outputs in {out}"
    )
    return wall


if __name__ == "__main__":
    sys.exit(main())
