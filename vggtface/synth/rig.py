"""The benchmark's ``rig`` family: separate cameras with different lenses on a narrow rig, a UV
network whose face template disagrees with the person's in the same way in every view, and
localised person-specific features. One of the families the defaults are chosen on (the held-out
family is ``vggtface.bench.synthetic.HELD_OUT``).

What goes wrong, and how it differs from the other families:
- capture: ``lenses`` cameras of different focal lengths (wide, normal, tele: about 700, 1000
  and 1420 px at 518 px), each at the distance at which the face fills about 70 % of its
  frame (about 0.3, 0.4 and 0.6 m), on a rig of two rows (above and below the eyes) over a
  narrow arc (yaw +-``yaw_deg``); the views cycle through the lenses, 4-14 views;
- person: the usual smooth change plus localised features: a nose hump, cheekbones, a chin
  cleft, brow ridges, bags under the eyes (Gaussian bumps and dents of 4-12 mm radius,
  ``feature_mm`` high, each side on its own);
- backbone: each lens's focal regressed towards the rig's mean (log f' = log f + ``pull``
  (mean log f - log f), a network's prior towards a typical field of view) with a per-view
  error (``focal_view``); each view's depth rescaled by its focal error so the unprojected
  surface keeps its image, cameras orbiting the face centre with their depth maps
  (``orbit_deg``), a per-view bowl-shaped depth error (``bowl``) and a per-view offset;
  flying pixels in a 2 px band beyond the silhouette;
- UV network: the same local displacements in every view at eight landmarks (eye corners,
  mouth corners, nose tip, brows, chin; ``landmark_mm`` each, Gaussian falloff of 1.5-2.5 cm
  in the atlas) and a common scale of the atlas about the face's UV centre (``uv_scale``);
  per view a small rotation of the UV plane and a grazing-angle lag at the rim; an occluder
  (a hair strand across the forehead, random UVs) in ``occluders`` views; isolated random UVs.
Written in the official layout (``families.write_official_layout``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vggtface.geometry import look_at, rotation_from_vector, vertex_normals

from .face import FaceFrame, hotspots
from .families import face_uv_of_view, scatter_outliers, silhouette_distance, soft_mask, write_official_layout
from .selfie import uv_per_mm
from .views import TrueView, observe_views, scaled_focal, unit_scene

LENSES_518 = (700.0, 1000.0, 1420.0)
"""The rig's focal lengths (px at 518 px): wide, normal, tele."""


@dataclass(frozen=True)
class RigLevel:
    """Magnitudes of one level (1 sigma, RMS or peak; lengths as named)."""

    yaw_deg: float
    feature_mm: float
    pull: float
    focal_view: float
    orbit_deg: float
    bowl: float
    depth_offset: float
    landmark_mm: float
    uv_scale: float
    uv_rot_deg: float
    rim_lag_mm: float
    occluders: int
    isolated: float
    mask_erode: float


RIG_LEVELS = {
    "typical": RigLevel(
        yaw_deg=30.0,
        feature_mm=1.2,
        pull=0.06,
        focal_view=0.012,
        orbit_deg=0.25,
        bowl=0.006,
        depth_offset=0.003,
        landmark_mm=3.0,
        uv_scale=0.012,
        uv_rot_deg=0.3,
        rim_lag_mm=1.5,
        occluders=1,
        isolated=0.01,
        mask_erode=1.5,
    ),
    "hard": RigLevel(
        yaw_deg=24.0,
        feature_mm=1.8,
        pull=0.1,
        focal_view=0.02,
        orbit_deg=0.45,
        bowl=0.01,
        depth_offset=0.005,
        landmark_mm=4.5,
        uv_scale=0.02,
        uv_rot_deg=0.6,
        rim_lag_mm=2.5,
        occluders=2,
        isolated=0.02,
        mask_erode=2.5,
    ),
}


GENERATOR = "rig/1"
"""Recorded with every capture: a cached capture of another generator version is written again."""


def _rng(level: str, seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream, 0x216, len(level) * 7])


def rig_cameras(level: str):
    """A capture geometry for ``make_capture(cameras=...)``: the two-row rig of the module doc."""
    lv = RIG_LEVELS[level]

    def path(frame: FaceFrame, views: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cols = int(np.ceil(views / 2))
        yaws = np.linspace(-lv.yaw_deg, lv.yaw_deg, cols) if cols > 1 else np.zeros(1)
        slots = [(y, p) for p in (9.0, -11.0) for y in (yaws if p > 0 else yaws[::-1])][:views]
        lens = np.array([LENSES_518[k % len(LENSES_518)] for k in range(views)])
        ext = np.zeros((views, 3, 4))
        focal = np.zeros(views)
        for k, (y, p) in enumerate(slots):
            f = lens[k] * (1.0 + 0.01 * rng.normal())
            dist = f * frame.width / (0.7 * 518.0)  # the face fills about 70 % of the frame
            a, b = np.deg2rad(y + rng.normal(0, 1.5)), np.deg2rad(p + rng.normal(0, 1.5))
            direction = np.cos(b) * (np.cos(a) * frame.front + np.sin(a) * frame.right) + np.sin(b) * frame.up
            up = rotation_from_vector(direction * np.deg2rad(rng.normal(0, 1.0))) @ frame.up
            ext[k] = look_at(frame.center + dist * direction, frame.center + rng.normal(0, 0.004, 3), up=up)
            focal[k] = f
        front = int(np.argmin([abs(y) + 0.2 * abs(p) for y, p in slots]))
        order = np.roll(np.arange(views), -front)
        return ext[order], focal[order]

    return path


def rig_detail(level: str):
    """Localised person-specific features for ``make_capture(detail=...)``."""
    lv = RIG_LEVELS[level]

    def detail(v: np.ndarray, f: np.ndarray, frame: FaceFrame, rng: np.random.Generator) -> np.ndarray:
        n = vertex_normals(v, f)
        if float(np.mean(n @ frame.front)) < 0:
            n = -n
        local = (v - frame.center) @ frame.axes.T
        w, h = frame.width, frame.height
        # (right, up) in face widths/heights, radius m, sign: nose hump, cheekbones, chin cleft,
        # brow ridges, eye bags
        features = [
            ((0.0, 0.08), 0.008, 1.0),
            ((-0.28, 0.02), 0.012, 0.8),
            ((0.28, 0.02), 0.012, 0.8),
            ((0.0, -0.4), 0.004, -0.7),
            ((-0.17, 0.3), 0.009, 0.6),
            ((0.17, 0.3), 0.009, 0.6),
            ((-0.17, 0.08), 0.006, 0.5),
            ((0.17, 0.08), 0.006, 0.5),
        ]
        disp = np.zeros(len(v))
        for (cx, cy), rad, sign in features:
            c = np.array([cx * w, cy * h]) + rng.normal(0, 0.003, 2)
            r = rad * rng.uniform(0.8, 1.25)
            amp = sign * lv.feature_mm * 1e-3 * rng.uniform(0.5, 1.2)
            disp += amp * np.exp(-0.5 * np.sum((local[:, :2] - c) ** 2, axis=1) / (r * r))
        return v + disp[:, None] * n

    return detail


def rig_geometry(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """VGGT-like npz arrays (depth, depth_conf [V,h,w], extrinsic [V,3,4], intrinsic [V,3,3];
    float32, pixel centres at +0.5, world = reported view 0, unit scale)."""
    from scipy.ndimage import distance_transform_edt

    lv = RIG_LEVELS[level]
    rng = _rng(level, seed, 1)
    size = capture.size
    k_gt = np.asarray(capture.intrinsic, dtype=np.float64)
    centre = np.asarray(capture.vertices_gt, dtype=np.float64).mean(0)
    mean_log = float(np.mean(np.log(0.5 * (k_gt[:, 0, 0] + k_gt[:, 1, 1]))))
    yy, xx = np.meshgrid((np.arange(size) + 0.5) / size * 2 - 1, (np.arange(size) + 0.5) / size * 2 - 1, indexing="ij")

    def observe(view: TrueView):
        valid, e_gt = view.valid, view.extrinsic
        f_true = 0.5 * (view.intrinsic[0, 0] + view.intrinsic[1, 1])
        log_f = np.log(f_true) + lv.pull * (mean_log - np.log(f_true)) + lv.focal_view * rng.normal()
        fac = float(np.exp(log_f) / f_true)
        k_i = scaled_focal(view.intrinsic, fac)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        q = rotation_from_vector(axis * np.deg2rad(lv.orbit_deg * rng.normal()))
        r_i = e_gt[:, :3] @ q.T
        c_true = -e_gt[:, :3].T @ e_gt[:, 3]
        c_new = centre + q @ (c_true - centre)
        e_i = np.concatenate([r_i, (-r_i @ c_new)[:, None]], axis=1)
        med = float(np.median(view.depth[valid])) if valid.any() else 1.0
        # a longer focal sees the same image from farther: depth scaled with the focal error
        cx, cy = rng.normal(0, 0.25, 2)
        bowl = np.sign(rng.normal()) * ((xx - cx) ** 2 + (yy - cy) ** 2 - 0.5)
        d_i = view.depth * fac * (1.0 + lv.bowl * bowl) + lv.depth_offset * med * rng.normal()
        far = 2.0 * med * fac
        conf_i = np.ones(d_i.shape)
        if valid.any() and not valid.all():
            dist, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
            band = (~valid) & (dist <= 2.0)
            t = rng.random(d_i.shape) ** 2
            d_i = np.where(valid, d_i, np.where(band, d_i[iy, ix] + t * (far - d_i[iy, ix]), far))
            conf_i = np.where(valid, 5.0 + 5.0 * rng.random(d_i.shape), np.where(band, 1.4, 1.0))
        else:
            d_i = np.where(valid, d_i, far)
        return d_i, conf_i, k_i, e_i

    depth, conf, intr, extr = observe_views(capture, observe)
    return unit_scene(depth, conf, intr, extr, np.asarray(capture.depth) > 0)


def _landmarks(capture) -> np.ndarray:
    """Eight UV landmarks [8,2]: eye corners (4), mouth corners (2), nose tip, chin."""
    hot, is_mouth = hotspots(capture.uvs, capture.faces, capture.regions)
    eyes, mouth = hot[~is_mouth], hot[is_mouth]
    if not len(eyes) or not len(mouth):
        eyes, mouth = np.array([[0.39, 0.40], [0.62, 0.40]]), np.array([[0.5, 0.59]])
    e_lo, e_hi = eyes[:, 0].min(), eyes[:, 0].max()
    e_y = float(np.median(eyes[:, 1]))
    m_lo, m_hi = mouth[:, 0].min(), mouth[:, 0].max()
    m_y = float(np.median(mouth[:, 1]))
    mid = 0.5 * (e_lo + e_hi)
    gap = 0.5 * (e_hi - e_lo)
    return np.array(
        [
            [e_lo, e_y],
            [mid - 0.35 * gap, e_y],
            [mid + 0.35 * gap, e_y],
            [e_hi, e_y],
            [m_lo, m_y],
            [m_hi, m_y],
            [mid, 0.45 * e_y + 0.55 * m_y],
            [mid, m_y + 0.4 * (m_y - e_y)],
        ]
    )


def rig_uv(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Pixel3DMM-like UV maps [V,hu,wu,2] (float32, [0,1]) and soft masks [V,h,w]."""
    from scipy.ndimage import distance_transform_edt

    lv = RIG_LEVELS[level]
    rng = _rng(level, seed, 2)
    common = _rng(level, seed, 3)
    v, us, size = capture.views, capture.uv_size, capture.size
    face_uv = np.asarray(capture.uvs, dtype=np.float64)
    uv_c = face_uv.mean(0)
    lo, hi = face_uv.min(0), face_uv.max(0)
    per_mm = uv_per_mm(capture)
    marks = _landmarks(capture)
    shifts = common.normal(size=(len(marks), 2))
    shifts *= lv.landmark_mm * per_mm / np.maximum(np.linalg.norm(shifts, axis=1, keepdims=True), 1e-12)
    shifts *= common.uniform(0.6, 1.2, (len(marks), 1))
    radii = common.uniform(1.5, 2.5, len(marks)) * 10.0 * per_mm
    scale = 1.0 + lv.uv_scale * common.choice([-1.0, 1.0]) * common.uniform(0.7, 1.2)
    uv_out = np.zeros((v, us, us, 2), np.float32)
    masks = np.zeros((v, size, size), np.float32)
    for i in range(v):
        cov, uv_t = face_uv_of_view(capture, i)
        bias = np.zeros_like(uv_t)
        for m, s, r in zip(marks, shifts, radii):
            bias += s * np.exp(-0.5 * np.sum((uv_t - m) ** 2, axis=-1, keepdims=True) / (r * r))
        a = np.deg2rad(lv.uv_rot_deg * rng.normal())
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        uv_i = uv_c + (scale * (uv_t - uv_c)) @ rot.T + bias
        rim = distance_transform_edt(cov)
        lag = np.clip(1.0 - rim / 10.0, 0.0, 1.0)[..., None] * lv.rim_lag_mm * per_mm
        towards = uv_c - uv_i
        uv_i = uv_i + lag * towards / np.maximum(np.linalg.norm(towards, axis=-1, keepdims=True), 1e-9)
        if i % max(v // max(lv.occluders, 1), 1) == 1 and lv.occluders > 0:
            ys, xs = np.nonzero(cov)
            if len(ys):
                top = ys.min() + 0.12 * (ys.max() - ys.min())
                gy, gx = np.mgrid[:us, :us]
                slope = rng.uniform(-0.6, 0.6)
                strand = (np.abs(gy - (top + slope * (gx - xs.mean()))) < rng.uniform(2.0, 4.0)) & cov
                uv_i[strand] = lo + rng.random((int(strand.sum()), 2)) * (hi - lo)
        scatter_outliers(uv_i, cov, rng, lv.isolated, lo, hi)
        uv_out[i] = np.clip(uv_i, 0.0, 1.0).astype(np.float32)
        sd = silhouette_distance(cov, size)
        masks[i] = soft_mask(sd - lv.mask_erode * abs(rng.normal()), 0.9)
    return {"uv": uv_out, "mask": masks}


def write_rig_layout(out_dir: str | Path, capture, level: str, seed: int, shape_scale: float = 1.0) -> Path:
    """Write the capture's ``rig`` observations in the official layout. Returns the folder."""
    info = {
        "family": "rig",
        "generator": GENERATOR,
        "level": level,
        "seed": int(seed),
        "shape_scale": shape_scale,
        "magnitudes": asdict(RIG_LEVELS[level]),
    }
    return write_official_layout(
        out_dir, capture, rig_geometry(capture, level, seed), rig_uv(capture, level, seed), info
    )
