"""The numpy z-buffer rasteriser against trimesh ray casts through pixel centres (+0.5)."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.geometry import look_at, pixel_centers, to_camera, unproject_pixels
from vggtface import raster as raster_mod
from vggtface.raster import rasterize
from vggtface.synth.shapes import half_ellipsoid

SIZE = 56


def _scene(yaw_deg: float):
    v, f, uv = half_ellipsoid(rows=13, cols=11)
    yaw = np.deg2rad(yaw_deg)
    center = np.array([0.0, 0.0, 0.06]) + 0.45 * np.array([np.sin(yaw), 0.1, np.cos(yaw)])
    ext = look_at(center, np.array([0.0, 0.0, 0.05]), up=np.array([0.0, 1.0, 0.0]))
    k = np.array([[90.0, 0.0, SIZE / 2 + 0.3], [0.0, 92.0, SIZE / 2 - 0.4], [0.0, 0.0, 1.0]])
    return v, f, uv, ext, k


class _BoxIndex:
    """Brute-force stand-in for the rtree index trimesh's ray_triangle_id takes (rtree is not a
    dependency): bounds (min, max) of everything, and the triangles whose AABB meets a box."""

    def __init__(self, triangles: np.ndarray):
        self.lo, self.hi = triangles.min(1), triangles.max(1)
        self.bounds = np.concatenate([self.lo.min(0), self.hi.max(0)])

    def intersection(self, box):
        box = np.asarray(box)
        hit = np.all(self.lo <= box[3:], axis=1) & np.all(self.hi >= box[:3], axis=1)
        return np.nonzero(hit)[0].tolist()


def _ray_cast(v, f, ext, k):
    from trimesh.ray.ray_triangle import ray_triangle_id

    tris = v[f]
    pix = pixel_centers(SIZE, SIZE).reshape(-1, 2)
    cam_c = -ext[:, :3].T @ ext[:, 3]
    far = unproject_pixels(pix, np.ones(len(pix)), k, ext)
    dirs = far - cam_c
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    tri, ray, loc = ray_triangle_id(tris, np.repeat(cam_c[None], len(pix), 0), dirs, tree=_BoxIndex(tris),
                                    multiple_hits=False)
    depth = np.zeros(len(pix))
    tri_id = np.full(len(pix), -1)
    depth[ray] = to_camera(loc, ext)[:, 2]
    tri_id[ray] = tri
    return depth.reshape(SIZE, SIZE), tri_id.reshape(SIZE, SIZE)


@pytest.mark.parametrize("yaw", [0.0, 65.0])
def test_depth_and_triangle_match_ray_casts(yaw):
    v, f, _, ext, k = _scene(yaw)
    r = rasterize(to_camera(v, ext), f, k, SIZE, SIZE)
    ray_depth, ray_tri = _ray_cast(v, f, ext, k)
    both = (r.tri >= 0) & (ray_tri >= 0)
    either = (r.tri >= 0) | (ray_tri >= 0)
    assert both.sum() > 300
    # coverage disagrees only on pixel centres that lie on the silhouette edge itself
    assert (either & ~both).sum() <= 0.01 * either.sum()
    rel = np.abs(r.depth[both] - ray_depth[both]) / ray_depth[both]
    assert rel.max() < 1e-5
    # the same triangle except where the centre lies on a shared edge (ties)
    assert (r.tri[both] == ray_tri[both]).mean() > 0.98
    assert np.all(r.depth[r.tri < 0] == 0)


def test_barycentrics_are_perspective_correct():
    """Interpolated camera-space vertices equal the pixel-centre ray at the rasterised depth."""
    v, f, _, ext, k = _scene(30.0)
    xc = to_camera(v, ext)
    r = rasterize(xc, f, k, SIZE, SIZE)
    cov = r.covered
    interp = r.interpolate(f, xc)[cov]
    ray = unproject_pixels(pixel_centers(SIZE, SIZE)[cov], r.depth[cov].astype(np.float64), k, np.eye(3, 4))
    assert np.abs(interp - ray).max() < 1e-5 * np.abs(ray).max()
    assert np.allclose(r.bary[cov].sum(-1), 1.0, atol=1e-5)
    assert r.bary[cov].min() > -1e-5


def test_nearest_surface_wins_and_chunking_is_invisible(monkeypatch):
    """Two parallel squares: the nearer one hides the farther; tiny chunks give the same result."""
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * 0.05
    v = np.concatenate([sq + [0, 0, 0.5], sq * 2 + [0, 0, 0.8]])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    k = np.array([[100.0, 0, 20], [0, 100.0, 20], [0, 0, 1]])
    r = rasterize(v, f, k, 40, 40)
    centre = r.tri[15:25, 15:25]
    assert set(np.unique(centre)) <= {0, 1}
    assert np.allclose(r.depth[15:25, 15:25], 0.5, atol=1e-6)
    ring = r.depth[[8, 31], 20]
    assert np.allclose(ring, 0.8, atol=1e-6)
    # exact coverage of the near square: centres (c + 0.5) within 20 +- 10 px
    cols = np.nonzero(r.depth[20] == np.float32(0.5))[0]
    assert cols.min() == 10 and cols.max() == 29
    monkeypatch.setattr(raster_mod, "_CHUNK", 7)
    r2 = rasterize(v, f, k, 40, 40)
    assert np.array_equal(r.tri, r2.tri) and np.array_equal(r.depth, r2.depth)


def test_triangles_behind_the_camera_are_skipped():
    v = np.array([[-0.1, -0.1, -0.5], [0.1, -0.1, -0.5], [0.0, 0.1, -0.5]])
    r = rasterize(v, np.array([[0, 1, 2]]), np.array([[100.0, 0, 20], [0, 100.0, 20], [0, 0, 1]]), 40, 40)
    assert not r.covered.any()
