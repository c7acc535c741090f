"""The cell file: the loader (every key, every refusal, defaults = today's constants) and the
shipped cells building a MuJoCo model that steps without a warning."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from services.common import cell as cellfile
from services.common import geometry as g
from services.common.cell import CellError, load_cell, parse_cell
from services.planner.config import PlannerConfig, cell_limits
from services.sim import model as sim_model

ROOT = Path(__file__).resolve().parents[1]
CELLS = sorted((ROOT / "deploy" / "cells").glob("*.toml"))


def _cell(text: str, tmp_path: Path) -> cellfile.Cell:
    path = tmp_path / "cell.toml"
    path.write_text(text)
    return load_cell(path)


def _refused(text: str, tmp_path: Path) -> str:
    with pytest.raises(CellError) as info:
        _cell(text, tmp_path)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_defaults_are_todays_constants() -> None:
    c = cellfile.PAPER_CELL
    geo = c.geometry
    assert geo.square_m == g.SQUARE_M and geo.border_m == g.BOARD_BORDER_M
    assert geo.half_plate_m == g.HALF_PLATE_M and geo.tallest_piece_m == g.TALLEST_PIECE_M
    assert geo.pieces == g.PIECES and geo.arms == g.ARMS
    assert geo.trays.slots == g.TRAY_SLOTS and geo.trays.pitch_m == g.SLOT_PITCH_M
    assert geo.trays.origin_xy_m == g.TRAY_ORIGIN_XY_M
    assert geo.trays.reserve_origin_xy_m == g.RESERVE_ORIGIN_XY_M
    assert c.board.light_rgb == (sim_model.LIGHT_SQUARE_GRAY,) * 3
    assert c.board.dark_rgb == (sim_model.DARK_SQUARE_GRAY,) * 3
    assert c.board.border_rgb == (sim_model.BORDER_GRAY,) * 3
    assert c.pieces.white_rgb == (sim_model.WHITE_PIECE_GRAY,) * 3
    assert c.pieces.black_rgb == (sim_model.BLACK_PIECE_GRAY,) * 3
    assert c.pieces.set == "shapes" and c.lights == ()
    assert c.ambient == sim_model.HEADLIGHT_AMBIENT
    assert 1.0 - c.ambient == pytest.approx(sim_model.HEADLIGHT_DIFFUSE)
    assert sim_model.CameraConfig.from_cell(c.camera).spec == c.camera
    assert c.camera.fovy_deg == sim_model.CameraConfig().fovy_deg
    free, carrying = cell_limits(geo)
    assert (free, carrying) == (PlannerConfig().free, PlannerConfig().carrying)
    assert load_cell(None) == c


def test_paper_toml_is_the_default_cell() -> None:
    paper = load_cell(ROOT / "deploy" / "cells" / "paper.toml")
    assert dataclasses.replace(paper, name="paper", path=None) == cellfile.PAPER_CELL
    assert paper.path == str(ROOT / "deploy" / "cells" / "paper.toml")


def test_the_default_cell_renders_todays_mjcf() -> None:
    """No cell and the paper cell give the very same model text."""
    assert sim_model.build_mjcf() == sim_model.build_mjcf(None, cellfile.PAPER_CELL)


def test_every_key_is_read(tmp_path: Path) -> None:
    c = _cell(
        """
name = "mine"
[board]
square_m = 0.055
border_m = 0.02
light_rgb = [0.9, 0.8, 0.7]
dark_rgb = [0.3, 0.2, 0.1]
border_rgb = [0.1, 0.1, 0.1]
texture = "wood"
texture_seed = 5
[pieces]
set = "staunton"
white_rgb = [0.9, 0.85, 0.7]
black_rgb = [0.1, 0.05, 0.05]
[pieces.height_m]
king = 0.095
[pieces.base_m]
king = 0.040
[camera]
position_m = [0.0, -0.1, 1.3]
look_at_m = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
fovy_deg = 30.0
width_px = 320
height_px = 240
color = "rgb"
noise_std = 1.0
light_jitter = 0.02
[[light]]
position_m = [0.3, 0.3, 1.5]
diffuse = 0.6
shadows = false
[ambient]
level = 0.3
[arms.w]
base_m = [0.0, -0.37]
yaw_rad = 1.5
upper_link_m = 0.33
fore_link_m = 0.31
link_height_m = 0.31
shoulder_range_rad = [-2.59, 2.59]
elbow_range_rad = [-2.6, 2.6]
quill_range_m = [0.0, 0.27]
shoulder_max_velocity_rad_s = 2.5
elbow_max_velocity_rad_s = 3.5
quill_max_velocity_m_s = 0.5
rest_m = [0.33, -0.28, 0.21]
max_speed_m_s = 0.4
max_accel_m_s2 = 1.5
max_jerk_m_s3 = 15.0
carry_max_speed_m_s = 0.25
carry_max_accel_m_s2 = 0.8
carry_max_jerk_m_s3 = 8.0
[trays]
slots = 24
columns = 4
pitch_m = 0.052
origin_m = [0.29, -0.03]
reserve_columns = 3
reserve_origin_m = [-0.29, -0.03]
[magnet]
grip_radius_m = 0.007
release_scatter_mm = 1.5
slip_accel_m_s2 = 4.0
""",
        tmp_path,
    )
    assert c.name == "mine"
    assert (c.geometry.square_m, c.geometry.border_m) == (0.055, 0.02)
    assert c.board == cellfile.BoardLook(
        (0.9, 0.8, 0.7), (0.3, 0.2, 0.1), (0.1, 0.1, 0.1), "wood", 5
    )
    assert c.pieces == cellfile.PiecesLook("staunton", (0.9, 0.85, 0.7), (0.1, 0.05, 0.05))
    assert c.geometry.pieces["king"] == g.PieceSpec(0.095, 0.040)
    assert c.geometry.pieces["pawn"] == g.PIECES["pawn"]
    assert c.camera == cellfile.CameraSpec(
        (0.0, -0.1, 1.3), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 30.0, 320, 240, "rgb", 1.0, 0.02
    )
    assert c.lights == (cellfile.Light((0.3, 0.3, 1.5), 0.6, False),)
    assert c.ambient == 0.3
    w = c.geometry.arms["w"]
    assert (w.base_xy_m, w.base_yaw_rad, w.upper_link_m, w.fore_link_m, w.link_height_m) == (
        (0.0, -0.37),
        1.5,
        0.33,
        0.31,
        0.31,
    )
    assert (w.shoulder_range_rad, w.elbow_range_rad, w.quill_range_m) == (
        (-2.59, 2.59),
        (-2.6, 2.6),
        (0.0, 0.27),
    )
    assert (
        w.shoulder_max_velocity_rad_s,
        w.elbow_max_velocity_rad_s,
        w.quill_max_velocity_m_s,
        w.rest_xyz_m,
    ) == (2.5, 3.5, 0.5, (0.33, -0.28, 0.21))
    assert (
        w.max_speed_m_s,
        w.max_accel_m_s2,
        w.max_jerk_m_s3,
        w.carry_max_speed_m_s,
        w.carry_max_accel_m_s2,
        w.carry_max_jerk_m_s3,
    ) == (0.4, 1.5, 15.0, 0.25, 0.8, 8.0)
    assert c.geometry.arms["b"] == g.ARMS["b"]
    assert c.geometry.trays == g.TrayLayout(24, 4, 0.052, (0.29, -0.03), 3, (-0.29, -0.03))
    assert c.magnet == cellfile.MagnetSpec(0.007, 1.5, 4.0)
    assert cell_limits(c.geometry)[1].max_acceleration_m_s2 == 0.8


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ("[board\nsquare_m = 1", "malformed TOML"),
        ("[board]\nsquare_mm = 52", "unknown key board.square_mm"),
        ("[board]\nsqaure_m = 0.05", "unknown key board.sqaure_m"),
        ("[boards]\nsquare_m = 0.05", "unknown key boards"),
        ("[pieces.height_m]\nemperor = 0.1", "unknown key pieces.height_m.emperor"),
        ("[arms.c]\nbase_m = [0, 0]", "unknown key arms.c"),
        ("[[light]]\ncolour = 1", "unknown key light[0].colour"),
        ("[board]\nsquare_m = 52", "board.square_m = 52: want 0.02..0.12 m"),
        ('[board]\nsquare_m = "52 mm"', "board.square_m: want a number"),
        ("[board]\nlight_rgb = [200, 200, 200]", "board.light_rgb[0] = 200"),
        ("[board]\nlight_rgb = [0.5, 0.5]", "board.light_rgb: want a list of 3 numbers"),
        (
            '[board]\ntexture = "marble"',
            "board.texture = 'marble': want one of flat | wood | vinyl",
        ),
        ('[pieces]\nset = "lego"', "pieces.set"),
        ('[camera]\ncolor = "bgr"', "camera.color"),
        ("[camera]\nwidth_px = 250.5", "camera.width_px: want an integer"),
        ("[camera]\nfovy_deg = 0.3", "camera.fovy_deg = 0.3"),
        ("[[light]]\nshadows = 1", "light[0].shadows: want true or false"),
        ("[ambient]\nlevel = 1.5", "ambient.level = 1.5"),
        ("[arms.w]\nelbow_range_rad = [2.0, -2.0]", "arms.w.elbow_range_rad"),
        ("[arms.w]\nshoulder_range_deg = [-150, 150]", "unknown key arms.w.shoulder_range_deg"),
        ("[trays]\nslots = 10", "trays.slots = 10: want 15..64"),
        ("[magnet]\nrelease_scatter_mm = -1", "magnet.release_scatter_mm"),
        ("name = 3", "name: want a one-line name"),
        ("[monitor]\nrange_m = 3", "unknown key monitor.range_m"),
        ("[monitor]\nfovy_deg = 200", "monitor.fovy_deg = 200"),
        ("[monitor]\nwidth_px = 4096", "monitor.width_px = 4096: want 16..480"),
    ],
)
def test_a_bad_key_is_refused_naming_it(text: str, names: str, tmp_path: Path) -> None:
    assert names in _refused(text, tmp_path)


def test_an_unreadable_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CellError, match="cannot read the cell file"):
        load_cell(tmp_path / "missing.toml")


def test_a_square_the_arm_cannot_reach_is_refused(tmp_path: Path) -> None:
    message = _refused("[arms.w]\nupper_link_m = 0.25\nfore_link_m = 0.25", tmp_path)
    assert message.startswith(f"{tmp_path / 'cell.toml'}: arms.w cannot reach square")
    assert "outside the reach" in message


def test_a_tray_slot_the_arm_cannot_reach_is_refused(tmp_path: Path) -> None:
    message = _refused("[trays]\norigin_m = [0.5, -0.04]", tmp_path)
    assert "cannot reach trays slot" in message


def test_a_reserve_slot_the_arm_cannot_reach_is_refused(tmp_path: Path) -> None:
    message = _refused("[trays]\nreserve_origin_m = [-0.6, -0.04]", tmp_path)
    assert "cannot reach reserve slot of whitequeen2" in message


def test_a_tray_on_the_board_is_refused(tmp_path: Path) -> None:
    assert "lies on the board plate" in _refused("[trays]\norigin_m = [0.1, -0.04]", tmp_path)


def test_a_quill_too_short_to_carry_is_refused(tmp_path: Path) -> None:
    assert "below the carry height" in _refused("[arms.b]\nquill_range_m = [0.0, 0.15]", tmp_path)


def test_a_piece_wider_than_a_square_is_refused(tmp_path: Path) -> None:
    message = _refused("[pieces.base_m]\nking = 0.06", tmp_path)
    assert "pieces.base_m.king = 0.06 m is wider than a square (board.square_m = 0.052 m)" in (
        message
    )


@pytest.mark.parametrize(
    ("camera", "why"),
    [
        ("fovy_deg = 15.0", "falls at pixel"),
        ("position_m = [0.3, 0.0, 1.2]\nlook_at_m = [0.3, 0.0, 0.0]", "falls at pixel"),
        (
            "position_m = [0.0, 0.0, -1.0]\nup = [0.0, 1.0, 0.0]\nlook_at_m = [0.0, 0.0, -2.0]",
            "behind it",
        ),
        ("up = [0.0, 0.0, 1.0]", "camera.up"),
    ],
)
def test_a_camera_that_does_not_see_the_whole_board_is_refused(
    camera: str, why: str, tmp_path: Path
) -> None:
    message = _refused(f"[camera]\n{camera}", tmp_path)
    assert why in message


def _in_view(cam: cellfile.CameraSpec, point: tuple[float, float, float]) -> bool:
    col, row, depth = cam.project(point)
    return depth > 0 and 0 <= col <= cam.width_px and 0 <= row <= cam.height_px


def _margin_corners(geo: g.Geometry, margin_m: float) -> list[tuple[float, float, float]]:
    x0, x1, y0, y1 = cellfile.workspace_box_m(geo)
    return [
        (x, y, z)
        for x in (x0 - margin_m, x1 + margin_m)
        for y in (y0 - margin_m, y1 + margin_m)
        for z in (0.0, cellfile.MONITOR_WATCH_HEIGHT_M)
    ]


@pytest.mark.parametrize("path", CELLS, ids=[p.stem for p in CELLS])
def test_the_monitor_sees_trays_reserve_and_a_margin_the_vision_camera_does_not(
    path: Path,
) -> None:
    """Issue 23: an intrusion is anything in the board, tray or reserve area; the vision
    camera sees the board and its edge only, the monitor's sensor all of it and 25 cm more."""
    c = load_cell(path)
    monitor = c.monitor.pinhole
    slots = [
        c.geometry.tray_slot_xy(a, s) for a in g.ARM_IDS for s in (0, c.geometry.trays.slots - 1)
    ]
    slots += [c.geometry.reserve_slot_xy(n) for n in g.RESERVE_PIECES]
    for x, y in slots:
        assert _in_view(monitor, (x, y, 0.0))
    assert not all(_in_view(c.camera, (x, y, 0.0)) for x, y in slots)
    assert all(_in_view(monitor, p) for p in _margin_corners(c.geometry, cellfile.MONITOR_MARGIN_M))
    assert not all(_in_view(monitor, p) for p in _margin_corners(c.geometry, 0.35))


def test_a_cell_without_monitor_gets_one_at_its_camera_sized_to_the_workspace(
    tmp_path: Path,
) -> None:
    c = _cell("[camera]\nposition_m = [0.0, -0.1, 1.4]\nfovy_deg = 22.0", tmp_path)
    m = c.monitor
    assert (m.position_m, m.look_at_m, m.up) == (c.camera.position_m, (0, 0, 0), (0, 1, 0))
    assert (m.width_px, m.height_px) == (128, 128)
    assert m.fovy_deg == cellfile.monitor_fovy_deg(m.pinhole, c.geometry, 128, 128)
    assert all(_in_view(m.pinhole, p) for p in _margin_corners(c.geometry, 0.25))
    narrower = dataclasses.replace(m, fovy_deg=m.fovy_deg - 1.0).pinhole
    assert not all(_in_view(narrower, p) for p in _margin_corners(c.geometry, 0.25))
    assert c.camera.fovy_deg == 22.0  # the vision camera is not touched
    given = _cell(
        "[monitor]\nposition_m = [0.0, 0.0, 1.5]\nfovy_deg = 80.0\nwidth_px = 96", tmp_path
    )
    assert (given.monitor.position_m, given.monitor.fovy_deg) == ((0.0, 0.0, 1.5), 80.0)
    assert (given.monitor.width_px, given.monitor.height_px) == (96, 128)


@pytest.mark.parametrize(
    ("monitor", "why"),
    [
        ("fovy_deg = 24.45", "monitor does not see the whole workspace"),
        ("look_at_m = [0.0, 0.0, 2.0]", "monitor does not see the whole workspace"),
        ("up = [0.0, 0.0, 1.0]", "monitor.up"),
    ],
)
def test_a_monitor_that_does_not_see_the_workspace_is_refused(
    monitor: str, why: str, tmp_path: Path
) -> None:
    assert why in _refused(f"[monitor]\n{monitor}", tmp_path)


def test_the_model_has_the_monitor_s_camera_and_the_vision_camera_as_before() -> None:
    import mujoco

    text = sim_model.build_mjcf()
    narrow = dataclasses.replace(
        cellfile.PAPER_CELL, monitor=cellfile.MonitorSpec(fovy_deg=10.0, width_px=64)
    )
    other = sim_model.build_mjcf(None, narrow)
    overhead = [ln for ln in text.splitlines() if 'name="overhead"' in ln]
    assert overhead == [ln for ln in other.splitlines() if 'name="overhead"' in ln]
    model = mujoco.MjModel.from_xml_string(text)
    cam = model.camera(sim_model.MONITOR_CAMERA)
    assert float(model.cam_fovy[cam.id]) == pytest.approx(cellfile.PAPER_CELL.monitor.fovy_deg)
    assert tuple(model.cam_pos[cam.id]) == pytest.approx(cellfile.PAPER_CELL.monitor.position_m)


def test_the_tournament_camera_is_oblique_from_the_side() -> None:
    """40-60 deg from vertical; white's half on one side of the image, black's on the other."""
    t = load_cell(ROOT / "deploy" / "cells" / "tournament.toml")
    cam = t.camera
    d = [p - q for p, q in zip(cam.look_at_m, cam.position_m, strict=True)]
    tilt = math.degrees(math.acos(-d[2] / math.hypot(*d)))
    assert 40 <= tilt <= 60
    assert (cam.width_px, cam.height_px, cam.color) == (640, 480, "rgb")
    white = cam.project((0.0, -3 * t.geometry.square_m, 0.0))[0]
    black = cam.project((0.0, 3 * t.geometry.square_m, 0.0))[0]
    assert white < cam.width_px / 2 < black
    assert t.geometry.square_m == 0.057 and t.geometry.pieces["king"].height_m == 0.095


@pytest.mark.parametrize("path", CELLS, ids=[p.stem for p in CELLS])
def test_a_shipped_cell_builds_and_steps_without_a_mujoco_warning(path: Path) -> None:
    """In a fresh process (MuJoCo's warning counters are per MjData, its log global)."""
    code = f"""
import mujoco, sys
from services.common.cell import load_cell
from services.sim.world import SimConfig, World
w = World(SimConfig(cell=load_cell({str(path)!r})))
w.reset("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1")
for _ in range(500):
    w.step()
img = w.render()
bad = [int(i) for i in range(len(w.data.warning)) if w.data.warning[i].number]
print(img.shape, bad)
sys.exit(1 if bad else 0)
"""
    env = {**os.environ, "MUJOCO_GL": "egl"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stdout + out.stderr
    cam = load_cell(path).camera
    channels = ", 3" if cam.color == "rgb" else ""
    assert out.stdout.startswith(f"({cam.height_px}, {cam.width_px}{channels})")


def test_every_key_in_the_docs_is_in_paper_toml() -> None:
    """docs/CELL.md and paper.toml name the same keys."""
    data = tomllib.loads((ROOT / "deploy" / "cells" / "paper.toml").read_text())
    doc = (ROOT / "docs" / "CELL.md").read_text()
    for table, keys in data.items():
        if isinstance(keys, dict):
            for key, value in keys.items():
                if isinstance(value, dict):
                    for sub in value:
                        assert f"`{sub}`" in doc, f"{table}.{key}.{sub}"
                else:
                    assert f"`{key}`" in doc, f"{table}.{key}"
    parse_cell(data)


def test_the_sim_renders_the_pose_the_file_gives() -> None:
    """The oblique tournament camera looks along its look_at_m, and where CameraSpec.project
    puts a pawn the image shows it: boxwood on white's side, ebony on black's."""
    from services.sim.world import SimConfig, World

    t = load_cell(ROOT / "deploy" / "cells" / "tournament.toml")
    cam = t.camera
    w = dataclasses.replace(
        sim_model.CameraConfig.from_cell(cam), noise_std=0.0, lighting_jitter=0.0
    )
    position, (qw, qx, qy, qz) = sim_model.camera_pose(w)
    assert position == cam.position_m
    # The camera's -z axis, rotated by its quaternion, points from it at look_at_m.
    view = (-2 * (qx * qz + qw * qy), -2 * (qy * qz - qw * qx), -(1 - 2 * (qx * qx + qy * qy)))
    want = [a - b for a, b in zip(cam.look_at_m, cam.position_m, strict=True)]
    norm = math.hypot(*want)
    assert view == pytest.approx(tuple(v / norm for v in want), abs=1e-9)
    world = World(SimConfig(cell=t, camera=w))
    try:
        world.reset("rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1")
        img = world.render().astype(np.float64)
    finally:
        world.close()
    pawn = t.geometry.pieces["pawn"].height_m

    def seen(square: str) -> np.ndarray:
        x, y = t.geometry.square_center(square)
        col, row, _ = cam.project((x, y, pawn * 0.6))
        return np.asarray(img[int(row), int(col)])

    for file in "cdef":
        white, black = seen(f"{file}2"), seen(f"{file}7")
        assert white.mean() > 3 * black.mean(), (file, white, black)
        hue = white / white.max()
        assert hue == pytest.approx(
            np.array(t.pieces.white_rgb) / max(t.pieces.white_rgb), abs=0.05
        ), (file, white)
