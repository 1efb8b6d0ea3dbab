"""Cameras (and optionally points with their observations) as a COLMAP text model, via pycolmap.

Conventions match COLMAP already: OpenCV camera-from-world [R|t] and pixel centres at +0.5,
so extrinsics and intrinsics are written unchanged. Written with the pycolmap 4.x API
(cameras with trivial rigs, images with trivial frames); the text files are rigs.txt,
cameras.txt, frames.txt, images.txt and points3D.txt.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np


def camera_params(k: np.ndarray, rel_tol: float = 1e-6) -> tuple[str, list[float]]:
    """COLMAP model name and params of an intrinsic [3,3]: SIMPLE_PINHOLE (f, cx, cy) when
    fx == fy, else PINHOLE (fx, fy, cx, cy)."""
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    if abs(fx - fy) <= rel_tol * max(abs(fx), abs(fy)):
        return "SIMPLE_PINHOLE", [0.5 * (fx + fy), cx, cy]
    return "PINHOLE", [fx, fy, cx, cy]


def colmap_text_model(
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    image_size: tuple[int, int],
    *,
    points: np.ndarray | None = None,
    observed: np.ndarray | None = None,
    names: list[str] | None = None,
) -> dict[str, bytes]:
    """File name -> bytes of a COLMAP text model.

    extrinsic [V,3,4] camera-from-world, intrinsic [V,3,3] (pixels, +0.5 centres), image_size
    (width, height). ``points`` [M,3] become points3D; ``observed`` bool [V,M] adds, for each
    true entry, a 2D point at the projection of the point in that image and a track element.
    Image names default to ``view_000.jpg``...
    """
    import pycolmap

    ext = np.asarray(extrinsic, dtype=np.float64)
    ks = np.asarray(intrinsic, dtype=np.float64)
    nv = len(ext)
    w, h = int(image_size[0]), int(image_size[1])
    names = names or [f"view_{i:03d}.jpg" for i in range(nv)]
    rec = pycolmap.Reconstruction()
    pts = None if points is None else np.asarray(points, dtype=np.float64)
    obs = None
    if pts is not None and observed is not None:
        obs = np.asarray(observed, dtype=bool)
    point2d_index = None
    if obs is not None:
        point2d_index = np.cumsum(obs, axis=1) - 1  # [V,M]: index of the 2D point in its image
    for i in range(nv):
        model, params = camera_params(ks[i])
        cam = pycolmap.Camera(model=model, width=w, height=h, params=params, camera_id=i + 1)
        rec.add_camera_with_trivial_rig(cam)
        if obs is not None:
            cam_pts = pts[obs[i]] @ ext[i, :, :3].T + ext[i, :, 3]
            uv = cam_pts[:, :2] / cam_pts[:, 2:3] @ ks[i, :2, :2].T + ks[i, :2, 2]
        else:
            uv = np.zeros((0, 2))
        image = pycolmap.Image(name=names[i], keypoints=uv, camera_id=i + 1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(ext[i]))
    if pts is not None:
        m = len(pts)
        if obs is not None:
            vert, view = np.nonzero(obs.T)  # observations grouped by point
            starts = np.searchsorted(vert, np.arange(m + 1)).tolist()
            image_ids = (view + 1).tolist()
            point2d = point2d_index[view, vert].tolist()
        else:
            starts = [0] * (m + 1)
        for j in range(m):
            track = pycolmap.Track()
            for k in range(starts[j], starts[j + 1]):
                track.add_element(image_ids[k], point2d[k])
            rec.add_point3D(pts[j], track)
    with tempfile.TemporaryDirectory(prefix="vggtface-colmap-") as tmp:
        rec.write_text(tmp)
        out = {}
        for name in sorted(os.listdir(tmp)):
            with open(os.path.join(tmp, name), "rb") as fh:
                out[name] = fh.read()
    return out
