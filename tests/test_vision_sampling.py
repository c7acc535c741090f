"""services/vision/sampling.sample: bilinear samples of an image at any number of points."""

from __future__ import annotations

import numpy as np

from services.vision import sampling


def test_more_points_than_a_remap_map_side_are_sampled() -> None:
    """A full-board read of a board seen nearly full asks for more than 32767 samples at
    once (cv2.remap's limit on a map's side; one row of them raised): each comes back as the
    same point sampled alone, gray and RGB, in the points' own shape."""
    rng = np.random.default_rng(0)
    img = rng.random((40, 50, 3), dtype=np.float32)
    pts = rng.random((150, 300, 2)) * [49, 39]
    out = sampling.sample(img, pts)
    assert out.shape == (150, 300, 3)
    for i, j in ((0, 0), (74, 151), (149, 299)):
        alone = sampling.sample(img, pts[i, j][None])
        assert np.allclose(out[i, j], alone[0])
    gray = sampling.sample(img[..., 0], pts.reshape(-1, 2))
    assert gray.shape == (45000, 1)
    assert np.allclose(gray[:, 0], out[..., 0].ravel())
