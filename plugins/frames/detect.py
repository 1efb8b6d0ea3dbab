"""Offline face detection with the Haar cascades shipped inside ``opencv-python-headless`` (< 5).

No weights are downloaded: the cascade XML files come with the OpenCV wheel
(``cv2.data.haarcascades``). Frontal cascades are tried first, then the profile cascade on the
image and on its mirror image (the cascade only knows one profile side).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vggtface.errors import UserError

LICENCE = (
    "crop=face uses OpenCV's bundled Haar cascades (Intel License Agreement for OpenCV, BSD-style, "
    "shipped in opencv-python-headless)"
)

PROFILE_SIZE = 0.8
"""A profile box is larger than a frontal box of the same face; this factor maps it to a frontal size."""

PROFILE_SHIFT = 0.12
"""A profile box reaches back over the cheek towards the ear; its centre is moved this fraction of
the box width towards the nose (left for the cascade's own side, right for the mirrored pass)."""

_CASCADES = (
    ("frontal", "haarcascade_frontalface_default.xml", False),
    ("frontal-alt2", "haarcascade_frontalface_alt2.xml", False),
    ("profile", "haarcascade_profileface.xml", False),
    ("profile-mirrored", "haarcascade_profileface.xml", True),
)


@dataclass(frozen=True)
class FaceBox:
    """A face box in source pixels: (x, y) top-left, w = h = side; ``size`` is the frontal-equivalent side."""

    x: float
    y: float
    w: float
    h: float
    detector: str
    rank: int = 0

    @property
    def center(self) -> tuple[float, float]:
        """Centre of the face: the box centre, moved towards the nose for profile boxes."""
        shift = {"profile": -PROFILE_SHIFT, "profile-mirrored": PROFILE_SHIFT}.get(self.detector, 0.0)
        return self.x + self.w * (0.5 + shift), self.y + self.h / 2.0

    @property
    def size(self) -> float:
        side = max(self.w, self.h)
        return side * PROFILE_SIZE if self.detector.startswith("profile") else side

    def to_json(self) -> dict:
        return {
            "box": [round(self.x, 2), round(self.y, 2), round(self.w, 2), round(self.h, 2)],
            "detector": self.detector,
        }


class HaarFaceDetector:
    """Face boxes from OpenCV's bundled Haar cascades, found at ``work_size`` pixels (longest side)."""

    def __init__(self, work_size: int = 640, min_face: float = 0.1):
        try:
            import cv2
        except ImportError:  # pragma: no cover - cv2 is a project dependency
            raise UserError("OpenCV is missing: run `pip install 'opencv-python-headless<5'`.") from None
        if not hasattr(cv2, "CascadeClassifier") or not hasattr(cv2, "data"):
            raise UserError(
                "This OpenCV build has no Haar cascades (OpenCV 5 dropped them): run "
                "`pip install 'opencv-python-headless>=4.8,<5'` for crop=face, or use frames.crop=center."
            )
        self._cv2 = cv2
        self.work_size = work_size
        self.min_face = min_face
        self._cascades = []
        for rank, (name, xml, mirrored) in enumerate(_CASCADES):
            c = cv2.CascadeClassifier(cv2.data.haarcascades + xml)
            if c.empty():
                raise UserError(f"OpenCV's cascade file {xml} is missing: reinstall `opencv-python-headless<5`.")
            self._cascades.append((rank, name, c, mirrored))

    def _prepare(self, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        cv2 = self._cv2
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        h, w = gray.shape
        s = min(1.0, self.work_size / max(h, w))
        if s < 1.0:
            gray = cv2.resize(gray, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        return cv2.equalizeHist(gray), s

    def _run(self, gray: np.ndarray, s: float, rank: int) -> list[FaceBox]:
        _, name, cascade, mirrored = self._cascades[rank]
        m = max(16, int(self.min_face * min(gray.shape)))
        img = np.ascontiguousarray(gray[:, ::-1]) if mirrored else gray
        boxes = cascade.detectMultiScale(img, scaleFactor=1.1, minNeighbors=5, minSize=(m, m))
        out = []
        for x, y, bw, bh in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
            if mirrored:
                x = gray.shape[1] - x - bw
            out.append(FaceBox(x / s, y / s, bw / s, bh / s, name, rank))
        return out

    def candidates(self, rgb: np.ndarray) -> list[FaceBox]:
        """Every box of every cascade (source pixels), in cascade order."""
        gray, s = self._prepare(rgb)
        return [b for rank in range(len(self._cascades)) for b in self._run(gray, s, rank)]

    def detect_capture(self, images: list[np.ndarray], temporal: bool = False) -> list[FaceBox | None]:
        """One face per image, consistent in size over the capture (see :func:`choose_faces`).

        The frontal cascade runs on every image first; the others only where it found no box of
        the capture's face size. ``temporal`` (frames of one video, in order): a face far from
        the faces of its neighbouring frames is replaced by the candidate nearest to them, or
        dropped (see :func:`temporal_check`).
        """
        prepared = [self._prepare(img) for img in images]
        cands = [self._run(g, s, 0) for g, s in prepared]
        ran = [{0} for _ in images]
        largest = [max(b.size for b in c) for c in cands if c]
        if not largest:
            for i, (g, s) in enumerate(prepared):
                self._extend(cands[i], ran[i], g, s, range(1, len(self._cascades)))
            chosen = choose_faces(cands)
            largest = [b.size for b in chosen if b is not None]
            ref = float(np.median(largest)) if largest else 0.0
        else:
            ref = float(np.median(largest))
            for i, (g, s) in enumerate(prepared):
                for rank in range(1, len(self._cascades)):
                    if any(_in_range(b, ref) for b in cands[i]):
                        break
                    self._extend(cands[i], ran[i], g, s, [rank])
            chosen = choose_faces(cands, ref=ref)
        if temporal and ref > 0:

            def more(i: int) -> list[FaceBox]:
                g, s = prepared[i]
                self._extend(cands[i], ran[i], g, s, range(1, len(self._cascades)))
                return cands[i]

            chosen = temporal_check(chosen, more, ref)
        return chosen

    def _extend(self, boxes: list[FaceBox], ran: set, gray: np.ndarray, s: float, ranks) -> None:
        for rank in ranks:
            if rank not in ran:
                ran.add(rank)
                boxes.extend(self._run(gray, s, rank))


def temporal_check(
    chosen: list[FaceBox | None], candidates, ref: float, window: int = 3, tol: float = 0.6
) -> list[FaceBox | None]:
    """Make faces of consecutive video frames agree in position.

    For each frame, the median centre of the faces of up to ``window`` frames on each side (at
    least three of them) is the expected position; a face farther than ``tol`` x ``ref`` from it
    (a stray box on clothes) is replaced by the nearest in-size candidate within that distance
    (``candidates(i)`` gives frame i's boxes from every cascade), or by None.
    """
    out = list(chosen)
    centres = np.array([b.center if b is not None else (np.nan, np.nan) for b in chosen], dtype=np.float64)
    for i in range(len(chosen)):
        lo, hi = max(0, i - window), min(len(chosen), i + window + 1)
        near = np.array([centres[j] for j in range(lo, hi) if j != i and np.isfinite(centres[j, 0])])
        if len(near) < 3:
            continue
        expect = np.median(near, axis=0)
        if out[i] is not None and np.hypot(*(np.asarray(out[i].center) - expect)) <= tol * ref:
            continue
        ok = [b for b in candidates(i) if _in_range(b, ref) and np.hypot(*(np.asarray(b.center) - expect)) <= tol * ref]
        out[i] = min(ok, key=lambda b: (b.rank, np.hypot(*(np.asarray(b.center) - expect)))) if ok else None
    return out


LOW, HIGH = 0.7, 1.4


def _in_range(box: FaceBox, ref: float, low: float = LOW, high: float = HIGH) -> bool:
    return low * ref <= box.size <= high * ref


def choose_faces(
    candidates: list[list[FaceBox]], low: float = LOW, high: float = HIGH, ref: float | None = None
) -> list[FaceBox | None]:
    """One face per frame, consistent in size over the capture.

    The reference size is ``ref`` or, by default, the median over frames of each frame's largest
    box (stray boxes are mostly small). Each frame then takes, among its boxes within [low, high] times
    that size, the one of the earliest cascade: stray boxes on clothes or background, which differ
    in size from the face, are ignored. Between boxes of that cascade, the one nearest to the median
    centre of the capture's faces wins (the largest in a first pass).
    """
    if ref is None:
        largest = [max(b.size for b in boxes) for boxes in candidates if boxes]
        if not largest:
            return [None] * len(candidates)
        ref = float(np.median(largest))
    oks = [[b for b in boxes if _in_range(b, ref, low, high)] for boxes in candidates]
    chosen = [min(ok, key=lambda b: (b.rank, -b.size)) if ok else None for ok in oks]
    centres = np.array([b.center for b in chosen if b is not None], dtype=np.float64)
    if len(centres) >= 3:
        mid = np.median(centres, axis=0)
        chosen = [
            min(ok, key=lambda b: (b.rank, float(np.hypot(*(np.asarray(b.center) - mid))))) if ok else None
            for ok in oks
        ]
    return chosen
