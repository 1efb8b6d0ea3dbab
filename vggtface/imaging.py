"""Image helpers shared by plugins (stacks of square crops)."""

from __future__ import annotations

import numpy as np


def resize_squares(images: np.ndarray, size: int) -> np.ndarray:
    """Stack of squares [V,S,S] or [V,S,S,C] (uint8 or float32) -> [V,size,size(,C)], same dtype,
    bilinear (OpenCV ``INTER_LINEAR``, pixel centres aligned); returned as is when S == size."""
    if images.shape[1] == size and images.shape[2] == size:
        return images
    import cv2

    return np.stack([cv2.resize(im, (size, size), interpolation=cv2.INTER_LINEAR) for im in images])
