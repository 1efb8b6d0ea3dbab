"""Pixel3DMM's input preprocessing: RGB float in [0, 1] at 512 x 512 from the square crop.

As the VGGTFace reference's ``preprocess.py``: the square crop is converted to float in [0, 1]
first and resized with bilinear interpolation (OpenCV ``INTER_LINEAR``) to 512 x 512. (Pixel3DMM's
own ``network_inference.py`` resizes the uint8 image with PIL's default filter instead; for a
512 px crop both are the identity.)
"""

from __future__ import annotations

import numpy as np

from vggtface.imaging import resize_squares

from .spec import INPUT_SIZE


def network_input(images: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """float32 [V,size,size,3] in [0,1] from uint8 RGB squares [V,S,S,3] (float first, then bilinear)."""
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3 or images.shape[1] != images.shape[2]:
        raise ValueError(f"expected uint8 [V,S,S,3] squares, got {images.dtype} {list(images.shape)}")
    return resize_squares(images.astype(np.float32) / 255.0, size)
