"""Camera and point geometry in the project's conventions (numpy, float64 inside).

Conventions:
- Pixels: x right, y down; the centre of pixel (col, row) is at (col + 0.5, row + 0.5), as
  in COLMAP. An image of width W spans x in [0, W].
- Cameras: OpenCV camera-from-world ``[R|t]`` (3x4): ``x_cam = R @ x_world + t``; the camera
  looks down +z, with +x right and +y down. ``K`` maps camera coordinates to pixels.
- World: the frame of view 0 (its extrinsic is ``[I|0]``) unless stated otherwise.
"""

from __future__ import annotations

import numpy as np


def pixel_centers(height: int, width: int) -> np.ndarray:
    """Pixel-centre coordinates [h,w,2] (x, y) with centres at +0.5, float64."""
    ys, xs = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return np.stack([xs, ys], axis=-1)


def to_camera(points: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points [...,3] into one camera's frame with extrinsic [3,4]."""
    e = np.asarray(extrinsic, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ e[:, :3].T + e[:, 3]


def project(points: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points [...,3] with one camera: (pixels [...,2], depth [...]).

    Depth is the camera-frame z; pixels of points with z <= 0 are not meaningful.
    """
    cam = to_camera(points, extrinsic)
    z = cam[..., 2]
    safe = np.where(np.abs(z) < 1e-12, 1e-12, z)
    k = np.asarray(intrinsic, dtype=np.float64)
    uv = cam[..., :2] / safe[..., None]
    px = uv @ k[:2, :2].T + k[:2, 2]
    return px, z


def project_views(points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project points [N,3] into every view: (pixels [V,N,2], depth [V,N]); batched matmuls."""
    p = np.asarray(points, dtype=np.float64)
    e = np.asarray(extrinsics, dtype=np.float64)
    k = np.asarray(intrinsics, dtype=np.float64)
    cam = np.matmul(p[None], np.transpose(e[:, :, :3], (0, 2, 1))) + e[:, None, :, 3]
    z = cam[..., 2]
    safe = np.where(np.abs(z) < 1e-12, 1e-12, z)
    uv = cam[..., :2] / safe[..., None]
    px = np.matmul(uv, np.transpose(k[:, :2, :2], (0, 2, 1))) + k[:, None, :2, 2]
    return px, z


def squared_reprojection_errors(
    points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, tracks: np.ndarray
) -> np.ndarray:
    """||pi_i(p_j) - q_ij||^2 [V,N] (px^2) of points [N,3] projected into every view against tracks
    [V,N,2] (px); +inf where a point is behind the camera."""
    px, z = project_views(points, intrinsics, extrinsics)
    s = np.sum((px - tracks) ** 2, axis=-1)
    return np.where(z > 0, s, np.inf)


def reprojection_errors(
    points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, tracks: np.ndarray
) -> np.ndarray:
    """||pi_i(p_j) - q_ij|| [V,N] (px): the square root of :func:`squared_reprojection_errors`."""
    return np.sqrt(squared_reprojection_errors(points, intrinsics, extrinsics, tracks))


def unproject_pixels(pixels: np.ndarray, depth: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points [...,3] of pixel positions [...,2] (+0.5 centres) at camera depth z [...]."""
    k = np.asarray(intrinsic, dtype=np.float64)
    kinv = np.linalg.inv(k)
    ones = np.ones(pixels.shape[:-1] + (1,))
    rays = np.concatenate([np.asarray(pixels, dtype=np.float64), ones], axis=-1) @ kinv.T
    cam = rays * np.asarray(depth, dtype=np.float64)[..., None]
    e = np.asarray(extrinsic, dtype=np.float64)
    r, t = e[:, :3], e[:, 3]
    return (cam - t) @ r  # R^T (x_cam - t)


def unproject_depth(depth: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points [h,w,3] (float32) of a depth map [h,w] at pixel centres (+0.5).

    ``intrinsic`` must follow the same +0.5 convention (principal point of a centred camera
    at (w/2, h/2)).
    """
    h, w = depth.shape
    return unproject_pixels(pixel_centers(h, w), depth, intrinsic, extrinsic).astype(np.float32)


def _camera_to_world(x_n: np.ndarray, y_n: np.ndarray, z: np.ndarray, e: np.ndarray, out: np.ndarray) -> None:
    """out[..., c] = (R^T (z [x_n, y_n, 1] - t))_c in float64, stored in ``out``'s dtype.

    The one kernel of :func:`unproject_depths` and :class:`DepthPointMap`: both apply the
    same operations in the same order to each pixel, so a point read through either is
    bit-identical (the store checks recomputed point maps by checksum)."""
    cam = (x_n * z - e[0, 3], y_n * z - e[1, 3], z - e[2, 3])
    r = e[:, :3]
    for c in range(3):  # row c of R^T applied to (camera point - t)
        out[..., c] = r[0, c] * cam[0] + r[1, c] * cam[1] + r[2, c] * cam[2]


def unproject_depths(depths: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> np.ndarray:
    """World point maps [V,h,w,3] (float32) of depth maps [V,h,w] (camera z), +0.5 pixel centres.

    X = R^T (z K^-1 [u, v, 1] - t), computed in float64 one view at a time (temporaries of one
    view); ``intrinsics`` [V,3,3] may have skew.
    """
    d = np.asarray(depths)
    k = np.asarray(intrinsics, dtype=np.float64)
    e = np.asarray(extrinsics, dtype=np.float64)
    views, h, w = d.shape
    u = np.arange(w, dtype=np.float64) + 0.5
    v = np.arange(h, dtype=np.float64) + 0.5
    out = np.empty((views, h, w, 3), np.float32)
    for i in range(views):
        y_n = ((v - k[i, 1, 2]) / k[i, 1, 1])[:, None]
        x_n = (u[None, :] - k[i, 0, 2] - k[i, 0, 1] * y_n) / k[i, 0, 0]
        _camera_to_world(x_n, y_n, d[i].astype(np.float64), e[i], out[i])
    return out


class DepthPointMap:
    """The point maps of :func:`unproject_depths`, unprojected only at the pixels read.

    ``at(view, flat)`` gives the float32 world points [M,3] of flat pixel indices (row-major
    over h x w), bit-identical to ``unproject_depths(...)[view].reshape(-1, 3)[flat]``: a
    stage that needs a few pixels per view (the tracks' neighbours) skips the full maps.
    """

    def __init__(self, depths: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray):
        self.depths = np.asarray(depths)
        self.intrinsics = np.asarray(intrinsics, dtype=np.float64)
        self.extrinsics = np.asarray(extrinsics, dtype=np.float64)
        self.shape = (*self.depths.shape, 3)

    def at(self, view: int, flat: np.ndarray) -> np.ndarray:
        w = self.depths.shape[2]
        k = self.intrinsics[view]
        flat = np.asarray(flat, dtype=np.int64)
        u = (flat % w).astype(np.float64) + 0.5
        v = (flat // w).astype(np.float64) + 0.5
        y_n = (v - k[1, 2]) / k[1, 1]
        x_n = (u - k[0, 2] - k[0, 1] * y_n) / k[0, 0]
        out = np.empty(flat.shape + (3,), np.float32)
        _camera_to_world(x_n, y_n, self.depths[view].reshape(-1)[flat].astype(np.float64), self.extrinsics[view], out)
        return out


def camera_centers(extrinsics: np.ndarray) -> np.ndarray:
    """World positions [V,3] of the camera centres (-R^T t)."""
    e = np.asarray(extrinsics, dtype=np.float64)
    return -np.einsum("vji,vj->vi", e[:, :, :3], e[:, :, 3])


def half_edges(faces: np.ndarray) -> np.ndarray:
    """The faces' directed edges [3F,2] int64, (a, b), (b, c), (c, a) of every face in turn (each
    interior edge twice, once each way; a boundary edge once)."""
    f = np.asarray(faces, dtype=np.int64)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def k_ring(faces: np.ndarray, seeds: np.ndarray, rings: int, n_vertices: int) -> np.ndarray:
    """Sorted vertex indices [int32] within ``rings`` edges of ``seeds`` (rings=0: the seeds)."""
    e = half_edges(faces)
    member = np.zeros(n_vertices, dtype=bool)
    member[np.asarray(seeds, dtype=np.int64)] = True
    for _ in range(max(0, rings)):
        grow = member.copy()
        grow[e[member[e[:, 0]], 1]] = True
        grow[e[member[e[:, 1]], 0]] = True
        member = grow
    return np.nonzero(member)[0].astype(np.int32)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals [N,3] (float64) of a triangle mesh, oriented by the
    faces' winding (counter-clockwise seen from the side the normal points to)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], cr)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)


def umeyama(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None, scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising sum w ||s R source + t - target||^2 (Umeyama 1991).

    source, target: [N,3]; returns s (float), R [3,3] (det +1), t [3].
    """
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mx, my = w @ x, w @ y
    xc, yc = x - mx, y - my
    cov = (yc * w[:, None]).T @ xc
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    r = u @ sign @ vt
    var_x = float(w @ np.sum(xc**2, axis=1))
    s = float(np.trace(np.diag(d) @ sign) / var_x) if scale and var_x > 0 else 1.0
    t = my - s * r @ mx
    return s, r, t


def apply_similarity(points: np.ndarray, s: float, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """s R p + t for points [...,3]."""
    return s * np.asarray(points, dtype=np.float64) @ np.asarray(r).T + np.asarray(t)


def fill_from_template(points: np.ndarray, known: np.ndarray, template_vertices: np.ndarray) -> np.ndarray:
    """Rows of ``points`` [N,3] where ``known`` is False replaced by the template [N,3]
    similarity-aligned (Umeyama) to the known rows; needs at least 3 known rows."""
    out = np.asarray(points, np.float64).copy()
    known = np.asarray(known, bool)
    if known.all():
        return out
    if known.sum() < 3:
        raise ValueError("at least 3 known points are needed to align the template")
    s, r, t = umeyama(template_vertices[known], out[known])
    out[~known] = apply_similarity(np.asarray(template_vertices)[~known], s, r, t)
    return out


def rotation_to_quaternion_xyzw(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix [3,3] (Eigen / pycolmap order)."""
    m = np.asarray(r, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [...,3,3] of vectors [...,3]: skew(a) @ b == cross(a, b)."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrices [...,3,3] of rotation vectors [...,3] (axis times angle in radians,
    Rodrigues); below 1e-12 rad the second-order series I + [w]x + [w]x^2 / 2."""
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = skew(w)
    small = th < 1e-12
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1.0 - np.cos(ths)) / (ths * ths))
    return np.eye(3) + a * k + b * (k @ k)


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, -1.0, 0.0])) -> np.ndarray:
    """OpenCV camera-from-world [3,4] of a camera at ``center`` looking at ``target``.

    ``up`` is the world direction that should appear up in the image (image y points down,
    so the camera's -y axis is aligned with it as far as possible).
    """
    c = np.asarray(center, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, dtype=np.float64), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    return np.concatenate([r, (-r @ c)[:, None]], axis=1)
