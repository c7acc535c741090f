"""Image messages <-> pixel arrays: the one codec of the camera frame on the bus (pure).

mono8 is (rows, cols) uint8, rgb8 (rows, cols, 3) uint8, both row-major in `data_b64`; gray
from rgb8 uses the one luma rule (services.common.gray).
"""

from __future__ import annotations

import base64

import numpy as np

from schemas.messages import Image
from services.common.gray import luma
from services.common.refusal import Refused


def encode(pixels: np.ndarray, stamp_s: float) -> Image:
    """The Image message of a frame: mono8 for (rows, cols), rgb8 for (rows, cols, 3)."""
    h, w = pixels.shape[:2]
    return Image(
        width_px=w,
        height_px=h,
        encoding="rgb8" if pixels.ndim == 3 else "mono8",
        stamp_s=stamp_s,
        data_b64=base64.b64encode(np.ascontiguousarray(pixels, dtype=np.uint8).tobytes()).decode(
            "ascii"
        ),
    )


def decode(msg: Image) -> np.ndarray:
    """A frame's pixels (inverse of `encode`); Refused `bad_image` when the size is wrong."""
    channels = 3 if msg.encoding == "rgb8" else 1
    raw = np.frombuffer(base64.b64decode(msg.data_b64), np.uint8)
    if raw.size != msg.width_px * msg.height_px * channels:
        raise Refused(
            "bad_image",
            f"image has {raw.size} bytes, want {msg.width_px}x{msg.height_px}x{channels}",
        )
    shape = (msg.height_px, msg.width_px) + ((3,) if channels == 3 else ())
    return raw.reshape(shape)


def decode_gray(msg: Image) -> np.ndarray:
    """A frame as (rows, cols) uint8 gray: rgb8 through the luma rule, rounded."""
    pixels = decode(msg)
    if pixels.ndim == 2:
        return pixels
    gray: np.ndarray = np.clip(np.rint(luma(pixels)), 0, 255).astype(np.uint8)
    return gray
