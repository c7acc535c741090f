"""The one image codec: round trips, the gray rule for rgb8, a clear refusal for a bad size."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.common import image_codec
from services.common.gray import luma
from services.common.refusal import Refused


def test_mono_and_rgb_round_trip_and_gray() -> None:
    rng = np.random.default_rng(3)
    mono = rng.integers(0, 256, (5, 7), dtype=np.uint8)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    m, c = image_codec.encode(mono, 1.5), image_codec.encode(rgb, 2.0)
    assert (m.encoding, m.width_px, m.height_px, m.stamp_s) == ("mono8", 7, 5, 1.5)
    assert c.encoding == "rgb8"
    assert np.array_equal(image_codec.decode(m), mono)
    assert np.array_equal(image_codec.decode(c), rgb)
    assert np.array_equal(image_codec.decode_gray(m), mono)
    want = np.clip(np.rint(luma(rgb)), 0, 255).astype(np.uint8)
    assert np.array_equal(image_codec.decode_gray(c), want)


def test_wrong_size_is_refused_naming_the_sizes() -> None:
    msg = dataclasses.replace(image_codec.encode(np.zeros((4, 4), np.uint8), 0.0), width_px=5)
    with pytest.raises(Refused) as info:
        image_codec.decode(msg)
    assert info.value.code == "bad_image" and "16 bytes, want 5x4x1" in info.value.message
