"""The physical description of a cell: board, pieces, trays, reserve, arms (`Geometry`).

A cell file (services/common/cell.py) yields one Geometry; the sim builds its MuJoCo model from
it, the planner plans against it, the gateway converts with it. `PAPER` is the paper's cell
(Tables 1-2 and today's arms and trays); the module-level constants and helpers below are its
values, for tests and pure helpers only: services take the Geometry their cell file gives.
Board frame per ARCHITECTURE.md: origin at the centre of the board surface, x toward the
h-file, y toward rank 8, z up, metres. Piece names and the start set are chess identities, the
same in every cell.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Literal, get_args

from schemas.messages import ArmId

SQUARE_M = 0.052
"""Edge of one square (paper Table 2)."""
BOARD_BORDER_M = 0.03
"""Frame around the 8x8 squares; the board plate is 8*SQUARE_M + 2*BORDER wide."""
HALF_BOARD_M = 4 * SQUARE_M
"""Board centre to the outer edge of the squares."""
HALF_PLATE_M = HALF_BOARD_M + BOARD_BORDER_M
"""Board centre to the edge of the board plate."""
FILES = "abcdefgh"
RANKS = "12345678"
COLORS = ("white", "black")
PIECE_TYPES = ("pawn", "knight", "bishop", "rook", "queen", "king")


@dataclass(frozen=True)
class PieceSpec:
    """Size of one piece type (paper Table 1)."""

    height_m: float
    """Top of the piece above its base: the magnet touches here."""
    base_diameter_m: float
    """Widest footprint extent."""


_PAPER_PIECES: dict[str, PieceSpec] = {
    "king": PieceSpec(0.096, 0.041),
    "queen": PieceSpec(0.084, 0.038),
    "bishop": PieceSpec(0.070, 0.030),
    "knight": PieceSpec(0.059, 0.027),
    "rook": PieceSpec(0.055, 0.024),
    "pawn": PieceSpec(0.050, 0.023),
}
PIECES: dict[str, PieceSpec] = dict(_PAPER_PIECES)
"""The paper cell's piece sizes (tests and pure helpers)."""
TALLEST_PIECE_M = max(p.height_m for p in PIECES.values())

_SQUARE_RE = re.compile(r"^[a-h][1-8]$")
_PIECE_RE = re.compile(r"^(white|black)(pawn|rook|knight|bishop|queen|king)(\d*)$")


def is_square(name: str) -> bool:
    """True for `a1`..`h8`."""
    return bool(_SQUARE_RE.match(name))


def square_center(square: str) -> tuple[float, float]:
    """Centre (x, y) of a square of the paper cell (Geometry.square_center for any cell)."""
    return PAPER.square_center(square)


def square_at(x_m: float, y_m: float) -> str | None:
    """The paper cell's square whose area holds (x, y), or None off the squares."""
    return PAPER.square_at(x_m, y_m)


# --- piece identities ------------------------------------------------------------------------

_BACK_RANK = ("rook", "knight", "bishop", "queen", "king", "bishop", "knight", "rook")


def _start_pieces() -> dict[str, tuple[str, str, str]]:
    start: dict[str, tuple[str, str, str]] = {}
    for color, back, front in (("white", "1", "2"), ("black", "8", "7")):
        for i, f in enumerate(FILES):
            start[f"{color}pawn{i + 1}"] = (color, "pawn", f + front)
            kind = _BACK_RANK[i]
            n = 1 if kind in ("king", "queen") or i < 4 else 2
            start[f"{color}{kind}{n}"] = (color, kind, f + back)
    return start


START_PIECES: dict[str, tuple[str, str, str]] = _start_pieces()
"""Piece name -> (colour, type, start square) for the 32 pieces of a game."""

RESERVE_COUNTS: dict[str, int] = {"queen": 4, "rook": 2, "bishop": 2, "knight": 2}
"""Extra pieces per colour for promotions."""


def _reserve_names() -> dict[str, tuple[str, str]]:
    names: dict[str, tuple[str, str]] = {}
    for color in COLORS:
        for kind, count in RESERVE_COUNTS.items():
            first = 2 if kind == "queen" else 3
            for n in range(first, first + count):
                names[f"{color}{kind}{n}"] = (color, kind)
    return names


RESERVE_PIECES: dict[str, tuple[str, str]] = _reserve_names()
"""Reserve piece name -> (colour, type), in the order a reserve is used."""
ALL_PIECES: tuple[str, ...] = (*START_PIECES, *RESERVE_PIECES)


def canonical_piece(name: str) -> str:
    """`whiteking` -> `whiteking1`; raise ValueError naming an unknown piece."""
    m = _PIECE_RE.match(name)
    if m is None:
        raise ValueError(f"unknown piece {name!r}: want <white|black><type><n>, e.g. whitepawn5")
    full = name if m.group(3) else name + "1"
    if full not in START_PIECES and full not in RESERVE_PIECES:
        raise ValueError(f"unknown piece {name!r}: no such piece in the start set or reserve")
    return full


def piece_color_type(name: str) -> tuple[str, str]:
    """(colour, type) of a piece name."""
    full = canonical_piece(name)
    if full in START_PIECES:
        color, kind, _ = START_PIECES[full]
        return color, kind
    return RESERVE_PIECES[full]


# --- arms, trays and reserve -----------------------------------------------------------------


@dataclass(frozen=True)
class ArmSpec:
    """A SCARA arm: shoulder and elbow about z, then a vertical quill carrying the magnet.

    Joint angles are relative to the arm's forward direction `base_yaw_rad`: at zero, both links
    point from the base toward the board centre. `quill_m` is the magnet tip's height above the
    board surface.
    """

    arm: ArmId
    """Which arm."""
    color: str
    """The side it plays."""
    base_xy_m: tuple[float, float]
    """Shoulder axis position."""
    base_yaw_rad: float
    """Direction the arm faces at zero joint angles."""
    upper_link_m: float
    """Shoulder to elbow."""
    fore_link_m: float
    """Elbow to quill axis."""
    link_height_m: float
    """Height of the links' underside above the board surface."""
    elbow_sign: int
    """IK branch: +1 elbow angle >= 0 always (one consistent branch)."""
    shoulder_range_rad: tuple[float, float]
    """Shoulder joint limits."""
    elbow_range_rad: tuple[float, float]
    """Elbow joint limits."""
    quill_range_m: tuple[float, float]
    """Tip height limits."""
    shoulder_max_velocity_rad_s: float
    """Shoulder speed limit."""
    elbow_max_velocity_rad_s: float
    """Elbow speed limit."""
    quill_max_velocity_m_s: float
    """Quill speed limit."""
    rest_xyz_m: tuple[float, float, float]
    """Tip position at rest: off the board, out of the camera's view of the squares."""
    max_speed_m_s: float = 0.5
    """Cartesian tip limits with the magnet empty: speed per axis ..."""
    max_accel_m_s2: float = 2.0
    """... acceleration per axis ..."""
    max_jerk_m_s3: float = 20.0
    """... and jerk per axis."""
    carry_max_speed_m_s: float = 0.3
    """The same limits while a piece hangs under the magnet (lower, so it does not swing or
    slip): speed ..."""
    carry_max_accel_m_s2: float = 1.0
    """... acceleration ..."""
    carry_max_jerk_m_s3: float = 10.0
    """... and jerk."""


def paper_arm(arm: ArmId) -> ArmSpec:
    """The paper cell's arm `w` or `b` (each side's defaults in a cell file)."""
    sign = -1.0 if arm == "w" else 1.0
    return ArmSpec(
        arm=arm,
        color="white" if arm == "w" else "black",
        base_xy_m=(0.0, sign * 0.36),
        base_yaw_rad=math.pi / 2 if arm == "w" else -math.pi / 2,
        upper_link_m=0.32,
        fore_link_m=0.30,
        link_height_m=0.30,
        elbow_sign=1,
        shoulder_range_rad=(-2.6, 2.6),
        elbow_range_rad=(-2.7, 2.7),
        quill_range_m=(0.0, 0.26),
        shoulder_max_velocity_rad_s=3.0,
        elbow_max_velocity_rad_s=4.0,
        quill_max_velocity_m_s=0.6,
        rest_xyz_m=(-sign * 0.34, sign * 0.27, 0.20),
    )


ARM_IDS: tuple[ArmId, ...] = get_args(ArmId)
"""The two arms, in every cell."""
ARM_OF_COLOR: dict[str, ArmId] = {"white": "w", "black": "b"}


def arm_of(color: str) -> Literal["w", "b"]:
    """The arm that plays a colour: `w` for white, `b` for black."""
    return ARM_OF_COLOR[color]


def captor_arm(color: str) -> ArmId:
    """The arm that captures pieces of a colour (its opponent's): whose tray they go to."""
    return "b" if color == "white" else "w"


@dataclass(frozen=True)
class TrayLayout:
    """Discard trays and reserve plates. White's are given; black's are them turned half a turn
    about the board centre."""

    slots: int = 23
    """Discard slots per arm: 15 captured pieces plus 8 promoted pawns."""
    columns: int = 4
    """Tray slots per row (rows run away from the arm's side, toward -y for white)."""
    pitch_m: float = 0.05
    """Centre-to-centre distance of tray and reserve slots."""
    origin_xy_m: tuple[float, float] = (0.28, -0.04)
    """White's tray slot 0 (right of the white arm)."""
    reserve_columns: int = 2
    """Reserve slots per row (columns run toward -x for white)."""
    reserve_origin_xy_m: tuple[float, float] = (-0.28, -0.04)
    """White's first reserve slot (left of the white arm)."""


@dataclass(frozen=True)
class Geometry:
    """Where everything of one cell is: board, piece sizes, arms, trays and reserve."""

    square_m: float = 0.052
    """Edge of one square (paper Table 2)."""
    border_m: float = 0.03
    """Frame around the 8x8 squares; the board plate is 8*square_m + 2*border_m wide."""
    pieces: dict[str, PieceSpec] = field(default_factory=lambda: dict(_PAPER_PIECES))
    """Size of each piece type."""
    arms: dict[ArmId, ArmSpec] = field(default_factory=lambda: {a: paper_arm(a) for a in ARM_IDS})
    """Arm `w` and arm `b`."""
    trays: TrayLayout = field(default_factory=TrayLayout)
    """Discard trays and reserve plates."""

    @property
    def half_board_m(self) -> float:
        """Board centre to the outer edge of the squares."""
        return 4 * self.square_m

    @property
    def half_plate_m(self) -> float:
        """Board centre to the edge of the board plate."""
        return self.half_board_m + self.border_m

    @property
    def tallest_piece_m(self) -> float:
        """Height of the tallest piece type."""
        return max(p.height_m for p in self.pieces.values())

    def square_center(self, square: str) -> tuple[float, float]:
        """Centre (x, y) of a square in the board frame; a1 = (-3.5 s, -3.5 s)."""
        if not is_square(square):
            raise ValueError(f"{square!r} is not a square a1..h8")
        f = FILES.index(square[0])
        r = RANKS.index(square[1])
        return ((f - 3.5) * self.square_m, (r - 3.5) * self.square_m)

    def square_at(self, x_m: float, y_m: float) -> str | None:
        """The square whose area holds (x, y), or None off the squares."""
        f = math.floor(x_m / self.square_m + 4.0)
        r = math.floor(y_m / self.square_m + 4.0)
        if 0 <= f < 8 and 0 <= r < 8:
            return FILES[f] + RANKS[r]
        return None

    def tray_slot_xy(self, arm: str, slot: int) -> tuple[float, float]:
        """Centre of a discard tray slot: the arm's right-hand side of the board."""
        if arm not in ARM_IDS:
            raise ValueError(f"unknown arm {arm!r}: want w or b")
        t = self.trays
        if not 0 <= slot < t.slots:
            raise ValueError(f"tray slot {slot} out of range 0..{t.slots - 1}")
        col, row = slot % t.columns, slot // t.columns
        x = t.origin_xy_m[0] + col * t.pitch_m
        y = t.origin_xy_m[1] - row * t.pitch_m
        return (x, y) if arm == "w" else (-x, -y)

    def reserve_slot_xy(self, piece: str) -> tuple[float, float]:
        """Where a reserve piece waits: the arm's left-hand side of the board."""
        full = canonical_piece(piece)
        if full not in RESERVE_PIECES:
            raise ValueError(f"{piece!r} is not a reserve piece")
        color, _ = RESERVE_PIECES[full]
        index = [n for n, (c, _) in RESERVE_PIECES.items() if c == color].index(full)
        t = self.trays
        col, row = index % t.reserve_columns, index // t.reserve_columns
        x = t.reserve_origin_xy_m[0] - col * t.pitch_m
        y = t.reserve_origin_xy_m[1] - row * t.pitch_m
        return (x, y) if color == "white" else (-x, -y)

    def initial_piece_xy(self, name: str) -> tuple[float, float]:
        """Where a piece stands at the start: its start square, or its reserve slot."""
        if name in START_PIECES:
            return self.square_center(START_PIECES[name][2])
        return self.reserve_slot_xy(name)


PAPER = Geometry()
"""The paper's cell (deploy/cells/paper.toml)."""
ARMS: dict[ArmId, ArmSpec] = PAPER.arms
"""The paper cell's arms (tests and pure helpers)."""
TRAY_SLOTS = PAPER.trays.slots
SLOT_PITCH_M = PAPER.trays.pitch_m
TRAY_ORIGIN_XY_M = PAPER.trays.origin_xy_m
RESERVE_ORIGIN_XY_M = PAPER.trays.reserve_origin_xy_m


def tray_slot_xy(arm: str, slot: int) -> tuple[float, float]:
    """The paper cell's tray slot centre (Geometry.tray_slot_xy for any cell)."""
    return PAPER.tray_slot_xy(arm, slot)


def reserve_slot_xy(piece: str) -> tuple[float, float]:
    """The paper cell's reserve slot of a piece (Geometry.reserve_slot_xy for any cell)."""
    return PAPER.reserve_slot_xy(piece)
