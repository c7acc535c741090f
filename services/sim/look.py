"""How the cell looks: piece set and colours, board surface, lights (pure: numpy, no MuJoCo).

`SceneLook()` is today's look, the one vision reads: the flat-gray `shapes` set on flat gray
squares under a headlight, no shadows. `STAUNTON_LOOK` is a real board's: Staunton pieces in
boxwood and ebony on a wood-grain board with a border, lit by spot lights that cast soft shadows
over an ambient term, headlight off. services/sim/model.py turns a look into MJCF; the board's
texture is an image made here (`board_texture`) and written into the compiled model
(`apply_textures`), since MJCF has no inline texture data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from services.common import cell as cellfile
from services.common import geometry as g
from services.sim import shadows as sim_shadows
from services.sim import staunton

PieceSet = Literal["shapes", "staunton"]
Texture = Literal["flat", "wood", "vinyl"]
ShadowMode = Literal["baked", "map"]
Rgb = tuple[float, float, float]

BOARD_TEXTURE_PX = 512
"""Board texture edge: 0.93 mm a texel on the paper's 0.476 m plate, about a 640x480 overhead
camera's pixel on the board (and a quarter of 1024's bake and upload)."""
BOARD_TEXTURE_NAME = "board_tex"
"""The MJCF texture the board plane shows (replaced after compiling)."""
DEFAULT_SHADOW_SIZE = 1024
"""Shadow map edge, texels (bench/bench_render.py measures 512/1024/2048)."""


@dataclass(frozen=True)
class Light:
    """A spot light aimed at the board centre, wide enough to light the whole cell."""

    position_m: tuple[float, float, float]
    """Board frame."""
    diffuse: float = 0.6
    """Diffuse intensity, 0..1 (white light)."""
    shadows: bool = True
    """Casts shadows (the renderer's costliest feature: see bench/bench_render.py)."""
    bulb_radius_m: float = 0.02
    """Size of the bulb: the larger, the softer the shadow's edge (MuJoCo's bulbradius)."""
    cutoff_deg: float = 25.0
    """Half-angle of the cone; also the shadow map's field of view."""


@dataclass(frozen=True)
class SceneLook:
    """Everything about the cell's appearance; the defaults are today's (vision's) look."""

    piece_set: PieceSet = "shapes"
    """`shapes`: distinct footprints for overhead vision; `staunton`: turned meshes."""
    white_rgb: Rgb = (0.95, 0.95, 0.95)
    """White pieces' albedo."""
    black_rgb: Rgb = (0.10, 0.10, 0.10)
    """Black pieces' albedo."""
    light_rgb: Rgb = (0.65, 0.65, 0.65)
    """Light squares (h1, a8)."""
    dark_rgb: Rgb = (0.40, 0.40, 0.40)
    """Dark squares (a1, h8)."""
    border_rgb: Rgb = (0.18, 0.18, 0.18)
    """The board's frame around the squares."""
    texture: Texture = "flat"
    """Board surface: flat colours, wood grain, or a vinyl roll-up board."""
    texture_seed: int = 0
    """Seeds the grain (each square its own cut of wood)."""
    lights: tuple[Light, ...] = ()
    """Spot lights; () with the headlight is today's flat light."""
    ambient: float = 0.45
    """Ambient light level (0..1); the headlight, when on, adds 1 - ambient of diffuse."""
    headlight: bool = True
    """MuJoCo's headlight (from the camera: no shadows anywhere). Today's look."""
    shadow_mode: ShadowMode = "baked"
    """How lights cast shadows: `baked`, the pieces' shadows drawn into the board texture
    when a piece moves (services/sim/shadows.py; the board only, at no cost per frame), or
    `map`, MuJoCo's shadow maps (on everything, several times a frame's cost on a CPU)."""
    shadow_size: int = DEFAULT_SHADOW_SIZE
    """Shadow map edge in texels, for `map`."""
    geometry: g.Geometry = field(default_factory=g.Geometry)
    """The sizes the look is drawn at: squares, border, each piece type's height and base."""

    @classmethod
    def from_cell(cls, cell: cellfile.Cell) -> SceneLook:
        """The look a cell file describes: with no [[light]], the paper's headlight."""
        return cls(
            piece_set=cell.pieces.set,
            white_rgb=cell.pieces.white_rgb,
            black_rgb=cell.pieces.black_rgb,
            light_rgb=cell.board.light_rgb,
            dark_rgb=cell.board.dark_rgb,
            border_rgb=cell.board.border_rgb,
            texture=cell.board.texture,
            texture_seed=cell.board.texture_seed,
            lights=tuple(
                Light(position_m=lt.position_m, diffuse=lt.diffuse, shadows=lt.shadows)
                for lt in cell.lights
            ),
            ambient=cell.ambient,
            headlight=not cell.lights,
            geometry=cell.geometry,
        )

    @property
    def shadows(self) -> bool:
        """True when some light casts shadows."""
        return any(light.shadows for light in self.lights)

    @property
    def shadow_maps(self) -> bool:
        """True when the renderer draws shadow maps."""
        return self.shadows and self.shadow_mode == "map"

    @property
    def baked_shadows(self) -> bool:
        """True when the pieces' shadows are baked into a board texture."""
        return self.shadows and self.shadow_mode == "baked" and self.texture != "flat"


STAUNTON_LOOK = SceneLook(
    piece_set="staunton",
    white_rgb=(0.90, 0.76, 0.54),
    black_rgb=(0.11, 0.08, 0.07),
    light_rgb=(0.86, 0.70, 0.48),
    dark_rgb=(0.47, 0.28, 0.15),
    border_rgb=(0.30, 0.17, 0.09),
    texture="wood",
    texture_seed=1,
    lights=(
        Light(position_m=(-0.45, -0.55, 1.1), diffuse=0.62, shadows=True),
        Light(position_m=(0.6, 0.4, 1.0), diffuse=0.18, shadows=False),
    ),
    ambient=0.32,
    headlight=False,
)
"""Boxwood and ebony on walnut and maple, a key light from white's left casting soft shadows,
a weak fill from the other side, some ambient."""


# --- MJCF fragments ----------------------------------------------------------------------------


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def visual_xml(look: SceneLook, headlight_ambient: float, headlight_diffuse: float) -> str:
    """The <headlight> element: today's (ambient + diffuse from the camera), or off but for
    the look's ambient term (a spot light's own ambient fades with its cone, as OpenGL's does,
    and would leave the cell's edges black)."""
    if look.headlight:
        return (
            f'<headlight ambient="{_f(*(3 * [headlight_ambient]))}" '
            f'diffuse="{_f(*(3 * [headlight_diffuse]))}" specular="0 0 0"/>'
        )
    return f'<headlight ambient="{_f(*(3 * [look.ambient]))}" diffuse="0 0 0" specular="0 0 0"/>'


def lights_xml(look: SceneLook) -> str:
    """<light> elements aimed at the board centre."""
    out = []
    for i, light in enumerate(look.lights):
        px, py, pz = light.position_m
        d = math.sqrt(px * px + py * py + pz * pz)
        amb = 0.0
        out.append(
            f'<light name="light{i}" type="spot" pos="{_f(px, py, pz)}" '
            f'dir="{_f(-px / d, -py / d, -pz / d)}" '
            f'castshadow="{str(light.shadows and look.shadow_maps).lower()}" '
            f'bulbradius="{light.bulb_radius_m:.6g}" cutoff="{light.cutoff_deg:.6g}" '
            f'exponent="0" diffuse="{_f(*(3 * [light.diffuse]))}" '
            f'ambient="{_f(*(3 * [amb]))}" specular="0.08 0.08 0.08"/>'
        )
    return "\n    ".join(out)


def mesh_name(kind: str, color: str) -> str:
    """MJCF mesh asset of one Staunton piece (only the knight's differ by colour: its facing)."""
    return f"staunton_{kind}{'_' + color if kind == 'knight' else ''}"


def staunton_parts(kind: str, color: str, geo: g.Geometry) -> list[staunton.Mesh]:
    """The meshes of one piece at the cell's size for its type."""
    spec = geo.pieces[kind]
    return staunton.piece_meshes(kind, color, height_m=spec.height_m, base_m=spec.base_diameter_m)


def staunton_assets_xml(look: SceneLook) -> str:
    """Inline <mesh vertex face> assets, one a piece type (the knight one a colour): its parts
    merged into one mesh, so a piece is one draw (per-geom cost shows on a CPU renderer)."""
    out = []
    for kind in g.PIECE_TYPES:
        for color in g.COLORS if kind == "knight" else g.COLORS[:1]:
            mesh = merged_piece_mesh(look, kind, color)
            out.append(
                f'<mesh name="{mesh_name(kind, color)}" '
                f'vertex="{_f(*mesh.vertices.ravel())}" '
                f'face="{" ".join(str(int(i)) for i in mesh.faces.ravel())}"/>'
            )
    return "\n    ".join(out)


def staunton_geoms(kind: str, color: str) -> list[str]:
    """The visual-only mesh geom of one Staunton piece (collision stays the body's cylinder)."""
    return [
        f'<geom class="visual" material="piece_{color}" type="mesh" '
        f'mesh="{mesh_name(kind, color)}"/>'
    ]


def board_xml(look: SceneLook) -> str:
    """Textured looks: one plane over the board plate showing squares and border."""
    half = look.geometry.half_plate_m
    return (
        f'<geom name="board_top" class="visual" material="board_top" type="plane" '
        f'size="{_f(half, half, 0.02)}" pos="0 0 -0.0001"/>'
    )


def board_assets_xml(look: SceneLook) -> str:
    """The texture (placeholder pixels, replaced by `apply_textures`) and its material."""
    shine = 0.25 if look.texture == "vinyl" else 0.1
    n = BOARD_TEXTURE_PX
    return (
        f'<texture name="{BOARD_TEXTURE_NAME}" type="2d" builtin="flat" width="{n}" '
        f'height="{n}" rgb1="0.5 0.5 0.5"/>\n    '
        f'<material name="board_top" texture="{BOARD_TEXTURE_NAME}" texrepeat="1 1" '
        f'texuniform="false" specular="{shine}" shininess="0.3" reflectance="0"/>'
    )


# --- the board texture -----------------------------------------------------------------------


def _smooth_noise(rng: np.random.Generator, n: int, cells: int) -> np.ndarray:
    """(n, n) value noise in [-1, 1]: a random (cells+1)^2 grid, bilinearly interpolated."""
    grid = rng.uniform(-1.0, 1.0, (cells + 1, cells + 1))
    u = np.linspace(0.0, cells, n, endpoint=False)
    i = np.floor(u).astype(int)
    f = u - i
    f = f * f * (3 - 2 * f)
    rows = grid[i] * (1 - f)[:, None] + grid[i + 1] * f[:, None]
    out: np.ndarray = rows[:, i] * (1 - f)[None, :] + rows[:, i + 1] * f[None, :]
    return out


def _wood(rng: np.random.Generator, n: int, rgb: Rgb) -> np.ndarray:
    """(n, n, 3) in 0..1: one cut of wood, the grain running along a random near-axis
    direction, rings wobbling with low-frequency noise, fine fibres across them."""
    y, x = np.mgrid[0:n, 0:n] / n
    along = rng.integers(2)
    a = (x, y)[along]
    b = (y, x)[along]
    centre = rng.uniform(-2.0, 2.0)
    wobble = 0.06 * _smooth_noise(rng, n, 3) + 0.015 * _smooth_noise(rng, n, 9)
    rings = np.sin(2 * math.pi * (np.abs(b - centre) * rng.uniform(9, 14) + wobble * 4 + 0.08 * a))
    fibres = _smooth_noise(rng, n, 40) * 0.5 + rng.normal(0, 0.25, (n, n))
    shade = 1.0 + 0.06 * rings + 0.035 * fibres + 0.05 * _smooth_noise(rng, n, 2)
    out: np.ndarray = np.clip(np.asarray(rgb)[None, None, :] * shade[:, :, None], 0.0, 1.0)
    return out


def _vinyl(rng: np.random.Generator, n: int, rgb: Rgb) -> np.ndarray:
    """A printed vinyl square: the colour with a faint mottle."""
    shade = 1.0 + 0.025 * _smooth_noise(rng, n, 6) + rng.normal(0, 0.01, (n, n))
    out: np.ndarray = np.clip(np.asarray(rgb)[None, None, :] * shade[:, :, None], 0.0, 1.0)
    return out


def board_texture(look: SceneLook, *, px: int = BOARD_TEXTURE_PX) -> np.ndarray:
    """(px, px, 3) uint8 image of the board plate seen from above: row 0 along rank 8's
    edge, column 0 along the a-file's. Each square is its own piece of wood (or vinyl) from
    `texture_seed`; `flat` gives the plain colours."""
    rng = np.random.default_rng(look.texture_seed)
    square_m, border_m = look.geometry.square_m, look.geometry.border_m
    plate = 8 * square_m + 2 * border_m
    img = np.empty((px, px, 3))
    img[:] = look.border_rgb
    edges = np.rint((border_m + square_m * np.arange(9)) / plate * px).astype(int)
    if look.texture == "wood":
        img[:] = _wood(rng, px, look.border_rgb)
    for ri in range(8):  # image row block ri: rank 8 - ri
        for fi in range(8):
            dark = (fi + (7 - ri)) % 2 == 0
            rgb = look.dark_rgb if dark else look.light_rgb
            r0, r1, c0, c1 = edges[ri], edges[ri + 1], edges[fi], edges[fi + 1]
            size = max(r1 - r0, c1 - c0)
            if look.texture == "wood":
                tile = _wood(rng, size, rgb)
            elif look.texture == "vinyl":
                tile = _vinyl(rng, size, rgb)
            else:
                tile = np.broadcast_to(np.asarray(rgb), (size, size, 3))
            img[r0:r1, c0:c1] = tile[: r1 - r0, : c1 - c0]
    if look.texture == "wood":  # a thin dark inlay line between squares and border
        w = max(1, px // 400)
        for e in (edges[0], edges[8]):
            img[e - w : e + w, edges[0] - w : edges[8] + w] *= 0.45
            img[edges[0] - w : edges[8] + w, e - w : e + w] *= 0.45
    out: np.ndarray = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
    return out


def apply_textures(model: Any, look: SceneLook) -> None:
    """Write the board texture into a compiled MjModel (before a Renderer is made: the
    renderer uploads textures when it is created). A look without one changes nothing."""
    if look.texture == "flat":
        return
    names = [model.texture(i).name for i in range(model.ntex)]
    if BOARD_TEXTURE_NAME not in names:
        return
    t = names.index(BOARD_TEXTURE_NAME)
    w, h = int(model.tex_width[t]), int(model.tex_height[t])
    img = board_texture(look, px=w)
    if img.shape[:2] != (h, w):
        raise ValueError(f"board texture is {img.shape[:2]}, the model's is {(h, w)}")
    # MuJoCo maps the texture's row 0 to the plane's +y edge, as the image has it.
    adr = int(model.tex_adr[t])
    model.tex_data[adr : adr + w * h * 3] = img.reshape(-1)


@dataclass(frozen=True)
class PieceMeshes:
    """One piece type's meshes in one colour, merged (the recording logs each once)."""

    vertices: np.ndarray
    """(n, 3) metres, piece body frame."""
    faces: np.ndarray
    """(m, 3) indices."""
    rgb: Rgb = field(default=(1.0, 1.0, 1.0))
    """Albedo."""


def merged_piece_mesh(look: SceneLook, kind: str, color: str) -> PieceMeshes:
    """All parts of one Staunton piece as one vertex/face list."""
    verts, faces, base = [], [], 0
    for m in staunton_parts(kind, color, look.geometry):
        verts.append(m.vertices)
        faces.append(m.faces + base)
        base += len(m.vertices)
    return PieceMeshes(
        np.concatenate(verts),
        np.concatenate(faces),
        look.white_rgb if color == "white" else look.black_rgb,
    )


def shadow_lights(look: SceneLook) -> list[sim_shadows.ShadowLight]:
    """The look's shadow-casting lights for the bake: each takes its share of the light on
    the board (diffuse at the board centre's incidence, over ambient plus every diffuse)."""

    def at_centre(light: Light) -> float:
        px, py, pz = light.position_m
        return light.diffuse * pz / math.sqrt(px * px + py * py + pz * pz)

    total = look.ambient + sum(at_centre(light) for light in look.lights)
    return [
        sim_shadows.ShadowLight(
            position_m=light.position_m,
            darkness=at_centre(light) / total,
            bulb_radius_m=light.bulb_radius_m,
        )
        for light in look.lights
        if light.shadows and total > 0
    ]


def piece_discs(look: SceneLook, name: str) -> np.ndarray:
    """A piece's outline as (z, cx, cy, r) discs in its body frame, for the shadow bake."""
    color, kind = g.piece_color_type(name)
    if look.piece_set == "staunton":
        return sim_shadows.discs_of(merged_piece_mesh(look, kind, color).vertices)
    spec = look.geometry.pieces[kind]
    return np.array(
        [(z, 0.0, 0.0, spec.base_diameter_m / 2) for z in np.linspace(0.0, spec.height_m, 4)]
    )
