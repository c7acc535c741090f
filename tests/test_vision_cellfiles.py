"""The learned vision on cells made of cell files and rendered by the sim's real World: the
shipped cells and seeded variations of them (tests/vision_cellfiles.py), told only what
services/vision/learned_core.py takes of a cell file."""

from __future__ import annotations

import math
import random
from pathlib import Path

import chess
import cv2
import numpy as np
import pytest

from services.common import cell as cellfile
from services.sim.world import World
from services.vision.learned import LearnedVision, MoveResult
from tests.vision_cellfiles import (
    ROOT,
    SHIPPED,
    cell_world,
    intrinsics,
    learned_at_start,
    random_cell,
    random_cells,
)
from tests.vision_scenes import Scene

SEED = 11
CELLS = random_cells(8, SEED, tuple(cellfile.load_cell(p) for p in SHIPPED))
"""Eight poses about the two shipped cameras (+-10 deg, +-5 cm, the image turned by any angle),
with their colours, textures and lights; the first a dark board in a dark frame, the second a
single low lamp."""


def _truth(cell: cellfile.Cell, xyz: list[tuple[float, float, float]]) -> np.ndarray:
    """Where the cell's camera shows board points (OpenCV's convention: pixel centres)."""
    pixels: np.ndarray = np.array([cell.camera.project(p)[:2] for p in xyz]) - 0.5
    return pixels


@pytest.mark.parametrize("cell", CELLS, ids=lambda c: c.name)
def test_pose_and_orientation_are_recovered_at_random_poses(cell: cellfile.Cell) -> None:
    """From the start position's image alone: every square centre within 1.5 px of where the
    cell's camera shows it, so a1 is where a1 is whatever the image's turn, and an oblique
    camera's centre within 2 cm of the cell file's (from nearly straight above a small tilt
    and a shift look alike: there the projection is what is held)."""
    world = cell_world(cell, SEED)
    try:
        Scene(world, random.Random(SEED), 0.008).reset(chess.STARTING_FEN)
        vision = LearnedVision(intrinsics(cell))
        vision.find_pose(world.render(), chess.Board())
        assert vision.pose is not None
        geo = cell.geometry
        centres = [(*geo.square_center(chess.square_name(s)), 0.0) for s in chess.SQUARES]
        err = np.linalg.norm(vision.pose.project(np.array(centres)) - _truth(cell, centres), axis=1)
        assert err.max() < 1.5, f"worst square {chess.square_name(int(err.argmax()))}"
        eye, target = np.asarray(cell.camera.position_m), np.asarray(cell.camera.look_at_m)
        off_vertical = math.degrees(math.acos((eye - target)[2] / np.linalg.norm(eye - target)))
        if off_vertical > 20:
            assert np.linalg.norm(vision.pose.camera_m - eye) < 0.02
    finally:
        world.close()


def test_the_random_cells_vary_what_the_issue_asks() -> None:
    """The seeded cells differ in what --randomize draws: a dark board in a dark frame, a single
    low lamp, cameras turned by different angles, textures with their seeds."""
    dark = CELLS[0].board
    assert max(dark.border_rgb) < 0.08 and max(dark.dark_rgb) < 0.25
    lamp = CELLS[1].lights
    assert len(lamp) == 1 and lamp[0].position_m[2] < 0.6 and lamp[0].shadows
    assert len({c.board.texture_seed for c in CELLS}) == len(CELLS)
    assert len({round(c.camera.up[0], 3) for c in CELLS}) == len(CELLS)
    again = random_cells(8, SEED, tuple(cellfile.load_cell(p) for p in SHIPPED))
    assert again == CELLS


def _random_fens(n: int, seed: int) -> list[str]:
    rng = random.Random(seed)
    out: list[str] = []
    while len(out) < n:
        board = chess.Board()
        for _ in range(rng.randint(10, 80)):
            moves = list(board.legal_moves)
            if not moves:
                break
            board.push(rng.choice(moves))
        if not any(m.promotion for m in board.move_stack):
            out.append(board.fen())
    return out


def test_a_whole_board_is_read_from_one_image_on_the_paper_cell() -> None:
    """--resume and repairs: learned from the start position only, then six random positions
    (pieces up to 8 mm off centre at any turn, noise and light change on): every square's
    occupancy and colour right, every white piece's type right (black pieces' walls show in
    their colour and smear with the view: bench_vision counts those), one king a side."""
    cell = cellfile.load_cell(SHIPPED[0])
    with learned_at_start(cell, SEED, 0.008) as (world, scene, vision):
        for fen in _random_fens(6, SEED):
            scene.reset(fen)
            seen = vision.read_board(world.render())
            want = chess.Board(fen).piece_map()
            assert {s: p.color for s, p in seen.items()} == {s: p.color for s, p in want.items()}
            assert {s: p for s, p in seen.items() if p.color} == {
                s: p for s, p in want.items() if p.color
            }, fen
            kings = [p for p in seen.values() if p.piece_type == chess.KING]
            assert sorted(p.color for p in kings) == [False, True]


def test_a_frames_light_is_measured_whatever_stands_where() -> None:
    """A repair's read cannot trust the squares last known empty: the frame's light comes from
    the squares that agree. White's pieces moved onto ranks 3-4 and black's pawns onto rank 5
    (of the start's empty squares only rank 6 stays empty) under a light dimmed to 80 %: the
    measured gain is 0.8 within 3 %."""
    from services.vision import board_read
    from services.vision import look as lk

    cell = cellfile.load_cell(SHIPPED[0])
    with learned_at_start(cell, SEED, 0.008, noise_std=2.0, light_jitter=0.0) as (
        world,
        scene,
        vision,
    ):
        scene.reset("rnbqkbnr/8/8/pppppppp/PPPPPPPP/RNBQKBNR/8/8 w - - 0 1")
        hl = world.model.vis.headlight
        hl.ambient[:] *= 0.8
        hl.diffuse[:] *= 0.8
        img = lk.channels(world.render())
        look, maps = vision.look, vision.maps
        assert look is not None and maps is not None
        gain = board_read.frame_gain(look, maps, img)
        assert abs(gain - 0.8) < 0.03


def test_black_pieces_in_mid_board_are_read_right_after_learning() -> None:
    """A --resume read, no move seen: the black pieces' walls, black too, lengthen their
    outline with the view, so from the start position's patches alone a knight or rook in
    mid-board was a pawn. Their cross-sections (board_read.TopBank) read every type right."""
    cell = cellfile.load_cell(SHIPPED[0])
    with learned_at_start(cell, SEED, 0.008, noise_std=2.0, light_jitter=0.0) as (
        world,
        scene,
        vision,
    ):
        tops = vision._tops
        assert tops is not None and tops.color == chess.BLACK
        fen = "4k3/1p6/2n1r3/3b1n2/2r1q3/3b4/8/4K3 w - - 0 1"
        scene.reset(fen)
        seen = vision.read_board(world.render())
        want = chess.Board(fen).piece_map()
        assert {chess.square_name(s): p.symbol() for s, p in seen.items()} == {
            chess.square_name(s): p.symbol() for s, p in want.items()
        }


LAMP_SEED = 90417
"""Issue 22's fresh seed: its three cells about the paper cell are a dark board in a
near-black frame (under a lamp above) and two single low lamps beside the board (a vinyl and
a wood board): before learn_check all three were refused as another position."""


def _lamp_cell(index: int) -> cellfile.Cell:
    return random_cells(3, LAMP_SEED, (cellfile.load_cell(SHIPPED[0]),))[index]


@pytest.mark.parametrize("index", [0, 1, 2], ids=["dark frame", "low lamp vinyl", "low lamp wood"])
def test_dark_frame_and_low_lamp_cells_are_learned_and_their_moves_read(index: int) -> None:
    """Learned from the start image (a low lamp's shadows had read as black pieces, a shadowed
    rim as a square's light, a white piece's lit walls as the light square under it), then the
    first moves: g8f6 read, e2e4 read or refused as a desync (under the wood board's lamp the
    pawn's shadow falls on d4 deeper than a shadow may), never another move."""
    cell = _lamp_cell(index)
    with learned_at_start(cell, LAMP_SEED, 0.008) as (world, scene, vision):
        board, read = chess.Board(), []
        for uci in ("e2e4", "g8f6"):
            before, move = world.render(), chess.Move.from_uci(uci)
            scene.play(board, move)
            read.append(vision.detect_move(board.fen(), before, world.render()).move_uci)
            board.push(move)
        assert read[0] in ("e2e4", None) and read[1] == "g8f6"
        assert index == 2 or read[0] == "e2e4"


def test_under_a_low_lamp_a_first_image_of_another_position_is_refused() -> None:
    """learn_check forgives shadows, not pieces: with the g1 knight gone and the e2 pawn on
    e4 the low-lamp wood cell's first image is refused, naming e2 and e4."""
    import mujoco

    from services.vision.learned import PositionMismatch

    cell = _lamp_cell(2)
    world = cell_world(cell, LAMP_SEED)
    try:
        scene = Scene(world, random.Random(LAMP_SEED), 0.008)
        scene.reset(chess.STARTING_FEN)
        world.teleport(scene.names["g1"], "off")
        world.teleport(scene.names["e2"], "e4")
        mujoco.mj_forward(world.model, world.data)
        vision = LearnedVision(intrinsics(cell))
        with pytest.raises(PositionMismatch) as exc:
            vision.learn(world.render(), chess.STARTING_FEN)
        assert {"e2", "e4"} <= set(exc.value.squares)
        assert vision.look is None
    finally:
        world.close()


def test_in_colour_a_first_image_of_another_position_is_refused() -> None:
    """In colour a shadow keeps its square's hue, so learn_check forgives no black-looking
    change there and tells white by its hue, not by being paler than the light squares: on
    the tournament cell (RGB, oblique) a black pawn on d6 and a white pawn on e4 are named."""
    import mujoco

    from services.vision.learned import PositionMismatch

    cell = cellfile.load_cell(SHIPPED[1])
    world = cell_world(cell, SEED)
    try:
        scene = Scene(world, random.Random(SEED), 0.008)
        scene.reset(chess.STARTING_FEN)
        world.teleport(scene.names["e2"], "e4")
        world.teleport(scene.names["d7"], "d6")
        mujoco.mj_forward(world.model, world.data)
        vision = LearnedVision(intrinsics(cell))
        with pytest.raises(PositionMismatch) as exc:
            vision.learn(world.render(), chess.STARTING_FEN)
        assert {"d6", "e4"} <= set(exc.value.squares)
    finally:
        world.close()


RIVAL_FEN = "1Rb1kbnr/4p3/n1pp1p1p/5Pp1/8/5r2/3PPNPP/2B1KB1R w Kk - 7 18"
"""Ply 35 of `bench_vision.py --cell-file deploy/cells/paper.toml --randomize 8 --seed 5` on its
eighth cell (a single low lamp at (-0.05, -0.45, 0.39)): the white rook on b8 goes to b2.
Here the other pieces stand centred (the trap is the rook's own: with the game's offsets too
b8b3 was confirmed without _rival_filled)."""
RIVAL_ROOK = {
    "b8": (-0.132273, 0.18639, -0.965771, 0.259397),
    "b2": (-0.135573, -0.129281, -0.608675, 0.79342),
}
"""The rook's pose in that ply (x, y and its yaw quaternion's w, z), before and after."""


def _set_pose(world: World, name: str, pose: tuple[float, float, float, float]) -> None:
    import mujoco

    j = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, name)
    adr = int(world.model.jnt_qposadr[j])
    world.data.qpos[adr : adr + 2] = pose[:2]
    world.data.qpos[adr + 3 : adr + 7] = (pose[2], 0.0, 0.0, pose[3])
    mujoco.mj_forward(world.model, world.data)


@pytest.mark.parametrize("noise_seed", [0, 2])
def test_a_change_on_a_square_a_rival_move_fills_is_no_shadow(noise_seed: int) -> None:
    """_rival_filled: under a low lamp a rook gone b8b2 into the board's dark corner changes
    b2 by no more than a shadow's factor, while its top over b3 makes b8b3 the best move.
    Forgiven as b8b3's shadow, b2 let b8b3 be confirmed (with _rival_filled False both
    seeds read b8b3); a change on a square a rival fills is no shadow: refused, or b8b2."""
    cell = random_cells(8, 5, (cellfile.load_cell(SHIPPED[0]),))[7]
    with learned_at_start(cell, noise_seed) as (world, scene, vision):
        scene.reset(RIVAL_FEN)
        rook = scene.names["b8"]
        _set_pose(world, rook, RIVAL_ROOK["b8"])
        before = world.render()
        world.teleport(rook, "b2")
        _set_pose(world, rook, RIVAL_ROOK["b2"])
        result = vision.detect_move(RIVAL_FEN, before, world.render())
        assert result.move_uci in (None, "b8b2"), result.reason
        # the trap is still set (else this ply no longer tests the rule): b8b3 scored best
        assert (
            result.move_uci == "b8b2" or max(result.scores, key=result.scores.__getitem__) == "b8b3"
        )


RAKING_DIR = Path(__file__).parent / "data" / "vision"
RAKING_FEN = "rnbq2nr/1pp2kp1/p4p1p/3pp3/4P2P/N4Q1N/P1PK1PP1/R1B2B1R w - - 0 9"
"""Ply 16 of `bench_vision.py --cell-file deploy/cells/paper.toml --randomize 3 --seed
20261224 --plies 60 --per-kind 0` on its second cell: a wood board under one lamp 0.43 m up
and 0.6 m to the side, whose shadows reach two and a half squares. The white queen goes f3f4;
the images, as the bench rendered them, are in tests/data/vision/raking_lamp_*.png."""


def _fixture(name: str) -> np.ndarray:
    image = cv2.imread(str(RAKING_DIR / name), cv2.IMREAD_UNCHANGED)
    assert image is not None, f"tests/data/vision/{name} is missing"
    return np.asarray(image)


def test_a_move_that_explains_less_than_what_changed_is_refused() -> None:
    """The queen's long shadow leaves d3 and e3 and falls on d4 and e4: every legal move
    scores below zero, f3d3 least so, and every square it does not explain passed as its
    shadow. Confirmed, it was a wrong move; the best move must score above zero."""
    cell = random_cells(3, 20261224, (cellfile.load_cell(SHIPPED[0]),))[1]
    first, before, after = (_fixture(f"raking_lamp_{n}.png") for n in ("first", "before", "after"))
    vision = LearnedVision(intrinsics(cell))
    vision.learn(first, chess.STARTING_FEN)
    result = vision.detect_move(RAKING_FEN, before, after)
    assert result.move_uci is None, f"confirmed {result.move_uci}"
    assert "scores" in result.reason and "f3d3" in result.reason, result.reason
    assert max(result.scores.values()) <= 0.0  # the trap is still set


def _read_game(cell: cellfile.Cell, seed: int, moves: tuple[str, ...]) -> list[MoveResult]:
    """Each move of a game from the start position, played in the cell's world (pieces nudged
    up to 8 mm), as a vision learned from the start image read it."""
    with learned_at_start(cell, seed, 0.008) as (world, scene, vision):
        board, out = chess.Board(), []
        for uci in moves:
            before, move = world.render(), chess.Move.from_uci(uci)
            scene.play(board, move)
            out.append(vision.detect_move(board.fen(), before, world.render()))
            board.push(move)
        return out


TOURNAMENT_LAMP = random_cells(2, 5, (cellfile.load_cell(SHIPPED[1]),))[1]
"""`bench_vision.py --cell-file deploy/cells/tournament.toml --randomize 6 --seed 5`'s second
cell: a wood board under one lamp 0.39 m up beside the a-file, whose pieces' shadows reach
across the next file (the camera beside the h-file sees them on its side). Main refused its
first image (a4's shadow read as a black piece)."""


def test_a_random_tournament_cell_under_a_low_lamp_is_learned_and_no_shadow_is_a_move() -> None:
    """Learned from the start image; then the pawns' long shadows leave the next file's pawn
    and fall beyond it: c2c3 was confirmed as d2d3 (d2 lightened, as no white pawn leaving a
    dark square does) and f2f4 as g2g4 (the g2 pawn it says stays on f2 does not show there).
    Each ply is read or refused, never another move."""
    moves = ("c2c3", "a7a5", "b2b4", "a5b4", "f2f4")
    for uci, result in zip(moves, _read_game(TOURNAMENT_LAMP, 5, moves), strict=True):
        assert result.move_uci in (uci, None), f"{uci} read as {result.move_uci}"


LOW_CAMERA = random_cells(4, 20261225, tuple(cellfile.load_cell(p) for p in SHIPPED))[3]
"""`bench_vision.py --cell-file shipped --randomize 4 --seed 20261225`'s fourth cell: about the
tournament cell, its camera 0.55 m up beside the h-file and one lamp 0.48 m up beside the
a-file. A piece on the nearer file hides most of the farther file's feet."""


def test_from_a_low_camera_a_move_behind_a_nearer_one_is_never_read_as_the_nearer() -> None:
    """e2e4 cast its shadow on f4, and f2f4, which explains e2 and e4 as hidden behind f2
    and f4, was confirmed at confidence 1.0 (so were c2c3 as d2d3, a7a6 as b7b6). Each ply
    is read or refused, and the refusal names both moves."""
    moves = ("b2b4", "h7h5", "h2h3", "g7g6", "e2e4", "c7c6", "c2c3", "a7a6")
    hidden = []
    for uci, result in zip(moves, _read_game(LOW_CAMERA, 20261225, moves), strict=True):
        assert result.move_uci in (uci, None), f"{uci} read as {result.move_uci}"
        if "hide" in result.reason:
            assert uci in result.reason, result.reason
            hidden.append(uci)
    assert "e2e4" in hidden, hidden


TWO_LAMPS = random_cells(4, 20261227, tuple(cellfile.load_cell(p) for p in SHIPPED))[0]
"""`bench_vision.py --cell-file shipped --randomize 4 --seed 20261227`'s first cell: about the
paper cell, a vinyl board under two lamps, in gray. A frame's light change (its flicker) moves
what lies around the board and the pieces, and leaves the board's squares as they were."""


FLICKER_GAME: tuple[str, ...] = ("b1a3", "b8c6", "a1b1", "a7a6", "a3b5", "h7h5")
FLICKER_GAME += ("b5c7", "d8c7", "e2e4", "c7h2", "f1a6", "h2g1")
"""The bench's first plies on that cell."""


def test_a_flicker_that_leaves_the_board_as_it_was_is_no_change() -> None:
    """The whole box's median light change (8 %) was applied to the board too, and every light
    square was taken for a change: a3b5 was refused as 'no legal move explains the changes at
    a2, a3, a4, a6, a8, b3, ...'. The board's own light change is measured on its empty
    squares; each of these plies is read."""
    read = [r.move_uci or r.reason for r in _read_game(TWO_LAMPS, 20261227, FLICKER_GAME)]
    assert read == list(FLICKER_GAME)


TOWARDS_BLACK = random_cells(6, 20261228, tuple(cellfile.load_cell(p) for p in SHIPPED))[0]
"""`bench_vision.py --cell-file shipped --randomize 6 --seed 20261228`'s first cell: about the
paper cell, its camera 0.15 m towards black's side, so it sees black's start ranks nearly from
above and the first rank 16 degrees off vertical."""


def test_a_promotion_leaning_unlike_its_start_pieces_is_typed_only_when_clear() -> None:
    """Black's patches were learned on ranks 7 and 8: b2a1n and f2g1n were confirmed as rook
    promotions at confidence 0.11 and 0.17. The patch is trusted there only from
    PROMOTION_MIN_CONF_UNSURE; each is refused naming its square, never another type."""
    with learned_at_start(TOWARDS_BLACK, 20261228, 0.008) as (world, scene, vision):
        for fen, uci in (
            ("8/1b4k1/3K4/B7/q2N4/8/Qp6/R7 b - - 0 1", "b2a1n"),
            ("8/k1K5/1n6/2Q5/3NB3/5R1q/5p2/6R1 b - - 0 1", "f2g1n"),
        ):
            scene.reset(fen)
            before = world.render()
            scene.play(chess.Board(fen), chess.Move.from_uci(uci))
            result = vision.detect_move(fen, before, world.render())
            assert result.move_uci in (uci, None), f"{uci} read as {result.move_uci}"
            if result.move_uci is None:
                assert result.desync_squares == (uci[2:4],) and "patch" in result.reason


def test_in_colour_under_a_low_lamp_a_first_image_of_another_position_is_refused() -> None:
    """learn_check forgives a low lamp's shadows in colour (darker than the square but of
    its hue, or well above black's brightness) and what stands beside the board, not
    pieces: on the low-lamp tournament cell a black pawn on d6, a white one on e4 and a black
    one on h6 (the edge nearest the camera, beside the trays) are named."""
    import mujoco

    from services.vision.learned import PositionMismatch

    world = cell_world(TOURNAMENT_LAMP, 5)
    try:
        scene = Scene(world, random.Random(5), 0.008)
        scene.reset(chess.STARTING_FEN)
        for src, dst in (("e2", "e4"), ("d7", "d6"), ("h7", "h6")):
            world.teleport(scene.names[src], dst)
        mujoco.mj_forward(world.model, world.data)
        vision = LearnedVision(intrinsics(TOURNAMENT_LAMP))
        with pytest.raises(PositionMismatch) as exc:
            vision.learn(world.render(), chess.STARTING_FEN)
        assert {"d6", "e4", "h6"} <= set(exc.value.squares)
        assert "gray levels from" not in str(exc.value)  # each colour stands out from both
    finally:
        world.close()


FAINT_PAWNS = random_cells(4, 20261227, tuple(cellfile.load_cell(p) for p in SHIPPED))[2]
"""`bench_vision.py --cell-file shipped --randomize 4 --seed 20261227`'s third cell: about the
paper cell, its white pieces nearly the gray of its light squares.
tests/data/vision/faint_pawn_first.png is the bench's start image."""


def test_a_first_image_refused_where_a_piece_is_as_pale_as_its_square_says_so() -> None:
    """The white pawn on c2 does not show against its light square: the image is refused
    naming c2, and the error gives the measured gap between white's colour and the light
    squares' (6 gray levels, under look.MIN_CONTRAST), not only the position it read."""
    import cv2

    from services.vision.learned import PositionMismatch
    from services.vision.look import MIN_CONTRAST

    first = cv2.imread(str(ROOT / "tests/data/vision/faint_pawn_first.png"), cv2.IMREAD_UNCHANGED)
    assert first is not None, "tests/data/vision/faint_pawn_first.png is missing"
    vision = LearnedVision(intrinsics(FAINT_PAWNS))
    with pytest.raises(PositionMismatch) as exc:
        vision.learn(first, chess.STARTING_FEN)
    assert "c2" in exc.value.squares
    assert "white pieces are" in str(exc.value) and "from the light squares" in str(exc.value)
    assert f"vision needs {MIN_CONTRAST:.0f}" in str(exc.value)


def _survey_cell(seed: int, index: int) -> cellfile.Cell:
    """The survey's random tournament cell `index` from `seed` (its own rng per cell)."""
    return random_cell(
        random.Random(seed + index),
        cellfile.load_cell(SHIPPED[1]),
        dark=True if index % 4 == 0 else None,
        low_lamp=True if index % 4 == 1 else None,
    )


@pytest.mark.parametrize(
    "cell",
    [
        _survey_cell(100, 9),
        _survey_cell(300, 19),
        random_cells(6, 5, (cellfile.load_cell(SHIPPED[1]),))[3],
    ],
    ids=["every other corner", "a side and a diagonal", "the frame's junction"],
)
def test_the_board_is_placed_on_its_own_corners(cell: cellfile.Cell) -> None:
    """Random tournament cells whose board was placed wrong: a camera 0.52 m up, whose pieces
    hide all but a few cells of the board's corner grid, grew a larger lattice of every other
    corner (the pose 33 cm off, the squares 'alike'); a dark board's seed cell of a side and
    a diagonal grew a lattice of the board's own corners, sheared (the camera a square off,
    every square read wrong); a grey frame's junction with a flat board's edge passed for a
    corner (the board a square off). A seed cell must be one square, and a corner alone on
    the grid's edge line is dropped: the camera within 2 cm."""
    world = cell_world(cell, 5)
    try:
        Scene(world, random.Random(5), 0.008).reset(chess.STARTING_FEN)
        vision = LearnedVision(intrinsics(cell))
        pose = vision.find_pose(world.render(), chess.Board())
        assert np.linalg.norm(pose.camera_m - np.asarray(cell.camera.position_m)) < 0.02
    finally:
        world.close()


ROOK_FEN = "1Rb1kbnr/4p3/n1pp1p1p/6p1/8/5r2/3PPNPP/2B1KB1R b Kk - 3 20"
"""Ply 60 of `bench_vision.py --cell-file shipped --randomize 8 --plies 80 --seed 5` on its
second cell (TOURNAMENT_LAMP's lamp, drawn about both shipped cells): the black rook goes f3a3
and its shadow falls on b3, nearer the camera."""


@pytest.mark.parametrize("offsets", [2, 3])
def test_a_black_rooks_shadow_on_the_square_before_it_is_no_rook(offsets: int) -> None:
    """From the h-file side b3 stands before a3: f3b3 explains a3's change (a rook on b3 hides
    it), and the rook's shadow darkened b3 to the dark squares' colour, which counted as a
    piece's wall: f3b3 was confirmed. A black piece's walls are black: refused, or f3a3."""
    cell = random_cells(8, 5, tuple(cellfile.load_cell(p) for p in SHIPPED))[1]
    world = cell_world(cell, 5)
    try:
        scene = Scene(world, random.Random(offsets), 0.008)
        scene.reset(chess.STARTING_FEN)
        vision = LearnedVision(intrinsics(cell))
        vision.learn(world.render(), chess.STARTING_FEN)
        scene.reset(ROOK_FEN)
        before = world.render()
        scene.play(chess.Board(ROOK_FEN), chess.Move.from_uci("f3a3"))
        read = vision.detect_move(ROOK_FEN, before, world.render()).move_uci
        assert read in ("f3a3", None), f"f3a3 read as {read}"
    finally:
        world.close()
