"""Vision's detect-move handler as a game calls it (not a test): per ply, from the request's two
Image messages to the reply, on a fresh service whose first ply learns the board, in game order
(each before-image is the last after-image), with the perturbed, noisy camera and changing light.

Same-run baseline: the handler of services/vision at git revision `--baseline` (default: the
last commit with the classic handler, which knew the sim's look; a revision without one runs
its learned service), on the very same request messages, timed in the same process right
after this tree's. The recording is off in both.

    MUJOCO_GL=egl .venv/bin/python bench/bench_vision_handler.py [--plies N] [--baseline REV]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_vision
import cv2
from quantiles import percentile

from schemas.messages import DetectMoveRequest
from services.common import cell as cellfile
from services.common import image_codec
from services.vision import adapter
from services.vision.learned_core import intrinsics_for_cell
from tests.vision_scenes import make_world, random_game_plies

BASELINE_REV = bench_vision.CLASSIC_REV
"""The last commit with the classic handler."""


def _service(module: Any) -> Any:
    """A fresh vision service of an adapter module: the classic one where it has it, else the
    learned one (told the paper cell's intrinsics)."""
    if hasattr(module, "VisionService"):
        return module.VisionService()
    return module.LearnedVisionService(intrinsics_for_cell(cellfile.load_cell()))


def play(service: Any, requests: list[tuple[DetectMoveRequest, str]]) -> dict[str, Any]:
    """Every request through one fresh service's handler: per-ply wall and CPU ms, misreads."""
    wall: list[float] = []
    cpu: list[float] = []
    wrong = 0
    for req, uci in requests:
        t0, c0 = time.perf_counter(), time.process_time()
        reply = service.detect_move(req, "bench")
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        wrong += reply.move_uci != uci
    close = getattr(service, "close", None)
    if close is not None:
        close()
    return {"wall": wall, "cpu": cpu, "wrong": wrong}


def line(label: str, r: dict[str, Any]) -> str:
    w, c = r["wall"][1:], r["cpu"][1:]
    return (
        f"{label:22s} first ply (learns) {r['wall'][0]:6.0f} ms; then p50 "
        f"{statistics.median(w):5.2f} ms (CPU {statistics.median(c):5.2f}), p95 "
        f"{percentile(w, 0.95):5.2f} ms, mean {statistics.mean(w):5.2f} ms; all plies "
        f"{sum(r['wall']) / 1e3:5.2f} s; {r['wrong']} misread"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--plies", type=int, default=200)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--baseline", default=BASELINE_REV, help="git revision ('' = none)")
    parser.add_argument(
        "--rounds", type=int, default=2, help="fresh services per tree, alternating"
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)  # as the vision service runs

    world = make_world(True, seed=args.seed)
    requests: list[tuple[DetectMoveRequest, str]] = []
    for ply in random_game_plies(world, seed=args.seed, plies=args.plies, max_offset_m=0.008):
        requests.append(
            (
                DetectMoveRequest(
                    fen_before=ply.fen_before,
                    image_before=image_codec.encode(ply.before, 1.0),
                    image_after=image_codec.encode(ply.after, 2.0),
                ),
                ply.move.uci(),
            )
        )
    world.close()
    base = bench_vision.baseline_module(args.baseline, "adapter") if args.baseline else None
    print(
        f"{len(requests)} plies of seeded random games, mono8 "
        f"{requests[0][0].image_after.width_px}x{requests[0][0].image_after.height_px}, "
        "perturbed camera, noise, changing light; recording off"
    )
    for rnd in range(args.rounds):
        print(line(f"this tree (round {rnd + 1})", play(_service(adapter), requests)))
        if base is not None:
            print(line(f"{args.baseline} (round {rnd + 1})", play(_service(base), requests)))


if __name__ == "__main__":
    main()
