"""The cell file: one TOML file describes a robot cell; `load_cell` is its only reader.

Every key is optional and defaults to the paper's cell (`PAPER_CELL`, the same as
deploy/cells/paper.toml). A file that cannot be used raises CellError with one line naming the
key or the first thing wrong: malformed TOML, an unknown key, a wrong type or unit, a square,
tray slot or reserve slot its arm cannot reach, a piece wider than a square, a camera that does
not see the whole board. docs/CELL.md documents every key. Each service takes only its part
(docs/CELL.md, "Who reads what"): the sim everything, planner and gateway `geometry`, vision the
camera's intrinsics and the square size, the conductor `name` and `path`.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from services.common import geometry as g
from services.common import kinematics as kin

Vec3 = tuple[float, float, float]
Rgb = tuple[float, float, float]


class CellError(ValueError):
    """A cell file that cannot be used; the text is one line naming the key or the fault."""


@dataclass(frozen=True)
class BoardLook:
    """How the board looks (the sim's business; vision learns it from images)."""

    light_rgb: Rgb = (0.65, 0.65, 0.65)
    """Light squares (a8, h1, ...), albedo 0..1 per channel."""
    dark_rgb: Rgb = (0.40, 0.40, 0.40)
    """Dark squares (a1, h8, ...)."""
    border_rgb: Rgb = (0.18, 0.18, 0.18)
    """The frame around the squares."""
    texture: Literal["flat", "wood", "vinyl"] = "flat"
    """Surface of the squares."""
    texture_seed: int = 0
    """Seed of a procedural texture."""


@dataclass(frozen=True)
class PiecesLook:
    """How the pieces look."""

    set: Literal["staunton", "shapes"] = "shapes"
    """`shapes`: the flat-topped solids vision reads today; `staunton`: lathe-turned pieces."""
    white_rgb: Rgb = (0.95, 0.95, 0.95)
    """White pieces, albedo 0..1."""
    black_rgb: Rgb = (0.10, 0.10, 0.10)
    """Black pieces."""


PAPER_FOVY_DEG = math.degrees(2.0 * math.atan(0.26 / 1.2))
"""The paper camera's vertical field of view: 0.26 m half view at 1.2 m (24.45 deg)."""


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera in the board frame: where it is, where it looks, what it returns."""

    position_m: Vec3 = (0.0, 0.0, 1.2)
    """Optical centre."""
    look_at_m: Vec3 = (0.0, 0.0, 0.0)
    """A point on the optical axis."""
    up: Vec3 = (0.0, 1.0, 0.0)
    """A direction that shows as up in the image (need not be square to the axis)."""
    fovy_deg: float = PAPER_FOVY_DEG
    """Vertical field of view."""
    width_px: int = 250
    """Image columns."""
    height_px: int = 250
    """Image rows."""
    color: Literal["gray", "rgb"] = "gray"
    """mono8 or rgb8 images."""
    noise_std: float = 2.0
    """Gaussian sensor noise, gray levels 0..255 (a cheap 8-bit camera)."""
    light_jitter: float = 0.08
    """Frame-to-frame relative change of the light (0.08: +-8 %)."""

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return (self.height_px / 2.0) / math.tan(math.radians(self.fovy_deg) / 2.0)

    def axes(self) -> tuple[Vec3, Vec3, Vec3]:
        """Camera axes in the board frame, MuJoCo's convention: x image right, y image up,
        z backward (the camera looks along -z). CellError for a degenerate pose."""
        back = _normalized(_sub(self.position_m, self.look_at_m), "camera.look_at_m")
        right = _normalized(_cross(self.up, back), "camera.up")
        return right, _cross(back, right), back

    def project(self, point_m: Vec3) -> tuple[float, float, float]:
        """(col, row, depth) of a board-frame point; pixel (i, j) covers [i, i+1) x [j, j+1).
        depth <= 0: behind the camera."""
        right, up, back = self.axes()
        d = _sub(point_m, self.position_m)
        depth = -_dot(d, back)
        if depth <= 1e-9:
            return (math.nan, math.nan, depth)
        f = self.focal_px
        return (
            self.width_px / 2.0 + f * _dot(d, right) / depth,
            self.height_px / 2.0 - f * _dot(d, up) / depth,
            depth,
        )


MONITOR_MARGIN_M = 0.25
"""How far around the workspace (board plate, trays, reserve) the monitor's default view
reaches: ISO 13855's separation for a hand, 1.6 m/s over the monitor's reaction and the arms'
stop (about 0.15 s), is about 25 cm."""
MONITOR_WATCH_HEIGHT_M = 0.2
"""The margin is in view up to this height over the board: a hand above the pieces."""
MONITOR_MAX_FOVY_DEG = 150.0
"""The widest default view (a sensor cannot see what lies behind it)."""


@dataclass(frozen=True)
class MonitorSpec:
    """The workspace monitor's depth sensor (issue 23): a pinhole depth camera of its own,
    wider than the vision camera, so that a hand is seen well before it reaches an arm. By
    default it sits where the vision camera is (an RGB-D unit's depth stream, or a safety
    sensor mounted beside it) with a view sized to the workspace and `MONITOR_MARGIN_M`
    around it; the vision camera and its images are not touched."""

    position_m: Vec3 = (0.0, 0.0, 1.2)
    """Optical centre (default: the vision camera's)."""
    look_at_m: Vec3 = (0.0, 0.0, 0.0)
    """A point on the optical axis (default: the vision camera's)."""
    up: Vec3 = (0.0, 1.0, 0.0)
    """A direction shown as up in the depth image (default: the vision camera's)."""
    fovy_deg: float = 71.0
    """Vertical field of view (default: `monitor_fovy_deg`, the least whole degree that
    shows the workspace and its margin; 71 for the paper cell)."""
    width_px: int = 128
    """Depth image columns."""
    height_px: int = 128
    """Depth image rows."""

    @property
    def pinhole(self) -> CameraSpec:
        """The sensor as a pinhole camera (its intrinsics and pose)."""
        return CameraSpec(
            position_m=self.position_m,
            look_at_m=self.look_at_m,
            up=self.up,
            fovy_deg=self.fovy_deg,
            width_px=self.width_px,
            height_px=self.height_px,
        )


def workspace_box_m(geo: g.Geometry) -> tuple[float, float, float, float]:
    """(x_lo, x_hi, y_lo, y_hi) of the workspace seen from above: the board plate and every
    tray and reserve slot with half a pitch around it (the area an intrusion is watched in)."""
    h, half = geo.half_plate_m, geo.trays.pitch_m / 2
    pts = [geo.tray_slot_xy(a, s) for a in g.ARM_IDS for s in range(geo.trays.slots)]
    pts += [geo.reserve_slot_xy(n) for n in g.RESERVE_PIECES]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    return (
        min(-h, min(xs) - half),
        max(h, max(xs) + half),
        min(-h, min(ys) - half),
        max(h, max(ys) + half),
    )


def _box_corners(geo: g.Geometry, margin_m: float, top_m: float) -> list[Vec3]:
    x0, x1, y0, y1 = workspace_box_m(geo)
    return [
        (x, y, z)
        for x in (x0 - margin_m, x1 + margin_m)
        for y in (y0 - margin_m, y1 + margin_m)
        for z in (0.0, top_m)
    ]


def monitor_fovy_deg(pose: CameraSpec, geo: g.Geometry, width_px: int, height_px: int) -> float:
    """The least whole-degree vertical field of view from `pose` (its position, look-at and
    up) at that image size that shows the workspace with `MONITOR_MARGIN_M` around it, up to
    `MONITOR_WATCH_HEIGHT_M` (at most `MONITOR_MAX_FOVY_DEG`)."""
    right, up, back = pose.axes()
    need = 0.0
    for p in _box_corners(geo, MONITOR_MARGIN_M, MONITOR_WATCH_HEIGHT_M):
        d = _sub(p, pose.position_m)
        depth = -_dot(d, back)
        if depth <= 1e-9:
            return MONITOR_MAX_FOVY_DEG
        need = max(
            need, abs(_dot(d, up)) / depth, abs(_dot(d, right)) / depth * height_px / width_px
        )
    fovy = math.ceil(math.degrees(2.0 * math.atan(need)) - 1e-9)
    return float(min(fovy, MONITOR_MAX_FOVY_DEG))


@dataclass(frozen=True)
class Light:
    """A point light (with none, a headlight at the camera lights the cell, as in the paper)."""

    position_m: Vec3 = (0.0, 0.0, 1.5)
    """Where it hangs."""
    diffuse: float = 0.5
    """Diffuse intensity 0..1 (all channels)."""
    shadows: bool = True
    """Casts shadows."""


@dataclass(frozen=True)
class MagnetSpec:
    """The electromagnets of both arms."""

    grip_radius_m: float = 0.008
    """The magnet grips a piece whose axis passes within this of the tip."""
    release_scatter_mm: float = 1.5
    """Standard deviation of where a released piece lands, per axis (0: where it was put)."""
    slip_accel_m_s2: float = 4.0
    """Lateral acceleration above which a carried piece slips (inf: never)."""


@dataclass(frozen=True)
class Cell:
    """One robot cell: what is where, how it looks, how its magnet holds."""

    name: str = "paper"
    """Short name (the file's stem): report.json's `cell` and the PGN's `Site`."""
    path: str | None = None
    """The file it came from (None: the built-in paper cell)."""
    geometry: g.Geometry = field(default_factory=g.Geometry)
    """Board, pieces' sizes, arms, trays and reserve."""
    board: BoardLook = field(default_factory=BoardLook)
    pieces: PiecesLook = field(default_factory=PiecesLook)
    camera: CameraSpec = field(default_factory=CameraSpec)
    lights: tuple[Light, ...] = ()
    """Point lights; none: the paper's headlight."""
    ambient: float = 0.45
    """Ambient light level 0..1 (with no [[light]], the headlight adds 1 - ambient diffuse)."""
    magnet: MagnetSpec = field(default_factory=MagnetSpec)
    monitor: MonitorSpec = field(default_factory=MonitorSpec)
    """The workspace monitor's depth sensor."""


PAPER_CELL = Cell()
"""The paper's cell, equal to deploy/cells/paper.toml."""


# --- vector helpers -----------------------------------------------------------------------------


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _normalized(v: Vec3, key: str) -> Vec3:
    n = math.sqrt(_dot(v, v))
    if n < 1e-9:
        raise CellError(
            f"{key}: degenerate camera pose (the camera looks along its up "
            "direction, or at its own position)"
        )
    return (v[0] / n, v[1] / n, v[2] / n)


def camera_quat(axes: tuple[Vec3, Vec3, Vec3]) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of the rotation whose columns are the given axes."""
    (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = axes
    m00, m01, m02 = xx, yx, zx
    m10, m11, m12 = xy, yy, zy
    m20, m21, m22 = xz, yz, zz
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


# --- parsing ------------------------------------------------------------------------------------


class _Table:
    """One TOML table being read: every key taken is ticked off; what is left is unknown."""

    def __init__(self, data: Mapping[str, Any], where: str):
        if not isinstance(data, Mapping):
            raise CellError(f"{where}: want a table, got {_kind(data)}")
        self.data = dict(data)
        self.where = where

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def take(self, name: str, default: Any, parse: Callable[[Any, str], Any]) -> Any:
        if name not in self.data:
            return default
        return parse(self.data.pop(name), self.key(name))

    def sub(self, name: str) -> _Table:
        return _Table(self.data.pop(name, {}), self.key(name))

    def done(self) -> None:
        for name in self.data:
            hint = _unit_hint(name)
            raise CellError(f"unknown key {self.key(name)}{hint}")


def _unit_hint(name: str) -> str:
    if name.endswith(("_mm", "_cm", "_in", "_deg", "_m", "_rad")):
        return " (wrong unit? each key has one unit, in its name: docs/CELL.md)"
    return " (docs/CELL.md lists the keys)"


def _kind(value: Any) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "a list",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def _number(
    lo: float, hi: float, unit: str = "", *, open_lo: bool = False
) -> Callable[[Any, str], float]:
    def parse(value: Any, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise CellError(
                f"{key}: want a number{unit and ' in ' + unit}, got {_kind(value)} {value!r}"
            )
        v = float(value)
        if math.isnan(v) or v < lo or v > hi or (open_lo and v == lo):
            rng = f"{'more than ' if open_lo else ''}{lo:g}..{hi:g}{unit and ' ' + unit}"
            raise CellError(f"{key} = {value!r}: want {rng} (check the unit)")
        return v

    return parse


def _integer(lo: int, hi: int) -> Callable[[Any, str], int]:
    def parse(value: Any, key: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CellError(f"{key}: want an integer, got {_kind(value)} {value!r}")
        if not lo <= value <= hi:
            raise CellError(f"{key} = {value}: want {lo}..{hi}")
        return value

    return parse


def _choice(*options: str) -> Callable[[Any, str], str]:
    def parse(value: Any, key: str) -> str:
        if value not in options:
            raise CellError(f"{key} = {value!r}: want one of {' | '.join(options)}")
        return str(value)

    return parse


def _boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise CellError(f"{key}: want true or false, got {_kind(value)} {value!r}")
    return value


def _name(value: Any, key: str) -> str:
    if not isinstance(value, str) or not value.strip() or "\n" in value:
        raise CellError(f"{key}: want a one-line name, got {_kind(value)} {value!r}")
    return value.strip()


def _vector(n: int, item: Callable[[Any, str], float]) -> Callable[[Any, str], tuple[float, ...]]:
    def parse(value: Any, key: str) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != n:
            raise CellError(f"{key}: want a list of {n} numbers, got {_kind(value)} {value!r}")
        return tuple(item(v, f"{key}[{i}]") for i, v in enumerate(value))

    return parse


def _interval(item: Callable[[Any, str], float]) -> Callable[[Any, str], tuple[float, float]]:
    pair = _vector(2, item)

    def parse(value: Any, key: str) -> tuple[float, float]:
        lo, hi = pair(value, key)
        if not lo < hi:
            raise CellError(f"{key} = {value!r}: want [low, high] with low < high")
        return (lo, hi)

    return parse


_LENGTH = _number(-5.0, 5.0, "m")
_POSITIVE_LENGTH = _number(0.0, 5.0, "m", open_lo=True)
_UNIT = _number(0.0, 1.0)
_RGB = _vector(3, _number(0.0, 1.0, "(0..1, not 0..255)"))
_XY = _vector(2, _LENGTH)
_XYZ = _vector(3, _LENGTH)
_ANGLE_RANGE = _interval(_number(-math.pi, math.pi, "rad"))


def _parse_board(t: _Table, base: Cell) -> tuple[float, float, BoardLook]:
    geo, look = base.geometry, base.board
    square = t.take("square_m", geo.square_m, _number(0.02, 0.12, "m"))
    border = t.take("border_m", geo.border_m, _number(0.0, 0.2, "m"))
    out = BoardLook(
        light_rgb=t.take("light_rgb", look.light_rgb, _RGB),
        dark_rgb=t.take("dark_rgb", look.dark_rgb, _RGB),
        border_rgb=t.take("border_rgb", look.border_rgb, _RGB),
        texture=t.take("texture", look.texture, _choice("flat", "wood", "vinyl")),
        texture_seed=t.take("texture_seed", look.texture_seed, _integer(0, 2**63 - 1)),
    )
    t.done()
    return square, border, out


def _parse_pieces(t: _Table, base: Cell) -> tuple[dict[str, g.PieceSpec], PiecesLook]:
    look = base.pieces
    out = PiecesLook(
        set=t.take("set", look.set, _choice("staunton", "shapes")),
        white_rgb=t.take("white_rgb", look.white_rgb, _RGB),
        black_rgb=t.take("black_rgb", look.black_rgb, _RGB),
    )
    heights, bases = t.sub("height_m"), t.sub("base_m")
    sizes: dict[str, g.PieceSpec] = {}
    for kind, spec in base.geometry.pieces.items():
        sizes[kind] = g.PieceSpec(
            height_m=heights.take(kind, spec.height_m, _number(0.01, 0.3, "m")),
            base_diameter_m=bases.take(kind, spec.base_diameter_m, _number(0.005, 0.2, "m")),
        )
    heights.done()
    bases.done()
    t.done()
    return sizes, out


def _parse_camera(t: _Table, base: CameraSpec) -> CameraSpec:
    out = CameraSpec(
        position_m=t.take("position_m", base.position_m, _XYZ),
        look_at_m=t.take("look_at_m", base.look_at_m, _XYZ),
        up=t.take("up", base.up, _vector(3, _number(-1e3, 1e3))),
        fovy_deg=t.take("fovy_deg", base.fovy_deg, _number(1.0, 170.0, "deg")),
        width_px=t.take("width_px", base.width_px, _integer(16, 4096)),
        height_px=t.take("height_px", base.height_px, _integer(16, 4096)),
        color=t.take("color", base.color, _choice("gray", "rgb")),
        noise_std=t.take("noise_std", base.noise_std, _number(0.0, 64.0, "gray levels")),
        light_jitter=t.take("light_jitter", base.light_jitter, _number(0.0, 0.9)),
    )
    t.done()
    return out


def _parse_monitor(t: _Table, camera: CameraSpec, geo: g.Geometry) -> MonitorSpec:
    """`[monitor]`: pose keys left out take the vision camera's; a field of view left out
    is sized to the workspace and its margin (`monitor_fovy_deg`)."""
    d = MonitorSpec()
    pose = CameraSpec(
        position_m=t.take("position_m", camera.position_m, _XYZ),
        look_at_m=t.take("look_at_m", camera.look_at_m, _XYZ),
        up=t.take("up", camera.up, _vector(3, _number(-1e3, 1e3))),
    )
    width = t.take("width_px", d.width_px, _integer(16, 480))
    height = t.take("height_px", d.height_px, _integer(16, 480))
    fovy = t.take("fovy_deg", None, _number(1.0, 170.0, "deg"))
    t.done()
    try:
        pose.axes()
    except CellError as exc:
        raise CellError(str(exc).replace("camera.", "monitor.")) from None
    if fovy is None:
        fovy = monitor_fovy_deg(pose, geo, width, height)
    return MonitorSpec(
        position_m=pose.position_m,
        look_at_m=pose.look_at_m,
        up=pose.up,
        fovy_deg=fovy,
        width_px=width,
        height_px=height,
    )


def _parse_lights(value: Any) -> tuple[Light, ...]:
    if not isinstance(value, list):
        raise CellError(f"light: want [[light]] tables, got {_kind(value)}")
    lights = []
    for i, item in enumerate(value):
        t = _Table(item, f"light[{i}]")
        d = Light()
        lights.append(
            Light(
                position_m=t.take("position_m", d.position_m, _XYZ),
                diffuse=t.take("diffuse", d.diffuse, _UNIT),
                shadows=t.take("shadows", d.shadows, _boolean),
            )
        )
        t.done()
    return tuple(lights)


def _parse_arm(t: _Table, spec: g.ArmSpec) -> g.ArmSpec:
    speed = _number(0.0, 100.0, "per s", open_lo=True)
    out = replace(
        spec,
        base_xy_m=t.take("base_m", spec.base_xy_m, _XY),
        base_yaw_rad=t.take(
            "yaw_rad", spec.base_yaw_rad, _number(-2 * math.pi, 2 * math.pi, "rad")
        ),
        upper_link_m=t.take("upper_link_m", spec.upper_link_m, _number(0.05, 2.0, "m")),
        fore_link_m=t.take("fore_link_m", spec.fore_link_m, _number(0.05, 2.0, "m")),
        link_height_m=t.take("link_height_m", spec.link_height_m, _POSITIVE_LENGTH),
        shoulder_range_rad=t.take("shoulder_range_rad", spec.shoulder_range_rad, _ANGLE_RANGE),
        elbow_range_rad=t.take("elbow_range_rad", spec.elbow_range_rad, _ANGLE_RANGE),
        quill_range_m=t.take(
            "quill_range_m", spec.quill_range_m, _interval(_number(0.0, 2.0, "m"))
        ),
        shoulder_max_velocity_rad_s=t.take(
            "shoulder_max_velocity_rad_s", spec.shoulder_max_velocity_rad_s, speed
        ),
        elbow_max_velocity_rad_s=t.take(
            "elbow_max_velocity_rad_s", spec.elbow_max_velocity_rad_s, speed
        ),
        quill_max_velocity_m_s=t.take("quill_max_velocity_m_s", spec.quill_max_velocity_m_s, speed),
        rest_xyz_m=t.take("rest_m", spec.rest_xyz_m, _XYZ),
        max_speed_m_s=t.take("max_speed_m_s", spec.max_speed_m_s, speed),
        max_accel_m_s2=t.take("max_accel_m_s2", spec.max_accel_m_s2, speed),
        max_jerk_m_s3=t.take("max_jerk_m_s3", spec.max_jerk_m_s3, _number(0.0, 1e4, open_lo=True)),
        carry_max_speed_m_s=t.take("carry_max_speed_m_s", spec.carry_max_speed_m_s, speed),
        carry_max_accel_m_s2=t.take("carry_max_accel_m_s2", spec.carry_max_accel_m_s2, speed),
        carry_max_jerk_m_s3=t.take(
            "carry_max_jerk_m_s3", spec.carry_max_jerk_m_s3, _number(0.0, 1e4, open_lo=True)
        ),
    )
    t.done()
    return out


def _parse_trays(t: _Table, base: g.TrayLayout) -> g.TrayLayout:
    out = g.TrayLayout(
        slots=t.take("slots", base.slots, _integer(15, 64)),
        columns=t.take("columns", base.columns, _integer(1, 16)),
        pitch_m=t.take("pitch_m", base.pitch_m, _number(0.01, 0.2, "m")),
        origin_xy_m=t.take("origin_m", base.origin_xy_m, _XY),
        reserve_columns=t.take("reserve_columns", base.reserve_columns, _integer(1, 10)),
        reserve_origin_xy_m=t.take("reserve_origin_m", base.reserve_origin_xy_m, _XY),
    )
    t.done()
    return out


def _parse_magnet(t: _Table, base: MagnetSpec) -> MagnetSpec:
    out = MagnetSpec(
        grip_radius_m=t.take("grip_radius_m", base.grip_radius_m, _number(0.001, 0.05, "m")),
        release_scatter_mm=t.take(
            "release_scatter_mm", base.release_scatter_mm, _number(0.0, 20.0, "mm")
        ),
        slip_accel_m_s2=t.take(
            "slip_accel_m_s2", base.slip_accel_m_s2, _number(0.0, math.inf, "m/s^2", open_lo=True)
        ),
    )
    t.done()
    return out


def parse_cell(data: Mapping[str, Any], *, name: str = "paper", path: str | None = None) -> Cell:
    """A Cell from parsed TOML (keys left out: the paper cell's); CellError on the first fault."""
    base = PAPER_CELL
    top = _Table(data, "")
    name = top.take("name", name, _name)
    square, border, board = _parse_board(top.sub("board"), base)
    sizes, pieces_look = _parse_pieces(top.sub("pieces"), base)
    camera = _parse_camera(top.sub("camera"), base.camera)
    lights = _parse_lights(top.data.pop("light", []))
    ambient_t = top.sub("ambient")
    ambient = ambient_t.take("level", base.ambient, _UNIT)
    ambient_t.done()
    arms_t = top.sub("arms")
    arms = {a: _parse_arm(arms_t.sub(a), base.geometry.arms[a]) for a in g.ARM_IDS}
    arms_t.done()
    trays = _parse_trays(top.sub("trays"), base.geometry.trays)
    magnet = _parse_magnet(top.sub("magnet"), base.magnet)
    monitor_t = top.sub("monitor")
    top.done()
    geometry = g.Geometry(square_m=square, border_m=border, pieces=sizes, arms=arms, trays=trays)
    camera.axes()  # a degenerate camera is named as such, not as the monitor it defaults
    monitor = _parse_monitor(monitor_t, camera, geometry)
    cell = Cell(
        name=name,
        path=path,
        geometry=geometry,
        board=board,
        pieces=pieces_look,
        camera=camera,
        lights=lights,
        ambient=ambient,
        magnet=magnet,
        monitor=monitor,
    )
    check_cell(cell)
    return cell


def load_cell(path: str | Path | None = None) -> Cell:
    """The cell of a TOML file (None: the built-in paper cell); CellError names the fault."""
    if path is None:
        return PAPER_CELL
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise CellError(f"{p}: cannot read the cell file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise CellError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CellError(f"{p}: malformed TOML: {exc}") from None
    try:
        return parse_cell(data, name=p.stem, path=str(p.resolve()))
    except CellError as exc:
        raise CellError(f"{p}: {exc}") from None


# --- checks that need the whole cell ------------------------------------------------------------

CARRY_CLEARANCE_M = 0.015
"""The planner carries a piece this far above the tallest standing one (PlannerConfig)."""


def check_cell(cell: Cell) -> None:
    """CellError for the first thing that makes the cell unusable (beyond single keys)."""
    geo = cell.geometry
    for kind, spec in geo.pieces.items():
        if spec.base_diameter_m > geo.square_m:
            raise CellError(
                f"pieces.base_m.{kind} = {spec.base_diameter_m:g} m is wider than a "
                f"square (board.square_m = {geo.square_m:g} m)"
            )
    _check_reach(geo)
    _check_camera(cell.camera, geo)
    _check_monitor(cell.monitor, geo)


def _check_reach(geo: g.Geometry) -> None:
    tallest = geo.tallest_piece_m
    carry = 2 * tallest + CARRY_CLEARANCE_M
    for arm, spec in geo.arms.items():
        if spec.quill_range_m[1] < carry:
            raise CellError(
                f"arms.{arm}.quill_range_m: the top {spec.quill_range_m[1]:g} m is "
                f"below the carry height {carry:.3f} m (two tallest pieces and "
                f"{CARRY_CLEARANCE_M} m)"
            )
        if spec.link_height_m < carry:
            raise CellError(
                f"arms.{arm}.link_height_m = {spec.link_height_m:g} m: the links "
                f"would hit a carried piece (carry height {carry:.3f} m)"
            )
        targets = [(f"square {f}{r}", geo.square_center(f + r)) for f in g.FILES for r in g.RANKS]
        targets += [
            (f"trays slot {s} of arm {arm}", geo.tray_slot_xy(arm, s))
            for s in range(geo.trays.slots)
        ]
        color = spec.color
        targets += [
            (f"reserve slot of {n}", geo.reserve_slot_xy(n))
            for n, (c, _) in g.RESERVE_PIECES.items()
            if c == color
        ]
        for what, (x, y) in targets:
            if (
                abs(x) < geo.half_plate_m + 1e-9
                and abs(y) < geo.half_plate_m + 1e-9
                and (what.startswith(("trays", "reserve")))
            ):
                raise CellError(
                    f"{what} at ({x:.3f}, {y:.3f}) m lies on the board plate "
                    f"(half width {geo.half_plate_m:.3f} m): move [trays]"
                )
            for z in (0.0, tallest):
                try:
                    kin.inverse(spec, x, y, z)
                except kin.Unreachable as exc:
                    raise CellError(
                        f"arms.{arm} cannot reach {what} at ({x:.3f}, {y:.3f}) m: {exc}"
                    ) from None
        try:
            kin.inverse(spec, *spec.rest_xyz_m)
        except kin.Unreachable as exc:
            raise CellError(f"arms.{arm}.rest_m is out of the arm's reach: {exc}") from None
        bx, by = spec.base_xy_m
        if abs(bx) < geo.half_plate_m and abs(by) < geo.half_plate_m:
            raise CellError(f"arms.{arm}.base_m = ({bx:g}, {by:g}) stands on the board plate")


def _check_camera(cam: CameraSpec, geo: g.Geometry) -> None:
    h = geo.half_plate_m
    for x, y, corner in ((-h, h, "a8"), (h, h, "h8"), (h, -h, "h1"), (-h, -h, "a1")):
        col, row, depth = cam.project((x, y, 0.0))
        if depth <= 0:
            raise CellError(
                f"camera does not see the whole board: the {corner} corner of the "
                "board is behind it (check camera.position_m and look_at_m)"
            )
        if not (0.0 <= col <= cam.width_px and 0.0 <= row <= cam.height_px):
            raise CellError(
                f"camera does not see the whole board: the {corner} corner of the "
                f"board falls at pixel ({col:.0f}, {row:.0f}), outside the "
                f"{cam.width_px}x{cam.height_px} image (check camera.position_m, "
                "look_at_m and fovy_deg)"
            )


def _check_monitor(monitor: MonitorSpec, geo: g.Geometry) -> None:
    """The monitor must see the whole workspace (board plate, trays, reserve) at the board's
    surface: an intrusion is anything there."""
    pin = monitor.pinhole
    for x, y, _ in _box_corners(geo, 0.0, 0.0)[::2]:
        col, row, depth = pin.project((x, y, 0.0))
        if depth <= 0 or not (0.0 <= col <= pin.width_px and 0.0 <= row <= pin.height_px):
            raise CellError(
                f"monitor does not see the whole workspace: its corner ({x:.3f}, {y:.3f}) m "
                "(board, trays and reserve) falls outside the depth image (check "
                "monitor.position_m, look_at_m and fovy_deg, or leave fovy_deg out)"
            )


# --- the --cell-file flag -----------------------------------------------------------------------


def add_cell_argument(parser: argparse.ArgumentParser) -> None:
    """`--cell-file FILE` (default: the built-in paper cell, deploy/cells/paper.toml)."""
    parser.add_argument(
        "--cell-file",
        default=None,
        metavar="FILE",
        help="the cell as a TOML file (docs/CELL.md; default: the paper's cell)",
    )


def cell_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Cell:
    """The cell --cell-file names; a bad one ends the process with exit 2 and one line."""
    try:
        return load_cell(args.cell_file)
    except CellError as exc:
        parser.exit(2, f"{parser.prog}: --cell-file: {exc}\n")
