"""What vision knows about the cell before it sees an image: the piece set's look and the camera's
intrinsics. No pose, no positions: those come from the image.

The values describe the same physical set as services/sim/model.py: tests/test_vision_core.py
compares every one with the sim (grays, the headlight, footprint outlines and heights against the
MJCF the sim renders, the queen's marker, the focal length). Vision keeps its own copy because a
real camera and board would be described here, not by a sim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.common import geometry as g
from services.common.cell import Cell

Polygon = tuple[tuple[float, float], ...]
"""A convex polygon in a piece's frame (metres, x toward the h-file, y toward rank 8)."""


def _circle(radius_m: float, n: int = 24) -> Polygon:
    angles = [2 * math.pi * k / n for k in range(n)]
    return tuple((radius_m * math.cos(a), radius_m * math.sin(a)) for a in angles)


def _rect(half_x_m: float, half_y_m: float) -> Polygon:
    return (
        (-half_x_m, -half_y_m),
        (half_x_m, -half_y_m),
        (half_x_m, half_y_m),
        (-half_x_m, half_y_m),
    )


def _triangle(radius_m: float) -> Polygon:
    return tuple(
        (
            radius_m * math.cos(math.pi / 2 + k * 2 * math.pi / 3),
            radius_m * math.sin(math.pi / 2 + k * 2 * math.pi / 3),
        )
        for k in range(3)
    )


def default_footprints() -> dict[str, tuple[Polygon, ...]]:
    """Top-view outline of each type as convex parts: pawn disc, rook square, knight bar along the
    files, bishop triangle (corner toward rank 8), queen disc, king cross."""
    d = {k: s.base_diameter_m for k, s in g.PIECES.items()}
    return {
        "pawn": (_circle(d["pawn"] / 2),),
        "rook": (_rect(d["rook"] * 0.45, d["rook"] * 0.45),),
        "knight": (_rect(d["knight"] / 2, d["knight"] / 4),),
        "bishop": (_triangle(d["bishop"] / 2),),
        "queen": (_circle(d["queen"] / 2),),
        "king": (_rect(d["king"] / 2, d["king"] * 0.18), _rect(d["king"] * 0.18, d["king"] / 2)),
    }


@dataclass(frozen=True)
class PieceSetLook:
    """Albedos (0..1 gray) and shapes of the board and pieces."""

    light_square: float = 0.65
    dark_square: float = 0.40
    border: float = 0.18
    table: float = 0.80
    white_piece: float = 0.95
    black_piece: float = 0.10
    marker: float = 0.55
    """Queen's inner top disc (both colours)."""
    queen_marker_frac: float = 0.5
    """Marker disc radius as a fraction of the queen's radius."""
    ambient: float = 0.45
    """Share of the light a wall seen edge-on still gets (headlight ambient term)."""
    footprints: dict[str, tuple[Polygon, ...]] = field(default_factory=default_footprints)
    heights_m: dict[str, float] = field(
        default_factory=lambda: {k: s.height_m for k, s in g.PIECES.items()}
    )

    def normalized(self, albedo: float) -> float:
        """A surface facing the camera in units where dark square = 0, light square = 1."""
        return (albedo - self.dark_square) / (self.light_square - self.dark_square)


@dataclass(frozen=True)
class VisionConfig:
    """Tunables of the vision pipeline, with the reason for each default."""

    look: PieceSetLook = field(default_factory=PieceSetLook)
    focal_px_per_image_px: float = (1.0 / 2.0) / (0.26 / 1.2)
    """Focal length / image height (the camera's intrinsics: 1.2 m up, 0.26 m half view; a
    cell file's camera.fovy_deg gives it, `for_cell`)."""
    square_m: float = g.SQUARE_M
    """Edge of one square (the cell file's board.square_m)."""
    border_m: float = g.BOARD_BORDER_M
    """Width of the board's frame: part of the look vision assumes today (the paper's)."""
    px_per_square: int = 32
    """Canonical top-down board resolution (a 250 px image has ~25 px per square)."""
    margin_m: float = 0.012
    """Canonical image extends this far beyond the board plate (search room at the edges)."""
    shift_m: float = 0.010
    """Pieces are searched up to this far from their square centre (8 mm allowed off centre)."""
    loss_cap: float = 1.0
    """Robust per-pixel loss cap, normalized units (one light/dark contrast)."""
    type_loss_cap: float = 0.2
    """Per-pixel loss cap when a promotion's piece type is chosen: tight, so every pixel counts
    as matched or not (a black top is 0.2 lighter than its walls; noise is about 0.05)."""
    side_weight: float = 0.5
    """Weight of the piece's side walls (their shade varies with the view angle)."""
    present_frac: float = 0.45
    """A piece is there when it explains at least this share of its ideal gain."""
    screen_px: int = 12
    """A full-board read fits pieces only on squares with at least this many pixels brighter
    than a light square or darker than a dark one (the smallest top covers about 110)."""
    near_px: int = 4
    """A full-board read compares the types within this many canonical pixels (6.5 mm) of where
    the first pass's best fit found the piece: the piece is there, whatever its type."""
    change_threshold: float = 0.5
    """Before/after pixel difference (normalized) that counts as a change."""
    min_change_area_frac: float = 0.05
    """An unexplained change blob larger than this share of a square is a desync."""
    report_off_centre_m: float = 0.003
    """Replies name the pieces standing farther than this from their square's centre (the fit
    moves in steps of one canonical pixel, ~1.6 mm, so smaller offsets are noise)."""
    max_corner_drift_px: float = 0.75
    """An image whose board corners moved more than this triggers recalibration."""
    rotation_step_deg: float = 15.0
    """Pieces are fitted at every rotation of this step: the arms have no wrist, so a carried
    piece turns with the forearm (and a human puts pieces down at any angle)."""
    symmetry_deg: dict[str, float] = field(
        default_factory=lambda: {
            "pawn": 360.0,
            "queen": 360.0,
            "rook": 90.0,
            "king": 90.0,
            "knight": 180.0,
            "bishop": 120.0,
        }
    )
    """Rotation after which a footprint looks the same again (discs: never turned)."""

    @property
    def grid(self) -> g.Geometry:
        """The board's squares at this square size (only its board fields are vision's)."""
        return g.Geometry(square_m=self.square_m, border_m=self.border_m)


def for_cell(cell: Cell) -> VisionConfig:
    """VisionConfig from the only parts of a cell vision takes: the camera's intrinsics
    (field of view; the resolution comes with each image) and the square size. Never the
    colours, shapes, heights, pose or light (today's vision still assumes the paper's look,
    PieceSetLook; the next issue teaches it the board)."""
    fovy = math.radians(cell.camera.fovy_deg)
    return VisionConfig(
        focal_px_per_image_px=0.5 / math.tan(fovy / 2.0), square_m=cell.geometry.square_m
    )
