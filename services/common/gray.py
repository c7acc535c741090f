"""RGB to gray, one rule for the camera, vision and the UDP image (ITU-R BT.601 luma)."""

from __future__ import annotations

import numpy as np

LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114], dtype=np.float32)
"""Weights of R, G and B in the gray level."""


def luma(rgb: np.ndarray) -> np.ndarray:
    """HxWx3 (any numeric type) -> HxW float32 gray, unrounded (callers add noise or round)."""
    out: np.ndarray = rgb.astype(np.float32) @ LUMA_WEIGHTS
    return out
