"""Seeded observation models: what a VGGT-like backbone and a Pixel3DMM-like UV network would
report for a synthetic capture.

Geometry (VGGT-like). VGGT's cameras and depths agree with each other far better than
independent per-view errors would: the backbone sees a *smoothly distorted scene* and reports
the cameras that best explain it. The model, in this order:

1. Scene warp (common to all views, world = ground-truth view 0, metres): ``W(x) = c + A (x - c)
   + b(x)``, A = I + a random symmetric matrix (entries ``stretch`` 1 sigma: an anisotropic stretch
   that no similarity removes), b a smooth random displacement field (``bumps`` RMS, wavelength
   6 cm).
2. Focal: ``f' = f (1 + focal_common) (1 + focal_view_i)`` (one common factor, small per-view ones).
3. Best-explaining cameras: each view's pose is fitted (Gauss-Newton, reprojection error) to
   the warped surface points seen at their true pixels with f'. The warped depth of a pixel is
   its warped point's z in that camera, so cameras and depths are consistent up to the
   non-rigid residual (well under a pixel at ``typical``).
4. Small independent per-view errors: a rotation about the camera centre (``rot_deg`` 1 sigma
   about a random axis) and a translation (``trans`` 1 sigma per axis); the depth map moves with
   its camera. ``stress`` keeps the scene/depth/UV errors of ``typical`` but uses large
   independent errors (1 deg is about 17 px at 518 px), the regime where per-view pose errors
   do not agree with the depths.
5. Depth per view: a smooth multiplicative field (``depth_smooth`` RMS, wavelength 0.6 of the
   image), per-pixel noise (``depth_pixel`` relative, 1 sigma), the surface extended 3 px beyond
   its silhouettes, a background plane at twice the face distance, and flying pixels: in a 2 px
   band around every depth discontinuity (> 3 %) a fraction ``flying`` of the pixels takes a
   depth drawn uniformly between the near and the far side.
6. Gauge and scale: world = the noisy view 0 (extrinsic [I|0]); lengths scaled so that the mean
   distance of the surface points from the origin is ``exp(N(0, scale_jitter))`` (VGGT-like
   normalisation; the metres per unit are reported). ``points`` = the noisy depth unprojected
   with the noisy cameras at pixel centres (+0.5). ``depth_conf``: 10 on the surface, 2 on the
   extension band, 1.5 on flying pixels, 1 on the background.

UV (Pixel3DMM-like), on the uv_size crop: the exact UV extended beyond the face (nearest
surface value), plus a smooth warp in UV space (``uv_warp`` RMS in UV units, wavelength 0.15;
60 % common to all views, 80 % per view), per-pixel noise (``uv_noise``, blurred over 1 px),
both multiplied near the eyes and mouth by up to ``uv_hot`` (Gaussian, sigma 0.04 UV around the
template's eye/mouth regions or holes), garbage off the face (a smooth random UV field growing
to 0.15 UV over 15 px outside the silhouette), and a soft mask (a sigmoid of the signed distance
to the true silhouette over 0.6 px, the silhouette shifted by a smooth field of ``mask_shift`` px
RMS). One UV unit is about 23 cm on a 15 cm wide face, so 0.003 UV is about one pixel at 0.7 m.
(What each level gives as track and reprojection errors on the FLAME template: the benchmark
notes.)

Magnitudes per level (1 sigma / RMS):

=============== ====== ====== ======= ====== ======
parameter       none   low    typical hard   stress
=============== ====== ====== ======= ====== ======
stretch         0      0.5 %  1 %     2 %    1 %
bumps           0      0.3 mm 0.8 mm  1.5 mm 0.8 mm
focal_common    0      1 %    2 %     4 %    2 %
focal_view      0      0.1 %  0.3 %   0.6 %  1 %
rot_deg         0      0.02   0.05    0.1    1.0
trans           0      0.1 mm 0.3 mm  0.6 mm 5 mm
depth_smooth    0      0.05 % 0.15 %  0.3 %  0.15 %
depth_pixel     0      0.02 % 0.05 %  0.1 %  0.05 %
flying          0      0.2    0.4     0.6    0.4
scale_jitter    0      0.1    0.1     0.1    0.1
uv_warp         0      0.0006 0.0015  0.003  0.0015
uv_noise        0      0.0004 0.0008  0.0015 0.0008
uv_hot          1      2      2.5     3      2.5
mask_shift      0      0.5 px 1 px    2 px   1 px
garbage         no     yes    yes     yes    yes
=============== ====== ====== ======= ====== ======

``none`` is exact: ground-truth cameras and depth (float32), exact UV and a binary coverage
mask, only the scale normalisation applied (and no flying pixels or garbage).
Everything is deterministic given (capture seed, level, seed).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from vggtface.geometry import pixel_centers, project, rotation_from_vector, unproject_depths, unproject_pixels

from .cameras import rebase
from .fields import fourier_field, image_field, uv_field_lookup
from .views import TrueView, observe_views

LEVEL_NAMES = ("none", "low", "typical", "hard", "stress")


@dataclass(frozen=True)
class NoiseLevel:
    """Magnitudes of one level (see the module docstring; lengths in metres)."""

    stretch: float = 0.0
    bumps: float = 0.0
    focal_common: float = 0.0
    focal_view: float = 0.0
    rot_deg: float = 0.0
    trans: float = 0.0
    depth_smooth: float = 0.0
    depth_pixel: float = 0.0
    flying: float = 0.0
    scale_jitter: float = 0.0
    uv_warp: float = 0.0
    uv_noise: float = 0.0
    uv_hot: float = 1.0
    mask_shift: float = 0.0
    garbage: bool = False


LEVELS: dict[str, NoiseLevel] = {
    "none": NoiseLevel(),
    "low": NoiseLevel(stretch=0.005, bumps=0.0003, focal_common=0.01, focal_view=0.001, rot_deg=0.02, trans=0.0001,
                      depth_smooth=0.0005, depth_pixel=0.0002, flying=0.2, scale_jitter=0.1,
                      uv_warp=0.0006, uv_noise=0.0004, uv_hot=2.0, mask_shift=0.5, garbage=True),
    "typical": NoiseLevel(stretch=0.01, bumps=0.0008, focal_common=0.02, focal_view=0.003, rot_deg=0.05, trans=0.0003,
                          depth_smooth=0.0015, depth_pixel=0.0005, flying=0.4, scale_jitter=0.1,
                          uv_warp=0.0015, uv_noise=0.0008, uv_hot=2.5, mask_shift=1.0, garbage=True),
    "hard": NoiseLevel(stretch=0.02, bumps=0.0015, focal_common=0.04, focal_view=0.006, rot_deg=0.1, trans=0.0006,
                       depth_smooth=0.003, depth_pixel=0.001, flying=0.6, scale_jitter=0.1,
                       uv_warp=0.003, uv_noise=0.0015, uv_hot=3.0, mask_shift=2.0, garbage=True),
    "stress": NoiseLevel(stretch=0.01, bumps=0.0008, focal_common=0.02, focal_view=0.01, rot_deg=1.0, trans=0.005,
                         depth_smooth=0.0015, depth_pixel=0.0005, flying=0.4, scale_jitter=0.1,
                         uv_warp=0.0015, uv_noise=0.0008, uv_hot=2.5, mask_shift=1.0, garbage=True),
}

_EXTEND_PX = 3
_EDGE_BAND = 2
_EDGE_JUMP = 0.03


def noise_level(level: str) -> NoiseLevel:
    """The magnitudes of a named level; ValueError naming the choices otherwise."""
    try:
        return LEVELS[level]
    except KeyError:
        raise ValueError(f"unknown noise level {level!r}; choose one of {', '.join(LEVEL_NAMES)}") from None


def _rng(capture, level: str, seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(capture.seed), LEVEL_NAMES.index(level), stream])


def _project(k: np.ndarray, r: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Pixels of world points with rotation r and translation t (vggtface.geometry.project)."""
    return project(pts, k, np.concatenate([r, np.asarray(t).reshape(3, 1)], axis=1))[0]


def fit_pose(k: np.ndarray, extrinsic: np.ndarray, points: np.ndarray, pixels: np.ndarray,
             iterations: int = 10) -> np.ndarray:
    """Camera-from-world [3,4] minimising the reprojection error of world points [M,3] against
    pixels [M,2] with intrinsics k, started at ``extrinsic`` (Gauss-Newton, numeric Jacobian)."""
    r = np.array(extrinsic[:, :3], dtype=np.float64)
    t = np.array(extrinsic[:, 3], dtype=np.float64)
    scale = float(np.median(np.abs(points @ r.T + t)[:, 2]))
    steps = np.array([1e-6] * 3 + [1e-6 * scale] * 3)
    for _ in range(iterations):
        res0 = (_project(k, r, t, points) - pixels).ravel()
        jac = np.empty((res0.size, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = steps[j]
            rj, tj = rotation_from_vector(d[:3]) @ r, rotation_from_vector(d[:3]) @ t + d[3:]
            jac[:, j] = ((_project(k, rj, tj, points) - pixels).ravel() - res0) / steps[j]
        delta = np.linalg.solve(jac.T @ jac + 1e-12 * np.eye(6), -jac.T @ res0)
        dr = rotation_from_vector(delta[:3])
        r, t = dr @ r, dr @ t + delta[3:]
        if np.max(np.abs(delta / steps)) < 1e-3:
            break
    return np.concatenate([r, t[:, None]], axis=1)


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates [M,3] of points [M,3] in (the planes of) triangles [M,3,3]."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - w1 - w2, w1, w2], axis=1)


def _edge_band(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from scipy.ndimage import maximum_filter, minimum_filter

    size = 2 * _EDGE_BAND + 1
    hi = maximum_filter(depth, size=size)
    lo = minimum_filter(depth, size=size)
    return (hi - lo) > _EDGE_JUMP * lo, lo, hi


def geometry_observation(
    capture, level: str = "typical", seed: int = 0, return_info: bool = False, scene_warp: bool = True
):
    """Backbone-like observation of a capture: dict of float32 arrays exactly as the geometry
    contract (depth [V,h,w], depth_conf [V,h,w], points [V,h,w,3], extrinsic [V,3,4],
    intrinsic [V,3,3]; world = noisy view 0; lengths in an arbitrary unit). With
    ``return_info`` also a dict with ``metres_per_unit`` and the magnitudes used. Without
    ``scene_warp`` the scene warp (step 1: ``stretch`` and ``bumps``) is left out and every other
    error is the same draw as with it."""
    from scipy.ndimage import distance_transform_edt

    named = noise_level(level)
    lv = named if scene_warp else replace(named, stretch=0.0, bumps=0.0)
    rng = _rng(capture, level, seed, 1)
    size = capture.size
    center = np.asarray(capture.vertices_gt, dtype=np.float64).mean(0)

    sym = rng.normal(size=(3, 3)) * lv.stretch
    a_mat = np.eye(3) + (sym + sym.T) / np.sqrt(2.0)
    bumps = fourier_field(rng, 3, 3, 0.06, terms=16)
    warped = named.stretch > 0 or named.bumps > 0  # the named level's: the draws do not depend on scene_warp
    verts = np.asarray(capture.vertices_gt, dtype=np.float64)
    faces = np.asarray(capture.faces, dtype=np.int64)
    # the smooth displacement is evaluated at the vertices and interpolated inside triangles
    # (triangles are a few mm, the field's wavelength 6 cm)
    vertex_bumps = lv.bumps * bumps(verts - center)

    def warp(x: np.ndarray, tri: np.ndarray) -> np.ndarray:
        b = _barycentric(x, verts[faces[tri]])
        return center + (x - center) @ a_mat.T + np.einsum("pk,pkc->pc", b, vertex_bumps[faces[tri]])

    focal_common = 1.0 + lv.focal_common * rng.normal()
    pix = pixel_centers(size, size)

    def observe(view: TrueView):
        i, valid, k_gt, e_gt = view.index, view.valid, view.intrinsic, view.extrinsic
        k_i = k_gt.copy()
        k_i[0, 0] *= focal_common * (1.0 + lv.focal_view * rng.normal())
        k_i[1, 1] = k_i[0, 0] * k_gt[1, 1] / k_gt[0, 0]
        d_i = view.depth.copy()
        e_i = e_gt
        if (warped or k_i[0, 0] != k_gt[0, 0]) and valid.any():
            px = pix[valid]
            world = unproject_pixels(px, view.depth[valid], k_gt, e_gt)
            world = warp(world, np.asarray(capture.tri_id[i])[valid])
            sub = rng.choice(len(world), size=min(3000, len(world)), replace=False)
            e_i = fit_pose(k_i, e_gt, world[sub], px[sub])
            d_i[valid] = world @ e_i[2, :3] + e_i[2, 3]
        if lv.rot_deg > 0 or lv.trans > 0:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            dr = rotation_from_vector(axis * np.deg2rad(lv.rot_deg * rng.normal()))
            e_i = np.concatenate([dr @ e_i[:, :3], (dr @ e_i[:, 3] + lv.trans * rng.normal(size=3))[:, None]], axis=1)
        if lv.depth_smooth > 0:
            d_i *= 1.0 + lv.depth_smooth * image_field(rng, size, size, 0.6, terms=8)
        if lv.depth_pixel > 0:
            d_i *= 1.0 + lv.depth_pixel * rng.normal(size=d_i.shape)
        far = 2.0 * (float(np.median(d_i[valid])) if valid.any() else 1.0)
        conf_i = np.where(valid, 10.0, 1.0)
        if valid.any() and not valid.all():
            dist, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
            band = (~valid) & (dist <= _EXTEND_PX)
            d_i = np.where(valid, d_i, np.where(band, d_i[iy, ix], far))
            conf_i[band] = 2.0
        elif not valid.any():
            d_i[:] = far
        if lv.flying > 0:
            edge, lo, hi = _edge_band(d_i)
            fly = edge & (rng.random(d_i.shape) < lv.flying)
            d_i = np.where(fly, lo + rng.random(d_i.shape) * (hi - lo), d_i)
            conf_i[fly] = 1.5
        return d_i, conf_i, k_i, e_i

    depth, conf, intr, extr = observe_views(capture, observe)
    extr, _ = rebase(extr, np.zeros((1, 3)))
    surface = np.asarray(capture.depth) > 0
    pts = unproject_depths(depth.astype(np.float32), intr, extr)
    mean_norm = float(np.linalg.norm(pts[surface], axis=-1).mean()) if surface.any() else 1.0
    scale = float(np.exp(lv.scale_jitter * rng.normal())) / mean_norm
    extr[:, :, 3] *= scale
    depth *= scale
    pts *= np.float32(scale)
    out = {
        "depth": depth.astype(np.float32),
        "depth_conf": conf.astype(np.float32),
        "points": pts,
        "extrinsic": extr.astype(np.float32),
        "intrinsic": intr.astype(np.float32),
    }
    if return_info:
        info = {"level": level, "seed": int(seed), "metres_per_unit": 1.0 / scale, **lv.__dict__}
        return out, info
    return out


def _hotspot_table(capture, factor: float, n: int = 256) -> np.ndarray | None:
    """Error multiplier on an n x n UV grid: 1 far from the eyes/mouth, ``factor`` at them."""
    if factor == 1.0:
        return None
    from scipy.spatial import cKDTree

    g = (np.arange(n) + 0.5) / n
    gu, gv = np.meshgrid(g, g, indexing="xy")
    d, _ = cKDTree(np.asarray(capture.hotspots_uv)).query(np.stack([gu.ravel(), gv.ravel()], 1))
    return (1.0 + (factor - 1.0) * np.exp(-0.5 * (d / 0.04) ** 2)).reshape(n, n)


def _hotspot_weight(table: np.ndarray | None, uv: np.ndarray) -> np.ndarray:
    if table is None:
        return np.ones(uv.shape[:-1])
    from scipy.ndimage import map_coordinates

    n = table.shape[0]
    coords = np.stack([uv[..., 1].ravel() * n - 0.5, uv[..., 0].ravel() * n - 0.5])
    return map_coordinates(table, coords, order=1, mode="nearest").reshape(uv.shape[:-1])


def uv_observation(capture, level: str = "typical", seed: int = 0) -> dict[str, np.ndarray]:
    """UV-network-like observation: uv f4 [V,hu,wu,2] in [0,1] and a soft mask f4 [V,hu,wu] in
    [0,1], on the capture's uv_size crop (same cameras as the images)."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    lv = noise_level(level)
    rng = _rng(capture, level, seed, 2)
    views, n = capture.views, capture.uv_size
    uv_out = np.zeros((views, n, n, 2), np.float32)
    mask_out = np.zeros((views, n, n), np.float32)
    common = fourier_field(rng, 2, 2, 0.15)
    table = _hotspot_table(capture, lv.uv_hot)
    for i in range(views):
        cov = np.asarray(capture.coverage[i], dtype=bool)
        uv = np.asarray(capture.uv[i], dtype=np.float64)
        if not cov.any():
            uv_out[i] = 0.0 if level == "none" else rng.random((n, n, 2))
            continue
        dist_out, (iy, ix) = distance_transform_edt(~cov, return_indices=True)
        uv = uv[iy, ix]  # the surface UV extended beyond the silhouette
        if level == "none":
            uv_out[i] = np.clip(uv, 0.0, 1.0)
            mask_out[i] = cov
            continue
        own = fourier_field(rng, 2, 2, 0.15)
        noise = gaussian_filter(rng.normal(size=(n, n, 2)), sigma=(1.0, 1.0, 0.0))
        noise *= lv.uv_noise / max(float(noise.std()), 1e-12)
        # warp and noise on and near the face (farther out the garbage field dominates)
        near = dist_out <= 16
        at = uv[near]
        delta = lv.uv_warp * (0.6 * uv_field_lookup(common, at) + 0.8 * uv_field_lookup(own, at))
        uv[near] += _hotspot_weight(table, at)[:, None] * (delta + noise[near])
        if lv.garbage:
            junk = image_field(rng, n, n, 0.3, channels=2)
            uv = uv + 0.15 * np.clip(dist_out / 15.0, 0.0, 1.0)[..., None] * junk
        signed = distance_transform_edt(cov) - dist_out
        signed = signed + lv.mask_shift * image_field(rng, n, n, 0.25, terms=8)
        mask_out[i] = 1.0 / (1.0 + np.exp(-np.clip(signed / 0.6, -50, 50)))
        uv_out[i] = np.clip(uv, 0.0, 1.0)
    return {"uv": uv_out, "mask": mask_out}
