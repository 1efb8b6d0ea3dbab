"""The silhouette term: no vertex projects far outside the face mask of any view but its worst.

The uv stage's face mask of view i, resampled to the geometry resolution h x w, cut at 0.5 and
closed by a disc of radius ``CLOSING`` px, gives its outline distance D_i(u): the distance (px,
pixel centres at +0.5) from pixel u to the nearest pixel that is face or enclosed by the face, 0
there. The eye and mouth holes count as inside, and the closing seals the thin gaps that would
join a hole to the background (the arms of glasses, which a face parser leaves out with the
lenses). A vertex p_j that projects to u_ij = pi_i(p_j) in front of camera i lies

    h_ij = max(0, D_i(u_ij) - m)        (px, m = ``margin``)

outside the face, beyond what the mask's own error may explain. The term is

    E_o = 1/2 w sum_j sum_{i != worst_j} h_ij^2

with worst_j the view of vertex j's largest h_ij left out, so that a mask that cuts into the face
in one view (a hand, a strand of hair, a poor parse) does not pull the mesh in. D_i is bilinear
between pixel centres; the Gauss-Newton row of h_ij is grad D_i(u_ij)^T d pi_i / d p_j. Every
vertex of the template is a point of the face, seen or hidden, so the term holds for all of them
in every view they project into; it places the rim that no track reaches.
"""

from __future__ import annotations

import numpy as np

from .surface import bilinear_cell

THRESHOLD = 0.5
"""Mask values above this are face."""
CLOSING = 12
"""Radius (px at the geometry resolution) of the disc the face mask is closed by before its holes are filled."""


def outline_distance(masks: np.ndarray, height: int, width: int) -> np.ndarray:
    """Outline distance [V,h,w] float32 (px, module doc) of face masks [V,hu,wu] in [0,1],
    resampled bilinearly (half-pixel centres) to h x w first, then closed and their holes filled;
    0 everywhere in a view whose mask has no face pixel."""
    import cv2

    out = np.zeros((len(masks), height, width), np.float32)
    for i, mask in enumerate(np.asarray(masks, dtype=np.float32)):
        if mask.shape != (height, width):
            mask = cv2.resize(mask, (width, height), interpolation=cv2.INTER_LINEAR)
        face = (mask > THRESHOLD).astype(np.uint8)
        if not face.any():  # no face found in this view: no evidence, no cost
            continue
        r = CLOSING
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        face = cv2.morphologyEx(np.pad(face, r + 1), cv2.MORPH_CLOSE, disc)[r + 1 : -r - 1, r + 1 : -r - 1]
        # the background reachable from the image border; what it does not reach is face or a hole in it
        padded = np.pad(1 - face, 1, constant_values=1)
        fill = np.zeros((height + 4, width + 4), np.uint8)
        cv2.floodFill(padded, fill, (0, 0), 2)
        outside = (padded[1:-1, 1:-1] == 2).astype(np.uint8)
        out[i] = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return out


def _bilinear(maps: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values [V,N] and gradients [V,N,2] (per px) of maps [V,h,w] at pixels px [V,N,2] (centres at
    +0.5; clamped to the image)."""
    v, n = px.shape[:2]
    view = np.repeat(np.arange(v), n)
    d00, d01, d10, d11, fx, fy = bilinear_cell(maps, view, px.reshape(-1, 2))
    value = (d00 * (1 - fx) + d01 * fx) * (1 - fy) + (d10 * (1 - fx) + d11 * fx) * fy
    grad = np.stack([(d01 - d00) * (1 - fy) + (d11 - d10) * fy, (d10 - d00) * (1 - fx) + (d11 - d01) * fx], axis=-1)
    return value.reshape(v, n), grad.reshape(v, n, 2)


def silhouette_term(
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    distance: np.ndarray,
    margin: float,
    weight: float,
    jacobians: bool = True,
) -> tuple[float, np.ndarray | None, np.ndarray | None, int]:
    """(E_o, its Gauss-Newton blocks [N,3,3], gradient [N,3], the number of (view, vertex) pairs
    counted with h_ij > 0) of points [N,3] (module doc); ``distance`` [V,h,w] from
    :func:`outline_distance`, cameras OpenCV camera-from-world, pixels at h x w."""
    rot = extrinsic[:, :, :3]
    cam = np.matmul(points[None], np.transpose(rot, (0, 2, 1))) + extrinsic[:, None, :, 3]  # [V,N,3]
    front = cam[..., 2] > 1e-12
    z = np.where(front, cam[..., 2], 1.0)
    xy = cam[..., :2] / z[..., None]
    px = intrinsic[:, None, :2, :2] @ xy[..., None]
    px = px[..., 0] + intrinsic[:, None, :2, 2]
    value, grad_px = _bilinear(distance, px)
    excess = np.where(front, np.maximum(value - margin, 0.0), 0.0)
    if len(excess) > 1:  # each vertex's worst view is left out
        np.put_along_axis(excess, np.argmax(excess, axis=0)[None], 0.0, axis=0)
    counted = excess > 0
    cost = 0.5 * weight * float(np.sum(excess * excess))
    if not jacobians:
        return cost, None, None, int(counted.sum())
    n = len(points)
    blocks = np.zeros((n, 3, 3))
    grad = np.zeros((n, 3))
    view, vertex = np.nonzero(counted)
    if len(view):
        zz = z[view, vertex]
        k = intrinsic[view, :2, :2]
        # d px / d cam = K2 [1/z, 0, -x/z; 0, 1/z, -y/z], then d cam / d p = R
        d_xy = np.zeros((len(view), 2, 3))
        d_xy[:, 0, 0] = d_xy[:, 1, 1] = 1.0 / zz
        d_xy[:, :, 2] = -xy[view, vertex] / zz[:, None]
        jac = np.einsum("ma,mab,mbc,mcd->md", grad_px[view, vertex], k, d_xy, rot[view])  # [M,3]
        h = excess[view, vertex]
        np.add.at(blocks, vertex, weight * jac[:, :, None] * jac[:, None, :])
        np.add.at(grad, vertex, (weight * h)[:, None] * jac)
    return cost, blocks, grad, int(counted.sum())
