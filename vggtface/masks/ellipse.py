"""``mask=ellipse``: a soft ellipse around the face that OpenCV's bundled Haar cascades find.

Per view: the frontal cascades, then the profile cascade on the image and on its mirror image,
on the crop scaled to at most :data:`WORK_SIZE` pixels; the largest box found wins. For a box
with top-left (x, y) and side s (crop pixels), the mask is

    m(p) = sigmoid((1 - r(p)) / softness),  r(p) = |((p - c) / (a, b))|,
    c = (x + s/2, y + s/2 + DROP s),  (a, b) = (HALF_WIDTH s, HALF_HEIGHT s),

normalised to a peak of 1: the box covers brows to mouth, so the ellipse reaches down to the
chin and up to the forehead. A view where no cascade finds a face gets an all-ones mask (the
face could be anywhere). No weights: the cascades ship with opencv-python-headless.
"""

from __future__ import annotations

import numpy as np

WORK_SIZE = 640
"""Longest side (pixels) the cascades run at."""
HALF_WIDTH = 0.45
HALF_HEIGHT = 0.62
DROP = 0.05
SOFTNESS = 0.04
"""Edge width of the soft ellipse, as a fraction of its radius."""
_CASCADES = (
    ("haarcascade_frontalface_default.xml", False),
    ("haarcascade_frontalface_alt2.xml", False),
    ("haarcascade_profileface.xml", False),
    ("haarcascade_profileface.xml", True),
)


def face_box(image: np.ndarray, min_face: float = 0.15) -> tuple[float, float, float] | None:
    """(x, y, side) in pixels of the largest face the cascades find in RGB ``image`` [H,W,3] u8, or None."""
    import cv2

    h, w = image.shape[:2]
    scale = min(1.0, WORK_SIZE / max(h, w))
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    if scale < 1.0:
        grey = cv2.resize(grey, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    grey = cv2.equalizeHist(grey)
    smallest = max(16, int(min_face * min(grey.shape)))
    best = None
    for xml, mirrored in _CASCADES:
        cascade = cv2.CascadeClassifier(cv2.data.haarcascades + xml)
        src = cv2.flip(grey, 1) if mirrored else grey
        found = cascade.detectMultiScale(src, scaleFactor=1.1, minNeighbors=5, minSize=(smallest, smallest))
        for bx, by, bw, bh in np.asarray(found).reshape(-1, 4):
            bx = grey.shape[1] - bx - bw if mirrored else bx
            if best is None or bw > best[2]:
                best = (float(bx), float(by), float(bw))
        if best is not None and not xml.startswith("haarcascade_profile"):
            break  # a frontal face: no need for the profile passes
    if best is None:
        return None
    return best[0] / scale, best[1] / scale, best[2] / scale


def ellipse_mask(box: tuple[float, float, float], height: int, width: int) -> np.ndarray:
    """The soft ellipse [height,width] float32 in [0,1] of a face box (x, y, side) (see the module doc)."""
    x, y, s = box
    cx, cy = x + s / 2.0, y + s / 2.0 + DROP * s
    a, b = HALF_WIDTH * s, HALF_HEIGHT * s
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32) + 0.5
    r = np.sqrt(((xx - cx) / a) ** 2 + ((yy - cy) / b) ** 2)
    m = 1.0 / (1.0 + np.exp(np.clip((r - 1.0) / SOFTNESS, -60.0, 60.0)))
    return (m / max(float(m.max()), 1e-12)).astype(np.float32)


def ellipse_masks(images: np.ndarray, size: int) -> tuple[np.ndarray, list[bool]]:
    """Masks [V,size,size] float32 in [0,1] for square crops ``images`` u8 [V,S,S,3]; whether each view had a face."""
    out = np.ones((len(images), size, size), np.float32)
    found = []
    for i, image in enumerate(images):
        box = face_box(image)
        found.append(box is not None)
        if box is not None:
            k = size / image.shape[0]
            out[i] = ellipse_mask((box[0] * k, box[1] * k, box[2] * k), size, size)
    return out, found
