"""The vision that learns the board (services/vision/learned.py) on cells it has never seen:
cameras at any pose, other colours, a lamp; told only the intrinsics and the square size."""

from __future__ import annotations

import ast
import math
import random
from dataclasses import replace
from pathlib import Path

import chess
import cv2
import mujoco
import numpy as np
import pytest

from schemas.messages import ArmId
from services.common import geometry as g
from services.common import kinematics as kin
from services.sim.look import STAUNTON_LOOK
from services.vision import board_pose
from services.vision.board_pose import BoardNotFound
from services.vision.learned import LearnedVision, PositionMismatch
from services.vision.look import CannotLearn
from tests.vision_cells import OBLIQUE, OVERHEAD, CellLook, CellWorld, look_at_quat, random_look
from tests.vision_scenes import Scene, reserve_ok

ROOT = Path(__file__).resolve().parent.parent
LEARNED_MODULES = ("board_pose", "sampling", "look", "learned")
ALLOWED_COMMON = {
    "__main__": ("common", "bus", "run_options", "cell", "add_cell_argument", "cell_from_args"),
    "adapter": (
        *("common", "image_codec", "recording", "bus", "BusOptions", "Service"),
        *("refusal", "Refused"),
    ),
    "learned_core": ("cell", "Cell"),
}
"""What of services.common each entry point may take: the bus, the image codec, the
recording, and the cell file only to build the intrinsics message (learned_core)."""


def _true_projection(look: CellLook, xyz: np.ndarray) -> np.ndarray:
    """Where the drawn camera shows board points (OpenCV pixel convention)."""
    q = look_at_quat(look.eye_m, look.target_m, look.roll_deg)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    r = m.reshape(3, 3)  # columns: camera x, y, z in the world
    cam = (xyz - np.asarray(look.eye_m)) @ r  # camera frame, looking along -z, y up
    f = (look.height_px / 2) / math.tan(math.radians(look.fovy_deg) / 2)
    u = look.width_px / 2 - 0.5 + f * cam[:, 0] / -cam[:, 2]
    v = look.height_px / 2 - 0.5 - f * cam[:, 1] / -cam[:, 2]
    out: np.ndarray = np.stack([u, v], axis=1)
    return out


def _learned(
    look: CellLook, fen: str = chess.STARTING_FEN, seed: int = 0
) -> tuple[CellWorld, Scene, LearnedVision]:
    cw = CellWorld(look, seed=seed)
    scene = Scene(cw.world, random.Random(seed), 0.008)
    scene.reset(fen)
    vision = LearnedVision(cw.intrinsics())
    vision.learn(cw.render(), fen)
    return cw, scene, vision


def _cells() -> list[CellLook]:
    rng = random.Random(7)
    return [
        OVERHEAD,
        OBLIQUE,
        replace(OVERHEAD, roll_deg=90.0),
        replace(OVERHEAD, roll_deg=33.0, fovy_deg=36.0),
        replace(OBLIQUE, eye_m=(-0.62, 0.05, 0.6), roll_deg=200.0),
        *(random_look(rng, OVERHEAD if i % 2 == 0 else OBLIQUE) for i in range(4)),
    ]


@pytest.mark.parametrize("look", _cells(), ids=lambda c: f"eye{c.eye_m}_roll{c.roll_deg:.0f}")
def test_pose_and_a1_are_found_at_any_camera(look: CellLook) -> None:
    """From the start position's image alone: every square within 1.5 px of where the drawn
    camera shows it (a1 where a1 is, whatever the image's turn), and an oblique camera's
    position within 2 cm (seen from nearly straight above, a small tilt and a shift look
    alike: there only the projection is held)."""
    cw = CellWorld(look)
    try:
        Scene(cw.world, random.Random(0), 0.008).reset(chess.STARTING_FEN)
        vision = LearnedVision(cw.intrinsics())
        vision.find_pose(cw.render(), chess.Board())
        assert vision.pose is not None
        eye, target = np.asarray(look.eye_m), np.asarray(look.target_m)
        off_vertical = math.degrees(math.acos((eye - target)[2] / np.linalg.norm(eye - target)))
        if off_vertical > 20:
            assert np.linalg.norm(vision.pose.camera_m - eye) < 0.02
        centres = np.array([(*g.square_center(f + r), 0.0) for f in g.FILES for r in g.RANKS])
        err = np.linalg.norm(vision.pose.project(centres) - _true_projection(look, centres), axis=1)
        assert err.max() < 1.5
    finally:
        cw.close()


def _play(
    cw: CellWorld, scene: Scene, vision: LearnedVision, plies: int, seed: int
) -> tuple[int, int]:
    """Random legal plies read from their images: (wrong moves confirmed, refusals)."""
    rng = random.Random(seed)
    board = chess.Board()
    scene.reset(board.fen())
    image = cw.render()
    wrong = refused = 0
    for _ in range(plies):
        moves = [m for m in board.legal_moves if reserve_ok(board, m)]
        special = [m for m in moves if board.is_capture(m) or board.is_castling(m) or m.promotion]
        move = rng.choice(special) if special and rng.random() < 0.4 else rng.choice(moves)
        fen = board.fen()
        scene.play(board, move)
        after = cw.render()
        result = vision.detect_move(fen, image, after)
        if result.move_uci is None:
            refused += 1
        elif result.move_uci != move.uci():
            wrong += 1
        else:
            assert 0.0 <= result.confidence <= 1.0 and result.margin > 0.0
        board.push(move)
        image = after
        if board.is_game_over():
            break
    return wrong, refused


def test_a_game_on_the_overhead_camera_is_read_exactly() -> None:
    """Noise and light change on, pieces up to 8 mm off centre at any turn."""
    cw, scene, vision = _learned(replace(OVERHEAD, noise_std=3.0, lighting_jitter=0.1))
    try:
        assert _play(cw, scene, vision, 60, seed=3) == (0, 0)
    finally:
        cw.close()


def test_a_game_on_an_oblique_rgb_camera_never_confirms_a_wrong_move() -> None:
    """640x480 RGB, 40 degrees off vertical: no ply is taken for another; where nearer pieces
    hide a square, vision may refuse (a desync) instead, rarely."""
    cw, scene, vision = _learned(OBLIQUE)
    try:
        wrong, refused = _play(cw, scene, vision, 50, seed=5)
        assert wrong == 0 and refused <= 5
    finally:
        cw.close()


def test_learns_from_a_given_position_and_a_knocked_camera_is_followed() -> None:
    """--start-fen / --resume: the look is learned from any known position; a camera knocked
    3 mm and 0.3 degree between two frames is followed (the move is still read)."""
    fen = "r3k2r/pp3ppp/2n1b3/3q4/3P4/2N2N2/PP3PPP/R2QR1K1 w kq - 0 12"
    cw, scene, vision = _learned(OVERHEAD, fen)
    try:
        before = cw.render()
        knocked = replace(OVERHEAD, eye_m=(0.003, -0.002, 1.2), target_m=(0.004, 0.0, 0.0))
        moved = CellWorld(knocked)
        moved.world.data.qpos[:] = scene.world.data.qpos
        mujoco.mj_forward(moved.world.model, moved.world.data)
        scene2 = Scene(moved.world, random.Random(0))
        scene2.names = dict(scene.names)
        scene2.play(chess.Board(fen), chess.Move.from_uci("f3e5"))
        result = vision.detect_move(fen, before, moved.render())
        moved.close()
        assert result.move_uci == "f3e5", result.reason
        assert vision.retracks == 1
    finally:
        cw.close()


def test_a_board_learned_without_some_types_is_still_read_whole() -> None:
    """A --start-fen of kings and pawns teaches no knight, bishop, rook or queen: the
    full-board read (and the board check built on it) types among the types it learned,
    instead of failing on the ones it has no patch of."""
    fen = "8/8/1k6/p1p1p1p1/P1P1P1P1/8/8/1K6 w - - 0 1"
    cw, _, vision = _learned(OVERHEAD, fen)
    try:
        image = cw.render()
        seen = vision.read_board(image)
        wrong, _ = vision.check(image, chess.Board(fen))
    finally:
        cw.close()
    assert {s: p.symbol() for s, p in seen.items()} == {
        s: p.symbol() for s, p in chess.Board(fen).piece_map().items()
    }
    assert wrong == []


def test_a_promotion_to_a_type_the_known_position_did_not_show_is_refused() -> None:
    """Learned from kings and pawns, vision has no view of a queen, rook, bishop or knight:
    e7e8q is refused as a type unclear (it raised an IndexError before), not guessed."""
    fen = "8/4P3/8/2k5/8/8/6K1/8 w - - 0 1"
    cw, scene, vision = _learned(OVERHEAD, fen)
    try:
        before = cw.render()
        scene.play(chess.Board(fen), chess.Move.from_uci("e7e8q"))
        result = vision.detect_move(fen, before, cw.render())
    finally:
        cw.close()
    assert result.move_uci is None
    assert "e7e8q" in result.reason and "type is unclear" in result.reason, result.reason


STAUNTON = replace(OVERHEAD, scene=STAUNTON_LOOK)
"""The paper's camera over the sim's Staunton look (wood board, a key light whose shadows are
baked into the board)."""


def _desync_case(change: str, look: CellLook = OVERHEAD) -> str | None:
    """The reply's move for a legal move (e2e4) made together with one unrelated change."""
    cw, scene, vision = _learned(look)
    try:
        before = cw.render()
        scene.play(chess.Board(), chess.Move.from_uci("e2e4"))
        if change in ("knocked", "knocked into the shadow"):
            # the d1 queen 10 mm toward the h-file, or the f2 pawn (where the Staunton key
            # light throws e2's shadow) 10 mm toward the h-file
            name = scene.names["d1" if change == "knocked" else "f2"]
            j = mujoco.mj_name2id(cw.world.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            adr = int(cw.world.model.jnt_qposadr[j])
            cw.world.data.qpos[adr] += 0.010
        elif change == "gone":
            cw.world.teleport(scene.names["b8"], "off")
        elif change == "arm":
            spec = g.ARMS["w"]
            joints = kin.inverse(spec, 0.05, 0.0, 0.15)
            arm_adr = [
                int(
                    cw.world.model.jnt_qposadr[
                        mujoco.mj_name2id(cw.world.model, mujoco.mjtObj.mjOBJ_JOINT, n)
                    ]
                )
                for n in _arm_joints("w")
            ]
            cw.world.data.qpos[arm_adr] = (joints.shoulder_rad, joints.elbow_rad, joints.quill_m)
        mujoco.mj_forward(cw.world.model, cw.world.data)
        result = vision.detect_move(chess.STARTING_FEN, before, cw.render())
        if result.move_uci is None:
            assert result.desync_squares and result.reason
        return result.move_uci
    finally:
        cw.close()


def _arm_joints(arm: ArmId) -> list[str]:
    from services.sim.world import arm_joint_names

    return list(arm_joint_names(arm))


@pytest.mark.parametrize("change", ["knocked", "gone", "arm"])
def test_a_legal_move_plus_an_unrelated_change_is_a_desync(change: str) -> None:
    """e2e4 with the d1 queen knocked 10 mm, the b8 knight gone, or an arm over the board:
    never a confirmed move (the check that no change lies outside the move's squares)."""
    assert _desync_case(change) is None


def test_the_same_move_alone_is_read() -> None:
    """The desync cases above refuse because of the unrelated change, not the move."""
    assert _desync_case("none") == "e2e4"


@pytest.mark.parametrize("change", ["knocked", "knocked into the shadow", "gone", "arm"])
def test_on_the_staunton_cell_a_legal_move_plus_an_unrelated_change_is_a_desync(
    change: str,
) -> None:
    """In gray a moved piece's shadow is a change no square of the move holds; vision takes
    a one-way, shadow-deep change near the move for it, never a knocked neighbour (one on the
    side the shadow falls to as well), a piece gone or an arm."""
    assert _desync_case(change, STAUNTON) is None


def test_on_the_staunton_cell_the_same_move_alone_is_read() -> None:
    """The Staunton desync cases refuse because of the unrelated change, not the move or its
    shadow."""
    assert _desync_case("none", STAUNTON) == "e2e4"


def test_a_game_on_the_staunton_overhead_camera_is_read_exactly() -> None:
    """The paper's gray camera over the Staunton look, noise and light change on, pieces up
    to 8 mm off centre: every ply is read right although the pieces' shadows move with them
    (and the baked board follows the light's change less than the pieces do)."""
    cw, scene, vision = _learned(replace(STAUNTON, noise_std=3.0, lighting_jitter=0.1), seed=1)
    try:
        assert _play(cw, scene, vision, 60, seed=3) == (0, 0)
    finally:
        cw.close()


def test_an_image_without_a_board_is_refused_in_one_line() -> None:
    cw = CellWorld(OVERHEAD)
    try:
        vision = LearnedVision(cw.intrinsics())
        blank = np.full((250, 250), 200, np.uint8)
        with pytest.raises(BoardNotFound, match="no chequer board found"):
            vision.learn(blank, chess.STARTING_FEN)
        noise = np.random.default_rng(0).integers(0, 255, (250, 250)).astype(np.uint8)
        with pytest.raises(BoardNotFound) as exc:
            vision.learn(cv2.GaussianBlur(noise, (0, 0), 2), chess.STARTING_FEN)
        assert "\n" not in str(exc.value)
        with pytest.raises(BoardNotFound, match="not learned the board"):
            vision.detect_move(chess.STARTING_FEN, blank, blank)
    finally:
        cw.close()


def test_a_first_image_not_of_the_given_position_names_the_squares() -> None:
    cw = CellWorld(OVERHEAD)
    try:
        scene = Scene(cw.world, random.Random(0))
        scene.reset(chess.STARTING_FEN)
        cw.world.teleport(scene.names["g1"], "off")  # a knight missing
        cw.world.teleport(scene.names["e2"], "e3")  # a pawn on the wrong square
        mujoco.mj_forward(cw.world.model, cw.world.data)
        vision = LearnedVision(cw.intrinsics())
        with pytest.raises(PositionMismatch) as exc:
            vision.learn(cw.render(), chess.STARTING_FEN)
        assert exc.value.squares == ["e2", "e3", "g1"]
    finally:
        cw.close()


@pytest.mark.parametrize(
    ("light", "refusal", "says"),
    [
        (0.44, CannotLearn, r"look alike: contrast 1?\d\.\d gray levels, want at least 12"),
        (0.42, BoardNotFound, r"no chequer board found: .* 0 corners"),
    ],
)
def test_a_board_whose_squares_look_alike_is_refused_with_its_contrast(
    light: float, refusal: type[Exception], says: str
) -> None:
    """Light squares 0.44 over dark 0.40: the chequer is found but is too faint to learn, and
    the refusal gives the measured contrast; at 0.42 not even its corners are found."""
    look = replace(
        OVERHEAD, light_square=(light,) * 3, dark_square=(0.40, 0.40, 0.40), noise_std=2.0
    )
    cw = CellWorld(look)
    try:
        cw.world.reset(chess.STARTING_FEN)
        vision = LearnedVision(cw.intrinsics())
        with pytest.raises(refusal, match=says) as exc:
            vision.learn(cw.render(), chess.STARTING_FEN)
        assert "\n" not in str(exc.value) and vision.look is None
    finally:
        cw.close()


def test_a_dark_wooden_board_in_a_dark_frame_is_learned() -> None:
    """Brown squares, the dark one nearly as dark as its frame, the light dimmed, seen
    obliquely in RGB: found by its corners, learned, played (a lamp's shadows are not yet
    told from black pieces: bench_vision --randomize counts those cells)."""
    look = replace(
        OBLIQUE,
        light_square=(0.45, 0.33, 0.22),
        dark_square=(0.18, 0.11, 0.07),
        border=(0.05, 0.04, 0.03),
        headlight=0.6,
    )
    cw, scene, vision = _learned(look)
    try:
        assert vision.look is not None and vision.look.contrast > 12
        wrong, _ = _play(cw, scene, vision, 20, seed=2)
        assert wrong == 0
    finally:
        cw.close()


def test_vision_is_told_nothing_of_the_sim() -> None:
    """Vision's modules import nothing from the sim, nor the project's piece geometry: all the
    core knows of a cell is the CameraIntrinsics message. Only the service's entry points (the
    CLI, the bus adapter) take the common code that builds that message from the cell file and
    carries it on the bus."""
    modules = sorted(p.stem for p in (ROOT / "services" / "vision").glob("*.py"))
    assert set(LEARNED_MODULES) <= set(modules)
    for name in modules:
        tree = ast.parse((ROOT / "services" / "vision" / f"{name}.py").read_text())
        imported = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                imported.add(node.module)
                imported |= {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                imported |= {a.name for a in node.names}
        allowed = ALLOWED_COMMON.get(name, ())
        forbidden = [
            m
            for m in imported
            if m.startswith("services.sim")
            or (m.startswith("services.common") and m.split(".")[-1] not in allowed)
        ]
        assert not forbidden, f"{name}.py imports {forbidden}"


def test_camera_matrix_from_fov_or_calibration() -> None:
    from schemas.messages import CameraIntrinsics

    a = board_pose.camera_matrix(
        CameraIntrinsics(width_px=640, height_px=480, fovy_deg=45.0, square_m=0.05)
    )
    f = 240 / math.tan(math.radians(22.5))
    assert np.allclose(a, np.array([[f, 0, 319.5], [0, f, 239.5], [0, 0, 1]]))
    b = board_pose.camera_matrix(
        CameraIntrinsics(
            width_px=640,
            height_px=480,
            fx_px=500.0,
            fy_px=510.0,
            cx_px=321.0,
            cy_px=240.0,
            square_m=0.05,
        )
    )
    assert np.allclose(b, np.array([[500, 0, 320.5], [0, 510, 239.5], [0, 0, 1]]))
    with pytest.raises(ValueError, match="fovy_deg or fx_px"):
        board_pose.camera_matrix(CameraIntrinsics(width_px=640, height_px=480, square_m=0.05))


def test_the_squares_a_move_changes_follow_the_rules() -> None:
    """The changed squares are worked out from the move without playing it (every legal move
    of every ply is scored): the same as playing it, over random games with every kind."""
    from services.vision.learned import _changed_squares

    rng = random.Random(0)
    kinds: set[str] = set()
    for _ in range(30):
        board = chess.Board()
        while not board.is_game_over() and board.ply() < 200:
            for move in board.legal_moves:
                played = board.copy(stack=False)
                played.push(move)
                before, after = board.piece_map(), played.piece_map()
                want = {
                    s: (before.get(s), after.get(s))
                    for s in set(before) | set(after)
                    if before.get(s) != after.get(s)
                }
                assert _changed_squares(board, move) == want
                kinds |= {
                    k
                    for k, on in (
                        ("castling", board.is_castling(move)),
                        ("en passant", board.is_en_passant(move)),
                        ("promotion", bool(move.promotion)),
                    )
                    if on
                }
            board.push(rng.choice(list(board.legal_moves)))
    assert kinds == {"castling", "en passant", "promotion"}


def test_many_points_are_sampled_at_once() -> None:
    """A full-board read of a board full of pieces samples more points than one cv2.remap row
    may hold (SHRT_MAX): sampling.sample reads them in rows, each as one point alone reads."""
    from services.vision import sampling

    rng = np.random.default_rng(0)
    img = rng.random((60, 80, 1)).astype(np.float32)
    pts = rng.random((40_000, 2)) * [79, 59]
    many = sampling.sample(img, pts)
    few = np.concatenate([sampling.sample(img, pts[i : i + 7]) for i in range(0, 70, 7)])
    assert many.shape == (40_000, 1)
    assert np.allclose(many[:70], few)
