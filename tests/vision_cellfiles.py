"""Cells made of cell files (services/common/cell.py), rendered by the sim's real World: the
shipped ones, and seeded variations of them that vision has never seen.

`random_cell` draws one variation of a cell: board and piece colours, the board's texture and
its seed, the lights (the headlight at another level, one or two lamps at any place and
strength, or a single low lamp beside the board), and the camera pose (turned up to 10 degrees
about the point it looks at, moved up to 5 cm, the image turned by any angle). Where the turned
board would leave the image the lens is widened just enough (the cell file's own camera check).
"""

from __future__ import annotations

import math
import random
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import chess
import numpy as np

from schemas.messages import CameraIntrinsics
from services.common import cell as cellfile
from services.sim import model as sim_model
from services.sim.world import SimConfig, World
from services.vision.learned import LearnedVision
from services.vision.learned_core import intrinsics_for_cell
from tests.cell_toml import toml_lines
from tests.vision_scenes import Scene

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = (ROOT / "deploy/cells/paper.toml", ROOT / "deploy/cells/tournament.toml")
STAUNTON = ROOT / "tests/data/staunton_overhead.toml"
"""The paper cell with the Staunton look: boxwood and ebony in gray under a key light."""
Rgb = tuple[float, float, float]


def cell_world(
    cell: cellfile.Cell,
    seed: int = 0,
    *,
    noise_std: float | None = None,
    light_jitter: float | None = None,
) -> World:
    """The sim's World of a cell, its camera with the cell's noise and light change (or those
    given), rendering as the sim service does."""
    cam = sim_model.CameraConfig.from_cell(cell.camera)
    cam = replace(
        cam,
        noise_std=cam.noise_std if noise_std is None else noise_std,
        lighting_jitter=cam.lighting_jitter if light_jitter is None else light_jitter,
    )
    return World(SimConfig(cell=cell, camera=cam, seed=seed))


def intrinsics(cell: cellfile.Cell) -> CameraIntrinsics:
    """What vision is told of a cell (the service's own reading of the cell file)."""
    return intrinsics_for_cell(cell)


@contextmanager
def learned_at_start(
    cell: cellfile.Cell,
    seed: int,
    max_offset_m: float = 0.0,
    **world_options: float | None,
) -> Iterator[tuple[World, Scene, LearnedVision]]:
    """The cell's world (cell_world's options), its scene in the start position (pieces
    nudged up to max_offset_m by random.Random(seed)) and a vision learned from its image;
    the world is closed after."""
    world = cell_world(cell, seed, **world_options)
    try:
        scene = Scene(world, random.Random(seed), max_offset_m)
        scene.reset(chess.STARTING_FEN)
        vision = LearnedVision(intrinsics(cell))
        vision.learn(world.render(), chess.STARTING_FEN)
        yield world, scene, vision
    finally:
        world.close()


def _tinted(rng: random.Random, lo: float, hi: float, hue: Rgb) -> Rgb:
    v = rng.uniform(lo, hi)
    return tuple(min(1.0, max(0.0, v * h * (1 + rng.uniform(-0.05, 0.05)))) for h in hue)  # type: ignore[return-value]


_HUES: tuple[Rgb, ...] = (
    (1.0, 1.0, 1.0),
    (1.15, 0.95, 0.75),
    (1.2, 0.9, 0.6),
    (0.85, 1.1, 0.8),
    (0.9, 0.95, 1.15),
)
"""Gray, two woods, a green vinyl, a blue one (each a tint of the drawn level)."""


def _colours(rng: random.Random, dark: bool) -> tuple[cellfile.BoardLook, cellfile.PiecesLook]:
    """Board and piece colours: a set stands out from its board (white pieces at least 1.15
    times the light squares, black ones at most 0.6 times the dark squares); `dark`: a dark
    board in a near-black frame."""
    hue = rng.choice(_HUES)
    if dark:
        light, dk = _tinted(rng, 0.32, 0.45, hue), _tinted(rng, 0.12, 0.2, hue)
        border = _tinted(rng, 0.03, 0.07, hue)
    else:
        light, dk = _tinted(rng, 0.5, 0.8, hue), _tinted(rng, 0.18, 0.42, hue)
        border = (
            _tinted(rng, 0.03, 0.12, hue) if rng.random() < 0.4 else _tinted(rng, 0.2, 0.6, hue)
        )
    white = _tinted(
        rng, min(1.0, 1.15 * max(light)) / max(hue), 1.0 / max(hue), rng.choice(_HUES[:3])
    )
    black = _tinted(rng, 0.02, 0.6 * min(dk), (1.0, 1.0, 1.0))
    board = cellfile.BoardLook(
        light_rgb=light,
        dark_rgb=dk,
        border_rgb=border,
        texture=rng.choice(("flat", "wood", "vinyl")),
        texture_seed=rng.randrange(1_000_000),
    )
    return board, cellfile.PiecesLook(white_rgb=white, black_rgb=black)


def _lights(rng: random.Random, low_lamp: bool) -> tuple[tuple[cellfile.Light, ...], float]:
    """(lights, ambient): the headlight alone at another level, one or two lamps anywhere
    above, or (`low_lamp`) a single lamp low beside the board."""
    if low_lamp:
        a = rng.uniform(0, 2 * math.pi)
        r, z = rng.uniform(0.45, 0.7), rng.uniform(0.3, 0.55)
        return (
            (
                cellfile.Light(
                    position_m=(r * math.cos(a), r * math.sin(a), z),
                    diffuse=rng.uniform(0.55, 0.85),
                    shadows=True,
                ),
            ),
            rng.uniform(0.12, 0.25),
        )
    kind = rng.random()
    if kind < 0.35:
        return (), rng.uniform(0.3, 0.6)
    lights = []
    for _ in range(1 if kind < 0.7 else 2):
        a = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(0.0, 0.6)
        lights.append(
            cellfile.Light(
                position_m=(r * math.cos(a), r * math.sin(a), rng.uniform(0.9, 1.6)),
                diffuse=rng.uniform(0.3, 0.7),
                shadows=rng.random() < 0.6,
            )
        )
    return tuple(lights), rng.uniform(0.2, 0.4)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: v turned by `angle` about the unit `axis`."""
    out: np.ndarray = (
        v * math.cos(angle)
        + np.cross(axis, v) * math.sin(angle)
        + axis * np.dot(axis, v) * (1 - math.cos(angle))
    )
    return out


def _camera(rng: random.Random, base: cellfile.CameraSpec) -> cellfile.CameraSpec:
    """The shipped camera turned up to 10 degrees about its target (about the vertical and
    about a level axis), moved up to 5 cm, its target up to 3 cm, the image turned by any
    angle."""
    eye, target = np.asarray(base.position_m), np.asarray(base.look_at_m)
    d = math.radians(10.0)
    v = _rotate(eye - target, np.array([0.0, 0.0, 1.0]), rng.uniform(-d, d))
    level = np.cross(v, [0.0, 0.0, 1.0])
    level = (
        level / np.linalg.norm(level) if np.linalg.norm(level) > 1e-9 else np.array([1.0, 0.0, 0.0])
    )
    v = _rotate(v, level, rng.uniform(-d, d))
    new_eye = target + v + np.array([rng.uniform(-0.05, 0.05) for _ in range(3)])
    new_target = target + np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0])
    right, up, _back = (np.asarray(a) for a in base.axes())
    roll = rng.uniform(0, 2 * math.pi)
    new_up = math.cos(roll) * up + math.sin(roll) * right
    return replace(base, position_m=_xyz(new_eye), look_at_m=_xyz(new_target), up=_xyz(new_up))


def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def random_cell(
    rng: random.Random,
    base: cellfile.Cell,
    *,
    dark: bool | None = None,
    low_lamp: bool | None = None,
    name: str = "random",
) -> cellfile.Cell:
    """One variation of `base` drawn from `rng` (see the module's docstring); `dark` and
    `low_lamp` force a dark board in a dark frame or a single low lamp (None: drawn). The
    geometry, the arms and the piece set stay the base's."""
    dark = rng.random() < 0.25 if dark is None else dark
    low_lamp = rng.random() < 0.25 if low_lamp is None else low_lamp
    board, pieces = _colours(rng, dark)
    lights, ambient = _lights(rng, low_lamp)
    camera = _camera(rng, base.camera)
    cell = replace(
        base,
        name=name,
        path=None,
        board=board,
        pieces=replace(pieces, set=base.pieces.set),
        lights=lights,
        ambient=ambient,
        camera=camera,
    )
    for _ in range(40):  # widen the lens until the whole board is in the image
        try:
            cellfile.check_cell(cell)
            return cell
        except cellfile.CellError:
            cell = replace(cell, camera=replace(cell.camera, fovy_deg=cell.camera.fovy_deg * 1.03))
    raise AssertionError(f"no lens shows the whole board from {cell.camera}")


def random_cells(n: int, seed: int, bases: tuple[cellfile.Cell, ...]) -> list[cellfile.Cell]:
    """n variations, about each base in turn: the first a dark board in a dark frame, the
    second a single low lamp, every fourth after them likewise; the rest drawn."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        base = bases[i % len(bases)]
        out.append(
            random_cell(
                rng,
                base,
                dark=True if i % 4 == 0 else None,
                low_lamp=True if i % 4 == 1 else None,
                name=f"random{i}-{base.name}",
            )
        )
    return out


def write_cell_file(cell: cellfile.Cell, base: Path, out: Path) -> Path:
    """`cell` (a variation of the cell file `base`) as a cell file, for real processes: the
    base's tables with the variation's look, lights and camera pose (the geometry, arms and
    monitor stay the base's)."""
    data = tomllib.loads(base.read_text())
    b, p, c = cell.board, cell.pieces, cell.camera
    data["name"] = cell.name
    data["board"].update(
        light_rgb=list(b.light_rgb),
        dark_rgb=list(b.dark_rgb),
        border_rgb=list(b.border_rgb),
        texture=b.texture,
        texture_seed=b.texture_seed,
    )
    data["pieces"].update(white_rgb=list(p.white_rgb), black_rgb=list(p.black_rgb))
    data["camera"].update(
        position_m=list(c.position_m),
        look_at_m=list(c.look_at_m),
        up=list(c.up),
        fovy_deg=c.fovy_deg,
    )
    data["ambient"] = {"level": cell.ambient}
    data["light"] = [
        {"position_m": list(lt.position_m), "diffuse": lt.diffuse, "shadows": lt.shadows}
        for lt in cell.lights
    ]
    lines = toml_lines(data)
    out.write_text("\n".join(lines) + "\n")
    if cellfile.load_cell(out).name != cell.name:
        raise AssertionError(f"{out} does not load as {cell.name}")
    return out
