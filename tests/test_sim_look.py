"""The Staunton look: meshes that are closed and of the cell's size, a model that loads and
steps without a warning, every piece seen where it stands, shadows away from the light, and
today's look untouched when none is asked for (real MuJoCo, EGL renders)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from services.common import geometry as g
from services.common import recording
from services.planner import examples
from services.sim import look as sim_look
from services.sim import model as sim_model
from services.sim import staunton
from services.sim.adapter import SimRobot
from services.sim.world import SimConfig, World

START_FEN = examples.START


@pytest.mark.parametrize("kind", g.PIECE_TYPES)
@pytest.mark.parametrize(
    "size", [(1.0, 1.0), (0.99, 1.0), (1.2, 1.1)], ids=["table1", "king95", "larger"]
)
def test_meshes_are_closed_and_of_the_requested_size(kind: str, size: tuple[float, float]) -> None:
    spec = g.PIECES[kind]
    height, base = spec.height_m * size[0], spec.base_diameter_m * size[1]
    for color in g.COLORS:
        parts = staunton.piece_meshes(kind, color, height_m=height, base_m=base)
        for mesh in parts:
            assert staunton.is_closed(mesh), (kind, mesh.name)
            assert staunton.signed_volume_m3(mesh) > 0, (kind, mesh.name)
        v = np.concatenate([m.vertices for m in parts])
        assert abs(v[:, 2].max() - height) <= 0.01 * height
        assert abs(v[:, 2].min()) < 1e-12
        assert abs(2 * np.hypot(v[:, 0], v[:, 1]).max() - base) <= 0.01 * base


def test_a_mesh_with_a_hole_is_not_closed() -> None:
    mesh = staunton.piece_meshes("pawn", "white", height_m=0.05, base_m=0.023)[0]
    holed = staunton.Mesh("holed", mesh.vertices, mesh.faces[1:])
    assert not staunton.is_closed(holed)
    flipped = staunton.Mesh(
        "flipped", mesh.vertices, np.vstack([mesh.faces[:1, ::-1], mesh.faces[1:]])
    )
    assert not staunton.is_closed(flipped)


def test_knights_face_the_opponent() -> None:
    for color, sign in (("white", 1.0), ("black", -1.0)):
        parts = staunton.piece_meshes("knight", color, height_m=0.059, base_m=0.027)
        muzzle = next(m for m in parts if m.name == "head2")
        assert sign * muzzle.vertices[:, 1].mean() > 0.003, color


def test_bad_sizes_and_types_are_refused() -> None:
    with pytest.raises(ValueError, match="must be positive"):
        staunton.piece_meshes("pawn", "white", height_m=0.0, base_m=0.02)
    with pytest.raises(ValueError, match="unknown piece type 'emperor'"):
        staunton.piece_meshes("emperor", "white", height_m=0.05, base_m=0.02)


def test_default_look_is_todays() -> None:
    look = sim_look.SceneLook()
    assert look.light_rgb == (sim_model.LIGHT_SQUARE_GRAY,) * 3
    assert look.dark_rgb == (sim_model.DARK_SQUARE_GRAY,) * 3
    assert look.border_rgb == (sim_model.BORDER_GRAY,) * 3
    assert look.white_rgb == (sim_model.WHITE_PIECE_GRAY,) * 3
    assert look.black_rgb == (sim_model.BLACK_PIECE_GRAY,) * 3
    assert look.piece_set == "shapes" and look.headlight and not look.shadows
    assert sim_model.build_mjcf() == sim_model.build_mjcf(look=look)
    assert "staunton_" not in sim_model.build_mjcf() and "<light" not in sim_model.build_mjcf()


def _no_warnings(world: World) -> bool:
    return [int(w.number) for w in world.data.warning] == [0] * len(world.data.warning)


def test_staunton_model_loads_steps_and_carries_without_a_warning() -> None:
    world = World(SimConfig(look=sim_look.STAUNTON_LOOK))
    m = world.model
    assert m.nlight == 2 and m.vis.headlight.diffuse.max() == 0
    meshes = {m.mesh(i).name for i in range(m.nmesh)}
    assert {
        "staunton_pawn",
        "staunton_rook",
        "staunton_king",
        "staunton_knight_white",
        "staunton_knight_black",
    } <= meshes
    world.reset(START_FEN)
    world.step(200)
    done = world.run_trajectory(examples.pick_place("w", "e2", "e4"))
    assert done.duration_s > 0
    p = world.piece_pose("whitepawn5")
    assert p.square == "e4" and math.dist((p.x_m, p.y_m), g.square_center("e4")) < 0.002
    assert _no_warnings(world)
    world.render()
    world.close()


def _segmentation(world: World) -> np.ndarray:
    """Body id of every pixel of the overhead camera (-1: nothing)."""
    cam = world.camera
    r = mujoco.Renderer(world.model, cam.height_px, cam.width_px)
    r.enable_segmentation_rendering()
    r.update_scene(world.data, "overhead")
    seg = r.render()
    r.close()
    geom = seg[:, :, 0]
    body = np.where(geom >= 0, world.model.geom_bodyid[np.maximum(geom, 0)], -1)
    return np.where(seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM), body, -1)


def test_every_piece_is_seen_where_it_stands() -> None:
    world = World(SimConfig(look=sim_look.STAUNTON_LOOK))
    placed = world.reset(START_FEN)
    world.teleport("whitepawn5", "e4")
    placed["e4"] = placed.pop("e2")
    seg = _segmentation(world)
    cam = world.camera
    for square, name in placed.items():
        body = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, f"piece_{name}")
        rows, cols = np.nonzero(seg == body)
        assert len(rows) >= 20, (name, len(rows))
        _, kind = g.piece_color_type(name)
        c, r = sim_model.board_to_pixel(cam, *g.square_center(square), g.PIECES[kind].height_m / 2)
        # Perspective leans tall pieces outward: their pixels still centre on their square.
        px_per_square = cam.focal_px * g.SQUARE_M / cam.height_m
        assert math.hypot(cols.mean() + 0.5 - c, rows.mean() + 0.5 - r) < 0.3 * px_per_square
    world.close()


def _shadow_direction(
    light_xyz: tuple[float, float, float], mode: Literal["baked", "map"]
) -> np.ndarray:
    """Unit image direction (col, row) from a lone king to the centroid of the pixels its
    shadow darkens (a render with the light casting shadows minus one without)."""
    frames = []
    for shadows in (True, False):
        look = dataclasses.replace(
            sim_look.STAUNTON_LOOK,
            shadow_mode=mode,
            lights=(sim_look.Light(position_m=light_xyz, diffuse=0.7, shadows=shadows),),
        )
        world = World(SimConfig(look=look))
        world.reset("8/8/8/8/4K3/8/8/k7 w - - 0 1")
        frames.append(world.render().astype(float))
        world.close()
    lit, flat = frames
    c, r = sim_model.board_to_pixel(world.camera, *world_xy("e4"))
    near = 1.5 * world.camera.focal_px * g.SQUARE_M / world.camera.height_m
    rows, cols = np.nonzero(flat - lit > 20)
    keep = np.hypot(cols + 0.5 - c, rows + 0.5 - r) < near  # the king's, not the other's
    rows, cols = rows[keep], cols[keep]
    assert len(rows) > 30
    d = np.array([cols.mean() + 0.5 - c, rows.mean() + 0.5 - r])
    unit: np.ndarray = d / np.linalg.norm(d)
    return unit


def world_xy(square: str) -> tuple[float, float]:
    return g.square_center(square)


@pytest.mark.parametrize("mode", ["baked", "map"])
@pytest.mark.parametrize("light", [(-0.45, -0.55, 1.1), (0.6, 0.3, 1.0)])
def test_shadows_fall_away_from_the_light(
    light: tuple[float, float, float], mode: Literal["baked", "map"]
) -> None:
    d = _shadow_direction(light, mode)
    lx, ly = world_xy("e4")
    away = np.array([lx - light[0], -(ly - light[1])])  # image rows grow toward -y
    away /= np.linalg.norm(away)
    assert float(d @ away) > math.cos(math.radians(25)), (d, away)


def test_board_texture_puts_a1_dark_and_its_neighbours_light() -> None:
    world = World(
        SimConfig(look=dataclasses.replace(sim_look.STAUNTON_LOOK, lights=(), ambient=1.0))
    )
    world.reset("8/8/8/8/8/8/8/8 w - - 0 1")
    img = world.render()
    cam = world.camera

    def at(square: str) -> float:
        c, r = sim_model.board_to_pixel(cam, *g.square_center(square))
        return float(img[int(r) - 3 : int(r) + 3, int(c) - 3 : int(c) + 3].mean())

    for dark, light in (("a1", "a2"), ("a1", "b1"), ("h8", "g8"), ("d4", "d5")):
        assert at(dark) + 40 < at(light), (dark, light)
    world.close()
    tex = sim_look.board_texture(sim_look.STAUNTON_LOOK, px=256)
    again = sim_look.board_texture(sim_look.STAUNTON_LOOK, px=256)
    other = sim_look.board_texture(
        dataclasses.replace(sim_look.STAUNTON_LOOK, texture_seed=2), px=256
    )
    assert np.array_equal(tex, again) and not np.array_equal(tex, other)


def test_a_baked_shadow_follows_its_piece() -> None:
    world = World(SimConfig(look=sim_look.STAUNTON_LOOK))
    world.reset("8/8/8/8/4K3/8/8/k7 w - - 0 1")
    cam = world.camera
    # The key light stands off a1's corner: e4's king throws its shadow toward f5.
    x, y = g.square_center("e4")
    c, r = sim_model.board_to_pixel(cam, x + 0.3 * g.SQUARE_M, y + 0.4 * g.SQUARE_M)

    def patch() -> float:
        img = world.render()
        return float(img[int(r) - 2 : int(r) + 2, int(c) - 2 : int(c) + 2].mean())

    shaded = patch()
    assert patch() == shaded  # nothing moved: the same bake
    world.teleport("whiteking1", "b2")
    assert patch() > shaded + 15
    world.close()


class _Publisher:
    """The one bus call SimRobot makes outside a route (ground truth after a command)."""

    def publish(self, route: object, msg: object) -> None:
        self.last = msg


def test_recording_logs_each_mesh_once_its_poses_the_lights_and_the_camera(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rrd = tmp_path / "look.rrd"
    stream = rr.RecordingStream("chessbot", recording_id="look-test")
    stream.save(str(rrd))
    previous = rr.set_thread_local_data_recording(stream)
    monkeypatch.setattr(recording, "_enabled", True)
    try:
        world = World(SimConfig(look=sim_look.STAUNTON_LOOK))
        world.reset(START_FEN)
        sim = SimRobot(world, _Publisher(), rerun_enabled=True)  # type: ignore[arg-type]
        sim.run_trajectory(examples.pick_place("w", "g1", "f3", "knight"), lambda: None)
        world.close()
    finally:
        rr.set_thread_local_data_recording(previous)
        stream.flush()
        stream.disconnect()
    meshes: dict[str, int] = {}
    poses: dict[str, list[str]] = {}
    roots = set()
    for chunk in RrdReader(str(rrd)).stream():
        path = chunk.entity_path.strip("/")
        roots.add("/".join(path.split("/")[:2]))
        names = chunk.to_record_batch().schema.names
        if path.startswith("scene/pieces/"):
            if any("vertex_positions" in n for n in names):
                assert chunk.is_static
                meshes[path] = meshes.get(path, 0) + chunk.num_rows
            if any("quaternion" in n for n in names):
                poses.setdefault(path, []).extend(["row"] * chunk.num_rows)
    assert len(meshes) == len(g.ALL_PIECES) and set(meshes.values()) == {1}
    assert len(poses["scene/pieces/whiteknight2"]) > 5  # carried: posed along its way
    assert len(poses["scene/pieces/blackking1"]) == 1  # at rest: posed once
    assert {"scene/lights", "scene/camera"} <= roots


@pytest.mark.parametrize("texture", ["flat", "wood", "vinyl"])
def test_every_board_texture_puts_dark_squares_where_they_belong(texture: str) -> None:
    look = dataclasses.replace(sim_look.STAUNTON_LOOK, texture=texture)  # type: ignore[arg-type]
    tex = sim_look.board_texture(look, px=256).astype(float).mean(axis=2)
    plate = 8 * g.SQUARE_M + 2 * g.BOARD_BORDER_M

    def at(square: str) -> float:
        x, y = g.square_center(square)
        c, r = int((x + plate / 2) / plate * 256), int((plate / 2 - y) / plate * 256)
        return float(tex[r - 2 : r + 2, c - 2 : c + 2].mean())

    assert at("a1") + 40 < at("b1") and at("h8") + 40 < at("h7")
    assert abs(float(tex[2:6, 2:6].mean()) - 255 * float(np.mean(look.border_rgb))) < 20
