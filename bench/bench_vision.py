"""Vision figures (not a test): ms per image and per move inference at 250x250, and accuracy
over seeded random games with and without perturbations.

Run: MUJOCO_GL=egl python bench/bench_vision.py [--plies N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from vision_scenes import make_world, random_game_plies

from services.vision import calibration as calib
from services.vision.core import VisionCore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--plies", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    for perturbed in (False, True):
        world = make_world(perturbed, seed=args.seed)
        core = VisionCore()
        per_image: list[float] = []
        per_move: list[float] = []
        cal_ms: list[float] = []
        errors = desyncs = 0
        for ply in random_game_plies(world, seed=args.seed, plies=args.plies,
                                     max_offset_m=0.008 if perturbed else 0.0):
            t0 = time.perf_counter()
            core.board_image(ply.after)
            per_image.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            result = core.detect_move(ply.fen_before, ply.before, ply.after)
            per_move.append((time.perf_counter() - t0) * 1e3)
            if len(cal_ms) < 20:
                t0 = time.perf_counter()
                calib.calibrate(ply.after)
                cal_ms.append((time.perf_counter() - t0) * 1e3)
            if result.move_uci is None:
                desyncs += 1
            if result.move_uci != ply.move.uci():
                errors += 1
        label = "perturbed" if perturbed else "nominal  "
        print(f"{label}: {args.plies} plies, {errors} errors ({desyncs} desyncs); "
              f"calibrate {statistics.median(cal_ms):.1f} ms, image (check+warp+normalize) "
              f"{statistics.median(per_image):.1f} ms, move inference (2 images) "
              f"{statistics.median(per_move):.1f} ms median, "
              f"{sorted(per_move)[int(0.95 * len(per_move))]:.1f} ms p95")


if __name__ == "__main__":
    main()
