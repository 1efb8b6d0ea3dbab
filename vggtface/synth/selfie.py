"""The benchmark's ``selfie`` family: a hand-held capture at arm's length, few views, a UV bias
that every view shares, fine person-specific detail, and a focal length per view.

What it has that ``classic``, ``bend``, ``blobs`` and ``drift`` lack:
- capture: a phone held at arm's length (``distance`` 0.28-0.5 m from the face centre) swept
  over a narrow arc (yaw +-``yaw_deg``), held a little below the face (pitch about -8 degrees
  with a slow wave), rolled a few degrees; 4-10 views. The frames stage crops each frame to the
  face, so the face fills ``fill`` of the 518 px crop in every view and the crop's focal length
  follows the distance: f = fill * 518 px * distance / face width (about 550-1400 px on one
  capture, as a zoom would give);
- person: the usual smooth change plus detail finer than it: 6-10 wrinkle-like grooves
  (Gaussian cross-section 2-3 mm wide, 2-5 cm long, ``detail_mm`` deep) across the forehead and
  beside the nose and mouth, and a fine random relief (wavelength 1.2 cm, 0.3 ``detail_mm``
  RMS) along the normals;
- backbone: the scene magnified with depth (x -> c + (1 + ``keystone`` z/w)(x - c) in the face's
  frame: the near nose larger, as a wrong focal makes a network see it) and strained; each
  view's focal off by a common error and a per-view one (``focal_common``, ``focal_view``); each
  camera the PnP fit of the distorted scene at the true pixels with that focal; a per-view
  depth scale and a tilted-plane depth error; rotation residuals the depth follows; flying
  pixels;
- UV network: a bias that is the same in every view, a smooth field over the UV atlas
  (wavelength 0.25 UV, ``uv_bias_mm`` RMS length on the face) twice as strong in windows around the eyes, the
  nose and the mouth; a smaller smooth per-view warp (``uv_view_mm``), blurred per-pixel noise,
  a blob or two of shifted UVs and a few isolated random UVs; soft mask borders.
Written in the official layout (``families.write_official_layout``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vggtface.geometry import half_edges, look_at, pixel_centers, rotation_from_vector, unproject_pixels, vertex_normals

from .face import FaceFrame, hotspots
from .families import (
    face_uv_of_view,
    fit_camera,
    flying_pixels,
    scatter_outliers,
    shift_blobs,
    silhouette_distance,
    soft_mask,
    write_official_layout,
)
from .fields import fourier_field, uv_field_lookup
from .views import TrueView, observe_views, scaled_focal, unit_scene


def uv_per_mm(capture) -> float:
    """UV units per millimetre on the capture's ground-truth face (the median over its edges)."""
    v = np.asarray(capture.vertices_gt, dtype=np.float64)
    uv = np.asarray(capture.uvs, dtype=np.float64)
    e = half_edges(capture.faces)
    mm = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) * 1000.0
    return float(np.median(np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1) / np.maximum(mm, 1e-12)))


@dataclass(frozen=True)
class SelfieLevel:
    """Magnitudes of one level (1 sigma or RMS; lengths as named)."""

    yaw_deg: float
    distance: tuple[float, float]  # metres from the face centre
    fill: tuple[float, float]  # fraction of the crop width the face fills
    detail_mm: float
    keystone: float
    strain: float
    focal_common: float
    focal_view: float
    view_scale: float
    depth_tilt: float
    rot_deg: float
    flying: float
    uv_bias_mm: float
    uv_view_mm: float
    uv_noise_mm: float
    hot: float
    blobs: int
    isolated: float
    mask_shift: float


SELFIE_LEVELS = {
    "typical": SelfieLevel(
        yaw_deg=30.0,
        distance=(0.28, 0.5),
        fill=(0.55, 0.8),
        detail_mm=0.8,
        keystone=0.02,
        strain=0.008,
        focal_common=0.03,
        focal_view=0.02,
        view_scale=0.005,
        depth_tilt=0.006,
        rot_deg=0.2,
        flying=0.5,
        uv_bias_mm=2.0,
        uv_view_mm=0.8,
        uv_noise_mm=0.3,
        hot=2.0,
        blobs=1,
        isolated=0.01,
        mask_shift=2.0,
    ),
    "hard": SelfieLevel(
        yaw_deg=22.0,
        distance=(0.25, 0.45),
        fill=(0.5, 0.85),
        detail_mm=1.2,
        keystone=0.035,
        strain=0.015,
        focal_common=0.05,
        focal_view=0.03,
        view_scale=0.008,
        depth_tilt=0.01,
        rot_deg=0.35,
        flying=0.7,
        uv_bias_mm=3.0,
        uv_view_mm=1.2,
        uv_noise_mm=0.5,
        hot=2.5,
        blobs=2,
        isolated=0.02,
        mask_shift=3.0,
    ),
}


GENERATOR = "selfie/1"
"""Recorded with every capture: a cached capture of another generator version is written again."""


def _rng(level: str, seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream, 0x5E1F1E, len(level)])


def selfie_cameras(level: str):
    """A capture geometry for ``make_capture(cameras=...)``: the arm's-length sweep of the module doc."""
    lv = SELFIE_LEVELS[level]

    def path(frame: FaceFrame, views: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(-1.0, 1.0, views) if views > 1 else np.zeros(1)
        span = lv.yaw_deg * rng.uniform(0.85, 1.15)
        yaw = span * t + rng.normal(0.0, 2.0, views) + rng.normal(0.0, 4.0)
        pitch = -8.0 + 6.0 * np.sin(np.pi * t + rng.uniform(0, 2 * np.pi)) + rng.normal(0.0, 2.0, views)
        lo, hi = lv.distance
        wave = 0.5 + 0.5 * np.sin(rng.uniform(1.0, 2.5) * np.pi * t + rng.uniform(0, 2 * np.pi))
        dist = np.clip(lo + (hi - lo) * wave + rng.normal(0.0, 0.02, views), lo, hi)
        roll = rng.normal(0.0, 4.0, views) + rng.normal(0.0, 3.0)
        aim = rng.normal(0.0, 0.008, (views, 3))
        fill = rng.uniform(*lv.fill, views)
        focal = fill * 518.0 * dist / frame.width
        order = np.roll(np.arange(views), -int(np.argmin(np.abs(yaw))))
        ext = np.zeros((views, 3, 4))
        for k, i in enumerate(order):
            a, b = np.deg2rad(yaw[i]), np.deg2rad(pitch[i])
            direction = np.cos(b) * (np.cos(a) * frame.front + np.sin(a) * frame.right) + np.sin(b) * frame.up
            up = rotation_from_vector(direction * np.deg2rad(roll[i])) @ frame.up
            ext[k] = look_at(frame.center + dist[i] * direction, frame.center + aim[i], up=up)
        return ext, focal[order]

    return path


def selfie_detail(level: str):
    """Fine person-specific detail for ``make_capture(detail=...)``: grooves and a fine relief."""
    lv = SELFIE_LEVELS[level]

    def detail(v: np.ndarray, f: np.ndarray, frame: FaceFrame, rng: np.random.Generator) -> np.ndarray:
        n = vertex_normals(v, f)
        if float(np.mean(n @ frame.front)) < 0:
            n = -n
        local = (v - frame.center) @ frame.axes.T  # right, up, front (metres)
        w, h = frame.width, frame.height
        disp = np.zeros(len(v))
        # (centre right, centre up, angle deg) in units of the face width/height: forehead lines,
        # nasolabial folds, crow's feet, a chin line
        sites = [
            (0.0, 0.33, 0.0),
            (0.0, 0.27, 0.0),
            (0.0, 0.39, 0.0),
            (-0.13, -0.08, 60.0),
            (0.13, -0.08, -60.0),
            (-0.3, 0.12, 30.0),
            (0.3, 0.12, -30.0),
            (0.0, -0.33, 0.0),
            (-0.08, 0.2, 80.0),
            (0.08, 0.2, -80.0),
        ]
        count = int(rng.integers(6, len(sites) + 1))
        for k in rng.choice(len(sites), size=count, replace=False):
            cx, cy, ang = sites[k]
            c = np.array([cx * w + rng.normal(0, 0.004), cy * h + rng.normal(0, 0.004)])
            a = np.deg2rad(ang + rng.normal(0, 8.0))
            along = np.array([np.cos(a), np.sin(a)])
            across = np.array([-along[1], along[0]])
            d = local[:, :2] - c
            s, q = d @ along, d @ across
            half_len = rng.uniform(0.01, 0.025)
            width = rng.uniform(0.002, 0.003)
            taper = np.clip(1.0 - (s / half_len) ** 2, 0.0, None)
            disp -= lv.detail_mm * 1e-3 * rng.uniform(0.6, 1.2) * taper * np.exp(-0.5 * (q / width) ** 2)
        relief = fourier_field(rng, 3, 1, 0.012, terms=24)
        disp += 0.3 * lv.detail_mm * 1e-3 * relief(local)[:, 0]
        return v + disp[:, None] * n

    return detail


def selfie_geometry(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """VGGT-like npz arrays (depth, depth_conf [V,h,w], extrinsic [V,3,4], intrinsic [V,3,3];
    float32, pixel centres at +0.5, world = reported view 0, unit scale)."""
    lv = SELFIE_LEVELS[level]
    rng = _rng(level, seed, 1)
    size = capture.size
    verts = np.asarray(capture.vertices_gt, dtype=np.float64)
    c = verts.mean(0)
    _, _, vt = np.linalg.svd(verts - c, full_matrices=False)
    front = vt[2] if vt[2] @ (-c) > 0 else -vt[2]
    width = float(np.ptp((verts - c) @ vt[0]))
    sym = rng.normal(size=(3, 3)) * lv.strain
    a_mat = np.eye(3) + (sym + sym.T) / np.sqrt(2.0)
    key = lv.keystone * (1.0 + 0.3 * rng.normal())

    def distort(x: np.ndarray) -> np.ndarray:
        rel = x - c
        gain = 1.0 + key * (rel @ front) / width
        return c + (rel * gain[:, None]) @ a_mat.T

    common = 1.0 + lv.focal_common * rng.normal()
    pix = pixel_centers(size, size)
    yy, xx = np.meshgrid((np.arange(size) + 0.5) / size * 2 - 1, (np.arange(size) + 0.5) / size * 2 - 1, indexing="ij")

    def observe(view: TrueView):
        valid = view.valid
        k_i = scaled_focal(view.intrinsic, common * (1.0 + lv.focal_view * rng.normal()))
        d_i = view.depth.copy()
        e_i = view.extrinsic.copy()
        if valid.any():
            px = pix[valid]
            world = distort(unproject_pixels(px, view.depth[valid], view.intrinsic, view.extrinsic))
            sub = rng.choice(len(world), size=min(2000, len(world)), replace=False)
            e_i = fit_camera(k_i, view.extrinsic, world[sub], px[sub])
            d_i[valid] = world @ e_i[2, :3] + e_i[2, 3]
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        dr = rotation_from_vector(axis * np.deg2rad(lv.rot_deg * rng.normal()))
        e_i = np.concatenate([dr @ e_i[:, :3], (dr @ e_i[:, 3])[:, None]], axis=1)
        gx, gy = rng.normal(size=2)
        tilt = (gx * xx + gy * yy) / np.hypot(gx, gy)
        d_i = d_i * (1.0 + lv.view_scale * rng.normal()) * (1.0 + lv.depth_tilt * tilt)
        med = float(np.median(d_i[valid])) if valid.any() else 1.0
        d_i = np.where(valid, d_i, 2.0 * med)
        d_i, fly = flying_pixels(rng, d_i, valid, lv.flying)
        conf_i = np.where(valid, 6.0 + 6.0 * rng.random(d_i.shape), 1.0)
        conf_i[fly] = 1.3
        return d_i, conf_i, k_i, e_i

    depth, conf, intr, extr = observe_views(capture, observe)
    return unit_scene(depth, conf, intr, extr, np.asarray(capture.depth) > 0)


def _windows(capture) -> tuple[np.ndarray, np.ndarray]:
    """(centres [K,2], radii [K]) in UV of the eyes, the mouth and the nose (between them)."""
    hot, is_mouth = hotspots(capture.uvs, capture.faces, capture.regions)
    eyes, mouth = hot[~is_mouth], hot[is_mouth]
    centres = []
    if len(eyes):
        split = eyes[:, 0] < np.median(eyes[:, 0])
        centres += [eyes[split].mean(0), eyes[~split].mean(0)] if split.any() and (~split).any() else [eyes.mean(0)]
    if len(mouth):
        centres.append(mouth.mean(0))
    if len(eyes) and len(mouth):
        centres.append(0.55 * mouth.mean(0) + 0.45 * eyes.mean(0))
    centres = np.array(centres) if centres else np.array([[0.5, 0.5]])
    return centres, np.full(len(centres), 0.06)


def selfie_uv(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Pixel3DMM-like UV maps [V,hu,wu,2] (float32, [0,1]) and soft masks [V,h,w]."""
    from scipy.ndimage import gaussian_filter

    lv = SELFIE_LEVELS[level]
    rng = _rng(level, seed, 2)
    v, us, size = capture.views, capture.uv_size, capture.size
    shared = fourier_field(_rng(level, seed, 3), 2, 2, 0.25, terms=16)
    centres, radii = _windows(capture)
    face_uv = np.asarray(capture.uvs, dtype=np.float64)
    lo, hi = face_uv.min(0), face_uv.max(0)
    # the shared field's RMS length over the template's UVs sets its unit
    unit = float(np.sqrt(np.mean(np.sum(uv_field_lookup(shared, face_uv) ** 2, axis=-1))))
    per_mm = uv_per_mm(capture)
    uv_out = np.zeros((v, us, us, 2), np.float32)
    masks = np.zeros((v, size, size), np.float32)
    for i in range(v):
        cov, uv_t = face_uv_of_view(capture, i)
        d = np.min(np.linalg.norm(uv_t[..., None, :] - centres, axis=-1) / radii, axis=-1)
        gain = 1.0 + (lv.hot - 1.0) * np.exp(-0.5 * d * d)
        own = fourier_field(rng, 2, 2, 0.18, terms=12)
        bias = lv.uv_bias_mm * uv_field_lookup(shared, uv_t) / max(unit, 1e-12)
        warp = lv.uv_view_mm * uv_field_lookup(own, uv_t) / np.sqrt(2.0)
        noise = gaussian_filter(rng.normal(size=uv_t.shape), (1.0, 1.0, 0.0))
        noise *= lv.uv_noise_mm / max(float(noise.std()), 1e-12)
        uv_i = uv_t + per_mm * (gain[..., None] * (bias + warp) + noise)
        shift_blobs(uv_i, cov, rng, lv.blobs, (3, 9), (0.015, 0.04))
        scatter_outliers(uv_i, cov, rng, lv.isolated, lo, hi)
        uv_out[i] = np.clip(uv_i, 0.0, 1.0).astype(np.float32)
        sd = silhouette_distance(cov, size)
        shift = gaussian_filter(rng.normal(size=(size, size)), 30)
        shift = lv.mask_shift * shift / max(float(shift.std()), 1e-12)
        masks[i] = soft_mask(sd + shift, 1.0)
    return {"uv": uv_out, "mask": masks}


def write_selfie_layout(out_dir: str | Path, capture, level: str, seed: int, shape_scale: float = 1.0) -> Path:
    """Write the capture's ``selfie`` observations in the official layout. Returns the folder."""
    info = {
        "family": "selfie",
        "generator": GENERATOR,
        "level": level,
        "seed": int(seed),
        "shape_scale": shape_scale,
        "magnitudes": asdict(SELFIE_LEVELS[level]),
    }
    return write_official_layout(
        out_dir, capture, selfie_geometry(capture, level, seed), selfie_uv(capture, level, seed), info
    )
