"""Vision on real sim renders: calibration, every kind of move, random games with and without
perturbations, desyncs, full-board reads."""

from __future__ import annotations

import math
import random
import re

import chess
import numpy as np
import pytest

from services.common import geometry as g
from services.sim import model as sim_model
from services.vision import config as vconfig
from services.vision.calibration import calibrate
from services.vision.core import VisionCore
from tests.vision_scenes import Scene, make_world, random_game_plies, special_cases

OFFSET_M = 0.008


def test_look_matches_the_sim() -> None:
    look = vconfig.PieceSetLook()
    assert look.light_square == sim_model.LIGHT_SQUARE_GRAY
    assert look.dark_square == sim_model.DARK_SQUARE_GRAY
    assert look.border == sim_model.BORDER_GRAY
    assert look.white_piece == sim_model.WHITE_PIECE_GRAY
    assert look.black_piece == sim_model.BLACK_PIECE_GRAY
    assert look.marker == sim_model.WHITE_MARKER_GRAY == sim_model.BLACK_MARKER_GRAY
    assert look.ambient == sim_model.HEADLIGHT_AMBIENT
    assert look.table == sim_model.TABLE_GRAY
    assert math.isclose(sim_model.HEADLIGHT_AMBIENT + sim_model.HEADLIGHT_DIFFUSE, 1.0)


def _geoms(kind: str) -> list[dict[str, str]]:
    """The attributes of the sim's visual geoms of one piece type (its MJCF text)."""
    return [
        dict(re.findall(r'(\w+)="([^"]*)"', geom))
        for geom in sim_model.piece_visual_geoms(kind, "white", g.PIECES[kind])
    ]


def _nums(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def test_footprints_heights_and_camera_match_the_sim() -> None:
    """Every value vision assumes about the pieces' shapes and the camera, against the MJCF the
    sim renders: footprint outlines, heights, the queen's marker, the focal length."""
    look = vconfig.PieceSetLook()
    fp = look.footprints
    for kind in ("pawn", "queen"):
        body = _geoms(kind)[0]
        assert body["type"] == "cylinder"
        radius, half = _nums(body["size"])
        (disc,) = fp[kind]
        assert [math.hypot(x, y) for x, y in disc] == pytest.approx([radius] * len(disc))
        assert 2 * half == pytest.approx(look.heights_m[kind])
    marker = _geoms("queen")[1]
    assert marker["material"] == "marker_white"
    assert _nums(marker["size"])[0] == pytest.approx(
        look.queen_marker_frac * _nums(_geoms("queen")[0]["size"])[0]
    )
    for kind in ("rook", "knight", "king"):
        boxes = _geoms(kind)
        assert len(boxes) == len(fp[kind])
        for box, part in zip(boxes, fp[kind], strict=True):
            assert box["type"] == "box"
            a, b, half = _nums(box["size"])
            assert np.array(sorted(part)) == pytest.approx(
                np.array(sorted([(-a, -b), (a, -b), (a, b), (-a, b)]))
            )
            assert 2 * half == pytest.approx(look.heights_m[kind])
    (bishop,) = _geoms("bishop")
    assert bishop["type"] == "mesh"
    mesh = sim_model.bishop_mesh(g.PIECES["bishop"])
    verts = np.array(_nums(dict(re.findall(r'(\w+)="([^"]*)"', mesh))["vertex"])).reshape(-1, 3)
    base = verts[verts[:, 2] == 0][:, :2]
    (triangle,) = fp["bishop"]
    assert np.array(triangle) == pytest.approx(base, abs=1e-12)
    assert verts[:, 2].max() == pytest.approx(look.heights_m["bishop"])
    cam = sim_model.CameraConfig()
    assert vconfig.VisionConfig().focal_px_per_image_px == pytest.approx(
        cam.focal_px / cam.height_px
    )


def test_calibration_finds_the_plate_corners() -> None:
    world = make_world(False)
    world.reset(chess.STARTING_FEN)
    cal = calibrate(world.render())
    h = g.HALF_PLATE_M
    cam = world.camera
    for (x, y), got in zip([(-h, h), (h, h), (h, -h), (-h, -h)], cal.corners_px, strict=True):
        col, row = sim_model.board_to_pixel(cam, x, y)
        assert abs(got[0] - (col - 0.5)) < 0.6 and abs(got[1] - (row - 0.5)) < 0.6
    assert abs(cal.camera_m[2] - cam.height_m) < 0.02


MOVE_CASES = [
    ("normal", chess.STARTING_FEN, "e2e4"),
    ("capture", "rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 2", "e4d5"),
    (
        "white castles short",
        "r3k2r/pppq1ppp/2n2n2/2bpp3/2BPP3/2N2N2/PPPQ1PPP/R3K2R w KQkq - 0 8",
        "e1g1",
    ),
    (
        "black castles long",
        "r3k2r/pppq1ppp/2n2n2/2bpp3/2BPP3/2N2N2/PPPQ1PPP/R4RK1 b kq - 1 8",
        "e8c8",
    ),
    ("en passant", "rnbqkbnr/ppp1p1pp/8/3pPp2/8/8/PPPP1PPP/RNBQKBNR w KQkq f6 0 3", "e5f6"),
    ("promotion", "8/4P1k1/8/8/8/8/6K1/8 w - - 0 1", "e7e8q"),
    ("underpromotion knight", "8/4P1k1/8/8/8/8/6K1/8 w - - 0 1", "e7e8n"),
    ("underpromotion rook with capture", "3r4/4P1k1/8/8/8/8/6K1/8 w - - 0 1", "e7d8r"),
    ("black underpromotes to bishop", "8/6k1/8/8/8/8/4p1K1/8 b - - 0 1", "e2e1b"),
]


@pytest.mark.parametrize("perturbed", [False, True])
@pytest.mark.parametrize(("name", "fen", "uci"), MOVE_CASES, ids=[c[0] for c in MOVE_CASES])
def test_every_move_type(name: str, fen: str, uci: str, perturbed: bool) -> None:
    world = make_world(perturbed, seed=3)
    scene = Scene(world, random.Random(5), OFFSET_M if perturbed else 0.0)
    scene.reset(fen)
    before = world.render()
    board = chess.Board(fen)
    scene.play(board, chess.Move.from_uci(uci))
    result = VisionCore().detect_move(fen, before, world.render())
    assert result.move_uci == uci, result.reason
    assert 0.0 < result.confidence <= 1.0
    assert result.runner_up_uci != uci


@pytest.mark.parametrize("perturbed", [False, True])
def test_random_games_read_without_error(perturbed: bool) -> None:
    world = make_world(perturbed, seed=11)
    core = VisionCore()
    errors = []
    count = 0
    for ply in random_game_plies(
        world, seed=2024, plies=210, max_offset_m=OFFSET_M if perturbed else 0.0
    ):
        result = core.detect_move(ply.fen_before, ply.before, ply.after)
        count += 1
        if result.move_uci != ply.move.uci():
            errors.append((ply.fen_before, ply.move.uci(), result.move_uci, result.reason))
    assert count == 210
    assert errors == []


def special_subset() -> list[tuple[str, str, str]]:
    """Every promotion piece on every promotion square as a push, captures onto the four
    corners, both castlings for both colours, en passant for both colours."""
    out: list[tuple[str, str, str]] = []
    seen: set[tuple[str, str]] = set()
    for kind, fen, uci in special_cases(seed=21, per_kind=1):
        corner = uci[2:4] in ("a8", "h8", "a1", "h1")
        push = uci[0] == uci[2]
        key = (kind, uci)
        if key in seen or (kind.startswith("promotion") and not (push or corner)):
            continue
        if kind == "en passant" and uci[0] not in "ah":
            continue
        seen.add(key)
        out.append((kind, fen, uci))
    return out


def test_special_moves_read_with_a_margin_under_noise() -> None:
    """Promotions (every piece, every square), castlings and en passant, with noise, lighting
    change, a displaced camera and pieces off centre at any turn: every read right, and the
    piece type of a promotion chosen by a clear margin over the next type."""
    cases = special_subset()
    kinds = {k for k, _, _ in cases}
    assert kinds == {
        "promotion q",
        "promotion r",
        "promotion b",
        "promotion n",
        "castling",
        "en passant",
    }
    assert sum(k == "castling" for k, _, _ in cases) == 4
    world = make_world(True, seed=8)
    scene = Scene(world, random.Random(6), OFFSET_M)
    core = VisionCore()
    wrong = []
    weak = []
    for _kind, fen, uci in cases:
        scene.reset(fen)
        before = world.render()
        scene.play(chess.Board(fen), chess.Move.from_uci(uci))
        result = core.detect_move(fen, before, world.render())
        if result.move_uci != uci:
            wrong.append((fen, uci, result.move_uci, result.reason))
        elif result.confidence < 0.1:
            weak.append((fen, uci, round(result.confidence, 3), result.runner_up_uci))
    assert wrong == []
    assert weak == []


def test_illegal_move_is_a_desync_naming_its_squares() -> None:
    world = make_world(False)
    scene = Scene(world, random.Random(0))
    scene.reset(chess.STARTING_FEN)
    before = world.render()
    scene.put(scene.names.pop("e2"), "e5")  # a pawn three squares forward
    result = VisionCore().detect_move(chess.STARTING_FEN, before, world.render())
    assert result.move_uci is None
    assert result.desync_squares == ("e2", "e5")


def test_piece_left_between_squares_is_a_desync() -> None:
    world = make_world(False)
    scene = Scene(world, random.Random(0))
    scene.reset(chess.STARTING_FEN)
    before = world.render()
    scene.put(scene.names.pop("g1"), "f3")
    scene.place_off_centre("whiteknight2", "f3")
    import mujoco  # the knight stands half-way between f3 and g3

    j = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, "whiteknight2")
    world.data.qpos[int(world.model.jnt_qposadr[j])] += 0.026
    mujoco.mj_forward(world.model, world.data)
    result = VisionCore().detect_move(chess.STARTING_FEN, before, world.render())
    assert result.move_uci is None
    assert "g1" in result.desync_squares


def _move_plus(change: str) -> str | None:
    """The classic core's reply to e2e4 made together with one unrelated change."""
    import mujoco

    world = make_world(False)
    scene = Scene(world, random.Random(0))
    scene.reset(chess.STARTING_FEN)
    before = world.render()
    scene.play(chess.Board(), chess.Move.from_uci("e2e4"))
    if change == "knocked":  # the d1 queen knocked 10 mm toward the h-file
        j = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, scene.names["d1"])
        world.data.qpos[int(world.model.jnt_qposadr[j])] += 0.010
    elif change == "gone":
        world.teleport(scene.names["b8"], "off")
    mujoco.mj_forward(world.model, world.data)
    result = VisionCore().detect_move(chess.STARTING_FEN, before, world.render())
    if result.move_uci is None:
        assert result.desync_squares and result.reason
    return result.move_uci


@pytest.mark.parametrize("change", ["knocked", "gone"])
def test_a_legal_move_plus_an_unrelated_change_is_a_desync(change: str) -> None:
    """e2e4 with the d1 queen knocked 10 mm or the b8 knight gone: never a confirmed move
    (the check that no change blob lies outside what the best move explains)."""
    assert _move_plus(change) is None


def test_the_move_without_the_unrelated_change_is_read() -> None:
    """The cases above refuse because of the unrelated change, not the move."""
    assert _move_plus("none") == "e2e4"


def test_no_change_is_a_desync() -> None:
    world = make_world(False)
    world.reset(chess.STARTING_FEN)
    image = world.render()
    result = VisionCore().detect_move(chess.STARTING_FEN, image, world.render())
    assert result.move_uci is None and result.desync_squares == ()


def random_positions(n: int, seed: int) -> list[str]:
    """Positions from seeded random games, 6-80 plies in."""
    rng = random.Random(seed)
    out: list[str] = []
    while len(out) < n:
        board = chess.Board()
        for _ in range(rng.randint(6, 80)):
            moves = list(board.legal_moves)
            if not moves:
                break
            board.push(rng.choice(moves))
        out.append(board.fen())
    return out


@pytest.mark.parametrize("perturbed", [False, True])
def test_full_board_read_is_exact(perturbed: bool) -> None:
    world = make_world(perturbed, seed=4)
    scene = Scene(world, random.Random(9), OFFSET_M if perturbed else 0.0)
    core = VisionCore()
    wrong = []
    for fen in random_positions(20, seed=77):
        scene.reset(fen)
        placement = core.read_board(world.render())
        if placement != fen.split(" ")[0]:
            wrong.append((fen, placement))
    assert wrong == []


@pytest.mark.parametrize("light", [0.8, 1.2])
def test_reads_under_a_dim_and_a_bright_light(light: float) -> None:
    """Board reads and a promotion read stay exact when the whole light is 20 % off: under a
    bright light white tops saturate at 255, and vision predicts them as the sensor shows them.
    (The World has no option for a steady light change: the headlight is set directly.)"""
    world = make_world(False, seed=2)
    headlight = world.model.vis.headlight
    headlight.ambient[:] = sim_model.HEADLIGHT_AMBIENT * light
    headlight.diffuse[:] = sim_model.HEADLIGHT_DIFFUSE * light
    scene = Scene(world, random.Random(3), OFFSET_M)
    core = VisionCore()
    wrong = []
    for fen in random_positions(3, seed=5):
        scene.reset(fen)
        placement = core.read_board(world.render())
        if placement != fen.split(" ")[0]:
            wrong.append((fen, placement))
    assert wrong == []
    fen = "8/1P4k1/8/8/8/8/6K1/8 w - - 0 1"
    scene.reset(fen)
    before = world.render()
    scene.play(chess.Board(fen), chess.Move.from_uci("b7b8n"))
    result = core.detect_move(fen, before, world.render())
    assert result.move_uci == "b7b8n", result.reason
    assert result.confidence >= 0.1
