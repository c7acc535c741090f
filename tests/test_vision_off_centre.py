"""The learned vision's off-centre offsets (services/vision/off_centre.py) on the paper cell's
renders (overhead 250x250 gray, shapes set), against the sim's piece poses: within the bound
bench/bench_off_centre.py measured, and reported in the service core's replies as the classic
core reports them (board frame, metres, only beyond 3 mm)."""

from __future__ import annotations

import random
from pathlib import Path

import chess
import mujoco
import numpy as np
import pytest

from services.common import cell as cellfile
from services.vision.learned import LearnedVision
from services.vision.learned_core import REPORT_OFF_CENTRE_M, LearnedCore
from services.vision.off_centre import MEASURABLE_M
from tests.vision_cellfiles import SHIPPED, STAUNTON, cell_world, intrinsics
from tests.vision_scenes import Scene

BOUND_MM = 5.5
"""Largest error allowed: bench/bench_off_centre.py measured p50 0.50, p95 1.72, max 5.05 mm
over 4,796 pieces (four 40-ply games, seed 11)."""
MEDIAN_MM = 1.0


def _truth_mm(scene: Scene, square: int) -> np.ndarray:
    name = scene.names[chess.square_name(square)]
    pose = scene.world.piece_pose(name)
    cx, cy = scene.world.geo.square_center(chess.square_name(square))
    offset_mm: np.ndarray = np.array([pose.x_m - cx, pose.y_m - cy]) * 1e3
    return offset_mm


@pytest.fixture(scope="module")
def game() -> tuple[Scene, LearnedVision, chess.Board, np.ndarray]:
    """The paper cell learned from a set-up start position, then 16 random plies whose
    pieces land up to 8 mm off centre; the last image."""
    cell = cellfile.load_cell(SHIPPED[0])
    world = cell_world(cell, 3)
    rng = random.Random(3)
    scene = Scene(world, rng, 0.0)
    board = chess.Board()
    scene.reset(board.fen())
    vision = LearnedVision(intrinsics(cell))
    vision.learn(world.render(), board.fen())
    scene.max_offset_m = 0.008
    for _ in range(16):
        move = rng.choice(list(board.legal_moves))
        scene.play(board, move)
        board.push(move)
    return scene, vision, board, world.render()


def test_every_piece_offset_is_measured_within_the_measured_bound(
    game: tuple[Scene, LearnedVision, chess.Board, np.ndarray],
) -> None:
    scene, vision, board, image = game
    seen = vision.read_board(image)
    got = vision.off_centre(image, seen)
    assert set(got) == set(board.piece_map())
    err = [float(np.hypot(*(_truth_mm(scene, s) - np.array(got[s]) * 1e3))) for s in got]
    assert max(err) <= BOUND_MM and float(np.median(err)) <= MEDIAN_MM
    moved = [s for s in got if np.hypot(*_truth_mm(scene, s)) > 4.5]
    assert moved, "the scene has pieces far off centre"
    assert all(np.hypot(*got[s]) * 1e3 > 4.0 for s in moved)


def test_black_is_measured_by_its_footprint_and_white_by_its_top(
    game: tuple[Scene, LearnedVision, chess.Board, np.ndarray],
) -> None:
    """A black piece's walls are black (its footprint is its base); a white piece's lit walls
    look like a light square, so its top and its learned height are used."""
    off = game[1].off_centre_measure
    assert off is not None
    assert off.footprint == {chess.WHITE: False, chess.BLACK: True}
    heights = [off.height_m[(chess.WHITE, t)] for t in (chess.PAWN, chess.BISHOP, chess.KING)]
    assert heights == sorted(heights) and 0.03 < heights[0] < heights[-1] < 0.12


def test_the_core_reports_the_moved_piece_and_a_read_boards_pieces_beyond_3_mm() -> None:
    """A knight put 6 mm off g1f3's square is reported on f3 (board frame, metres); the
    same move put down on the centre reports nothing; a read board reports it too."""
    cell = cellfile.load_cell(SHIPPED[0])
    world = cell_world(cell, 0)
    scene = Scene(world, random.Random(0))
    board = chess.Board()
    scene.reset(board.fen())
    before = world.render()
    core = LearnedCore(intrinsics(cell))
    assert core.read_board(before, board.fen()).matches
    scene.play(board, chess.Move.from_uci("g1f3"))
    centred = world.render()
    name = scene.names["f3"]
    j = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, name)
    adr = int(world.model.jnt_qposadr[j])
    world.data.qpos[adr] -= 0.006
    mujoco.mj_forward(world.model, world.data)
    off = world.render()
    for after, far in ((centred, False), (off, True)):
        result = core.detect_move(board.fen(), before, after)
        assert result.move_uci == "g1f3"
        got = core.off_centre_after(board.fen(), "g1f3", after)
        assert ("f3" in got) == far
        if far:
            dx, dy = got["f3"]
            assert abs(dx + 0.006) < 0.002 and abs(dy) < 0.002
    board.push_uci("g1f3")
    read = core.read_board(off, board.fen())
    assert read.matches and "f3" in read.off_centre_m
    assert all(np.hypot(*d) > REPORT_OFF_CENTRE_M for d in read.off_centre_m.values())
    # A read asked to measure other squares only (a capture's victim check) leaves f3 out.
    only = core.read_board(off, board.fen(), {chess.F3})
    assert only.matches and set(only.off_centre_m) == {"f3"}
    assert core.read_board(off, board.fen(), {chess.E2, chess.D1}).off_centre_m == {}


def _nudged(scene: Scene, square: str, dx: float, dy: float) -> np.ndarray:
    """The image with the piece on `square` moved (dx, dy) metres (board frame)."""
    world = scene.world
    j = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, scene.names[square])
    adr = int(world.model.jnt_qposadr[j])
    world.data.qpos[adr : adr + 2] += (dx, dy)
    mujoco.mj_forward(world.model, world.data)
    image: np.ndarray = world.render()
    return image


def _learned(path: Path) -> tuple[Scene, LearnedCore, chess.Board, np.ndarray]:
    """A cell learned from its centred start position: the scene, core, board and image."""
    cell = cellfile.load_cell(path)
    scene = Scene(cell_world(cell, 0), random.Random(0))
    board = chess.Board()
    scene.reset(board.fen())
    image = scene.world.render()
    core = LearnedCore(intrinsics(cell))
    assert core.read_board(image, board.fen()).matches
    return scene, core, board, image


def test_the_oblique_camera_measures_black_by_the_base_rims_it_sees() -> None:
    """From the tournament camera the footprint and the top read the centred start pieces
    5-10 mm off; the near half of a black base's rim, where no nearer piece hides it, reads
    them within MEASURABLE_M: black is measured, a piece whose rim is hidden is left unknown
    (not zero), and a knight put 6 mm toward the camera (the direction the image shows least)
    or across is read within 2 mm. White's boxwood base on maple squares shows no rim: white
    stays unmeasured and the core names it."""
    scene, core, board, start = _learned(SHIPPED[1])
    try:
        off = core.vision.off_centre_measure
        assert off is not None and off.by_rim[chess.BLACK]
        assert off.learned_off_m[chess.BLACK] <= MEASURABLE_M < off.learned_off_m[chess.WHITE]
        assert set(core.unmeasured()) == {"white"}
        got = core.vision.off_centre(start, board.piece_map())
        assert chess.H8 in got and chess.G8 not in got
        assert all(board.piece_at(q).color == chess.BLACK for q in got)  # type: ignore[union-attr]
        for uci in ("a2a3", "g8f6"):
            scene.play(board, chess.Move.from_uci(uci))
            board.push_uci(uci)
        for dx, dy in ((0.006, 0.0), (-0.006, 0.004)):
            image = _nudged(scene, "f6", dx, dy)
            got = core.vision.off_centre(image, board.piece_map())
            assert np.hypot(got[chess.F6][0] - dx, got[chess.F6][1] - dy) < 0.002
            _nudged(scene, "f6", -dx, -dy)
        read = core.read_board(scene.world.render(), board.fen())
        assert read.matches and "f6" not in read.off_centre_m
    finally:
        scene.world.close()


def test_overhead_staunton_black_is_measured_past_its_shadow() -> None:
    """Over the Staunton set the key lamp casts each piece's soft shadow beside it, which on a
    dark square reads black: the top measure reads black's centred start pieces 5 mm off. Only
    samples near black's own colour taken (a cut, OffCentre.cut), they read within
    MEASURABLE_M, and a pawn put 6 mm off is read within 2 mm; white (boxwood on a maple of
    nearly its gray) stays unmeasured."""
    scene, core, board, _ = _learned(STAUNTON)
    try:
        off = core.vision.off_centre_measure
        assert off is not None and off.cut[chess.BLACK] < 1.0
        assert off.learned_off_m[chess.BLACK] <= MEASURABLE_M < off.learned_off_m[chess.WHITE]
        assert set(core.unmeasured()) == {"white"}
        for uci in ("a2a3", "e7e5"):
            scene.play(board, chess.Move.from_uci(uci))
            board.push_uci(uci)
        image = _nudged(scene, "e5", 0.004, -0.0045)
        got = core.vision.off_centre(image, board.piece_map())
        assert np.hypot(got[chess.E5][0] - 0.004, got[chess.E5][1] + 0.0045) < 0.002
        assert all(board.piece_at(q).color == chess.BLACK for q in got)  # type: ignore[union-attr]
        assert "e5" in core.read_board(image, board.fen()).off_centre_m
    finally:
        scene.world.close()


def test_the_paper_cell_is_measured(
    game: tuple[Scene, LearnedVision, chess.Board, np.ndarray],
) -> None:
    off = game[1].off_centre_measure
    assert off is not None and max(off.learned_off_m.values()) < MEASURABLE_M
    assert off.measured(chess.WHITE) and off.measured(chess.BLACK)


def test_a_tall_piece_of_a_colour_measured_by_its_footprint_is_measured_by_its_top() -> None:
    """Learned from kings and pawns (a --start-fen), white is measured by its footprint,
    which its pawns show without parallax; the white king's top, seen outward, weighs in its
    footprint (it read 10 mm off on e1's centre), so the king is measured by its top: moved
    to e1 and put 5 mm off, it reads so. Drifting unseen, it was missed by the magnet."""
    fen = "8/8/1k6/p1p1p1p1/P1P1P1P1/8/8/1K6 w - - 0 1"
    cell = cellfile.load_cell(SHIPPED[0])
    scene = Scene(cell_world(cell, 0), random.Random(0))
    try:
        scene.reset(fen)
        vision = LearnedVision(intrinsics(cell))
        vision.learn(scene.world.render(), fen)
        off = vision.off_centre_measure
        assert off is not None and off.footprint[chess.WHITE]
        assert (chess.WHITE, chess.KING) in off.by_top
        assert (chess.WHITE, chess.PAWN) not in off.by_top
        scene.put(scene.names.pop("b1"), "e1")
        image = _nudged(scene, "e1", 0.005, 0.0)
        got = vision.off_centre(image, {chess.E1: chess.Piece(chess.KING, chess.WHITE)})
        assert float(np.hypot(*(_truth_mm(scene, chess.E1) - np.array(got[chess.E1]) * 1e3))) < 1.5
    finally:
        scene.world.close()


def test_every_eighth_detection_measures_every_piece() -> None:
    """A rook knocked 7 mm before a ply's before-image shows in no detection; the moved
    pieces' offsets never name it, but every WHOLE_BOARD_EVERY-th reply measures every piece,
    so the conductor re-centres it then."""
    from services.sim.world import World
    from services.vision.learned_core import WHOLE_BOARD_EVERY, intrinsics_for_cell

    world = World()
    try:
        board = chess.Board()
        world.reset(board.fen())
        core = LearnedCore(intrinsics_for_cell(world.cell))
        assert core.read_board(world.render(), board.fen()).matches
        names = dict(world.reset(board.fen()))
        world.nudge("whiterook1", 0.007, 0.0)
        moves = ["g1f3", "g8f6", "f3g1", "f6g8"] * 2
        seen = []
        for uci in moves[:WHOLE_BOARD_EVERY]:
            before = world.render()
            move = chess.Move.from_uci(uci)
            world.teleport(names[uci[:2]], uci[2:4])
            names[uci[2:4]] = names.pop(uci[:2])
            after = world.render()
            assert core.detect_move(board.fen(), before, after).move_uci == uci
            seen.append("a1" in core.off_centre_after(board.fen(), uci, after))
            board.push(move)
    finally:
        world.close()
    assert seen == [False] * (WHOLE_BOARD_EVERY - 1) + [True]
