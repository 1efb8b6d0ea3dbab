"""resize_squares: the one bilinear resize of square crops (OpenCV INTER_LINEAR, centres aligned)."""

from __future__ import annotations

import numpy as np

from vggtface.imaging import resize_squares


def test_resize_squares_keeps_dtype_and_matches_the_centre_aligned_bilinear_formula():
    x = np.arange(4 * 4, dtype=np.float32).reshape(1, 4, 4)  # value = 4 * row + col
    y = resize_squares(x, 8)
    assert y.shape == (1, 8, 8) and y.dtype == np.float32
    # output pixel centre i + 0.5 samples input coordinate (i + 0.5) / 2 - 0.5, clamped at the border
    src = np.clip((np.arange(8) + 0.5) / 2 - 0.5, 0, 3)
    np.testing.assert_allclose(y[0], 4 * src[:, None] + src[None, :], atol=1e-4)
    rgb = np.random.default_rng(0).integers(0, 256, size=(2, 6, 6, 3), dtype=np.uint8)
    out = resize_squares(rgb, 3)
    assert out.shape == (2, 3, 3, 3) and out.dtype == np.uint8
    assert resize_squares(rgb, 6) is rgb  # same size: no copy, no change
