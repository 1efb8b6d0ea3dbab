"""Square crops: where they lie in each source image and how they are cut and resized.

A crop is (x0, y0, size) in source pixels (integers, x right, y down; the square covers
[x0, x0+size) x [y0, y0+size)) plus the scale S/size of the stored S x S image, so that a crop
pixel position (u, v) (continuous, centres at +0.5) maps to (x0 + u/scale, y0 + v/scale) in
the source. Parts of the square outside the image are padded with black.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def center_square(width: int, height: int) -> tuple[int, int, int]:
    """The centre square of a W x H image (as the reference: offset floor((W-H)/2))."""
    side = min(width, height)
    return (width - side) // 2, (height - side) // 2, side


def _place(center: float, side: int, extent: int, shift: bool) -> int:
    start = int(round(center - side / 2.0))
    if shift:
        if side <= extent:
            return int(min(max(start, 0), extent - side))
        return -((side - extent) // 2)
    return start


def face_squares(
    centers: np.ndarray,
    sizes: np.ndarray,
    image_sizes: np.ndarray,
    margin: float,
    shift: bool,
) -> tuple[np.ndarray, int]:
    """Squares [V,3] (x0, y0, side) around face centres [V,2] with one side for all frames.

    ``sizes`` [V] are face sizes (NaN where no face was found: those frames get a centred square);
    ``image_sizes`` [V,2] (W, H). The common side is the median face size times (1 + 2 margin).
    ``shift`` moves a square inside the image where it fits, else it stays centred on the face
    (padded).
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    sizes = np.asarray(sizes, dtype=np.float64).reshape(-1)
    image_sizes = np.asarray(image_sizes, dtype=np.int64).reshape(-1, 2)
    found = np.isfinite(sizes)
    if not found.any():
        raise ValueError("no face sizes")
    side = max(8, int(round(float(np.median(sizes[found])) * (1.0 + 2.0 * margin))))
    out = np.zeros((len(sizes), 3), dtype=np.int64)
    for i, ((w, h), ok) in enumerate(zip(image_sizes, found)):
        cx, cy = centers[i] if ok else (w / 2.0, h / 2.0)
        out[i] = (_place(cx, side, int(w), shift), _place(cy, side, int(h), shift), side)
    return out, side


def cut_square(image: np.ndarray, x0: int, y0: int, side: int) -> np.ndarray:
    """The side x side region at (x0, y0) of an [H,W,C] image; outside pixels are zero."""
    h, w = image.shape[:2]
    if x0 >= 0 and y0 >= 0 and x0 + side <= w and y0 + side <= h:
        return image[y0 : y0 + side, x0 : x0 + side]
    out = np.zeros((side, side) + image.shape[2:], dtype=image.dtype)
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + side, w), min(y0 + side, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def resize_square(square: np.ndarray, size: int) -> np.ndarray:
    """Resize a square image to size x size (area filter when shrinking, bilinear when enlarging)."""
    if square.shape[0] == size:
        return np.ascontiguousarray(square)
    import cv2

    interp = cv2.INTER_AREA if size < square.shape[0] else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(square), (size, size), interpolation=interp)


def extract_crops(images: Sequence[np.ndarray], squares: np.ndarray, max_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut and resize every square to one size S = min(max_size, largest side): no crop loses
    detail below ``max_size``; a smaller crop (a photo of lower resolution) is enlarged.

    Returns images u8 [V,S,S,3] and crop f4 [V,4] = (x0, y0, side, S/side).
    """
    squares = np.asarray(squares, dtype=np.int64).reshape(-1, 3)
    s = int(min(max_size, int(squares[:, 2].max())))
    out = np.empty((len(images), s, s, 3), dtype=np.uint8)
    for i, (img, (x0, y0, side)) in enumerate(zip(images, squares)):
        out[i] = resize_square(cut_square(img, int(x0), int(y0), int(side)), s)
    crop = np.column_stack([squares.astype(np.float64), s / squares[:, 2].astype(np.float64)]).astype(np.float32)
    return out, crop


def crop_to_source(points: np.ndarray, crop: np.ndarray) -> np.ndarray:
    """Map crop pixel positions [...,2] of one view back to source pixels with its crop row (x0, y0, size, scale)."""
    x0, y0, _, scale = (float(c) for c in crop)
    return np.asarray(points, dtype=np.float64) / scale + np.array([x0, y0])
