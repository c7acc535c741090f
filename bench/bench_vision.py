"""Vision figures (not a test): the vision that learns the board (services/vision/learned.py),
told only the camera's intrinsics and the square size; move inference and full-board read
times, misreads and the confidence and margin per kind of move, on sim renders with noise and
light change, pieces up to 8 mm off centre at any turn.

The plies: seeded random games, plus every promotion piece on every promotion square (pushes and
captures, corners too), both castlings for both colours and en passant for both colours, each in
random surroundings. Every ply is read from its two images alone; a misread is any ply whose read
move is not the move played (a refusal counts too).

Cell files (issue 22 item 5, the default: deploy/cells/paper.toml): `--cell-file FILE
[--randomize N --seed S]` renders through the sim's real World built from the cell file
(tests/vision_cellfiles.py; `shipped`: paper.toml and tournament.toml), or through N seeded
variations of it (colours, texture and its seed, lights with a single low lamp and dark boards
in dark frames among them, the camera turned 10 degrees, moved 5 cm, the image turned any
angle). `--plies` (2,000) plies a cell: the special moves (`--per-kind` surroundings each),
random-game plies for the rest; then `--boards` full-board reads of random positions.

The tests' run-time cells: `--cell overhead|oblique` (the sim's 250x250 gray overhead camera; a
640x480 RGB camera 40 degrees off vertical beside the h-file) or `--randomize N` alone (N cells
drawn from --seed about those two cameras).

Same-run baselines: `--learned-baseline REV` (the learned vision at git revision REV on the same
images), and on the paper's look the classic core, the vision that knew the sim's look by heart,
as it was at CLASSIC_REV (read from git: it left services/vision).

Run: MUJOCO_GL=egl python bench/bench_vision.py [--cell-file FILE] [--plies N] [--per-kind N]
"""

from __future__ import annotations

import argparse
import importlib
import random
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import chess
import cv2
import numpy as np

from services.common import cell as cellfile
from services.sim.look import STAUNTON_LOOK
from services.sim.world import World
from services.vision.learned import LearnedVision
from services.vision.learned_core import intrinsics_for_cell
from tests.vision_cellfiles import SHIPPED, cell_world, random_cells
from tests.vision_cells import OBLIQUE, OVERHEAD, CellLook, CellWorld, random_look
from tests.vision_scenes import Scene, random_game_plies, reserve_ok, special_cases

ROOT = Path(__file__).resolve().parent.parent
CLASSIC_REV = "5d4b726"
"""The last commit whose services/vision held the classic core, the vision that knew the sim's
look by heart: the same-run baseline where a cell has the paper's look (read from git, as
`--learned-baseline` is; the core itself left services/vision, issue 22 item 1)."""


def baseline_core(rev: str) -> Any | None:
    """A VisionCore of services/vision at git revision `rev`; None when it is not there."""
    module = baseline_module(rev, "core")
    return None if module is None else module.VisionCore()


def baseline_module(rev: str, module: str) -> ModuleType | None:
    """Module `module` of services/vision at git revision `rev`, imported from a temporary copy
    under a package name of its own (two revisions, the learned baseline and the classic
    core, are read side by side); None (with a note) when the revision is not there."""
    tmp = Path(tempfile.mkdtemp(prefix="vision_base_"))
    name_of_pkg = "vision_base_" + "".join(c if c.isalnum() else "_" for c in rev)
    pkg = tmp / name_of_pkg
    pkg.mkdir()
    try:
        names = subprocess.run(
            ["git", "-C", str(ROOT), "ls-tree", "--name-only", rev, "services/vision/"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.split()
        for name in names:
            text = subprocess.run(
                ["git", "-C", str(ROOT), "show", f"{rev}:{name}"],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            (pkg / Path(name).name).write_text(text.replace("services.vision", name_of_pkg))
    except subprocess.CalledProcessError as exc:
        print(f"baseline: revision {rev} not readable ({exc.stderr.strip()}); no baseline")
        return None
    sys.path.insert(0, str(tmp))
    return importlib.import_module(f"{name_of_pkg}.{module}")


def kind_of(board: chess.Board, move: chess.Move) -> str:
    """quiet, capture, castling, en passant or promotion <piece>."""
    if move.promotion:
        return "promotion " + chess.piece_symbol(move.promotion)
    if board.is_castling(move):
        return "castling"
    if board.is_en_passant(move):
        return "en passant"
    return "capture" if board.is_capture(move) else "quiet"


def pct(values: list[float], q: float) -> float:
    """The q-quantile (nearest rank) of a non-empty list."""
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--random-plies",
        type=int,
        default=None,
        help="random-game plies (--cell/--randomize alone: default 1200; else see --plies)",
    )
    parser.add_argument(
        "--per-kind",
        type=int,
        default=4,
        help="random surroundings per special move (promotions: x16 squares "
        "x4 pieces x push/captures)",
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--boards", type=int, default=10, help="full-board reads")
    parser.add_argument(
        "--cell", choices=("overhead", "oblique"), help="learned vision on this cell"
    )
    parser.add_argument(
        "--look",
        choices=("shapes", "staunton"),
        default="shapes",
        help="with --cell: the sim's piece set and board (staunton: "
        "services/sim/look.py STAUNTON_LOOK, wood board, baked shadows)",
    )
    parser.add_argument(
        "--randomize",
        type=int,
        default=0,
        metavar="N",
        help="learned vision on N random cells (with --cell-file: N variations "
        "of that cell file; alone: of the tests' run-time cells)",
    )
    parser.add_argument(
        "--cell-file",
        metavar="FILE",
        action="append",
        help="learned vision on the sim's World built from this cell file "
        "(repeat for several; 'shipped': deploy/cells/paper.toml and "
        "tournament.toml)",
    )
    parser.add_argument(
        "--plies",
        type=int,
        default=2000,
        help="with --cell-file: plies a cell, the special moves first, random-"
        "game plies for the rest (--random-plies overrides the rest)",
    )
    parser.add_argument(
        "--noise-std",
        type=float,
        default=None,
        help="with --cell-file: sensor noise (default: the cell file's)",
    )
    parser.add_argument(
        "--lighting-jitter",
        type=float,
        default=None,
        help="with --cell-file: light change a frame (default: the cell file's)",
    )
    parser.add_argument(
        "--learned-baseline",
        default="",
        metavar="REV",
        help="with --cell-file: also read the plies and the full boards "
        "with services/vision as at REV, on the same images",
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)  # as the vision service runs
    if args.cell_file:
        cellfile_main(args)
        return
    if args.cell or args.randomize:
        if args.random_plies is None:
            args.random_plies = 1200
        learned_main(args)
        return

    args.cell_file = [str(ROOT / "deploy/cells/paper.toml")]
    cellfile_main(args)


def cell_plies(
    world: World,
    render: Callable[[], np.ndarray],
    rng: random.Random,
    n_random: int,
    per_kind: int,
    seed: int,
) -> list[tuple[str, str, Any, Any]]:
    """(fen, uci, before, after): seeded random games (restarting at their end), then the
    special moves in random surroundings."""
    out: list[tuple[str, str, Any, Any]] = [
        (p.fen_before, p.move.uci(), p.before, p.after)
        for p in random_game_plies(
            world, seed=seed, plies=n_random, max_offset_m=0.008, rng=rng, render=render
        )
    ]
    scene = Scene(world, rng, 0.008)
    for _kind, fen, uci in special_cases(seed, per_kind):
        scene.reset(fen)
        before = render()
        scene.play(chess.Board(fen), chess.Move.from_uci(uci))
        out.append((fen, uci, before, render()))
    return out


def learned_main(args: argparse.Namespace) -> None:
    """Figures of the learned vision on fixed or random cells."""
    rng = random.Random(args.seed)
    cells: list[tuple[str, CellLook]] = []
    if args.randomize:
        for i in range(args.randomize):
            base = OVERHEAD if i % 2 == 0 else OBLIQUE
            cells.append(
                (
                    f"random {i} about {'overhead' if i % 2 == 0 else 'oblique'}",
                    random_look(rng, base),
                )
            )
    else:
        base = OVERHEAD if args.cell == "overhead" else OBLIQUE
        staunton = STAUNTON_LOOK if args.look == "staunton" else None
        cells.append(
            (
                args.cell + (" staunton" if staunton else ""),
                CellLook(
                    **{**base.__dict__, "noise_std": 3.0, "lighting_jitter": 0.1, "scene": staunton}
                ),
            )
        )
    total_bad = total = 0
    all_ms: dict[str, list[float]] = defaultdict(list)
    for name, look in cells:
        cw = CellWorld(look, seed=args.seed)
        plies = cell_plies(cw.world, cw.render, rng, args.random_plies, args.per_kind, args.seed)
        vision = LearnedVision(cw.intrinsics())
        scene = Scene(cw.world, rng, 0.008)
        scene.reset(chess.STARTING_FEN)
        t0 = time.perf_counter()
        try:
            vision.learn(cw.render(), chess.STARTING_FEN)
        except Exception as exc:  # a figure, not a test: say why and go on
            print(f"{name}: not learned: {exc}")
            total_bad += len(plies)
            total += len(plies)
            cw.close()
            continue
        learn_ms = (time.perf_counter() - t0) * 1e3
        conf: dict[str, list[float]] = defaultdict(list)
        margin: dict[str, list[float]] = defaultdict(list)
        misread: dict[str, int] = defaultdict(int)
        refused = 0
        examples: list[str] = []
        ms: list[float] = []
        size = f"{look.width_px}x{look.height_px} {'RGB' if look.rgb else 'gray'}"
        for fen, uci, before, after in plies:
            t0 = time.perf_counter()
            r = vision.detect_move(fen, before, after)
            ms.append((time.perf_counter() - t0) * 1e3)
            kind = kind_of(chess.Board(fen), chess.Move.from_uci(uci))
            if r.move_uci != uci:
                misread[kind] += 1
                refused += r.move_uci is None
                if len(examples) < 5:
                    examples.append(f"{fen} {uci}: read {r.move_uci} ({r.reason})")
            else:
                conf[kind].append(r.confidence)
                margin[kind].append(r.margin)
        all_ms[size] += ms
        reads, read_ms, squares_wrong = 0, [], 0
        exact = 0
        for fen, uci, _b, after in plies[: args.boards]:
            board = chess.Board(fen)
            board.push_uci(uci)
            t0 = time.perf_counter()
            seen = vision.read_board(after)
            read_ms.append((time.perf_counter() - t0) * 1e3)
            want = board.piece_map()
            bad = sum(seen.get(s) != want.get(s) for s in chess.SQUARES)
            squares_wrong += bad
            exact += bad == 0
            reads += 1
        bad_n = sum(misread.values())
        total_bad += bad_n
        total += len(plies)
        print(
            f"{name} ({size}, lamp {'yes' if look.lamp_m else 'no'}): {len(plies)} plies, "
            f"{bad_n} misread ({refused} of them refused as desync, "
            f"{bad_n - refused} wrong moves), learn {learn_ms:.0f} ms, move p50 "
            f"{statistics.median(ms):.1f} ms; full-board {exact}/{reads} exact, "
            f"{100 * (1 - squares_wrong / max(64 * reads, 1)):.2f} % squares, p50 "
            f"{statistics.median(read_ms) if read_ms else 0:.0f} ms"
        )
        for e in examples:
            print("    " + e)
        for kind in sorted(set(conf) | set(misread)):
            c, mg = conf.get(kind, []), margin.get(kind, [])
            if c:
                print(
                    f"    {kind:12s} {len(c) + misread.get(kind, 0):5d} plies "
                    f"{misread.get(kind, 0):3d} misread  conf p5 {pct(c, 0.05):.3f} p50 "
                    f"{statistics.median(c):.3f}  margin p5 {pct(mg, 0.05):.3f} p50 "
                    f"{statistics.median(mg):.3f}"
                )
        old = (
            baseline_core(CLASSIC_REV)
            if args.cell == "overhead" and not args.randomize and look.scene is None
            else None
        )
        if old is not None:
            wrong, old_ms = 0, []
            for fen, uci, before, after in plies:
                t0 = time.perf_counter()
                wrong += old.detect_move(fen, before, after).move_uci != uci
                old_ms.append((time.perf_counter() - t0) * 1e3)
            print(
                f"  same-run baseline (the classic core at {CLASSIC_REV}, the sim's look): "
                f"{wrong} misread, move p50 {statistics.median(old_ms):.1f} ms"
            )
        cw.close()
    print(
        f"all cells: {total_bad} misread of {total} plies; move p50 "
        + ", ".join(f"{k} {statistics.median(v):.1f} ms" for k, v in all_ms.items())
    )


# --- cell files: the sim's real World ----------------------------------------------------------


@dataclass
class Reads:
    """One reader's figures on one cell's plies."""

    conf: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    margin: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    misread: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    refused: int = 0
    examples: list[str] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)

    @property
    def bad(self) -> int:
        return sum(self.misread.values())


def read_plies(reader: Any, plies: list[tuple[str, str, Any, Any]]) -> Reads:
    """Every ply read from its two images by `reader` (detect_move(fen, before, after))."""
    out = Reads()
    for fen, uci, before, after in plies:
        t0 = time.perf_counter()
        r = reader.detect_move(fen, before, after)
        out.ms.append((time.perf_counter() - t0) * 1e3)
        kind = kind_of(chess.Board(fen), chess.Move.from_uci(uci))
        if r.move_uci != uci:
            out.misread[kind] += 1
            out.refused += r.move_uci is None
            if r.move_uci is not None or out.refused <= 5:  # every wrong move, 5 refusals
                out.examples.append(f"{fen} {uci}: read {r.move_uci} ({r.reason})")
        else:
            out.conf[kind].append(r.confidence)
            out.margin[kind].append(getattr(r, "margin", 1.0 - r.confidence))
    return out


def print_reads(label: str, r: Reads) -> None:
    if not r.ms:
        return
    print(
        f"  {label}: {r.bad} misread of {len(r.ms)} ({r.refused} refused as desync, "
        f"{r.bad - r.refused} wrong moves), move p50 {statistics.median(r.ms):.1f} ms, "
        f"p95 {pct(r.ms, 0.95):.1f} ms"
    )
    for e in r.examples:
        print("      " + e)
    for kind in sorted(set(r.conf) | set(r.misread)):
        c, mg = r.conf.get(kind, []), r.margin.get(kind, [])
        line = (
            f"    {kind:12s} {len(c) + r.misread.get(kind, 0):5d} plies "
            f"{r.misread.get(kind, 0):4d} misread"
        )
        if c:
            line += (
                f"  conf p5 {pct(c, 0.05):.3f} p50 {statistics.median(c):.3f}  margin p5 "
                f"{pct(mg, 0.05):.3f} p50 {statistics.median(mg):.3f}"
            )
        print(line)


def random_positions(n: int, seed: int) -> list[str]:
    """Positions of seeded random games, 6 to 120 plies in (promotions and all)."""
    rng = random.Random(seed)
    out: list[str] = []
    while len(out) < n:
        board = chess.Board()
        for _ in range(rng.randint(6, 120)):
            moves = [m for m in board.legal_moves if reserve_ok(board, m)]
            if not moves:
                break
            board.push(rng.choice(moves))
        out.append(board.fen())
    return out


def read_boards(
    readers: dict[str, Any],
    world: World,
    render: Callable[[], np.ndarray],
    fens: list[str],
    seed: int,
) -> None:
    """Full-board reads of random positions (pieces off centre, turned), every reader on the
    same images: squares right, boards exact, time."""
    if not fens:
        return
    scene = Scene(world, random.Random(seed), 0.008)
    wrong = {k: 0 for k in readers}
    exact = {k: 0 for k in readers}
    ms: dict[str, list[float]] = {k: [] for k in readers}
    examples: dict[str, list[str]] = {k: [] for k in readers}
    for fen in fens:
        scene.reset(fen)
        image = render()
        want = chess.Board(fen).piece_map()
        for label, reader in readers.items():
            t0 = time.perf_counter()
            try:
                seen = reader.read_board(image)
            except Exception as exc:  # a figure, not a test: a crash reads no square right
                seen = {}
                if len(examples[label]) < 3:
                    examples[label].append(f"read_board failed: {str(exc)[:120]}")
            ms[label].append((time.perf_counter() - t0) * 1e3)
            if isinstance(seen, str):  # the classic core answers a placement
                seen = chess.Board(seen + " w - - 0 1").piece_map()
            bad = [s for s in chess.SQUARES if seen.get(s) != want.get(s)]
            wrong[label] += len(bad)
            exact[label] += not bad
            if bad and len(examples[label]) < 3:
                examples[label].append(
                    ", ".join(
                        f"{chess.square_name(s)} {want.get(s) or '-'}->{seen.get(s) or '-'}"
                        for s in bad[:4]
                    )
                )
    for label in readers:
        n = len(fens)
        print(
            f"  full-board read, {label}: {100 * (1 - wrong[label] / (64 * n)):.2f} % of "
            f"squares, {exact[label]}/{n} boards exact, p50 "
            f"{statistics.median(ms[label]):.0f} ms, p95 {pct(ms[label], 0.95):.0f} ms"
        )
        for e in examples[label]:
            print("      " + e)


def _reads_like_the_paper(cell: cellfile.Cell) -> bool:
    """True where the classic core (the sim's look by heart) can read the cell: the paper's
    look, lights and camera pose."""
    p = cellfile.PAPER_CELL
    pose = ("position_m", "look_at_m", "up", "fovy_deg", "width_px", "height_px", "color")
    return (
        cell.board == p.board
        and cell.pieces == p.pieces
        and cell.lights == p.lights
        and cell.ambient == p.ambient
        and cell.geometry == p.geometry
        and all(getattr(cell.camera, k) == getattr(p.camera, k) for k in pose)
    )


def run_cell(
    args: argparse.Namespace, cell: cellfile.Cell, base_learned: ModuleType | None
) -> tuple[int, int, str, list[float]]:
    """One cell's figures; (misread, plies, image kind, move times)."""
    world = cell_world(cell, args.seed, noise_std=args.noise_std, light_jitter=args.lighting_jitter)
    cam = world.camera
    size = f"{cam.width_px}x{cam.height_px} {'RGB' if cam.rgb else 'gray'}"
    lights = (
        ", ".join(
            f"lamp at {tuple(round(v, 2) for v in lt.position_m)} {lt.diffuse:.2f}"
            for lt in cell.lights
        )
        or "headlight"
    )
    print(
        f"{cell.name} ({size}, {cell.pieces.set}, {cell.board.texture} "
        f"{cell.board.texture_seed}, {lights}, ambient {cell.ambient:.2f}, noise "
        f"{cam.noise_std:g}, light change {cam.lighting_jitter:g}, camera at "
        f"{tuple(round(v, 3) for v in cell.camera.position_m)} fovy "
        f"{cell.camera.fovy_deg:.1f})"
    )
    rng = random.Random(args.seed)
    n_special = len(special_cases(args.seed, args.per_kind))
    n_random = (
        args.random_plies if args.random_plies is not None else max(0, args.plies - n_special)
    )
    plies = cell_plies(world, world.render, rng, n_random, args.per_kind, args.seed)
    readers: dict[str, Any] = {}
    Scene(world, rng, 0.008).reset(chess.STARTING_FEN)
    first = world.render()  # every reader learns from the same image
    for label, cls in (
        ("learned", LearnedVision),
        (
            f"learned at {args.learned_baseline}",
            base_learned.LearnedVision if base_learned else None,
        ),
    ):
        if cls is None:
            continue
        vision = cls(intrinsics_for_cell(cell))
        t0 = time.perf_counter()
        try:
            vision.learn(first, chess.STARTING_FEN)
        except Exception as exc:  # a figure, not a test: say why and go on
            print(f"  {label}: not learned: {exc}")
            continue
        print(f"  {label}: learned in {(time.perf_counter() - t0) * 1e3:.0f} ms")
        readers[label] = vision
    classic = baseline_core(CLASSIC_REV) if _reads_like_the_paper(cell) else None
    if classic is not None:
        readers[f"classic core at {CLASSIC_REV} (same-run baseline)"] = classic
    if "learned" not in readers:
        world.close()
        return len(plies), len(plies), size, []
    results = {}
    for label, reader in readers.items():  # every reader the same plies: each learns from them
        results[label] = read_plies(reader, plies)
        print_reads(label, results[label])
    read_boards(
        readers, world, world.render, random_positions(args.boards, args.seed + 1), args.seed
    )
    world.close()
    return results["learned"].bad, len(plies), size, results["learned"].ms


def cellfile_main(args: argparse.Namespace) -> None:
    """Learned vision on cell files rendered by the sim's World, or on variations of them."""
    files = [str(p) for f in args.cell_file for p in (SHIPPED if f == "shipped" else (f,))]
    try:
        bases = tuple(cellfile.load_cell(f) for f in files)
    except cellfile.CellError as exc:
        sys.exit(f"bench_vision: --cell-file: {exc}")
    cells = random_cells(args.randomize, args.seed, bases) if args.randomize else list(bases)
    base_learned = (
        baseline_module(args.learned_baseline, "learned") if args.learned_baseline else None
    )
    bad = total = 0
    all_ms: dict[str, list[float]] = defaultdict(list)
    for cell in cells:
        b, n, size, ms = run_cell(args, cell, base_learned)
        bad, total = bad + b, total + n
        all_ms[size] += ms
    print(
        f"all {len(cells)} cells: {bad} misread of {total} plies; move p50 "
        + ", ".join(f"{k} {statistics.median(v):.1f} ms" for k, v in all_ms.items() if v)
    )


if __name__ == "__main__":
    main()
