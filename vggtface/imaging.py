"""Image helpers shared by plugins and the inspection tools (square crops, RGB resizes, the colour map)."""

from __future__ import annotations

import numpy as np


def resize_squares(images: np.ndarray, size: int) -> np.ndarray:
    """Stack of squares [V,S,S] or [V,S,S,C] (uint8 or float32) -> [V,size,size(,C)], same dtype,
    bilinear (OpenCV ``INTER_LINEAR``, pixel centres aligned); returned as is when S == size."""
    if images.shape[1] == size and images.shape[2] == size:
        return images
    import cv2

    return np.stack([cv2.resize(im, (size, size), interpolation=cv2.INTER_LINEAR) for im in images])


# Viridis sampled at ten evenly spaced points (0, 1/9, ..., 1); linear interpolation between them.
_VIRIDIS_ANCHORS = np.array(
    [
        [0x44, 0x01, 0x54],
        [0x48, 0x28, 0x78],
        [0x3E, 0x49, 0x89],
        [0x31, 0x68, 0x8E],
        [0x26, 0x82, 0x8E],
        [0x1F, 0x9E, 0x89],
        [0x35, 0xB7, 0x79],
        [0x6E, 0xCE, 0x58],
        [0xB5, 0xDE, 0x2B],
        [0xFD, 0xE7, 0x25],
    ],
    dtype=np.float64,
)


def colormap(t: np.ndarray) -> np.ndarray:
    """Viridis-like colours u8 [...,3] for values ``t`` (clipped to [0, 1]; NaN -> 0)."""
    t = np.nan_to_num(np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0), nan=0.0)
    pos = t * (len(_VIRIDIS_ANCHORS) - 1)
    i0 = np.minimum(np.floor(pos).astype(np.int64), len(_VIRIDIS_ANCHORS) - 2)
    frac = (pos - i0)[..., None]
    rgb = _VIRIDIS_ANCHORS[i0] * (1.0 - frac) + _VIRIDIS_ANCHORS[i0 + 1] * frac
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def resize_rgb(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Bilinear resize of a u8 RGB image to ``width`` x ``height`` (Pillow)."""
    from PIL import Image

    image = np.asarray(image, dtype=np.uint8)
    if image.shape[1] == width and image.shape[0] == height:
        return image.copy()
    return np.asarray(Image.fromarray(image).resize((int(width), int(height)), Image.Resampling.BILINEAR))
