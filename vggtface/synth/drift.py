"""The solver benchmark's ``drift`` family: a third independent observation model, one of the
families the solver defaults are chosen on.

What goes wrong here, unlike ``classic``, ``bend`` and ``blobs``:
- backbone: each view's whole point cloud is off by a small rigid *orbit* about the face
  centre (camera and depth move together: ``orbit_deg`` 1 sigma), its depth has a per-view
  affine error d' = a_i d + b_i (``depth_gain`` and ``depth_offset`` relative, 1 sigma), every
  view has its own focal (``focal_view`` 1 sigma, around a common error ``focal``), and
  flying pixels fill a 2 px band beyond the silhouette;
- UV network: a per-view affine map of the UV plane about the face's UV centre (rotation
  ``uv_rot_deg``, scale ``uv_scale``, shift ``uv_shift_mm``), a grazing-angle lag near the
  silhouette (UVs pulled towards the face centre by up to ``rim_lag_mm`` within 12 px of the
  rim), and ``mirror`` patches per view whose UVs are mirrored left-right (a network that
  confuses the two sides), plus ``isolated`` random-UV pixels;
- masks: each view's soft mask eroded or dilated by a constant ``mask_offset`` px (1 sigma).
Written in the official layout by :func:`write_drift_layout` (same files as
``vggtface.synth.families.write_layout``; the per-view loop: ``vggtface.synth.views``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vggtface.geometry import rotation_from_vector

from .families import (
    UV_PER_MM,
    disk,
    face_uv_of_view,
    scatter_outliers,
    silhouette_distance,
    soft_mask,
    write_official_layout,
)
from .views import TrueView, observe_views, scaled_focal, unit_scene

@dataclass(frozen=True)
class DriftLevel:
    orbit_deg: float
    depth_gain: float
    depth_offset: float
    focal: float
    focal_view: float
    uv_rot_deg: float
    uv_scale: float
    uv_shift_mm: float
    rim_lag_mm: float
    mirror: int
    isolated: float
    mask_offset: float


DRIFT_LEVELS = {
    "typical": DriftLevel(
        orbit_deg=0.25,
        depth_gain=0.004,
        depth_offset=0.003,
        focal=0.03,
        focal_view=0.008,
        uv_rot_deg=0.4,
        uv_scale=0.006,
        uv_shift_mm=0.8,
        rim_lag_mm=2.0,
        mirror=2,
        isolated=0.01,
        mask_offset=1.5,
    ),
    "hard": DriftLevel(
        orbit_deg=0.5,
        depth_gain=0.008,
        depth_offset=0.006,
        focal=0.05,
        focal_view=0.015,
        uv_rot_deg=0.8,
        uv_scale=0.012,
        uv_shift_mm=1.6,
        rim_lag_mm=3.5,
        mirror=4,
        isolated=0.02,
        mask_offset=2.5,
    ),
}


def _rng(level: str, seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream, 0xD71F7, len(level)])


def drift_geometry(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """VGGT-like npz arrays (depth, depth_conf, extrinsic, intrinsic; float32, +0.5 centres)."""
    from scipy.ndimage import distance_transform_edt

    lv = DRIFT_LEVELS[level]
    rng = _rng(level, seed, 1)
    centre = np.asarray(capture.vertices_gt, dtype=np.float64).mean(0)
    common = 1.0 + lv.focal * rng.normal()

    def observe(view: TrueView):
        valid, e_gt = view.valid, view.extrinsic
        k_i = scaled_focal(view.intrinsic, common * (1.0 + lv.focal_view * rng.normal()))
        # the camera orbits the face centre with its depth map: world points of this view move
        # rigidly by the inverse orbit
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        q = rotation_from_vector(axis * np.deg2rad(lv.orbit_deg * rng.normal()))
        r_i = e_gt[:, :3] @ q.T
        c_true = -e_gt[:, :3].T @ e_gt[:, 3]
        c_new = centre + q @ (c_true - centre)
        e_i = np.concatenate([r_i, (-r_i @ c_new)[:, None]], axis=1)
        d_i = view.depth.copy()
        med = float(np.median(d_i[valid])) if valid.any() else 1.0
        d_i = np.where(valid, (1.0 + lv.depth_gain * rng.normal()) * d_i + lv.depth_offset * med * rng.normal(), 0.0)
        # depth in the focal-changed camera: keep the same world point at the same pixel ray
        far = 2.0 * med
        conf_i = np.ones(d_i.shape)
        if valid.any() and not valid.all():
            dist, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
            band = (~valid) & (dist <= 2.0)
            t = rng.random(d_i.shape)
            d_i = np.where(valid, d_i, np.where(band, d_i[iy, ix] + t * (far - d_i[iy, ix]), far))
            conf_i = np.where(valid, 10.0, np.where(band, 1.5, 1.0))
        else:
            d_i = np.where(valid, d_i, far)
        return d_i, conf_i, k_i, e_i

    depth, conf, intr, extr = observe_views(capture, observe)
    return unit_scene(depth, conf, intr, extr, np.asarray(capture.depth) > 0)


def drift_uv(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Pixel3DMM-like UV maps [V,hu,wu,2] and soft masks [V,h,w] (float32)."""
    from scipy.ndimage import distance_transform_edt

    lv = DRIFT_LEVELS[level]
    rng = _rng(level, seed, 2)
    v, us, size = capture.views, capture.uv_size, capture.size
    face_uv = np.asarray(capture.uvs, dtype=np.float64)
    uv_c = face_uv.mean(0)
    lo, hi = face_uv.min(0), face_uv.max(0)
    uv_out = np.zeros((v, us, us, 2), np.float32)
    masks = np.zeros((v, size, size), np.float32)
    for i in range(v):
        cov, uv_t = face_uv_of_view(capture, i)
        a = np.deg2rad(lv.uv_rot_deg * rng.normal())
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) * (1.0 + lv.uv_scale * rng.normal())
        shift = lv.uv_shift_mm * UV_PER_MM * rng.normal(size=2)
        uv_i = uv_c + (uv_t - uv_c) @ rot.T + shift
        rim = distance_transform_edt(cov)
        lag = np.clip(1.0 - rim / 12.0, 0.0, 1.0)[..., None] * (lv.rim_lag_mm * UV_PER_MM)
        towards = uv_c - uv_i
        uv_i = uv_i + lag * towards / np.maximum(np.linalg.norm(towards, axis=-1, keepdims=True), 1e-9)
        ys, xs = np.nonzero(cov)
        for _ in range(lv.mirror if len(ys) else 0):
            j = rng.integers(len(ys))
            rad = rng.uniform(4, 9)
            patch = disk(cov.shape, ys[j], xs[j], rad) & cov
            uv_i[patch, 0] = 2 * uv_c[0] - uv_i[patch, 0]
        scatter_outliers(uv_i, cov, rng, lv.isolated, lo, hi)
        uv_out[i] = np.clip(uv_i, 0, 1).astype(np.float32)
        sd = silhouette_distance(cov, size)
        masks[i] = soft_mask(sd + lv.mask_offset * rng.normal(), 1.2)
    return {"uv": uv_out, "mask": masks}


def write_drift_layout(out_dir: str | Path, capture, level: str, seed: int, shape_scale: float = 1.0) -> Path:
    """Write the capture's ``drift`` observations in the official layout. Returns the folder."""
    info = {
        "family": "drift",
        "level": level,
        "seed": int(seed),
        "shape_scale": shape_scale,
        "magnitudes": asdict(DRIFT_LEVELS[level]),
    }
    return write_official_layout(
        out_dir, capture, drift_geometry(capture, level, seed), drift_uv(capture, level, seed), info
    )
