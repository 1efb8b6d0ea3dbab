"""The ground-truth face: the template's face frame, metric rescaling, and a person-specific change.

Units: metres. The template may come in any orientation and scale; :func:`face_frame` finds
its front (area-weighted mean normal, signed so the middle of the face lies in front of its
outer rim), its up direction (given, or from eye and mouth regions, or from the UV layout, in
which v grows downwards as in Pixel3DMM's and FLAME's layouts) and its width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vggtface.geometry import half_edges

from .fields import fourier_field

FACE_WIDTH_M = 0.15
"""Target face width (metres) when the template is not already of a plausible metric size."""

_DEFAULT_HOTSPOTS_UV = np.array([[0.39, 0.40], [0.62, 0.40], [0.50, 0.59]])
"""Eyes and mouth in Pixel3DMM's UV layout: used when a template has neither regions nor holes."""


@dataclass(frozen=True)
class FaceFrame:
    """Orthonormal face axes in template coordinates: ``right`` (image right of a frontal camera,
    i.e. the subject's left), ``up``, ``front`` (out of the face) and ``center``; ``width`` and
    ``height`` are the extents along right and up (template units)."""

    center: np.ndarray
    right: np.ndarray
    up: np.ndarray
    front: np.ndarray
    width: float
    height: float

    @property
    def axes(self) -> np.ndarray:
        """Rows right, up, front [3,3]."""
        return np.stack([self.right, self.up, self.front])


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Closed boundary loops (vertex indices in order) of a triangle mesh, longest first."""
    e = half_edges(faces)
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    border = e[cnt[inv.ravel()] == 1]
    nxt: dict[int, int] = {int(a): int(b) for a, b in border}
    loops: list[np.ndarray] = []
    seen: set[int] = set()
    for start in list(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start and cur in nxt and cur not in seen:
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def _region_vertices(regions: dict[str, np.ndarray] | None, n: int, words: tuple[str, ...]) -> np.ndarray:
    if not regions:
        return np.zeros(0, dtype=np.int64)
    out = []
    for name, idx in regions.items():
        low = name.lower()
        if any(w in low for w in words) and "inner" not in low:
            a = np.asarray(idx, dtype=np.int64).ravel()
            if len(a) and a.max() < n and a.min() >= 0:
                out.append(a)
    return np.unique(np.concatenate(out)) if out else np.zeros(0, dtype=np.int64)


def face_frame(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray | None = None,
               regions: dict[str, np.ndarray] | None = None, up: np.ndarray | None = None) -> FaceFrame:
    """The face axes of an open face-like template (see module docstring for the rules)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    front = cr.sum(0)
    if np.linalg.norm(front) < 1e-12:
        raise ValueError("the template has no dominant facing direction (is it an open face surface?)")
    front /= np.linalg.norm(front)
    loops = boundary_loops(f)
    if loops:
        rim = v[loops[0]]
        if (v @ front).mean() < (rim @ front).mean():
            front = -front
    if up is None:
        eyes = _region_vertices(regions, len(v), ("eye",))
        mouth = _region_vertices(regions, len(v), ("mouth", "lip"))
        if len(eyes) and len(mouth):
            up_dir = v[eyes].mean(0) - v[mouth].mean(0)
        elif uvs is not None:
            x = v - v.mean(0)
            coef, *_ = np.linalg.lstsq(x, np.asarray(uvs, dtype=np.float64)[:, 1] - np.mean(uvs[:, 1]), rcond=None)
            up_dir = -coef  # v grows downwards in the UV layout
        else:
            raise ValueError("cannot tell the face's up direction: give `up`, eye/mouth regions or UVs")
    else:
        up_dir = np.asarray(up, dtype=np.float64)
    up_dir = up_dir - (up_dir @ front) * front
    up_dir /= np.linalg.norm(up_dir)
    right = np.cross(up_dir, front)
    local = v @ np.stack([right, up_dir, front]).T
    lo, hi = local.min(0), local.max(0)
    center_local = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, np.median(local[:, 2])])
    center = center_local @ np.stack([right, up_dir, front])
    return FaceFrame(center, right, up_dir, front, float(hi[0] - lo[0]), float(hi[1] - lo[1]))


def metric_scale(frame: FaceFrame, width: float = FACE_WIDTH_M, plausible: tuple[float, float] = (0.11, 0.21)) -> float:
    """Factor that brings the template to metres: 1 when its width is already plausible (metres),
    else the factor that makes it ``width`` wide."""
    if plausible[0] <= frame.width <= plausible[1]:
        return 1.0
    return width / frame.width


def person_deformation(vertices: np.ndarray, frame: FaceFrame, rng: np.random.Generator,
                       stretch: float = 0.03, amplitude: float = 0.002, wavelength: float = 0.07) -> np.ndarray:
    """A smooth person-specific change of a metric face (vertices [N,3], metres, in the frame's
    template coordinates): per-axis stretch about the centre (``stretch`` relative, 1 sigma) plus a
    smooth displacement field (``amplitude`` metres RMS, ``wavelength`` metres)."""
    v = np.asarray(vertices, dtype=np.float64)
    axes = frame.axes
    local = (v - frame.center) @ axes.T
    local = local * (1.0 + stretch * rng.normal(size=3))
    field = fourier_field(rng, 3, 3, wavelength, terms=16)
    local = local + amplitude * field(local)
    return local @ axes + frame.center


def hotspots(
    uvs: np.ndarray, faces: np.ndarray, regions: dict[str, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """UV points [K,2] near which UV predictions err more, and which of them belong to the mouth
    (bool [K]; the others are eyes): eye and mouth regions where given, else the vertices of the
    template's holes (boundary loops other than the outer rim; the lowest of three is the mouth),
    else fixed positions in Pixel3DMM's layout."""
    uv = np.asarray(uvs, dtype=np.float64)
    eyes = _region_vertices(regions, len(uv), ("eye",))
    mouth = _region_vertices(regions, len(uv), ("mouth", "lip"))
    mouth = np.setdiff1d(mouth, eyes)
    if len(eyes) or len(mouth):
        idx = np.concatenate([eyes, mouth])
        return uv[idx], np.arange(len(idx)) >= len(eyes)
    loops = boundary_loops(faces)[1:]
    if loops:
        idx = np.concatenate(loops)
        label = np.zeros(len(idx), bool)
        if len(loops) >= 3:
            lowest = int(np.argmax([uv[loop, 1].mean() for loop in loops[:3]]))
            start = sum(len(loop) for loop in loops[:lowest])
            label[start : start + len(loops[lowest])] = True
        return uv[idx], label
    return _DEFAULT_HOTSPOTS_UV.copy(), np.array([False, False, True])
