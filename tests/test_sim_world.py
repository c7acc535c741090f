"""The sim's MuJoCo world, driven directly: model health, determinism, kinematics, camera."""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from schemas.messages import ArmId
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.refusal import Refused
from services.planner import examples
from services.sim import model as sim_model
from services.sim.world import SimConfig, World, check_point, joint_limits

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"


@pytest.fixture(scope="module")
def world() -> Iterator[World]:
    w = World()
    yield w
    w.close()


def test_model_loads_and_steps_without_warnings(world: World) -> None:
    world.reset(START_FEN)
    before = {p.piece: p for p in world.piece_poses()}
    world.step(500)
    assert [int(w.number) for w in world.data.warning] == [0] * len(world.data.warning)
    for p in world.piece_poses():
        b = before[p.piece]
        assert math.hypot(p.x_m - b.x_m, p.y_m - b.y_m) < 1e-5, p.piece
        assert p.tilt_rad < 1e-3
        assert abs(p.z_m) < 5e-4


def test_fixed_seed_gives_identical_runs() -> None:
    cam = sim_model.CameraConfig(noise_std=3.0, lighting_jitter=0.1)
    runs = []
    for _ in range(2):
        w = World(SimConfig(camera=cam, seed=7))
        w.reset(START_FEN)
        traj = examples.pick_place("w", "e2", "e4")
        w.run_trajectory(traj)
        runs.append((w.data.qpos.copy(), w.render()))
        w.close()
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1])


def _targets(arm: ArmId) -> list[tuple[str, tuple[float, float]]]:
    color = g.ARMS[arm].color
    out = [(sq, g.square_center(sq)) for sq in (f + r for f in g.FILES for r in g.RANKS)]
    out += [(f"tray{s}", g.tray_slot_xy(arm, s)) for s in range(g.TRAY_SLOTS)]
    out += [(n, g.reserve_slot_xy(n)) for n, (c, _) in g.RESERVE_PIECES.items() if c == color]
    return out


@pytest.mark.parametrize("arm", ["w", "b"])
def test_ik_fk_round_trip_matches_mujoco_tip_site(world: World, arm: ArmId) -> None:
    spec = g.ARMS[arm]
    qadr = [
        world.model.jnt_qposadr[world.model.joint(n).id]
        for n in (f"arm_{arm}_shoulder", f"arm_{arm}_elbow", f"arm_{arm}_quill")
    ]
    site = world.model.site(f"arm_{arm}_tip").id
    saved = world.data.qpos.copy()
    try:
        for name, (x, y) in _targets(arm):
            for z in (0.0, 0.05, 0.2):
                j = kin.inverse(spec, x, y, z)
                fk = kin.forward(spec, j)
                assert math.dist(fk, (x, y, z)) < 1e-9, name
                world.data.qpos[qadr] = (j.shoulder_rad, j.elbow_rad, j.quill_m)
                mujoco.mj_kinematics(world.model, world.data)
                tip = world.data.site_xpos[site]
                assert math.dist(tuple(tip), fk) < 1e-6, (name, tuple(tip), fk)
    finally:
        world.data.qpos[:] = saved
        mujoco.mj_forward(world.model, world.data)


def _square_mean(img: np.ndarray, cam: sim_model.CameraConfig, square: str) -> float:
    x, y = g.square_center(square)
    h = g.SQUARE_M * 0.35
    c0, r0 = sim_model.board_to_pixel(cam, x - h, y + h)
    c1, r1 = sim_model.board_to_pixel(cam, x + h, y - h)
    return float(img[int(r0) : int(r1), int(c0) : int(c1)].mean())


def test_empty_board_colours_and_frame(world: World) -> None:
    world.reset("8/8/8/8/8/8/8/8 w - - 0 1")
    img = world.render()
    cam = world.camera
    assert img.shape == (250, 250) and img.dtype == np.uint8
    for sq in ("a1", "c3", "h8", "e5"):
        assert abs(_square_mean(img, cam, sq) - 255 * sim_model.DARK_SQUARE_GRAY) < 12, sq
    for sq in ("h1", "a8", "d5", "e4"):
        assert abs(_square_mean(img, cam, sq) - 255 * sim_model.LIGHT_SQUARE_GRAY) < 12, sq
    # Border frame just outside a1's corner, table beyond it.
    c, r = sim_model.board_to_pixel(cam, -4 * g.SQUARE_M - 0.015, -4 * g.SQUARE_M - 0.015)
    assert abs(float(img[int(r), int(c)]) - 255 * sim_model.BORDER_GRAY) < 12


@pytest.mark.parametrize(
    ("piece", "square"),
    [("whitequeen1", "d5"), ("blackpawn3", "b2"), ("blackknight1", "g7"), ("whiterook2", "a1")],
)
def test_teleported_piece_shows_on_its_square(world: World, piece: str, square: str) -> None:
    world.reset("8/8/8/8/8/8/8/8 w - - 0 1")
    empty = world.render().copy()
    assert world.teleport(piece, square) == square
    img = world.render()
    cam = world.camera
    white = piece.startswith("white")
    changed = []
    for sq in (f + r for f in g.FILES for r in g.RANKS):
        delta = _square_mean(img, cam, sq) - _square_mean(empty, cam, sq)
        if abs(delta) > 15:
            changed.append((sq, delta))
    assert [sq for sq, _ in changed] == [square]
    assert (changed[0][1] > 0) == white


def test_arms_at_rest_do_not_occlude_squares(world: World) -> None:
    world.reset("8/8/8/8/8/8/8/8 w - - 0 1")
    img = world.render()  # arms at rest (reset): every square shows its own colour
    cam = world.camera
    for sq in (f + r for f in g.FILES for r in g.RANKS):
        fi, ri = g.FILES.index(sq[0]), g.RANKS.index(sq[1])
        want = sim_model.DARK_SQUARE_GRAY if (fi + ri) % 2 == 0 else sim_model.LIGHT_SQUARE_GRAY
        assert abs(_square_mean(img, cam, sq) - 255 * want) < 12, sq


def test_teleport_off_goes_to_capturing_arms_tray(world: World) -> None:
    world.reset(START_FEN)
    assert world.teleport("whitepawn5", "off") == "tray:b:0"
    assert world.teleport("blackqueen", "off") == "tray:w:0"
    assert world.teleport("whitepawn6", "off") == "tray:b:1"
    p = world.piece_pose("whitepawn5")
    assert math.dist((p.x_m, p.y_m), g.tray_slot_xy("b", 0)) < 1e-9


def test_teleport_refusals_change_nothing(world: World) -> None:
    world.reset(START_FEN)
    qpos = world.data.qpos.copy()
    for piece, space, code in [
        ("whitepawn9", "e4", "unknown_piece"),
        ("whitepawn5", "i9", "unknown_space"),
        ("whitepawn5", "e7", "occupied"),
    ]:
        with pytest.raises(Refused) as err:
            world.teleport(piece, space)
        assert err.value.code == code
    assert np.array_equal(qpos, world.data.qpos)


def test_reset_uses_reserve_and_faults_when_exhausted(world: World) -> None:
    placed = world.reset("QQQQ4/8/8/8/8/8/8/k6K w - - 0 1")
    queens = sorted(placed[sq] for sq in ("a8", "b8", "c8", "d8"))
    assert queens == ["whitequeen1", "whitequeen2", "whitequeen3", "whitequeen4"]
    assert world.board()["h1"] == "whiteking1"
    with pytest.raises(Refused) as err:
        world.reset("QQQQQQ2/8/8/8/8/8/8/k6K w - - 0 1")
    assert err.value.code == "reserve_exhausted" and "6 white queen" in err.value.message
    with pytest.raises(Refused) as err:
        world.reset("8/8/8/8/8/8/8/PPPPPPPPP w - - 0 1")
    assert err.value.code == "invalid_fen"


def test_camera_offset_moves_the_image_and_sizes_are_configurable() -> None:
    shifted = sim_model.CameraConfig(
        offset_xyz_m=(0.005, 0.0, 0.0), offset_rpy_rad=(0.0, 0.0, math.radians(1.0))
    )
    wide = sim_model.CameraConfig(width_px=320, height_px=240, rgb=True)
    images = []
    for cam in (sim_model.CameraConfig(), shifted, wide):
        w = World(SimConfig(camera=cam))
        w.reset(START_FEN)
        images.append(w.render())
        w.close()
    assert images[1].shape == images[0].shape
    assert np.abs(images[1].astype(int) - images[0]).mean() > 2
    assert images[2].shape == (240, 320, 3)


KNOCKING = dataclasses.replace(examples.POINT_TO_POINT, carrying=examples.POINT_TO_POINT.free)
"""A carry as fast as a free move (0.5 m/s): the knocked pawn tumbles."""


def test_sleeping_world_moves_pieces_like_an_awake_one() -> None:
    """Sleeping islands change speed, not outcome: a pick/place whose carried piece knocks a
    sleeping one over ends with the same poses as with every body awake, the released piece
    lands on the surface, and the resting pieces really sleep."""
    fen = "rnbqkbnr/ppp1pppp/8/8/8/3p4/PPPPPPPP/RNBQKBNR w KQkq - 0 1"
    ends = []
    for sleep in (True, False):
        w = World(SimConfig(sleep=sleep))
        w.reset(fen)
        w.step(100)
        asleep_before = w.sleeping_pieces()
        h = g.PIECES["pawn"].height_m
        # e2 -> c4 carried low and fast, straight over the black pawn on d3.
        w.run_trajectory(examples.pick_place("w", "e2", "c4", carry_z_m=h + 0.02, config=KNOCKING))
        w.step(300)
        ends.append(({p.piece: p for p in w.piece_poses()}, asleep_before, w.sleeping_pieces()))
        w.close()
    (slept, asleep_a, asleep_b), (awake, none_a, none_b) = ends
    assert asleep_a == len(g.ALL_PIECES) and asleep_b > len(g.ALL_PIECES) // 2
    assert none_a == none_b == 0
    for name, p in slept.items():
        q = awake[name]
        if name != "blackpawn4":
            assert math.hypot(p.x_m - q.x_m, p.y_m - q.y_m) < 2e-4, name
            assert abs(p.z_m - q.z_m) < 2e-4 and abs(p.tilt_rad - q.tilt_rad) < 0.01, name
    # The knocked pawn tumbles (chaotic: where exactly it rolls differs), in both worlds.
    d3 = g.square_center("d3")
    for knocked in (slept["blackpawn4"], awake["blackpawn4"]):
        assert math.hypot(knocked.x_m - d3[0], knocked.y_m - d3[1]) > 0.02
        assert knocked.tilt_rad > 1.0
    assert slept["whitepawn5"].square == "c4" and abs(slept["whitepawn5"].z_m) < 5e-4


def test_trajectory_check_refuses_the_first_fault_a_point_by_point_check_finds(
    world: World,
) -> None:
    """check_trajectory screens all points at once; on trajectories with faults put in at
    random (joint, Cartesian or time values) it refuses exactly what checking each point in
    order refuses: the same first point, code and message."""
    world.reset(START_FEN)
    base = examples.pick_place("w", "e2", "e4")
    spec, limits = g.ARMS["w"], joint_limits(g.ARMS["w"])
    names = ("t_s", "shoulder_rad", "elbow_rad", "quill_m", "x_m", "y_m", "z_m")
    rng = random.Random(11)
    codes = set()
    for _ in range(150):
        pts = list(base.points)
        for _ in range(rng.choice((1, 2))):
            i = rng.randrange(len(pts))
            name = rng.choice(names)
            delta = rng.choice((-0.0019, -0.0005, 0.0009, 0.00101, 0.005, 0.1, -0.5, math.nan))
            pts[i] = dataclasses.replace(pts[i], **{name: getattr(pts[i], name) + delta})
        traj = dataclasses.replace(base, points=tuple(pts))
        try:
            for i, p in enumerate(pts):
                check_point(spec, limits, i, p, pts[i - 1] if i else None)
            expected = None
        except Refused as exc:
            expected = (exc.code, exc.message)
        try:
            world.check_trajectory(traj)
            got = None
        except Refused as exc:
            got = (exc.code, exc.message)
        assert got == expected
        if expected:
            codes.add(expected[0])
    assert {"joint_limit", "below_board", "bad_trajectory", "velocity_limit"} <= codes
    q = np.array([(p.shoulder_rad, p.elbow_rad, p.quill_m) for p in base.points])
    fk = [kin.forward(spec, kin.Joints(*row)) for row in q.tolist()]
    assert np.allclose(kin.forward_many(spec, q), fk, rtol=0, atol=1e-12)
