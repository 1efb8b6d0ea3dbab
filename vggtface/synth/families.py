"""Independent observation models for the solver benchmark: what a VGGT-like backbone and a
Pixel3DMM-like UV network report, written in the official VGGTFace input layout.

``vggtface.synth.noise`` (family ``classic``) is the model the defaults were first tuned on;
the family kept out of every choice is ``vggtface.bench.synthetic.HELD_OUT``. The two generators
here were written separately, with other error structures, so that a default chosen on some
families can be reported on one that took no part in the choice. Both
start from the same ground-truth render (``vggtface.synth.capture``: depth, UV, coverage and
shaded images of a person-specific FLAME face) and differ in what goes wrong (the per-view loop:
``vggtface.synth.views``):

``bend`` (a distorted but self-consistent backbone; smooth, view-dependent UV bias)
  - scene: the whole scene bent (quadratic in the face's right/up coordinates, along its
    front) and strained (random symmetric 3 x 3, ``strain`` 1 sigma); each camera is the one
    that best explains the distorted scene (OpenCV PnP on the distorted surface at the true
    pixels, with a focal off by ``focal`` 1 sigma common to all views);
  - per view: depth scaled by (1 + ``view_scale`` N(0,1)) and by a quadratic image-space field
    of peak ``depth_lowfreq``; a rotation residual of ``rot_deg`` about the camera centre (the
    depth map moves with the camera); flying pixels in 1-3 px bands at depth edges;
  - UV: a smooth warp (quadratic in UV, ``uv_warp`` mm RMS, ``uv_common`` of it the same in
    every view), a bias ``window_bias`` times stronger in elliptic windows around the eyes and
    the mouth; few blobs; soft mask with a border shifted by a smooth field of ``mask_shift`` px.

``blobs`` (backbone cameras that disagree with its depth; structured UV outliers)
  - scene: strained only; cameras the true ones with the focal off and rotation residuals of
    ``rot_deg`` and translation residuals that the depth does *not* follow (the per-view
    points are unprojected with the true camera, then reported with the perturbed one);
  - per view: a radial depth error (``depth_lowfreq`` at the image corner) and a per-view
    scale; flying pixels in 1-3 px bands;
  - UV: a warp made of a few Gaussian bumps in UV space (``uv_warp`` mm RMS; ``uv_common`` of
    it shared by all views); ``blobs`` blobs per view, 6-20 px across, whose UVs are shifted by
    2-5 % of the UV range; ``isolated`` of the face pixels with uniformly random face UVs;
    soft mask borders shifted by ``mask_shift`` px.

Lengths in metres before the backbone-like normalisation (world = the reported view 0, scale
so that the mean distance of the surface points from the origin is 1). One UV unit is about
23 cm on the 15 cm wide face, so 1 mm is 0.0043 UV. Everything is deterministic given
(family, level, capture seed).

On disk (:func:`write_layout`): ``mv_image/view_XX.png`` (518 px), ``uv/view_XX_uv.npy``
(512 x 512 x 2 float32 in [0,1]), ``mask/view_XX.npy`` (518 x 518 float32 soft mask),
``vggt_pred.npz`` (depth, depth_conf [V,518,518], extrinsic [V,3,4], intrinsic [V,3,3] with
pixel centres at +0.5: read with ``geometry.pixel_centers=half``), ``truth.npz`` (vertices_gt
[N,3] metres, faces; detail_mm [N], how far the person-specific detail moved each vertex, where
the capture has it) and ``capture.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vggtface.geometry import pixel_centers, rotation_from_vector, unproject_pixels

from .face import hotspots
from .views import TrueView, observe_views, scaled_focal, unit_scene

UV_PER_MM = 1.0 / 230.0
"""UV units per millimetre on the 15 cm wide synthetic face (about)."""


@dataclass(frozen=True)
class FamilyLevel:
    """Magnitudes of one family level (1 sigma or RMS; see the module doc)."""

    strain: float
    bend: float  # peak bend displacement at the face rim, relative to the face half-width
    focal: float
    view_scale: float
    depth_lowfreq: float
    rot_deg: float
    trans_mm: float
    flying: float
    uv_warp: float  # mm RMS
    uv_common: float  # fraction of the warp shared by all views
    window_bias: float
    blobs: int
    blob_shift: tuple[float, float]  # UV units
    isolated: float
    mask_shift: float  # px


FAMILIES: dict[str, dict[str, FamilyLevel]] = {
    "bend": {
        "typical": FamilyLevel(
            strain=0.012,
            bend=0.03,
            focal=0.03,
            view_scale=0.004,
            depth_lowfreq=0.006,
            rot_deg=0.12,
            trans_mm=0.0,
            flying=0.5,
            uv_warp=1.6,
            uv_common=0.5,
            window_bias=2.5,
            blobs=1,
            blob_shift=(0.01, 0.03),
            isolated=0.005,
            mask_shift=1.5,
        ),
        "hard": FamilyLevel(
            strain=0.02,
            bend=0.05,
            focal=0.05,
            view_scale=0.008,
            depth_lowfreq=0.01,
            rot_deg=0.25,
            trans_mm=0.0,
            flying=0.7,
            uv_warp=2.6,
            uv_common=0.5,
            window_bias=3.0,
            blobs=2,
            blob_shift=(0.01, 0.04),
            isolated=0.01,
            mask_shift=3.0,
        ),
    },
    "blobs": {
        "typical": FamilyLevel(
            strain=0.008,
            bend=0.0,
            focal=0.02,
            view_scale=0.003,
            depth_lowfreq=0.005,
            rot_deg=0.2,
            trans_mm=0.4,
            flying=0.4,
            uv_warp=1.2,
            uv_common=0.6,
            window_bias=2.0,
            blobs=4,
            blob_shift=(0.02, 0.05),
            isolated=0.03,
            mask_shift=2.5,
        ),
        "hard": FamilyLevel(
            strain=0.015,
            bend=0.0,
            focal=0.04,
            view_scale=0.006,
            depth_lowfreq=0.01,
            rot_deg=0.35,
            trans_mm=0.8,
            flying=0.6,
            uv_warp=2.0,
            uv_common=0.6,
            window_bias=2.5,
            blobs=6,
            blob_shift=(0.02, 0.06),
            isolated=0.05,
            mask_shift=3.5,
        ),
    },
}


def _rng(family: str, level: str, seed: int, stream: int) -> np.random.Generator:
    tag = [ord(c) for c in f"{family}/{level}"]
    return np.random.default_rng([int(seed), stream, *tag])


def _face_axes(vertices: np.ndarray, extrinsic0: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre [3], axes [3,3] rows right/up/front, half-width) of the GT face in world: the
    principal axes of the vertices, front pointing to camera 0 (world = view 0, so the camera
    centre is the origin)."""
    c = vertices.mean(0)
    _, _, vt = np.linalg.svd(vertices - c, full_matrices=False)
    right, up, front = vt[0], vt[1], vt[2]
    if front @ (-c) < 0:
        front = -front
    up = np.cross(front, right)
    half = float(np.abs((vertices - c) @ right).max())
    return c, np.stack([right, up, front]), half


def _distortion(rng: np.random.Generator, lv: FamilyLevel, centre: np.ndarray, axes: np.ndarray, half: float):
    """x -> c + (I + S)(x - c) + bend(x): S random symmetric (``strain``), bend along the face's
    front, quadratic in its right/up coordinates (``bend`` x half-width at the rim)."""
    sym = rng.normal(size=(3, 3)) * lv.strain
    a = np.eye(3) + (sym + sym.T) / np.sqrt(2.0)
    kr, ku = rng.normal(size=2) * lv.bend * half

    def apply(x: np.ndarray) -> np.ndarray:
        local = (x - centre) @ axes.T / half
        bent = (kr * local[:, 0] ** 2 + ku * local[:, 1] ** 2)[:, None] * axes[2]
        return centre + (x - centre) @ a.T + bent

    return apply


def fit_camera(k: np.ndarray, ext0: np.ndarray, world: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """The camera [3,4] that best explains ``world`` points at ``pixels`` (OpenCV PnP, iterative,
    started at ``ext0``); both in the +0.5 pixel-centre convention of ``k``."""
    import cv2

    rvec, _ = cv2.Rodrigues(ext0[:, :3])
    ok, rvec, tvec = cv2.solvePnP(
        world.astype(np.float64),
        pixels.astype(np.float64),
        k,
        None,
        rvec.copy(),
        ext0[:, 3:].copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        return ext0.copy()
    r, _ = cv2.Rodrigues(rvec)
    return np.concatenate([r, tvec.reshape(3, 1)], axis=1)


def flying_pixels(
    rng: np.random.Generator, depth: np.ndarray, valid: np.ndarray, fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """Flying pixels: in a band of 1-3 px (varying smoothly along the edge) outside and inside
    every surface/background edge, a ``fraction`` of the pixels takes a depth between the near
    and the far side. Returns (depth, bool mask of the flying pixels)."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    out_dist = distance_transform_edt(~valid)
    in_dist = distance_transform_edt(valid)
    width = 1.0 + 2.0 * np.clip(gaussian_filter(rng.random(depth.shape), 12) * 12 - 5.5, 0, 1)
    band = ((out_dist > 0) & (out_dist <= width)) | ((in_dist > 0) & (in_dist <= 0.5 * width))
    fly = band & (rng.random(depth.shape) < fraction)
    near = np.where(valid, depth, 0)
    _, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
    near = near[iy, ix]
    far = 2.0 * float(np.median(depth[valid])) if valid.any() else 1.0
    t = rng.random(depth.shape) ** 2  # mostly near the surface, a few far out
    out = np.where(fly, near + t * (far - near), depth)
    return out, fly


def geometry_observation(capture, family: str, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """VGGT-like npz arrays of a capture: depth, depth_conf [V,h,w], extrinsic [V,3,4],
    intrinsic [V,3,3] (float32; pixel centres at +0.5; world = reported view 0, unit scale)."""
    lv = FAMILIES[family][level]
    rng = _rng(family, level, seed, 1)
    size = capture.size
    e_gt = np.asarray(capture.extrinsic, dtype=np.float64)
    verts = np.asarray(capture.vertices_gt, dtype=np.float64)
    centre, axes, half = _face_axes(verts, e_gt[0])
    distort = _distortion(rng, lv, centre, axes, half)
    focal = 1.0 + lv.focal * rng.normal()
    pix = pixel_centers(size, size)
    yy, xx = np.meshgrid((np.arange(size) + 0.5) / size * 2 - 1, (np.arange(size) + 0.5) / size * 2 - 1, indexing="ij")

    def observe(view: TrueView):
        valid = view.valid
        k_i = scaled_focal(view.intrinsic, focal)
        d_i = view.depth.copy()
        e_i = view.extrinsic.copy()
        if valid.any():
            px = pix[valid]
            world = distort(unproject_pixels(px, view.depth[valid], view.intrinsic, view.extrinsic))
            if family == "bend":
                sub = rng.choice(len(world), size=min(2000, len(world)), replace=False)
                e_i = fit_camera(k_i, view.extrinsic, world[sub], px[sub])
                d_i[valid] = world @ e_i[2, :3] + e_i[2, 3]
            else:  # blobs: the depth of the true camera, a camera the depth does not follow
                d_i[valid] = world @ view.extrinsic[2, :3] + view.extrinsic[2, 3]
        if lv.rot_deg > 0:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            dr = rotation_from_vector(axis * np.deg2rad(lv.rot_deg * rng.normal()))
            centre_i = -e_i[:, :3].T @ e_i[:, 3]
            r_new = dr @ e_i[:, :3]
            e_i = np.concatenate([r_new, (-r_new @ centre_i)[:, None]], axis=1)
        if lv.trans_mm > 0:
            e_i[:, 3] += lv.trans_mm * 1e-3 * rng.normal(size=3)
        if family == "bend":
            qa = rng.normal(size=3)
            field = qa[0] * xx * xx + qa[1] * yy * yy + qa[2] * xx * yy
            field = field / max(np.abs(field).max(), 1e-12)
        else:
            cx, cy = rng.normal(size=2) * 0.3
            field = np.sign(rng.normal()) * ((xx - cx) ** 2 + (yy - cy) ** 2) / 2.0
        d_i = d_i * (1.0 + lv.view_scale * rng.normal()) * (1.0 + lv.depth_lowfreq * field)
        d_i = np.where(valid, d_i, 2.0 * float(np.median(d_i[valid])) if valid.any() else 1.0)
        d_i, fly = flying_pixels(rng, d_i, valid, lv.flying)
        conf_i = np.where(valid, 8.0 + 4.0 * rng.random(d_i.shape), 1.0)
        conf_i[fly] = 1.2
        return d_i, conf_i, k_i, e_i

    depth, conf, intr, extr = observe_views(capture, observe)
    return unit_scene(depth, conf, intr, extr, np.asarray(capture.depth) > 0)


def _window_weight(uv: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """1 inside the union of elliptic windows (centre [K,2], radii [K,2] in UV), smooth edge."""
    w = np.zeros(uv.shape[:-1])
    for c, r in zip(centres, radii):
        d = np.sqrt((((uv - c) / r) ** 2).sum(-1))
        w = np.maximum(w, np.clip(1.5 - d, 0.0, 1.0))
    return w


def _uv_warp(rng: np.random.Generator, family: str, uv: np.ndarray, face: np.ndarray) -> np.ndarray:
    """A smooth displacement [...,2] of UV positions with unit RMS over the ``face`` pixels:
    quadratic (bend) or a sum of Gaussian bumps (blobs)."""
    u = (uv - 0.5) * 2
    if family == "bend":
        basis = np.stack([u[..., 0], u[..., 1], u[..., 0] ** 2, u[..., 1] ** 2, u[..., 0] * u[..., 1]], -1)
        coef = rng.normal(size=(5, 2))
        out = basis @ coef
        return out / np.sqrt(np.mean(out[face] ** 2) + 1e-20)
    out = np.zeros(uv.shape)
    for _ in range(6):
        c = rng.uniform(-0.6, 0.6, 2)
        s = rng.uniform(0.15, 0.35)
        out += rng.normal(size=2) * np.exp(-(((u - c) / s) ** 2).sum(-1, keepdims=True))
    return out / np.sqrt(np.mean(out[face] ** 2) + 1e-20)


def face_uv_of_view(capture, view: int) -> tuple[np.ndarray, np.ndarray]:
    """(coverage bool [hu,wu], UV [hu,wu,2] float64) of one view: the true UV, extended beyond
    the face by its nearest face pixel (what a UV network predicts off the face)."""
    from scipy.ndimage import distance_transform_edt

    cov = np.asarray(capture.coverage[view], bool)
    uv = np.asarray(capture.uv[view], dtype=np.float64)
    if cov.any() and not cov.all():
        _, (iy, ix) = distance_transform_edt(~cov, return_indices=True)
        uv = uv[iy, ix]
    return cov, uv


def silhouette_distance(coverage: np.ndarray, size: int) -> np.ndarray:
    """Signed distance [size,size] (px, > 0 inside) to the face silhouette of a UV-resolution
    coverage map resized to the image resolution."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    m = cv2.resize(coverage.astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR) > 0.5
    return distance_transform_edt(m) - distance_transform_edt(~m)


def disk(shape: tuple[int, int], y: float, x: float, radius: float) -> np.ndarray:
    """Boolean [H,W]: the pixels within ``radius`` (px) of row ``y``, column ``x``."""
    yy, xx = np.ogrid[: shape[0], : shape[1]]
    return (yy - y) ** 2 + (xx - x) ** 2 <= radius * radius


def shift_blobs(uv: np.ndarray, cov: np.ndarray, rng: np.random.Generator, count: int,
                radius: tuple[float, float], shift: tuple[float, float]) -> None:
    """Shift the UVs of ``count`` discs inside ``cov`` (radius uniform in ``radius`` px, a random
    direction, magnitude uniform in ``shift`` UV units), in place: Pixel3DMM's patch outliers."""
    ys, xs = np.nonzero(cov)
    for _ in range(count if len(ys) else 0):
        j = rng.integers(len(ys))
        blob = disk(cov.shape, ys[j], xs[j], rng.uniform(*radius)) & cov
        ang = rng.uniform(0, 2 * np.pi)
        uv[blob] += rng.uniform(*shift) * np.array([np.cos(ang), np.sin(ang)])


def scatter_outliers(uv: np.ndarray, cov: np.ndarray, rng: np.random.Generator, share: float,
                     lo: np.ndarray, hi: np.ndarray) -> None:
    """Replace a ``share`` of the UVs inside ``cov`` by uniform ones in the box [lo, hi], in place."""
    iso = cov & (rng.random(cov.shape) < share)
    uv[iso] = lo + rng.random((int(iso.sum()), 2)) * (hi - lo)


def soft_mask(signed_distance: np.ndarray, softness: float) -> np.ndarray:
    """Face mask in [0,1] (float32) from a signed distance to the silhouette (px, > 0 inside): a
    logistic of ``softness`` px."""
    return (1.0 / (1.0 + np.exp(-signed_distance / softness))).astype(np.float32)


def uv_observation(capture, family: str, level: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Pixel3DMM-like UV maps [V,512,512,2] (float32, [0,1]) and soft masks [V,518,518]."""
    from scipy.ndimage import gaussian_filter

    lv = FAMILIES[family][level]
    rng = _rng(family, level, seed, 2)
    v, us, size = capture.views, capture.uv_size, capture.size
    hot, _ = hotspots(capture.uvs, capture.faces, capture.regions)
    # eye/mouth windows: cluster the hotspot UVs into three windows (two eyes, mouth)
    centres, radii = [], []
    for sel in (hot[:, 0] < 0.5, hot[:, 0] >= 0.5):
        pts = hot[sel & (hot[:, 1] < np.median(hot[:, 1]) + 0.02)]
        if len(pts):
            centres.append(pts.mean(0))
            radii.append(np.maximum(pts.std(0) * 2.5, 0.03))
    low = hot[hot[:, 1] > np.median(hot[:, 1]) + 0.02]
    if len(low):
        centres.append(low.mean(0))
        radii.append(np.maximum(low.std(0) * 2.5, 0.03))
    centres, radii = np.array(centres), np.array(radii)
    uv_out = np.zeros((v, us, us, 2), np.float32)
    masks = np.zeros((v, size, size), np.float32)
    face_uv = np.asarray(capture.uvs)
    lo_uv, hi_uv = face_uv.min(0), face_uv.max(0)
    for i in range(v):
        cov, uv_t = face_uv_of_view(capture, i)
        face = cov if cov.any() else np.ones_like(cov)
        common = _uv_warp(_rng(family, level, seed, 3), family, uv_t, face)  # same coefficients in every view
        own = _uv_warp(rng, family, uv_t, face)
        win = 1.0 + (lv.window_bias - 1.0) * _window_weight(uv_t, centres, radii)[..., None]
        warp = (np.sqrt(lv.uv_common) * common + np.sqrt(1 - lv.uv_common) * own) * win
        uv_i = uv_t + lv.uv_warp * UV_PER_MM * warp
        uv_i += 0.3 * UV_PER_MM * gaussian_filter(rng.normal(size=uv_i.shape), (1, 1, 0))
        # structured outliers: blobs whose UVs are shifted
        shift_blobs(uv_i, cov, rng, lv.blobs, (3, 10), lv.blob_shift)
        scatter_outliers(uv_i, cov, rng, lv.isolated, lo_uv, hi_uv)
        uv_out[i] = np.clip(uv_i, 0.0, 1.0).astype(np.float32)
        # soft mask at the image resolution: the silhouette moved by a smooth field
        sd = silhouette_distance(cov, size)
        shift = gaussian_filter(rng.normal(size=(size, size)), 25)
        shift = lv.mask_shift * shift / max(float(shift.std()), 1e-12)
        masks[i] = soft_mask(sd + shift, 0.8)
    return {"uv": uv_out, "mask": masks}


def write_official_layout(out_dir: str | Path, capture, geometry: dict, observation: dict, info: dict) -> Path:
    """Write a capture's backbone arrays (``geometry``: the npz), UV maps and masks
    (``observation``), its images, its ground truth and ``info`` in the official layout (see
    the module doc). Returns the folder."""
    from PIL import Image

    out = Path(out_dir)
    for sub in ("mv_image", "uv", "mask"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for i in range(capture.views):
        stem = f"view_{i:02d}"
        Image.fromarray(capture.images[i]).save(out / "mv_image" / f"{stem}.png", compress_level=1)
        np.save(out / "uv" / f"{stem}_uv.npy", observation["uv"][i])
        np.save(out / "mask" / f"{stem}.npy", observation["mask"][i])
    np.savez(out / "vggt_pred.npz", **geometry)
    truth = {"vertices_gt": np.asarray(capture.vertices_gt), "faces": np.asarray(capture.faces)}
    if capture.detail is not None:
        truth["detail_mm"] = 1000.0 * np.asarray(capture.detail)
    np.savez(out / "truth.npz", **truth)
    (out / "capture.json").write_text(
        json.dumps({**info, "views": capture.views, "pixel_centers": "half"}, indent=2) + "\n"
    )
    return out


def write_layout(out_dir: str | Path, capture, family: str, level: str, seed: int, shape_scale: float = 1.0) -> Path:
    """Write the capture's observations of ``family``/``level`` in the official layout (see the
    module doc). Returns the folder."""
    info = {
        "family": family,
        "level": level,
        "seed": int(seed),
        "shape_scale": shape_scale,
        "magnitudes": asdict(FAMILIES[family][level]),
    }
    return write_official_layout(
        out_dir,
        capture,
        geometry_observation(capture, family, level, seed),
        uv_observation(capture, family, level, seed),
        info,
    )
