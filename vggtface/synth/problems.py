"""Small self-made solve problems with a known answer (the solver tests, ``vggtface bench synthetic --quick``).

A face-like height field (metres, about 15 cm wide), cameras from ``look_at`` around it,
tracks = exact projections (+0.5 pixel-centre convention) plus optional noise and outliers,
and a perturbed start (cameras, focal, points). World = view 0's camera frame. The problem is
plain arrays named as the solve plugins' ``SolveProblem`` fields: ``SolveProblem(**case.arrays)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vggtface.geometry import apply_similarity, look_at, project_views, rotation_from_vector, umeyama


@dataclass
class SyntheticCase:
    """A generated problem and its ground truth (same world frame as the problem).

    arrays: tracks [V,N,2] px, visible bool [V,N], points [N,3] (the start), seen bool [N],
    extrinsic [V,3,4], intrinsic [V,3,3], faces [F,3], template [N,3], image_size (w, h)."""

    arrays: dict[str, Any]
    true_points: np.ndarray  # [N,3]
    true_extrinsic: np.ndarray  # [V,3,4]
    true_intrinsic: np.ndarray  # [V,3,3]
    outliers: np.ndarray  # bool [V,N], tracks replaced by garbage


def face_surface(rows: int = 24, cols: int = 20, width: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """A face-like open surface: vertices [N,3] (metres, facing -z) and faces [F,3] (Delaunay)."""
    from scipy.spatial import Delaunay

    height = width * 1.3
    gx, gy = np.meshgrid(np.linspace(-1, 1, cols), np.linspace(-1, 1, rows))
    gx = gx + 0.35 / cols * np.sin(7.0 * gy)  # irregular rows, not a perfect grid
    inside = gx**2 + gy**2 <= 1.0 + 1e-9
    x, y = gx[inside], gy[inside]
    r2 = np.clip(x**2 + y**2, 0, 1)
    bulge = 0.45 * width * np.sqrt(1.0 - 0.8 * r2)
    nose = 0.12 * width * np.exp(-((x / 0.18) ** 2 + ((y + 0.05) / 0.35) ** 2))
    brows = 0.03 * width * np.exp(-(((np.abs(x) - 0.35) / 0.2) ** 2 + ((y + 0.35) / 0.1) ** 2))
    z = -(bulge + nose + brows)
    verts = np.stack([x * width / 2, y * height / 2, z], axis=1)
    faces = Delaunay(np.stack([x, y], axis=1)).simplices.astype(np.int32)
    return verts, faces


def make_case(
    views: int = 16,
    rows: int = 24,
    cols: int = 20,
    size: int = 518,
    noise_px: float = 0.0,
    outlier_fraction: float = 0.0,
    start_rot_deg: float = 0.2,
    start_trans: float = 0.002,
    start_focal: float = 0.03,
    start_points: float = 0.002,
    few_views: int = 6,
    seed: int = 0,
) -> SyntheticCase:
    """Generate a problem: V cameras (yaw about +-70 deg, pitch, 0.5-0.9 m) around a face surface.

    ``few_views`` vertices are left with at most one visible track (to exercise the Laplacian).
    Lengths in metres, pixels at ``size`` x ``size`` with +0.5 centres.
    """
    rng = np.random.default_rng(seed)
    obj, faces = face_surface(rows, cols)
    n = len(obj)
    yaw = np.linspace(-70, 70, views) * np.pi / 180
    yaw = np.roll(yaw, -(views // 2))  # view 0 frontal
    pitch = rng.uniform(-20, 20, views) * np.pi / 180
    pitch[0] = 0.0
    dist = rng.uniform(0.5, 0.9, views)
    centre = np.array([0.0, 0.0, -0.03])
    focal = 1.5 * size
    k = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
    ext_obj = []
    for i in range(views):
        d = np.array([np.sin(yaw[i]) * np.cos(pitch[i]), np.sin(pitch[i]), -np.cos(yaw[i]) * np.cos(pitch[i])])
        ext_obj.append(look_at(centre + dist[i] * d, centre))
    ext_obj = np.stack(ext_obj)
    # world = view 0's camera frame
    r0, t0 = ext_obj[0, :, :3], ext_obj[0, :, 3]
    pts = obj @ r0.T + t0
    ext = np.empty_like(ext_obj)
    for i in range(views):
        r, t = ext_obj[i, :, :3], ext_obj[i, :, 3]
        ext[i, :, :3] = r @ r0.T
        ext[i, :, 3] = t - r @ r0.T @ t0
    intr = np.repeat(k[None], views, axis=0)
    # per-vertex normals of the object surface (pointing towards -z, the face's front)
    normals = np.zeros_like(obj)
    tri = obj[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn *= np.sign(-fn[:, 2:3] + 1e-30)  # orient towards -z
    for c in range(3):
        np.add.at(normals, faces[:, c], fn)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals_w = normals @ r0.T
    centres = -np.einsum("vji,vj->vi", ext[:, :, :3], ext[:, :, 3])
    to_cam = centres[:, None, :] - pts[None]
    facing = np.einsum("vnk,nk->vn", to_cam, normals_w) / np.linalg.norm(to_cam, axis=-1)
    px, z = project_views(pts, intr, ext)
    inside = (px > 0).all(-1) & (px < size).all(-1) & (z > 0)
    visible = (facing > 0.2) & inside & (rng.random((views, n)) > 0.1)
    # a few vertices seen by at most one view
    few = rng.choice(n, size=min(few_views, n), replace=False)
    for j in few:
        keep = rng.random() < 0.5
        views_j = np.flatnonzero(visible[:, j])
        visible[:, j] = False
        if keep and len(views_j):
            visible[rng.choice(views_j), j] = True
    tracks = px + rng.normal(0, noise_px, px.shape) if noise_px > 0 else px.copy()
    outliers = visible & (rng.random((views, n)) < outlier_fraction)
    offsets = rng.normal(0, 1, px.shape)
    offsets *= rng.uniform(20, 60, (views, n, 1)) / np.linalg.norm(offsets, axis=-1, keepdims=True)
    tracks = np.where(outliers[..., None], tracks + offsets, tracks)
    # perturbed start: view 0 exact (world = view 0), others perturbed
    ext0 = ext.copy()
    for i in range(1, views):
        axis = rng.normal(size=3)
        dr = rotation_from_vector(axis / np.linalg.norm(axis) * np.deg2rad(start_rot_deg) * rng.normal())
        ext0[i, :, :3] = dr @ ext[i, :, :3]
        ext0[i, :, 3] = dr @ ext[i, :, 3] + rng.normal(0, start_trans, 3)
    intr0 = intr.copy()
    intr0[:, 0, 0] *= 1 + start_focal * rng.normal(size=views)
    intr0[:, 1, 1] = intr0[:, 0, 0]
    smooth = np.sin(pts @ rng.normal(size=(3, 3)) * 20.0)
    pts0 = pts + start_points * smooth + 0.2 * start_points * rng.normal(size=pts.shape)
    seen = visible.any(0)
    template = obj + 0.004 * np.sin(obj @ rng.normal(size=(3, 3)) * 15.0)  # another person's shape, object frame
    arrays = {
        "tracks": tracks,
        "visible": visible,
        "points": pts0,
        "seen": seen,
        "extrinsic": ext0,
        "intrinsic": intr0,
        "faces": faces,
        "template": template,
        "image_size": (size, size),
    }
    return SyntheticCase(arrays, pts, ext, intr, outliers)


def aligned_error_mm(points: np.ndarray, truth: np.ndarray, fit: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex error [N] in mm after a similarity alignment (fitted on ``fit`` vertices)."""
    m = np.ones(len(points), bool) if fit is None else fit
    s, r, t = umeyama(points[m], truth[m])
    return np.linalg.norm(apply_similarity(points, s, r, t) - truth, axis=1) * 1000.0
