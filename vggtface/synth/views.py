"""The per-view loop every backbone-like observation model shares (``classic`` in noise.py,
``bend``/``blobs`` in families.py, ``drift`` in drift.py).

A model sees one view at a time, in view order, as its ground truth (:class:`TrueView`: camera
depth in metres, OpenCV camera-from-world, +0.5 pixel centres) and returns what its backbone
reports for it; :func:`observe_views` collects the views. :func:`unit_scene` then expresses a
reported scene the way VGGT does: world = reported view 0, lengths scaled so that the surface
points lie at a mean distance 1 from the origin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from vggtface.geometry import pixel_centers, unproject_pixels

from .cameras import rebase


@dataclass(frozen=True)
class TrueView:
    """One view of a capture: index, depth f8 [h,w] (camera z, metres; 0 off the surface), valid
    bool [h,w] (the surface), intrinsic f8 [3,3], extrinsic f8 [3,4]. Read only: copy to change."""

    index: int
    depth: np.ndarray
    valid: np.ndarray
    intrinsic: np.ndarray
    extrinsic: np.ndarray


ViewModel = Callable[[TrueView], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
"""A view's observation: (depth [h,w], depth_conf [h,w], intrinsic [3,3], extrinsic [3,4])."""


def observe_views(capture, model: ViewModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``model`` applied to every view of ``capture`` in order: (depth [V,h,w], depth_conf
    [V,h,w], intrinsic [V,3,3], extrinsic [V,3,4]), float64."""
    gt_depth = np.asarray(capture.depth, dtype=np.float64)
    k_gt = np.asarray(capture.intrinsic, dtype=np.float64)
    e_gt = np.asarray(capture.extrinsic, dtype=np.float64)
    v, size = capture.views, capture.size
    depth = np.zeros((v, size, size))
    conf = np.ones((v, size, size))
    intr = k_gt.copy()
    extr = e_gt.copy()
    for i in range(v):
        depth[i], conf[i], intr[i], extr[i] = model(TrueView(i, gt_depth[i], gt_depth[i] > 0, k_gt[i], e_gt[i]))
    return depth, conf, intr, extr


def scaled_focal(intrinsic: np.ndarray, factor: float) -> np.ndarray:
    """A copy of K [3,3] with both focal lengths times ``factor`` (principal point kept)."""
    k = np.array(intrinsic, dtype=np.float64)
    k[0, 0] *= factor
    k[1, 1] *= factor
    return k


def unit_scene(
    depth: np.ndarray, conf: np.ndarray, intr: np.ndarray, extr: np.ndarray, surface: np.ndarray
) -> dict[str, np.ndarray]:
    """The reported scene in view 0's frame, scaled so that the points of ``surface`` (bool
    [V,h,w]) unprojected from ``depth`` lie at a mean distance 1 from the origin: float32 depth,
    depth_conf [V,h,w], extrinsic [V,3,4], intrinsic [V,3,3] (as a VGGT-like npz)."""
    extr, _ = rebase(extr, np.zeros((1, 3)))
    size = depth.shape[-1]
    pix = pixel_centers(size, size)
    norms = [
        np.linalg.norm(unproject_pixels(pix[surface[i]], depth[i][surface[i]], intr[i], extr[i]), axis=1)
        for i in range(len(depth))
        if surface[i].any()
    ]
    scale = 1.0 / float(np.concatenate(norms).mean()) if norms else 1.0
    extr[:, :, 3] *= scale
    depth = depth * scale
    return {
        "depth": depth.astype(np.float32),
        "depth_conf": conf.astype(np.float32),
        "extrinsic": extr.astype(np.float32),
        "intrinsic": intr.astype(np.float32),
    }
