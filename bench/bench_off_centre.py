"""The learned vision's off-centre offsets (services/vision/off_centre.py) against the sim's
truth (not a test): seeded random games on a cell file, every piece put down up to 8 mm off its
square's centre, each ply's after-image read whole (read_board) and the moved pieces read as a
detected move leaves them. Prints the error's p50/p95 (mm), how often a piece more than 4 mm
off (the conductor's re-centring threshold) is reported more than 4 mm off, and how often one
less than 4 mm off is (a false re-centring costs a motion); then the same per colour, with
how many of its pieces were measured at all (a piece whose measure cannot see it is left
out). Same-run baseline: saying zero.

Run: MUJOCO_GL=egl python bench/bench_off_centre.py [--cell-file FILE] [--plies N] [--seed S]
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import chess
import numpy as np
from quantiles import percentile

from services.common import cell as cellfile
from services.vision.learned import LearnedVision
from tests.vision_cellfiles import cell_world, intrinsics
from tests.vision_scenes import Scene, reserve_ok

THRESHOLD_MM = 4.0
WORST = 0.0
"""Print each piece measured farther off than this (mm; --worst)."""
Pair = tuple[np.ndarray, np.ndarray]
"""(true, measured) offset in mm."""
Pairs = dict[bool, list[Pair]]
"""Colour -> its pieces' pairs."""


def truth_mm(scene: Scene, square: int) -> np.ndarray:
    """The sim's offset (mm, board frame) of the piece on a square."""
    name = scene.names[chess.square_name(square)]
    pose = scene.world.piece_pose(name)
    cx, cy = scene.world.geo.square_center(chess.square_name(square))
    offset_mm: np.ndarray = np.array([pose.x_m - cx, pose.y_m - cy]) * 1e3
    return offset_mm


def measure(
    cell: cellfile.Cell, plies: int, seed: int, start_off: bool
) -> tuple[Pairs, Pairs, list[int], float]:
    """Per colour, (true, measured) mm pairs of every piece of each full read and of each
    move's moved pieces; per colour, how many pieces the full reads held (measured or not,
    index 1 white); and the mean ms of one full read's offsets."""
    world = cell_world(cell, seed)
    rng = random.Random(seed)
    scene = Scene(world, rng, 0.008 if start_off else 0.0)
    board = chess.Board()
    scene.reset(board.fen())
    vision = LearnedVision(intrinsics(cell))
    vision.learn(world.render(), board.fen())
    scene.max_offset_m = 0.008
    full: Pairs = {chess.WHITE: [], chess.BLACK: []}
    moved: Pairs = {chess.WHITE: [], chess.BLACK: []}
    held = [0, 0]
    ms: list[float] = []
    for _ in range(plies):
        moves = [m for m in board.legal_moves if reserve_ok(board, m)]
        if board.is_game_over() or not moves or board.ply() > 120:
            break
        move = rng.choice(moves)
        scene.play(board, move)
        board.push(move)
        image = world.render()
        seen = vision.read_board(image)
        t = time.perf_counter()
        got = vision.off_centre(image, seen)
        ms.append((time.perf_counter() - t) * 1e3)
        for s, p in board.piece_map().items():
            held[p.color] += 1
            if s in got and seen.get(s, p).color == p.color:
                pair = (truth_mm(scene, s), np.array(got[s]) * 1e3)
                full[p.color].append(pair)
                if WORST and np.hypot(*(pair[0] - pair[1])) > WORST:
                    print(
                        f"  seed {seed} ply {board.ply()} {chess.square_name(s)} {p.symbol()}: "
                        f"true {pair[0].round(1)} measured {pair[1].round(1)} mm"
                    )
                if s == move.to_square:
                    moved[p.color].append(pair)
    return full, moved, held, float(np.mean(ms)) if ms else 0.0


def report(what: str, pairs: list[Pair]) -> None:
    """The error figures of (true, measured) pairs, and the zero baseline's."""
    if not pairs:
        print(f"{what}: nothing measured")
        return
    for name, pick in (("measured", 1), ("zero baseline", None)):
        err = [float(np.hypot(*(t - (m if pick else 0 * t)))) for t, m in pairs]
        far = [(t, m) for t, m in pairs if np.hypot(*t) > THRESHOLD_MM]
        near = [(t, m) for t, m in pairs if np.hypot(*t) <= THRESHOLD_MM]
        hit = sum(np.hypot(*m) > THRESHOLD_MM for _, m in far) if pick else 0
        false = sum(np.hypot(*m) > THRESHOLD_MM for _, m in near) if pick else 0
        print(
            f"{what} [{name}]: n={len(pairs)} error p50 {percentile(err, 0.5):.2f} mm, "
            f"p95 {percentile(err, 0.95):.2f} mm, max {max(err):.2f} mm; "
            f">4 mm off reported >4 mm: {hit}/{len(far)}; "
            f"<=4 mm off reported >4 mm: {false}/{len(near)}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cell-file", default="deploy/cells/paper.toml")
    parser.add_argument("--plies", type=int, default=40, help="plies a game")
    parser.add_argument("--games", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--start-off",
        action="store_true",
        help="the learning image's pieces off centre too (a set-up leaves them centred)",
    )
    parser.add_argument("--worst", type=float, default=0.0, help="print errors above (mm)")
    args = parser.parse_args()
    global WORST
    WORST = args.worst
    cell = cellfile.load_cell(args.cell_file)
    full: Pairs = {chess.WHITE: [], chess.BLACK: []}
    moved: Pairs = {chess.WHITE: [], chess.BLACK: []}
    held = [0, 0]
    ms = []
    for g in range(args.games):
        f, m, h, t = measure(cell, args.plies, args.seed + g, args.start_off)
        for c in (chess.WHITE, chess.BLACK):
            full[c] += f[c]
            moved[c] += m[c]
            held[c] += h[c]
        ms.append(t)
    print(
        f"cell {cell.name}: {args.games} games x {args.plies} plies; offsets of a full read "
        f"{np.mean(ms):.1f} ms"
    )
    report("full reads", full[chess.WHITE] + full[chess.BLACK])
    report("moved pieces", moved[chess.WHITE] + moved[chess.BLACK])
    for c, name in ((chess.WHITE, "white"), (chess.BLACK, "black")):
        print(f"{name}: {len(full[c])} of {held[c]} pieces of the full reads measured")
        report(f"  {name} full reads", full[c])
        report(f"  {name} moved pieces", moved[c])


if __name__ == "__main__":
    main()
