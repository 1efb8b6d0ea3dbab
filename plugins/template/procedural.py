"""template=procedural: a built-in face-like open surface with UVs (no files needed).

A height field over an elliptic disc (width ``width`` metres, height 4/3 of that) with two eye
holes and a mouth hole, triangulated by a Delaunay triangulation of boundary samples and an
interior hexagonal grid, then midpoint-subdivided like the FLAME template. Frame: x towards
the subject's left, y up, z out of the face (towards a frontal camera); metres. UVs are the
planar (x, y) position mapped into [0.05, 0.95]. Fully deterministic.
"""

from __future__ import annotations


import numpy as np
from pydantic import Field

from vggtface.plugin import Inputs, Params, Plugin, Result

from .build import build_template


class ProceduralParams(Params):
    width: float = Field(default=0.15, gt=0, description="face width in metres (height is 4/3 of it)")
    spacing: float = Field(
        default=0.005, gt=0, description="edge length of the base mesh in metres at width 0.15 (scales with width)"
    )
    subdivision: int = Field(default=1, ge=0, le=4, description="midpoint subdivision passes")
    region_rings: int = Field(
        default=0, ge=0, le=20, description="edge rings (of the base mesh) grown around each boundary loop"
    )


# Layout in units of the half-width: (centre x, centre y, semi-axis x, semi-axis y).
_OUTER = (0.0, 0.0, 1.0, 4.0 / 3.0)
_HOLES = (
    (0.43, 0.33, 0.17, 0.08),  # left eye (subject's left, +x)
    (-0.43, 0.33, 0.17, 0.08),  # right eye
    (0.0, -0.60, 0.30, 0.07),  # mouth
)


def _ellipse_samples(cx: float, cy: float, ax: float, ay: float, step: float) -> np.ndarray:
    """Points on an ellipse at (about) equal arc-length spacing ``step``, counter-clockwise."""
    t = np.linspace(0.0, 2 * np.pi, 2049)
    dense = np.stack([cx + ax * np.cos(t), cy + ay * np.sin(t)], axis=1)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(8, int(np.ceil(arc[-1] / step)))
    s = np.linspace(0.0, arc[-1], n, endpoint=False)
    return np.stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])], axis=1)


def _inside(p: np.ndarray, e: tuple[float, float, float, float]) -> np.ndarray:
    cx, cy, ax, ay = e
    return ((p[:, 0] - cx) / ax) ** 2 + ((p[:, 1] - cy) / ay) ** 2 < 1.0


def _height(p: np.ndarray) -> np.ndarray:
    """Face-like relief z(x, y) in half-width units: a curved cap, a nose, brows, cheeks."""
    x, y = p[:, 0], p[:, 1]
    cap = 0.9 * np.sqrt(np.clip(1.0 - (x / 1.25) ** 2 - (y / 1.6) ** 2, 0.0, None))
    nose = 0.32 * np.exp(-((x / 0.13) ** 2) - ((y + 0.02) / 0.32) ** 2)
    tip = 0.08 * np.exp(-((x / 0.09) ** 2) - ((y + 0.28) / 0.09) ** 2)
    brow = 0.07 * np.exp(-(((np.abs(x) - 0.42) / 0.28) ** 2) - ((y - 0.55) / 0.1) ** 2)
    cheeks = 0.05 * np.exp(-(((np.abs(x) - 0.5) / 0.25) ** 2) - ((y + 0.15) / 0.25) ** 2)
    lips = 0.05 * np.exp(-((x / 0.35) ** 2) - ((y + 0.6) / 0.12) ** 2)
    return cap + nose + tip + brow + cheeks + lips


def face_surface(width: float = 0.15, spacing: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base (unsubdivided) surface: vertices [N,3] f8 metres, faces [F,3] i8 (counter-clockwise
    seen from +z), uvs [N,2] f8."""
    from scipy.spatial import Delaunay, cKDTree

    half = width / 2.0
    h = spacing / 0.075  # in half-width units: the mesh density does not change with width
    curves = [_ellipse_samples(*_OUTER, h)] + [_ellipse_samples(*e, 0.8 * h) for e in _HOLES]
    border = np.concatenate(curves)
    rows = np.arange(-_OUTER[3], _OUTER[3] + h, h * np.sqrt(3) / 2)
    cols = np.arange(-_OUTER[2] - h, _OUTER[2] + h, h)
    gx, gy = np.meshgrid(cols, rows)
    gx = gx + 0.5 * h * (np.arange(len(rows))[:, None] % 2)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    keep = _inside(grid, _OUTER) & ~np.any([_inside(grid, e) for e in _HOLES], axis=0)
    grid = grid[keep]
    dist, _ = cKDTree(border).query(grid)
    grid = grid[dist > 0.6 * h]
    pts = np.concatenate([border, grid])
    tri = Delaunay(pts).simplices.astype(np.int64)
    cen = pts[tri].mean(axis=1)
    ok = _inside(cen, _OUTER) & ~np.any([_inside(cen, e) for e in _HOLES], axis=0)
    tri = tri[ok]
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
    used = np.unique(tri)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    pts, tri = pts[used], remap[tri]
    verts = np.concatenate([pts, _height(pts)[:, None]], axis=1) * half
    uvs = np.stack([0.5 + 0.45 * pts[:, 0] / _OUTER[2], 0.5 + 0.45 * pts[:, 1] / _OUTER[3]], axis=1)
    return verts, tri, uvs


class ProceduralTemplate(Plugin):
    stage = "template"
    name = "procedural"
    version = "1"
    Params = ProceduralParams
    summary = "built-in face-like open surface (eye and mouth holes, planar UVs); no files needed"

    def run(self, inputs: Inputs, params: ProceduralParams) -> Result:
        v, f, uv = face_surface(params.width, params.spacing)
        return build_template(
            v,
            f,
            uv,
            subdivision=params.subdivision,
            region_rings=params.region_rings,
            attrs={"source": "procedural", "units": "metres"},
        )
