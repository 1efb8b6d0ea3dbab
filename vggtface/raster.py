"""A vectorised numpy z-buffer rasteriser for triangle meshes (pinhole cameras).

Conventions (as vggtface.geometry): pixels x right, y down, the centre of pixel (col, row)
at (col + 0.5, row + 0.5); a pixel is covered by a triangle when its centre lies inside the
projected triangle (both windings, no culling). Depth is the camera-frame z of the surface
point seen through the pixel centre, i.e. exactly what a ray cast through that centre hits.

Method: every triangle is splatted over the pixel centres of its screen bounding box, all
triangles at once (candidates generated with ``np.repeat``, processed in chunks), the
screen-space barycentrics of each candidate come from per-triangle edge equations, and the
nearest candidate per pixel wins (one stable sort on ``pixel + normalised depth``). The
returned barycentrics are perspective-correct (weights of the 3D surface point), so any
per-vertex attribute interpolates as ``sum_k bary[..., k] * attr[faces[tri, k]]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_CHUNK = 2_000_000  # candidate pixels per chunk (bounds the memory of one pass)


@dataclass
class Raster:
    """Rasterised view: depth f4 [h,w] (camera z, 0 = no surface), tri i4 [h,w] (-1 = none),
    bary f4 [h,w,3] (perspective-correct, 0 where no surface)."""

    depth: np.ndarray
    tri: np.ndarray
    bary: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        return self.tri >= 0

    def interpolate(self, faces: np.ndarray, attr: np.ndarray) -> np.ndarray:
        """Per-vertex attribute [N,C] interpolated at every covered pixel: [h,w,C] (0 elsewhere)."""
        attr = np.asarray(attr)
        h, w = self.tri.shape
        out = np.zeros((h, w, attr.shape[1]), dtype=np.float64)
        cov = self.covered
        t = self.tri[cov]
        b = self.bary[cov].astype(np.float64)
        f = np.asarray(faces)[t]
        out[cov] = np.einsum("pk,pkc->pc", b, attr[f].astype(np.float64))
        return out


def rasterize(points_cam: np.ndarray, faces: np.ndarray, intrinsic: np.ndarray, height: int, width: int,
              near: float = 1e-4) -> Raster:
    """Rasterise a mesh given in camera coordinates (points_cam [N,3], metres; faces [F,3]).

    ``intrinsic`` [3,3] maps camera coordinates to pixels (+0.5 centres). Triangles with a
    vertex closer than ``near`` are skipped. Returns a :class:`Raster` at height x width.
    """
    x = np.asarray(points_cam, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    k = np.asarray(intrinsic, dtype=np.float64)
    z = x[:, 2]
    zs = np.where(z > near, z, 1.0)
    sx = k[0, 0] * x[:, 0] / zs + k[0, 1] * x[:, 1] / zs + k[0, 2]
    sy = k[1, 1] * x[:, 1] / zs + k[1, 2]

    tx, ty, tz = sx[f], sy[f], z[f]  # [F,3]
    # edge equations: b_k(p) = a_k px + c_k py + d_k (screen barycentric of vertex k)
    x0, x1, x2 = tx[:, 0], tx[:, 1], tx[:, 2]
    y0, y1, y2 = ty[:, 0], ty[:, 1], ty[:, 2]
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    ok = (np.abs(area) > 1e-12) & np.all(tz > near, axis=1)
    xmin = np.ceil(tx.min(1) - 0.5)
    xmax = np.floor(tx.max(1) - 0.5)
    ymin = np.ceil(ty.min(1) - 0.5)
    ymax = np.floor(ty.max(1) - 0.5)
    xmin, ymin = np.maximum(xmin, 0), np.maximum(ymin, 0)
    xmax, ymax = np.minimum(xmax, width - 1), np.minimum(ymax, height - 1)
    nx = (xmax - xmin + 1).astype(np.int64)
    ny = (ymax - ymin + 1).astype(np.int64)
    ok &= (nx > 0) & (ny > 0)
    idx = np.nonzero(ok)[0]

    inv = 1.0 / np.where(ok, area, 1.0)
    # coefficient arrays [F,3] for the three barycentrics
    ea = np.stack([(y1 - y2), (y2 - y0), (y0 - y1)], axis=1) * inv[:, None]
    ec = np.stack([(x2 - x1), (x0 - x2), (x1 - x0)], axis=1) * inv[:, None]
    ed = np.stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], axis=1) * inv[:, None]
    iz = 1.0 / np.where(tz > near, tz, 1.0)

    counts = nx[idx] * ny[idx]
    ends = np.cumsum(counts)
    pix_l, dep_l, tri_l, bar_l = [], [], [], []
    start_c = 0
    while start_c < len(idx):
        base = ends[start_c - 1] if start_c else 0
        stop_c = int(np.searchsorted(ends, base + _CHUNK, side="right"))
        stop_c = max(stop_c, start_c + 1)
        sel = idx[start_c:stop_c]
        cnt = counts[start_c:stop_c]
        t = np.repeat(sel, cnt)
        offs = np.arange(int(cnt.sum()), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w_rep = nx[t]
        px = xmin[t] + offs % w_rep
        py = ymin[t] + offs // w_rep
        cx, cy = px + 0.5, py + 0.5
        b = ea[t] * cx[:, None] + ec[t] * cy[:, None] + ed[t]
        inside = np.all(b >= -1e-9, axis=1)
        t, b, px, py = t[inside], b[inside], px[inside], py[inside]
        bz = b * iz[t]
        s = bz.sum(1)
        pix_l.append((py * width + px).astype(np.int64))
        dep_l.append(1.0 / s)
        tri_l.append(t)
        bar_l.append(bz / s[:, None])
        start_c = stop_c

    depth = np.zeros(height * width, dtype=np.float32)
    tri = np.full(height * width, -1, dtype=np.int32)
    bary = np.zeros((height * width, 3), dtype=np.float32)
    if pix_l:
        pix = np.concatenate(pix_l)
        dep = np.concatenate(dep_l)
        if len(pix):
            key = pix + np.clip(dep / (dep.max() * 1.000001), 0.0, 0.999999)
            order = np.argsort(key, kind="stable")
            ps = pix[order]
            first = np.ones(len(ps), dtype=bool)
            first[1:] = ps[1:] != ps[:-1]
            win = order[first]
            tris = np.concatenate(tri_l)
            bars = np.concatenate(bar_l)
            depth[pix[win]] = dep[win]
            tri[pix[win]] = tris[win]
            bary[pix[win]] = bars[win]
    return Raster(depth.reshape(height, width), tri.reshape(height, width), bary.reshape(height, width, 3))
