"""Vision's overlay as an image for a player's page: the changed squares and the move drawn
on the after-image (services/vision/adapter.py, overlay_image)."""

from __future__ import annotations

import numpy as np

from services.common import image_codec
from services.vision.adapter import overlay_image


def outlines(size_px: int = 25) -> dict[str, np.ndarray]:
    """Square outlines of a board filling a 200x200 image, rank 8 at the top."""
    out = {}
    for f, file in enumerate("abcdefgh"):
        for r, rank in enumerate("12345678"):
            x0, y0 = f * size_px + 0.5, (7 - r) * size_px + 0.5
            out[file + rank] = np.array(
                [
                    [x0, y0],
                    [x0 + size_px, y0],
                    [x0 + size_px, y0 + size_px],
                    [x0, y0 + size_px],
                    [x0, y0],
                ]
            )
    return out


def test_the_overlay_marks_the_changed_squares_and_the_move() -> None:
    after = np.full((200, 200), 128, np.uint8)
    msg = overlay_image(after, outlines(), ("e2", "e4"), "e2e4", 3.5)
    assert (msg.encoding, msg.width_px, msg.height_px, msg.stamp_s) == ("rgb8", 200, 200, 3.5)
    rgb = image_codec.decode(msg)
    yellow = (rgb[:, :, 0] > 200) & (rgb[:, :, 1] > 150) & (rgb[:, :, 2] < 80)
    green = (rgb[:, :, 1] > 180) & (rgb[:, :, 0] < 100)
    assert yellow[150:175, 100:125].any() and yellow[100:125, 100:125].any()  # e2, e4
    assert not yellow[:, :100].any()  # nothing on the a-d files
    assert green[110:165, 105:120].any()  # the arrow between the two squares
    quiet = image_codec.decode(overlay_image(after, outlines(), (), None, 0.0))
    assert (quiet == 128).all()  # nothing seen, nothing drawn
