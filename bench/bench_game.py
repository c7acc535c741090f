"""A full robot-vs-robot game to game over, through deploy/run_all.sh; prints its figures.

    .venv/bin/python bench/bench_game.py [--movetime 0.05] [--max-plies 300] [--out DIR]

Wall time, sim (motion) time, and the pipeline overhead per ply — everything but engine thinking
and arm motion: wall_s - solver_ms - execute_wall_s (image, vision, planning, bus, persistence) —
as p50 and p95.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--movetime", type=float, default=0.05)
    parser.add_argument("--max-plies", type=int, default=300)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-game-"))
    started = time.perf_counter()
    run = subprocess.run(["bash", "deploy/run_all.sh", "--out", str(out), "--movetime",
                          str(args.movetime), "--max-plies", str(args.max_plies),
                          "--bus", "tcp/127.0.0.1:7491"], cwd=ROOT)
    wall = time.perf_counter() - started
    if run.returncode != 0:
        print(f"bench_game: run_all.sh failed ({run.returncode})", file=sys.stderr)
        return 1
    report = json.loads((out / "report.json").read_text())
    plies = report["plies"]
    sim_s = sum(p["timing"]["motion_s"] for p in plies)
    overhead = [p["timing"]["wall_s"] - p["timing"]["solver_ms"] / 1000.0
                - p["timing"].get("execute_wall_s", 0.0) for p in plies]
    print(f"game: {report['result']} ({report['termination']}) in {len(plies)} plies")
    print(f"wall time (run_all.sh, incl. start-up): {wall:.1f} s")
    print(f"sim time of arm motion: {sim_s:.1f} s  (x{sim_s / max(wall, 1e-9):.2f} of wall)")
    print(f"pipeline overhead per ply: p50 {statistics.median(overhead) * 1000:.0f} ms, "
          f"p95 {percentile(overhead, 0.95) * 1000:.0f} ms")
    vision = [p["timing"]["vision_ms"] for p in plies]
    plan = [p["timing"]["plan_ms"] for p in plies]
    print(f"vision ms per ply: p50 {statistics.median(vision):.0f}, p95 "
          f"{percentile(vision, 0.95):.0f}; plan ms: p50 {statistics.median(plan):.0f}, "
          f"p95 {percentile(plan, 0.95):.0f}")
    print(f"detection ok: {sum(p['detection_ok'] for p in plies)}/{len(plies)}; outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
