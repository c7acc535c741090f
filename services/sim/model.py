"""MJCF of the whole cell, generated from its Cell (services/common/cell.py; pure: no MuJoCo).

Everything a camera sees is defined here, with named constants, so that the vision code and the
renders agree on one appearance. Gray levels are albedos under a flat headlight: a surface facing
the camera renders at about `albedo * 255`.

Footprints (top view) stay distinct under any yaw, because a SCARA without a wrist turns a
carried piece with its fore link: pawn small disc, rook square, knight 2:1 rectangle, bishop
triangle, queen large disc with an inner marker disc, king plus-shaped cross.

Body naming (the world relies on it):
    piece_<name>            free body per piece, origin at the base centre, z up
    arm_<a>_upper/fore/quill  SCARA links; joints arm_<a>_shoulder/elbow/quill
    site arm_<a>_tip        magnet tip (quill qpos = its height above the board surface)
    equality weld_<a>_<name>  magnet weld between arm <a>'s quill and a piece (inactive at start)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from services.common import cell as cellfile
from services.common import geometry as g

if TYPE_CHECKING:
    from services.sim.look import SceneLook

# --- appearance (gray albedo 0..1; RGB = gray unless a name says otherwise) --------------------
# The board's and pieces' colours come from the cell file; the values named here are the paper
# cell's (its defaults, which vision's look copies) and the parts no cell file describes.

LIGHT_SQUARE_GRAY = 0.65
"""Light squares (a8, h1, ...)."""
DARK_SQUARE_GRAY = 0.40
"""Dark squares (a1, h8, ...)."""
BORDER_GRAY = 0.18
"""The board frame around the 8x8 squares: darker than any square, lighter than the table edge."""
TABLE_GRAY = 0.80
"""Table surface around the board (background of the image)."""
WHITE_PIECE_GRAY = 0.95
"""White pieces."""
BLACK_PIECE_GRAY = 0.10
"""Black pieces."""
WHITE_MARKER_GRAY = 0.55
"""Top marker (queen's inner disc) on white pieces."""
BLACK_MARKER_GRAY = 0.55
"""Top marker on black pieces."""
TRAY_GRAY = 0.30
"""Discard tray and reserve plates."""
SLOT_MARK_GRAY = 0.50
"""Slot markers on trays and reserve plates."""
ARM_RGB = (0.85, 0.45, 0.15)
"""Arm links (orange; never in view of the squares at rest)."""
MAGNET_RGB = (0.6, 0.1, 0.1)
"""Electromagnet disc under the quill."""

RENDER_SLICES = 24
"""Cylinder/disc polygon sides, rendered with 2 stacks: a frame's cost grows with both."""

HEADLIGHT_AMBIENT = 0.45
"""The paper cell's headlight ambient term (its ambient.level): with diffuse 0.55 a face
toward the camera shows its albedo."""
HEADLIGHT_DIFFUSE = 0.55
"""The paper cell's headlight diffuse term (1 - ambient.level with no [[light]])."""

# Piece footprints (top view), as fractions of geometry.PIECES[type].base_diameter_m:
PAWN_DIAMETER_FRAC = 1.0
"""pawn: a small cylinder."""
ROOK_SIDE_FRAC = 0.9
"""rook: a square box, sides along x/y."""
KNIGHT_LENGTH_FRAC, KNIGHT_WIDTH_FRAC = 1.0, 0.5
"""knight: a rectangle, long side along x (file direction)."""
BISHOP_TRIANGLE_FRAC = 1.0
"""bishop: an equilateral triangle (circumscribed diameter), one corner toward +y."""
QUEEN_DIAMETER_FRAC, QUEEN_MARKER_FRAC = 1.0, 0.5
"""queen: a large cylinder with an inner top disc of the marker gray."""
KING_SPAN_FRAC, KING_BAR_FRAC = 1.0, 0.36
"""king: a plus/cross of two bars, span along x and y."""

PIECE_DENSITY_KG_M3 = 900.0
"""Collision cylinders carry the mass."""

# --- physics -----------------------------------------------------------------------------------

TIMESTEP_S = 0.002
"""Physics step (500 Hz, the trajectory sampling rate)."""
QUILL_ABOVE_LINK_M = 0.06
"""The quill rod sticks up this far above the link top when the tip touches the board."""
LINK_THICKNESS_M = 0.03
"""Links are boxes this tall and this wide."""
MAGNET_RADIUS_M = 0.009
"""Electromagnet disc radius."""
MAGNET_THICKNESS_M = 0.008
"""Electromagnet disc thickness (its bottom face is the tip)."""
SHOULDER_KP, ELBOW_KP, QUILL_KP = 1500.0, 800.0, 4000.0
"""Position gains (N m/rad, N/m)."""
SHOULDER_KV, ELBOW_KV, QUILL_KV = 60.0, 25.0, 120.0
"""Velocity-tracking gains: a velocity actuator with the setpoint's velocity as its control."""
SHOULDER_ARMATURE, ELBOW_ARMATURE, QUILL_ARMATURE = 0.05, 0.02, 0.2
"""Reflected rotor inertia: keeps the stiff servos stable at the 2 ms step."""
UPPER_LINK_KG, FORE_LINK_KG, QUILL_KG = 0.6, 0.4, 0.15
"""Link masses (gravity-compensated)."""
WELD_SOLREF = (0.005, 1.0)
"""Magnet weld stiffness: time constant, damping ratio."""


@dataclass(frozen=True)
class CameraConfig:
    """The sim's camera: the cell's pinhole (pose, field of view, image) plus a mounting error
    and sensor effects. The default is the paper's: straight above, rank 8 at the top, file a
    on the left, noise-free (unit tests compare pixels)."""

    width_px: int = 250
    """Image columns."""
    height_px: int = 250
    """Image rows."""
    rgb: bool = False
    """False: mono8 gray (the paper); True: rgb8."""
    position_m: tuple[float, float, float] = (0.0, 0.0, 1.2)
    """Optical centre in the board frame."""
    look_at_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """A point on the optical axis."""
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """A direction shown as up in the image."""
    fovy_deg: float = cellfile.PAPER_FOVY_DEG
    """Vertical field of view."""
    offset_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose error of the mounted camera: translation (for vision robustness tests)."""
    offset_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose error of the mounted camera: roll, pitch, yaw about the camera's x, y, z."""
    noise_std: float = 0.0
    """Gaussian sensor noise, in gray levels (0..255), seeded."""
    lighting_jitter: float = 0.0
    """Per-frame relative change of the light (0.1: +-10 %), seeded."""

    @classmethod
    def from_cell(cls, cam: cellfile.CameraSpec) -> CameraConfig:
        """The camera a cell file describes, with its noise and light jitter."""
        return cls(
            width_px=cam.width_px,
            height_px=cam.height_px,
            rgb=cam.color == "rgb",
            position_m=cam.position_m,
            look_at_m=cam.look_at_m,
            up=cam.up,
            fovy_deg=cam.fovy_deg,
            noise_std=cam.noise_std,
            lighting_jitter=cam.light_jitter,
        )

    @property
    def spec(self) -> cellfile.CameraSpec:
        """The nominal pinhole (no mounting error)."""
        return cellfile.CameraSpec(
            position_m=self.position_m,
            look_at_m=self.look_at_m,
            up=self.up,
            fovy_deg=self.fovy_deg,
            width_px=self.width_px,
            height_px=self.height_px,
            color="rgb" if self.rgb else "gray",
        )

    @property
    def height_m(self) -> float:
        """Optical centre above the board surface."""
        return self.position_m[2]

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return self.spec.focal_px


def board_to_pixel(
    cam: CameraConfig, x_m: float, y_m: float, z_m: float = 0.0
) -> tuple[float, float]:
    """Nominal camera (no offset): board point -> (col, row), continuous; pixel (i, j) covers
    [i, i+1) x [j, j+1), so its centre is (i + 0.5, j + 0.5)."""
    col, row, _ = cam.spec.project((x_m, y_m, z_m))
    return (col, row)


def camera_pose(
    cam: CameraConfig,
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Camera position and quaternion (w, x, y, z) in the world, offset included.

    The nominal orientation looks from position_m at look_at_m with `up` up (MuJoCo: the
    camera looks along its -z, image right is its +x); the offset's roll, pitch and yaw turn
    it about its own axes, and its translation moves it in the board frame.
    """
    px, py, pz = cam.position_m
    ox, oy, oz = cam.offset_xyz_m
    base = cellfile.camera_quat(cam.spec.axes())
    roll, pitch, yaw = cam.offset_rpy_rad
    return (px + ox, py + oy, pz + oz), _quat_mul(base, _quat_rpy(roll, pitch, yaw))


MONITOR_CAMERA = "monitor"
"""The workspace monitor's depth sensor in the model (the cell's `[monitor]`)."""


def monitor_camera_xml(monitor: cellfile.MonitorSpec) -> str:
    """The monitor's own camera: its pose and field of view (it renders depth only)."""
    quat = cellfile.camera_quat(monitor.pinhole.axes())
    return (
        f'<camera name="{MONITOR_CAMERA}" pos="{_f(*monitor.position_m)}" '
        f'quat="{_f(*quat)}" fovy="{monitor.fovy_deg:.12g}"/>'
    )


def _quat_mul(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _quat_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def piece_gray(color: str) -> float:
    """Albedo of a piece of this colour."""
    return WHITE_PIECE_GRAY if color == "white" else BLACK_PIECE_GRAY


def _f(*values: float) -> str:
    return " ".join(f"{v:.12g}" for v in values)


def piece_visual_geoms(kind: str, color: str, spec: g.PieceSpec) -> list[str]:
    """MJCF <geom> elements (visual only) for one piece of this size, in its body frame (base
    centre)."""
    d, h = spec.base_diameter_m, spec.height_m
    mat = f'material="piece_{color}"'
    marker = f'material="marker_{color}"'
    vis = 'class="visual"'
    half = h / 2
    if kind == "pawn":
        return [
            f'<geom {vis} {mat} type="cylinder" size="{_f(d * PAWN_DIAMETER_FRAC / 2, half)}" '
            f'pos="0 0 {half:.12g}"/>'
        ]
    if kind == "rook":
        s = d * ROOK_SIDE_FRAC / 2
        return [f'<geom {vis} {mat} type="box" size="{_f(s, s, half)}" pos="0 0 {half:.12g}"/>']
    if kind == "knight":
        return [
            f'<geom {vis} {mat} type="box" '
            f'size="{_f(d * KNIGHT_LENGTH_FRAC / 2, d * KNIGHT_WIDTH_FRAC / 2, half)}" '
            f'pos="0 0 {half:.12g}"/>'
        ]
    if kind == "bishop":
        return [f'<geom {vis} {mat} type="mesh" mesh="bishop"/>']
    if kind == "queen":
        r = d * QUEEN_DIAMETER_FRAC / 2
        return [
            f'<geom {vis} {mat} type="cylinder" size="{_f(r, half)}" pos="0 0 {half:.12g}"/>',
            f'<geom {vis} {marker} type="cylinder" size="{_f(r * QUEEN_MARKER_FRAC, 0.0005)}" '
            f'pos="0 0 {h + 0.0003:.12g}"/>',
        ]
    if kind == "king":
        a, b = d * KING_SPAN_FRAC / 2, d * KING_BAR_FRAC / 2
        return [
            f'<geom {vis} {mat} type="box" size="{_f(a, b, half)}" pos="0 0 {half:.12g}"/>',
            f'<geom {vis} {mat} type="box" size="{_f(b, a, half)}" pos="0 0 {half:.12g}"/>',
        ]
    raise ValueError(f"unknown piece type {kind!r}")


def bishop_mesh(spec: g.PieceSpec) -> str:
    """MJCF <mesh> of the bishop's triangular prism (convex hull of its six corners)."""
    r = spec.base_diameter_m * BISHOP_TRIANGLE_FRAC / 2
    verts: list[float] = []
    for z in (0.0, spec.height_m):
        for k in range(3):
            a = math.pi / 2 + k * 2 * math.pi / 3
            verts += [r * math.cos(a), r * math.sin(a), z]
    return f'<mesh name="bishop" vertex="{_f(*verts)}"/>'


def _piece_body(name: str, look: SceneLook) -> str:
    from services.sim import look as sim_look

    geo = look.geometry
    color, kind = g.piece_color_type(name)
    spec = geo.pieces[kind]
    x, y = geo.initial_piece_xy(name)
    visual = (
        sim_look.staunton_geoms(kind, color)
        if look.piece_set == "staunton"
        else piece_visual_geoms(kind, color, spec)
    )
    geoms = "\n      ".join(visual)
    return (
        f'<body name="piece_{name}" pos="{_f(x, y, 0.0)}">\n'
        f'      <freejoint name="{name}"/>\n'
        f'      <geom class="piece_collision" type="cylinder" '
        f'size="{_f(spec.base_diameter_m / 2, spec.height_m / 2)}" '
        f'pos="0 0 {spec.height_m / 2:.12g}"/>\n'
        f"      {geoms}\n"
        f"    </body>"
    )


def _arm_bodies(spec: g.ArmSpec) -> str:
    a = spec.arm
    bx, by = spec.base_xy_m
    zl = spec.link_height_m
    t = LINK_THICKNESS_M
    l1, l2 = spec.upper_link_m, spec.fore_link_m
    yaw = spec.base_yaw_rad
    quill_len = zl + t + QUILL_ABOVE_LINK_M
    qlo, qhi = spec.quill_range_m
    slo, shi = spec.shoulder_range_rad
    elo, ehi = spec.elbow_range_rad
    arm = 'material="arm"'
    return f"""
    <body name="arm_{a}_base" pos="{_f(bx, by, 0.0)}">
      <geom class="visual" {arm} type="cylinder" size="0.03 {zl / 2:.12g}" pos="0 0 {zl / 2:.12g}"/>
      <body name="arm_{a}_upper" pos="0 0 {zl:.12g}" euler="0 0 {yaw:.12g}" gravcomp="1">
        <joint name="arm_{a}_shoulder" type="hinge" axis="0 0 1" range="{_f(slo, shi)}"
               armature="{SHOULDER_ARMATURE}"/>
        <geom class="arm_part" {arm} type="box" size="{_f(l1 / 2, t / 2, t / 2)}"
              pos="{_f(l1 / 2, 0, t / 2)}" mass="{UPPER_LINK_KG}"/>
        <body name="arm_{a}_fore" pos="{_f(l1, 0, t)}" gravcomp="1">
          <joint name="arm_{a}_elbow" type="hinge" axis="0 0 1" range="{_f(elo, ehi)}"
                 armature="{ELBOW_ARMATURE}"/>
          <geom class="arm_part" {arm} type="box" size="{_f(l2 / 2, t / 2 * 0.8, t / 2)}"
                pos="{_f(l2 / 2, 0, t / 2)}" mass="{FORE_LINK_KG}"/>
          <body name="arm_{a}_quill" pos="{_f(l2, 0, -zl - t)}" gravcomp="1">
            <joint name="arm_{a}_quill" type="slide" axis="0 0 1" range="{_f(qlo, qhi)}"
                   armature="{QUILL_ARMATURE}"/>
            <geom class="arm_part" {arm} type="cylinder" size="0.006 {quill_len / 2:.12g}"
                  pos="0 0 {quill_len / 2:.12g}" mass="{QUILL_KG}"/>
            <geom class="arm_part" material="magnet" type="cylinder"
                  size="{_f(MAGNET_RADIUS_M, MAGNET_THICKNESS_M / 2)}"
                  pos="0 0 {MAGNET_THICKNESS_M / 2:.12g}" mass="0.01"/>
            <site name="arm_{a}_tip" pos="0 0 0" size="0.003"/>
          </body>
        </body>
      </body>
    </body>"""


def _arm_actuators(spec: g.ArmSpec) -> str:
    a = spec.arm
    slo, shi = spec.shoulder_range_rad
    elo, ehi = spec.elbow_range_rad
    qlo, qhi = spec.quill_range_m
    sv, ev, qv = (
        spec.shoulder_max_velocity_rad_s,
        spec.elbow_max_velocity_rad_s,
        spec.quill_max_velocity_m_s,
    )
    return f"""
    <position name="arm_{a}_shoulder_pos" joint="arm_{a}_shoulder" kp="{SHOULDER_KP}"
              ctrlrange="{_f(slo, shi)}"/>
    <position name="arm_{a}_elbow_pos" joint="arm_{a}_elbow" kp="{ELBOW_KP}"
              ctrlrange="{_f(elo, ehi)}"/>
    <position name="arm_{a}_quill_pos" joint="arm_{a}_quill" kp="{QUILL_KP}"
              ctrlrange="{_f(qlo, qhi)}"/>
    <velocity name="arm_{a}_shoulder_vel" joint="arm_{a}_shoulder" kv="{SHOULDER_KV}"
              ctrlrange="{_f(-2 * sv, 2 * sv)}"/>
    <velocity name="arm_{a}_elbow_vel" joint="arm_{a}_elbow" kv="{ELBOW_KV}"
              ctrlrange="{_f(-2 * ev, 2 * ev)}"/>
    <velocity name="arm_{a}_quill_vel" joint="arm_{a}_quill" kv="{QUILL_KV}"
              ctrlrange="{_f(-2 * qv, 2 * qv)}"/>"""


def _static_scenery(geo: g.Geometry, look: SceneLook) -> str:
    from services.sim import look as sim_look

    parts: list[str] = []
    half_board = geo.half_plate_m
    parts.append(
        '<geom name="table" class="visual" material="table" type="box" '
        'size="1.0 1.0 0.01" pos="0 0 -0.013"/>'
    )
    parts.append(
        f'<geom name="board_frame" class="visual" material="border" type="box" '
        f'size="{_f(half_board, half_board, 0.01)}" pos="0 0 -0.011"/>'
    )
    hs = geo.square_m / 2
    if look.texture != "flat":
        parts.append(sim_look.board_xml(look))
    for fi, f in enumerate(g.FILES if look.texture == "flat" else ""):
        for ri, r in enumerate(g.RANKS):
            x, y = geo.square_center(f + r)
            mat = "dark" if (fi + ri) % 2 == 0 else "light"
            parts.append(
                f'<geom name="sq_{f}{r}" class="visual" material="{mat}" type="box" '
                f'size="{_f(hs, hs, 0.0005)}" pos="{_f(x, y, -0.0005)}"/>'
            )
    for arm in g.ARM_IDS:
        xy = [geo.tray_slot_xy(arm, s) for s in range(geo.trays.slots)]
        parts.append(_plate(f"tray_{arm}", xy, geo.trays.pitch_m))
        for s, (x, y) in enumerate(xy):
            parts.append(
                f'<geom name="tray_{arm}_slot{s:02d}" class="visual" material="slot" '
                f'type="cylinder" size="0.012 0.0005" pos="{_f(x, y, -0.0015)}"/>'
            )
    for color in g.COLORS:
        names = [n for n, (c, _) in g.RESERVE_PIECES.items() if c == color]
        xy = [geo.reserve_slot_xy(n) for n in names]
        parts.append(_plate(f"reserve_{color}", xy, geo.trays.pitch_m))
        for n, (x, y) in zip(names, xy, strict=True):
            parts.append(
                f'<geom name="reserve_slot_{n}" class="visual" material="slot" '
                f'type="cylinder" size="0.012 0.0005" pos="{_f(x, y, -0.0015)}"/>'
            )
    return "\n    ".join(parts)


def _plate(name: str, xy: list[tuple[float, float]], pitch_m: float) -> str:
    xs, ys = [p[0] for p in xy], [p[1] for p in xy]
    m = pitch_m / 2
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    hx, hy = (max(xs) - min(xs)) / 2 + m, (max(ys) - min(ys)) / 2 + m
    return (
        f'<geom name="{name}" class="visual" material="tray" type="box" '
        f'size="{_f(hx, hy, 0.001)}" pos="{_f(cx, cy, -0.003)}"/>'
    )


def _visual_and_defaults(cam: CameraConfig, look: SceneLook) -> str:
    """The MJCF's <visual> (offscreen size, shadows, light) and its geom classes."""
    from services.sim import look as sim_look
    from services.sim.hand import CONTACT_SOLIMP, CONTACT_SOLREF, HAND_BIT

    return f"""  <visual>
    <global offwidth="{max(cam.width_px, 640)}" offheight="{max(cam.height_px, 480)}"
            fovy="{cam.fovy_deg:.12g}"/>
    <quality shadowsize="{look.shadow_size if look.shadow_maps else 0}" offsamples="0"
             numslices="{RENDER_SLICES}" numstacks="2" numquads="1"/>
    {sim_look.visual_xml(look, look.ambient, 1.0 - look.ambient)}
    <map znear="0.05" zfar="20"/>
  </visual>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="arm_part">
      <geom contype="{HAND_BIT}" conaffinity="0" group="1" density="0" solref="{CONTACT_SOLREF}"
            solimp="{CONTACT_SOLIMP}"/>
    </default>
    <default class="piece_collision">
      <geom group="3" rgba="1 0 0 0" density="{PIECE_DENSITY_KG_M3}" friction="0.6 0.01 0.001"
            condim="4"/>
    </default>
  </default>"""


def _materials(look: SceneLook) -> str:
    """The MJCF materials: squares, border, table, pieces and their markers, trays, arms."""

    def mat(name: str, rgb: tuple[float, float, float]) -> str:
        return (
            f'<material name="{name}" rgba="{_f(*rgb, 1.0)}" specular="0" shininess="0" '
            f'reflectance="0"/>'
        )

    def gmat(name: str, v: float) -> str:
        return mat(name, (v, v, v))

    return "\n    ".join(
        [
            mat("light", look.light_rgb),
            mat("dark", look.dark_rgb),
            mat("border", look.border_rgb),
            gmat("table", TABLE_GRAY),
            mat("piece_white", look.white_rgb),
            mat("piece_black", look.black_rgb),
            gmat("marker_white", WHITE_MARKER_GRAY),
            gmat("marker_black", BLACK_MARKER_GRAY),
            gmat("tray", TRAY_GRAY),
            gmat("slot", SLOT_MARK_GRAY),
            mat("arm", ARM_RGB),
            mat("magnet", MAGNET_RGB),
        ]
    )


def build_mjcf(
    cam: CameraConfig | None = None,
    cell: cellfile.Cell | None = None,
    *,
    look: SceneLook | None = None,
) -> str:
    """The MJCF text of a cell (default: the paper's): board, 52 pieces, trays, reserve, both
    arms, lights, and the camera `cam` (default: the cell's own, noise-free), in `look`
    (services/sim/look.py; None: the cell's). A textured look needs `look.apply_textures` on
    the compiled model."""
    from services.sim import look as sim_look
    from services.sim.hand import hand_mjcf

    cell = cell or cellfile.PAPER_CELL
    cam = cam or CameraConfig.from_cell(cell.camera)
    geo = cell.geometry
    look = look or sim_look.SceneLook.from_cell(cell)
    pos, quat = camera_pose(cam)
    pieces = "\n    ".join(_piece_body(n, look) for n in g.ALL_PIECES)
    arms = "".join(_arm_bodies(geo.arms[a]) for a in g.ARM_IDS)
    actuators = "".join(_arm_actuators(geo.arms[a]) for a in g.ARM_IDS)
    welds = "\n    ".join(
        f'<weld name="weld_{a}_{n}" body1="arm_{a}_quill" body2="piece_{n}" active="false" '
        f'solref="{_f(*WELD_SOLREF)}"/>'
        for a in g.ARM_IDS
        for n in g.ALL_PIECES
    )
    return f"""<mujoco model="chessbot_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP_S}" integrator="implicitfast" cone="elliptic"/>
{_visual_and_defaults(cam, look)}
  <asset>
    {_materials(look)}
    {bishop_mesh(geo.pieces["bishop"])}
    {sim_look.staunton_assets_xml(look) if look.piece_set == "staunton" else ""}
    {sim_look.board_assets_xml(look) if look.texture != "flat" else ""}
  </asset>
  <worldbody>
    <geom name="surface" type="plane" size="1 1 0.1" group="3" rgba="0 0 0 0"
          friction="0.6 0.01 0.001" condim="4"/>
    {_static_scenery(geo, look)}
    {sim_look.lights_xml(look)}
    <camera name="overhead" pos="{_f(*pos)}" quat="{_f(*quat)}" fovy="{cam.fovy_deg:.12g}"/>
    {monitor_camera_xml(cell.monitor)}
    {pieces}
    {arms}
    {hand_mjcf()}
  </worldbody>
  <equality>
    {welds}
  </equality>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
