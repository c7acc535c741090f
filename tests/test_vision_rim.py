"""The rim measure's circle fit (services/vision/rim.py) on points drawn on the near half of a
base's outline, as the oblique tournament camera sees it: the centre is found, and a rim seen
over too narrow an arc, scattered off any circle, or narrower across than the read type's
radius (a misread type) is refused or takes the radius that fits."""

from __future__ import annotations

from types import SimpleNamespace
from typing import cast

import chess
import numpy as np

from services.vision import rim
from services.vision.sampling import SquareMaps

SQUARE_M = 0.057
MAPS = cast(
    SquareMaps,
    SimpleNamespace(pose=SimpleNamespace(camera_m=np.array([0.8, 0.0, 0.67]), square_m=SQUARE_M)),
)
"""What the fit reads of the maps: the camera's position and the square's size."""
SQUARE = chess.E4
CENTRE = np.array([0.003, -0.002])
"""The base's true offset (metres)."""


def _arc(radius_m: float, half_deg: float, n: int = 21) -> np.ndarray:
    """Points on the base's outline facing the camera, `half_deg` either side of the line from
    the camera's foot."""
    _, u, w = rim._frame(MAPS, SQUARE)
    t = np.radians(np.linspace(-half_deg, half_deg, n))
    out: np.ndarray = CENTRE + radius_m * (
        -np.cos(t)[:, None] * u[None, :] + np.sin(t)[:, None] * w[None, :]
    )
    return out


def test_the_centre_of_the_near_half_of_a_rim_is_found() -> None:
    got = rim.fit(_arc(0.012, 80.0), MAPS, SQUARE, [0.012])
    assert got is not None and np.hypot(*(got - CENTRE)) < 1e-4


def test_a_rim_seen_over_a_narrow_arc_is_unknown() -> None:
    """Fewer than RIM_LINES points, or spanning less than RIM_ARC radii across."""
    assert rim.fit(_arc(0.012, 80.0, n=rim.RIM_LINES - 1), MAPS, SQUARE, [0.012]) is None
    assert rim.fit(_arc(0.012, 20.0), MAPS, SQUARE, [0.012]) is None


def test_a_rim_that_is_no_circle_is_unknown() -> None:
    """Points alternately a third of the radius in and out (a pale base's walls taken for the
    square, its top's edge found instead)."""
    pts = _arc(0.012, 80.0)
    _, u, _ = rim._frame(MAPS, SQUARE)
    pts = pts + np.where(np.arange(len(pts)) % 2 == 0, 1.0, -1.0)[:, None] * 0.004 * u[None, :]
    assert rim.fit(pts, MAPS, SQUARE, [0.012]) is None


def test_a_rim_narrower_than_the_read_type_takes_the_radius_its_width_shows() -> None:
    """A rook's rim (11.7 mm) read as a bishop's (14.7 mm): the larger circle fits the near arc
    3 mm farther from the camera; seen across both sides alike, the rook's radius is taken."""
    pts = _arc(0.0117, 88.0)
    wrong = rim.fit(pts, MAPS, SQUARE, [0.0147])
    assert wrong is not None and np.hypot(*(wrong - CENTRE)) > 0.002
    got = rim.fit(pts, MAPS, SQUARE, [0.0147, 0.0117])
    assert got is not None and np.hypot(*(got - CENTRE)) < 1e-4
