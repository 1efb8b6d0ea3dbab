"""The benchmark's ``phone`` family: frames picked from a hand-held phone video of a face, kept out
of every choice of the defaults (the held-out family, ``vggtface.bench.synthetic.HELD_OUT``).

What goes wrong, and how it differs from the other families:
- capture: the frames of one continuous sweep, in time order (view 0 is the first frame, not
  the most frontal one), picked at uneven times; the path is a one-sided arc (yaw from
  ``yaw_deg[0]`` to ``yaw_deg[1]`` degrees, to a random side of the face) with a wobble of
  ``wobble_deg``, pitch drifting a few degrees, the distance moving monotonically across
  ``distance`` (0.25-0.45 m: the arm pulled in or out while sweeping) and the phone rolled by
  up to ``roll_deg``. The phone's auto-framing zoom follows the distance with a lag (a fifth
  of the sweep) and steps once by ``zoom_step`` (in as the phone moves away), so the focal
  length differs between frames (about 450-1150 px at 518 px) and the face fills ``fill`` of
  the frame only roughly; 4-8 views;
- person: the usual smooth change plus sharp-edged detail around the mouth and the jaw: fuller
  lips (a plateau ``detail_mm`` high over the lips whose border rises within 1 mm), two
  philtrum ridges (1.2 mm wide, half as high) and a ridge along one side of the jaw only
  (3 mm wide, 4 cm long, 0.8 ``detail_mm``): an asymmetry a symmetric template lacks;
- backbone: every depth map too flat (relief compressed towards its median depth by
  ``flatten`` at 0.35 m, more for nearer views, 25 % spread); the reported focal lags behind
  the zoom in time (log f' = log f + ``focal_lag`` (log f_prev - log f), f_prev the previous
  frame's) with a common error (``focal_common``) and a per-view one (``focal_view``), while
  the depth is the image's, so each view's cloud is laterally scaled by f / f'; camera
  centres jittered along the path's tangent (``path_mm``, a third of it across) and a roll
  residual about the optical axis (``roll_err_deg``); ``blurred`` views smeared by motion
  blur (one-sided, ``blur_px`` long at 518 px along the image motion of the path): their
  images and depth smeared (the depth within the face) and the depth rescaled as a whole
  (``blur_depth``), their confidence lower; confidence falling to 1 at the silhouette over
  ``rim_px``; flying pixels (``flying`` of the edge band);
- UV network: a bias the same in every view that depends on the face region: the template's
  atlas split into eight soft regions (forehead, eyes, nose, cheeks, mouth, chin: centres from
  the eye and mouth regions, borders ``region_edge_mm`` wide), each with its own shift
  (``uv_region_mm`` 0.5-1.3x) and its own linear scale about its centre (``region_scale``);
  plus a shift that depends only on the view's yaw (``uv_yaw_mm`` at 30 degrees, growing
  across the face, the same for views at the same angle); the blurred views' UV maps smeared
  by the same motion; blurred per-pixel noise (``uv_noise_mm``), isolated random UVs
  (``isolated``) and soft masks grown by up to ``mask_px`` on the side the camera moves to.
Lengths in mm at the face unless named otherwise (px at 518 px, relative factors).
Written in the official layout (``families.write_official_layout``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from vggtface.geometry import look_at, rotation_from_vector, vertex_normals

from .face import FaceFrame, hotspots
from .families import face_uv_of_view, flying_pixels, scatter_outliers, silhouette_distance, soft_mask
from .families import write_official_layout
from .selfie import uv_per_mm
from .views import TrueView, observe_views, scaled_focal, unit_scene


@dataclass(frozen=True)
class PhoneLevel:
    """Magnitudes of one level (1 sigma, RMS or peak; lengths as named)."""

    yaw_deg: tuple[float, float]  # start and end of the arc
    wobble_deg: float
    distance: tuple[float, float]  # metres from the face centre
    fill: tuple[float, float]  # fraction of the frame width the zoom aims the face to fill
    zoom_step: float  # factor of the one zoom change during the sweep
    roll_deg: float
    detail_mm: float
    flatten: float
    focal_common: float
    focal_lag: float
    focal_view: float
    path_mm: float
    roll_err_deg: float
    blurred: int
    blur_px: float
    blur_depth: float
    rim_px: float
    flying: float
    uv_region_mm: float
    region_scale: float
    region_edge_mm: float
    uv_yaw_mm: float
    uv_noise_mm: float
    isolated: float
    mask_px: float


PHONE_LEVELS = {
    "typical": PhoneLevel(
        yaw_deg=(-5.0, 35.0),
        wobble_deg=2.0,
        distance=(0.25, 0.45),
        fill=(0.56, 0.66),
        zoom_step=1.35,
        roll_deg=4.0,
        detail_mm=1.0,
        flatten=0.08,
        focal_common=0.04,
        focal_lag=0.25,
        focal_view=0.015,
        path_mm=3.0,
        roll_err_deg=0.3,
        blurred=1,
        blur_px=6.0,
        blur_depth=0.015,
        rim_px=8.0,
        flying=0.5,
        uv_region_mm=2.5,
        region_scale=0.04,
        region_edge_mm=6.0,
        uv_yaw_mm=1.2,
        uv_noise_mm=0.3,
        isolated=0.01,
        mask_px=2.0,
    ),
    "hard": PhoneLevel(
        yaw_deg=(-3.0, 25.0),
        wobble_deg=3.0,
        distance=(0.25, 0.45),
        fill=(0.53, 0.66),
        zoom_step=1.5,
        roll_deg=6.0,
        detail_mm=1.5,
        flatten=0.14,
        focal_common=0.06,
        focal_lag=0.35,
        focal_view=0.025,
        path_mm=5.0,
        roll_err_deg=0.5,
        blurred=2,
        blur_px=10.0,
        blur_depth=0.025,
        rim_px=12.0,
        flying=0.7,
        uv_region_mm=3.5,
        region_scale=0.07,
        region_edge_mm=5.0,
        uv_yaw_mm=2.0,
        uv_noise_mm=0.5,
        isolated=0.02,
        mask_px=3.0,
    ),
}


GENERATOR = "phone/1"
"""Recorded with every capture: a cached capture of another generator version is written again."""

REGIONS = ("forehead", "right_eye", "left_eye", "nose", "right_cheek", "left_cheek", "mouth", "chin")
"""The soft regions of the UV atlas that carry their own bias (right/left: of the image of a frontal view)."""


def _rng(level: str, seed: int, stream: int, views: int) -> np.random.Generator:
    """The generator of one stream of a capture's observations: each case of a family (its
    number of views) draws its own biases."""
    return np.random.default_rng([int(seed), stream, 0x9407E, 3 * len(level) + 1, int(views)])


def phone_cameras(level: str):
    """A capture geometry for ``make_capture(cameras=...)``: the video sweep of the module doc."""
    lv = PHONE_LEVELS[level]

    def path(frame: FaceFrame, views: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(0.0, 1.0, views) if views > 1 else np.zeros(1)
        if views > 1:  # frames picked at uneven times, still in time order
            t = np.sort(np.clip(t + rng.uniform(-0.3, 0.3, views) / (views - 1), 0.0, 1.0))

        def wave(amp: float, cycles: tuple[float, float], at: np.ndarray) -> np.ndarray:
            return amp * np.sin(2 * np.pi * rng.uniform(*cycles) * at + rng.uniform(0, 2 * np.pi))

        side = rng.choice([-1.0, 1.0])
        start = lv.yaw_deg[0] + rng.normal(0.0, 1.5)
        end = lv.yaw_deg[1] + rng.normal(0.0, 3.0)
        yaw = side * (start + (end - start) * t + wave(lv.wobble_deg, (1.5, 3.0), t))
        pitch = rng.normal(-4.0, 3.0) + wave(3.0, (0.3, 0.6), t) + wave(0.5 * lv.wobble_deg, (2.0, 4.0), t)
        roll = rng.normal(0.0, 0.5 * lv.roll_deg) + wave(lv.roll_deg, (0.5, 1.2), t)
        lo, hi = lv.distance
        ends = np.array([lo + rng.uniform(0.0, 0.03), hi - rng.uniform(0.0, 0.03)])
        if rng.random() < 0.5:
            ends = ends[::-1]

        def dist_at(at: np.ndarray) -> np.ndarray:
            return ends[0] + (ends[1] - ends[0]) * np.clip(at, 0.0, 1.0)

        dist = np.clip(dist_at(t) + wave(0.01, (1.0, 2.0), t), lo, hi)
        # the auto-framing zoom aims at the distance of a fifth of the sweep earlier, and steps by
        # ``zoom_step`` once, at a random time of the sweep (in as the phone moves away, out as it nears)
        fill = rng.uniform(*lv.fill)
        step = np.where(t < rng.uniform(0.3, 0.7), -0.5, 0.5) * np.sign(ends[1] - ends[0])
        zoom = lv.zoom_step**step * (1.0 + wave(0.01, (2.0, 4.0), t))
        focal = fill * 518.0 * dist_at(t - 0.2) / frame.width * zoom
        ext = np.zeros((views, 3, 4))
        for i in range(views):
            a, b = np.deg2rad(yaw[i]), np.deg2rad(pitch[i])
            direction = np.cos(b) * (np.cos(a) * frame.front + np.sin(a) * frame.right) + np.sin(b) * frame.up
            up = rotation_from_vector(direction * np.deg2rad(roll[i])) @ frame.up
            ext[i] = look_at(frame.center + dist[i] * direction, frame.center + rng.normal(0.0, 0.005, 3), up=up)
        return ext, focal

    return path


def phone_detail(level: str):
    """Person-specific detail for ``make_capture(detail=...)``: lips, philtrum, one jaw ridge."""
    lv = PHONE_LEVELS[level]

    def detail(v: np.ndarray, f: np.ndarray, frame: FaceFrame, rng: np.random.Generator) -> np.ndarray:
        n = vertex_normals(v, f)
        if float(np.mean(n @ frame.front)) < 0:
            n = -n
        local = (v - frame.center) @ frame.axes.T  # right, up, front (metres)
        x, y = local[:, 0], local[:, 1]
        w, h = frame.width, frame.height
        amp = lv.detail_mm * 1e-3
        # fuller lips: an elliptic plateau around the mouth with a border that rises within 1 mm
        mx, my = rng.normal(0.0, 0.002), -0.24 * h + rng.normal(0.0, 0.002)
        ax, ay = 0.18 * w * rng.uniform(0.9, 1.1), 0.065 * h * rng.uniform(0.9, 1.15)
        r = np.sqrt(((x - mx) / ax) ** 2 + ((y - my) / ay) ** 2)
        disp = amp * rng.uniform(0.8, 1.2) / (1.0 + np.exp((r - 1.0) * min(ax, ay) / 0.0004))
        # philtrum: two ridges from the upper lip up to the nose base
        top, bottom = my + ay + 0.012, my + 0.6 * ay
        along = np.clip((y - bottom) / (top - bottom), 0.0, 1.0)
        inside = (y > bottom) & (y < top)
        for sign in (-1.0, 1.0):
            cx = mx + sign * (0.004 + 0.0015 * along)
            disp += 0.5 * amp * inside * np.sin(np.pi * along) * np.exp(-0.5 * ((x - cx) / 0.0012) ** 2)
        # one side of the jaw only: a ridge from below the ear towards the chin
        side = rng.choice([-1.0, 1.0])
        p0 = np.array([side * 0.36 * w, -0.26 * h]) + rng.normal(0.0, 0.003, 2)
        p1 = np.array([side * 0.2 * w, -0.42 * h]) + rng.normal(0.0, 0.003, 2)
        seg = p1 - p0
        length = float(np.linalg.norm(seg))
        d = local[:, :2] - p0
        s = d @ seg / length
        q = (d @ np.array([-seg[1], seg[0]])) / length
        taper = np.clip(1.0 - (2.0 * s / length - 1.0) ** 2, 0.0, None)
        disp += 0.8 * amp * rng.uniform(0.8, 1.2) * taper * np.exp(-0.5 * (q / 0.003) ** 2)
        return v + disp[:, None] * n

    return detail


def _motion(capture, level: str, seed: int) -> dict[int, tuple[np.ndarray, float]]:
    """The motion-blurred views: view -> (unit image direction (x, y) of the blur, length px at
    518 px). The direction is the image motion of the camera's path there."""
    lv = PHONE_LEVELS[level]
    rng = _rng(level, seed, 4, capture.views)
    v = capture.views
    e = np.asarray(capture.extrinsic, dtype=np.float64)
    centres = np.stack([-x[:, :3].T @ x[:, 3] for x in e])
    out = {}
    for i in sorted(rng.choice(v, size=min(lv.blurred, v), replace=False).tolist()) if v > 1 else []:
        tangent = centres[min(i + 1, v - 1)] - centres[max(i - 1, 0)]
        img = (e[i, :, :3] @ tangent)[:2]
        norm = float(np.linalg.norm(img))
        direction = img / norm if norm > 1e-12 else np.array([1.0, 0.0])
        out[int(i)] = (direction, lv.blur_px * rng.uniform(0.7, 1.3))
    return out


def _smear(image: np.ndarray, direction: np.ndarray, length: float, samples: int = 9) -> np.ndarray:
    """One-sided motion blur of ``image`` [H,W] or [H,W,C]: the mean of the image sampled at 0 to
    ``length`` px along ``direction`` (x, y), bilinear, edges repeated."""
    from scipy.ndimage import map_coordinates

    h, w = image.shape[:2]
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    chans = image[..., None] if image.ndim == 2 else image
    out = np.zeros(chans.shape)
    for s in np.linspace(0.0, length, samples):
        coords = np.stack([yy + s * direction[1], xx + s * direction[0]])
        for c in range(chans.shape[-1]):
            out[..., c] += map_coordinates(chans[..., c], coords, order=1, mode="nearest")
    out /= samples
    return out[..., 0] if image.ndim == 2 else out


def _reported_focal(capture, level: str, rng: np.random.Generator) -> np.ndarray:
    """Per-view factor [V] of the backbone's focal over the true one: a lag behind the zoom in
    time order, a common error and a per-view one."""
    lv = PHONE_LEVELS[level]
    log_f = np.log(0.5 * (capture.intrinsic[:, 0, 0] + capture.intrinsic[:, 1, 1]))
    prev = np.concatenate([log_f[:1], log_f[:-1]])
    common = lv.focal_common * rng.normal()
    return np.exp(lv.focal_lag * (prev - log_f) + common + lv.focal_view * rng.normal(size=len(log_f)))


def phone_geometry(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """VGGT-like npz arrays (depth, depth_conf [V,h,w], extrinsic [V,3,4], intrinsic [V,3,3];
    float32, pixel centres at +0.5, world = reported view 0, unit scale)."""
    from scipy.ndimage import distance_transform_edt

    lv = PHONE_LEVELS[level]
    rng = _rng(level, seed, 1, capture.views)
    e_gt = np.asarray(capture.extrinsic, dtype=np.float64)
    v = capture.views
    centre = np.asarray(capture.vertices_gt, dtype=np.float64).mean(0)
    cams = np.stack([-x[:, :3].T @ x[:, 3] for x in e_gt])
    factor = _reported_focal(capture, level, rng)
    blur = _motion(capture, level, seed)

    def observe(view: TrueView):
        i, valid = view.index, view.valid
        k_i = scaled_focal(view.intrinsic, float(factor[i]))
        tangent = cams[min(i + 1, v - 1)] - cams[max(i - 1, 0)]
        tangent = tangent / max(float(np.linalg.norm(tangent)), 1e-12) if v > 1 else np.zeros(3)
        c_new = cams[i] + 1e-3 * lv.path_mm * (rng.normal() * tangent + rng.normal(size=3) / 3.0)
        roll = rotation_from_vector(np.array([0.0, 0.0, np.deg2rad(lv.roll_err_deg * rng.normal())]))
        r_new = roll @ view.extrinsic[:, :3]
        e_i = np.concatenate([r_new, (-r_new @ c_new)[:, None]], axis=1)
        med = float(np.median(view.depth[valid])) if valid.any() else 1.0
        dist = float(np.linalg.norm(cams[i] - centre))
        flat = min(lv.flatten * (0.35 / max(dist, 1e-6)) * np.exp(0.25 * rng.normal()), 0.9)
        d_i = np.where(valid, med + (1.0 - flat) * (view.depth - med), 2.0 * med)
        base = 5.0 + 4.0 * rng.random(d_i.shape)
        if i in blur:
            direction, length = blur[i]
            # smeared within the face (off the face: its nearest depth), then rescaled as a whole
            _, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
            smeared = _smear(d_i[iy, ix], direction, length * capture.size / 518.0)
            d_i = np.where(valid, smeared * (1.0 + lv.blur_depth * rng.normal()), d_i)
            base *= 0.6
        d_i, fly = flying_pixels(rng, d_i, valid, lv.flying)
        rim = np.clip(distance_transform_edt(valid) / lv.rim_px, 0.0, 1.0)
        conf_i = np.where(valid, 1.0 + (base - 1.0) * rim, 1.0)
        conf_i[fly] = 1.2
        return d_i, conf_i, k_i, e_i

    depth, conf, intr, extr = observe_views(capture, observe)
    return unit_scene(depth, conf, intr, extr, np.asarray(capture.depth) > 0)


def region_centres(capture) -> np.ndarray:
    """UV centres [8,2] of :data:`REGIONS`, placed from the template's eye and mouth regions."""
    hot, is_mouth = hotspots(capture.uvs, capture.faces, capture.regions)
    eyes, mouth = hot[~is_mouth], hot[is_mouth]
    split = eyes[:, 0] < np.median(eyes[:, 0]) if len(eyes) else np.zeros(0, bool)
    if not len(mouth) or not split.any() or split.all():
        eye_r, eye_l, m = np.array([0.39, 0.40]), np.array([0.62, 0.40]), np.array([0.5, 0.59])
    else:
        eye_r, eye_l, m = eyes[split].mean(0), eyes[~split].mean(0), mouth.mean(0)
    mid = 0.5 * (eye_r + eye_l)
    down, half = m - mid, 0.5 * (eye_l - eye_r)
    return np.array(
        [
            mid - 0.75 * down,
            eye_r,
            eye_l,
            mid + 0.5 * down,
            eye_r + 0.75 * down - 0.3 * half,
            eye_l + 0.75 * down + 0.3 * half,
            m,
            m + 0.55 * down,
        ]
    )


def region_bias(capture, level: str, seed: int, uv: np.ndarray) -> np.ndarray:
    """The view-consistent part of the UV error at true UVs ``uv`` [...,2] (UV units): a soft
    partition of the atlas into :data:`REGIONS`, each with its own shift and linear scale."""
    lv = PHONE_LEVELS[level]
    rng = _rng(level, seed, 3, capture.views)
    per_mm = uv_per_mm(capture)
    c = region_centres(capture)
    k = len(c)
    angle = rng.uniform(0.0, 2.0 * np.pi, k)
    shifts = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    shifts *= lv.uv_region_mm * per_mm * rng.uniform(0.5, 1.3, (k, 1))
    sym = rng.normal(size=(k, 2, 2)) * lv.region_scale
    linear = 0.5 * (sym + np.swapaxes(sym, 1, 2))
    spacing = 0.5 * float(np.linalg.norm(c[2] - c[1]))
    tau = 0.5 * lv.region_edge_mm * per_mm * spacing
    rel = uv[..., None, :] - c  # [...,K,2]
    logits = -np.sum(rel**2, axis=-1) / tau
    weight = np.exp(logits - logits.max(-1, keepdims=True))
    weight /= weight.sum(-1, keepdims=True)
    reach = np.linalg.norm(rel, axis=-1, keepdims=True)
    rel = rel * np.minimum(1.0, 0.15 / np.maximum(reach, 1e-12))  # the scale part bounded far from a centre
    local = shifts + np.einsum("kij,...kj->...ki", linear, rel)
    return np.einsum("...k,...ki->...i", weight, local)


def view_yaw_deg(capture) -> np.ndarray:
    """Each view's yaw [V] (degrees) about the face: the camera centre's angle from the face's
    front towards the direction in which the template's u grows."""
    verts = np.asarray(capture.vertices_gt, dtype=np.float64)
    c = verts.mean(0)
    _, _, vt = np.linalg.svd(verts - c, full_matrices=False)
    front = vt[2] if vt[2] @ (-c) > 0 else -vt[2]
    u = np.asarray(capture.uvs, dtype=np.float64)[:, 0]
    right, *_ = np.linalg.lstsq(verts - c, u - u.mean(), rcond=None)
    right -= (right @ front) * front
    right /= max(float(np.linalg.norm(right)), 1e-12)
    e = np.asarray(capture.extrinsic, dtype=np.float64)
    d = np.stack([-x[:, :3].T @ x[:, 3] for x in e]) - c
    return np.rad2deg(np.arctan2(d @ right, d @ front))


def yaw_bias(capture, level: str, seed: int, uv: np.ndarray, yaw_deg: float) -> np.ndarray:
    """The part of the UV error [...,2] (UV units) that depends on the viewing angle only: a
    shift of ``uv_yaw_mm`` x sin(yaw) / sin(30 deg), growing across the face along u."""
    lv = PHONE_LEVELS[level]
    rng = _rng(level, seed, 5, capture.views)
    per_mm = uv_per_mm(capture)
    tilt = np.deg2rad(rng.normal(0.0, 15.0))
    face_u = np.asarray(capture.uvs, dtype=np.float64)[:, 0]
    u_c, half_u = 0.5 * (face_u.min() + face_u.max()), 0.5 * np.ptp(face_u)
    gain = 1.0 + 0.5 * np.clip((uv[..., 0] - u_c) / max(half_u, 1e-12), -1.0, 1.0)
    amount = lv.uv_yaw_mm * per_mm * np.sin(np.deg2rad(yaw_deg)) / np.sin(np.deg2rad(30.0))
    return amount * gain[..., None] * np.array([np.cos(tilt), np.sin(tilt)])


def phone_uv(capture, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Pixel3DMM-like UV maps [V,hu,wu,2] (float32, [0,1]) and soft masks [V,h,w]."""
    from scipy.ndimage import gaussian_filter

    lv = PHONE_LEVELS[level]
    rng = _rng(level, seed, 2, capture.views)
    v, us, size = capture.views, capture.uv_size, capture.size
    face_uv = np.asarray(capture.uvs, dtype=np.float64)
    lo, hi = face_uv.min(0), face_uv.max(0)
    per_mm = uv_per_mm(capture)
    yaw = view_yaw_deg(capture)
    blur = _motion(capture, level, seed)
    xs = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    uv_out = np.zeros((v, us, us, 2), np.float32)
    masks = np.zeros((v, size, size), np.float32)
    for i in range(v):
        cov, uv_t = face_uv_of_view(capture, i)
        bias = region_bias(capture, level, seed, uv_t) + yaw_bias(capture, level, seed, uv_t, float(yaw[i]))
        noise = gaussian_filter(rng.normal(size=uv_t.shape), (1.5, 1.5, 0.0))
        noise *= lv.uv_noise_mm * per_mm / max(float(noise.std()), 1e-12)
        uv_i = uv_t + bias + noise
        softness = 1.0
        if i in blur:
            direction, length = blur[i]
            uv_i = _smear(uv_i, direction, length * us / 518.0)
            softness += length / 3.0
        scatter_outliers(uv_i, cov, rng, lv.isolated, lo, hi)
        uv_out[i] = np.clip(uv_i, 0.0, 1.0).astype(np.float32)
        # grown towards the side the camera moves to (the background the blur and the turn drag in)
        moving = blur[i][0] if i in blur else np.array([np.sign(yaw[i]) or 1.0, 0.0])
        ramp = np.clip(0.5 + 0.5 * (moving[0] * xs[None, :] + moving[1] * xs[:, None]), 0.0, 1.0)
        grow = lv.mask_px * rng.uniform(0.5, 1.0) * ramp
        masks[i] = soft_mask(silhouette_distance(cov, size) + grow, softness)
    return {"uv": uv_out, "mask": masks}


def write_phone_layout(out_dir: str | Path, capture, level: str, seed: int, shape_scale: float = 1.0) -> Path:
    """Write the capture's ``phone`` observations in the official layout. Returns the folder."""
    info = {
        "family": "phone",
        "generator": GENERATOR,
        "level": level,
        "seed": int(seed),
        "shape_scale": shape_scale,
        "magnitudes": asdict(PHONE_LEVELS[level]),
    }
    images = np.array(capture.images, copy=True)
    for i, (direction, length) in _motion(capture, level, seed).items():
        smeared = _smear(images[i].astype(np.float64), direction, length * capture.size / 518.0)
        images[i] = np.clip(np.rint(smeared), 0, 255).astype(np.uint8)
    blurred = replace(capture, images=images)
    return write_official_layout(
        out_dir, blurred, phone_geometry(capture, level, seed), phone_uv(capture, level, seed), info
    )
