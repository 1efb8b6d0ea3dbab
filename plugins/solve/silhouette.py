"""The silhouette term: no vertex projects far outside the face mask of any view but its worst.

The uv stage's face mask of view i, resampled to the geometry resolution h x w and cut at 0.5,
joined by its occluder mask where it gives one (cut at 0.5: hair, a hat, glasses, ears, the neck,
which may hide the face or border it), and closed by an octagon of inradius ``CLOSING`` px (a disc's
stand-in that is quicker to dilate and erode by, :func:`close_octagon`), gives its
outline distance D_i(u): the distance (px, pixel centres at +0.5) from pixel u to the nearest
pixel that is face, occluder or enclosed by them, 0 there (exact within ``BOX_MARGIN`` px of the
box around them; beyond that box, D_i(c) + |u - c| for c the nearest pixel of the box, an upper
bound that still points inwards, so the transform need not cover the whole frame). The eye and mouth holes count as
inside, and the closing seals the thin gaps that would join a hole to the background (the arms of
glasses, which a face parser leaves out with the lenses). A forehead under a fringe thus lies
inside in every view. A vertex p_j that projects to u_ij = pi_i(p_j) in front of camera i lies

    h_ij = max(0, D_i(u_ij) - m)        (px, m = ``margin``)

outside the face, beyond what the mask's own error may explain. The term is

    E_o = 1/2 w sum_j sum_{i != worst_j} h_ij^2

with worst_j the view of vertex j's largest h_ij left out, so that a mask that cuts into the face
in one view (a hand, a strand of hair, a poor parse) does not pull the mesh in. A vertex that the
solve's points put more than ``REACH`` px beyond the margin in a view other than its worst, in a
patch of at least ``PATCH`` of the vertices, and every vertex within ``RINGS`` edges of the patch,
is taken for covered and left out too: no error of the UVs carries a region of the face that
far, but hair or a hat that the masks cut out and no occluder mask covers does (a fringe over the
forehead in every view), and the vertices at its edge would otherwise be pulled in with the mesh
behind them. D_i is bilinear between pixel centres; the Gauss-Newton row of h_ij is
grad D_i(u_ij)^T d pi_i / d p_j. Every vertex of the template is a point of the face, seen or
hidden, so the term holds for all of them in every view they project into; it places the rim
that no track reaches.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import project_views

from .laplacian import adjacency
from .surface import bilinear_cell

THRESHOLD = 0.5
"""Mask values above this are face."""
CLOSING = 12
"""Inradius (px at the geometry resolution) of the octagon the face mask is closed by before its holes are filled."""
BOX_MARGIN = 32
"""Px around the box of a view's face (and occluder) pixels within which the outline distance is exact
(at least ``CLOSING`` + 1, so that the closing and the holes are those of the whole frame)."""
REACH = 20.0
"""A vertex whose h_ij exceeds this (px) in a view other than its worst, at the solve's points, is taken
for covered: no error of the UVs carries a vertex that far out, but hair the masks cut out does."""
PATCH = 0.01
"""Only a patch of at least this share of the vertices so far out is taken for covered: a few vertices
that far out are the solve's error at the rim, a patch is a region the masks cut out."""
RINGS = 6
"""The vertices within this many edges of one taken for covered are taken for covered too."""


def resampled_mask(mask: np.ndarray, height: int, width: int) -> np.ndarray:
    """A mask [hu,wu] as float32 at h x w, resampled bilinearly (half-pixel centres) where its size differs."""
    import cv2

    m = np.asarray(mask, dtype=np.float32)
    return m if m.shape == (height, width) else cv2.resize(m, (width, height), interpolation=cv2.INTER_LINEAR)


def projection_jacobians(
    points: np.ndarray, extrinsic: np.ndarray, intrinsic: np.ndarray, view: np.ndarray, vertex: np.ndarray
) -> np.ndarray:
    """d pi_i / d p_j [M,2,3] (px per scene unit) at the pairs (view [M], vertex [M]) of points [N,3], cameras
    OpenCV camera-from-world: K2 [1/z, 0, -x/z; 0, 1/z, -y/z] R, for these pairs only."""
    rot = extrinsic[view, :, :3]
    cam = np.einsum("mij,mj->mi", rot, points[vertex]) + extrinsic[view, :, 3]
    z = cam[:, 2]
    d_xy = np.zeros((len(view), 2, 3))
    d_xy[:, 0, 0] = d_xy[:, 1, 1] = 1.0 / z
    d_xy[:, :, 2] = -cam[:, :2] / (z * z)[:, None]
    return np.einsum("mab,mbc,mcd->mad", intrinsic[view, :2, :2], d_xy, rot)


def outline_distance(
    masks: np.ndarray, height: int, width: int, occluder: np.ndarray | None = None
) -> np.ndarray:
    """Outline distance [V,h,w] float32 (px, module doc) of face masks [V,hu,wu] in [0,1], joined by
    the occluder masks [V,hu,wu] where given, resampled bilinearly (half-pixel centres) to h x w
    first, then closed and their holes filled; 0 everywhere in a view whose mask has no face pixel."""
    import cv2

    out = np.zeros((len(masks), height, width), np.float32)
    for i, mask in enumerate(masks):
        face = resampled_mask(mask, height, width) > THRESHOLD
        if not face.any():  # no face found in this view: no evidence, no cost
            continue
        if occluder is not None:
            face |= resampled_mask(occluder[i], height, width) > THRESHOLD
        face = face.astype(np.uint8)
        x, y, bw, bh = cv2.boundingRect(face)
        y0, y1 = max(y - BOX_MARGIN, 0), min(y + bh + BOX_MARGIN, height)
        x0, x1 = max(x - BOX_MARGIN, 0), min(x + bw + BOX_MARGIN, width)
        box = close_octagon(np.ascontiguousarray(face[y0:y1, x0:x1]), CLOSING)
        # the box's border is the image border's or background joined to it; what the background reached from
        # it leaves is face or a hole in it
        outside = border_background(1 - box)
        out[i] = beyond_box(pixel_distance(outside.astype(np.uint8)), y0, x0, height, width)
    return out


def border_background(background: np.ndarray) -> np.ndarray:
    """bool [h,w]: the pixels of a uint8 background image [h,w] (non-zero: background) that the image border
    reaches through background (4-connected); the background it does not reach is the holes."""
    import cv2

    h, w = background.shape
    padded = np.pad(background, 1, constant_values=1)
    cv2.floodFill(padded, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2)
    return padded[1:-1, 1:-1] == 2


def beyond_box(inner: np.ndarray, y0: int, x0: int, height: int, width: int) -> np.ndarray:
    """A map [height,width] float32 that is ``inner`` [hb,wb] on its box (top left corner (y0, x0)) and,
    at a pixel u outside it, inner(c) + |u - c| with c the box's pixel nearest to u."""
    hb, wb = inner.shape
    ys, xs = np.arange(height), np.arange(width)
    cy, cx = np.clip(ys, y0, y0 + hb - 1), np.clip(xs, x0, x0 + wb - 1)
    dy, dx = (ys - cy).astype(np.float32), (xs - cx).astype(np.float32)
    out = np.empty((height, width), np.float32)
    rows = slice(y0, y0 + hb)
    out[rows, x0 : x0 + wb] = inner
    out[rows, :x0] = inner[:, :1] + np.abs(dx[:x0])[None]  # beside the box: along the rows
    out[rows, x0 + wb :] = inner[:, -1:] + dx[x0 + wb :][None]
    for band, edge in ((slice(0, y0), y0), (slice(y0 + hb, height), y0 + hb - 1)):  # above, below: the nearest row
        out[band] = (out[edge] - np.abs(dx))[None] + np.sqrt(dy[band, None] ** 2 + dx[None] ** 2)
    return out


def pixel_distance(image: np.ndarray) -> np.ndarray:
    """The Euclidean distance [h,w] float32 (px) from each non-zero pixel of a uint8 image to its nearest
    zero pixel (0 there). OpenCV's exact transform, snapped to the square root of the integer it
    approximates (a squared distance between pixel centres): its float rounding changes with its
    thread count, and the solve would with it."""
    import cv2

    d = cv2.distanceTransform(image, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.sqrt(np.rint(d * d, out=d), out=d)


def close_octagon(image: np.ndarray, radius: int) -> np.ndarray:
    """The closing of a binary uint8 image by an octagon of inradius ``radius`` px (the image padded so
    that its border cuts nothing off): a square of half-side a = round((sqrt 2 - 1) r) followed by a
    diamond of radius r - a, whose sum has the extent r along both axes and both diagonals. The square
    is separable and the diamond r - a steps of a 3 x 3 cross, several times quicker than a disc's
    structuring element, within 1 px of its closing."""
    import cv2

    a = int(round((np.sqrt(2.0) - 1.0) * radius))
    square = np.ones((2 * a + 1, 2 * a + 1), np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    pad = radius + 1
    grown = cv2.dilate(cv2.dilate(np.pad(image, pad), square), cross, iterations=radius - a)
    closed = cv2.erode(cv2.erode(grown, square), cross, iterations=radius - a, borderValue=1)
    return np.ascontiguousarray(closed[pad:-pad, pad:-pad])


def bilinear_gradient(maps: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values [V,N] and gradients [V,N,2] (per px) of maps [V,h,w] at pixels px [V,N,2] (centres at
    +0.5; clamped to the image)."""
    v, n = px.shape[:2]
    view = np.repeat(np.arange(v), n)
    d00, d01, d10, d11, fx, fy = bilinear_cell(maps, view, px.reshape(-1, 2))
    value = (d00 * (1 - fx) + d01 * fx) * (1 - fy) + (d10 * (1 - fx) + d11 * fx) * fy
    grad = np.stack([(d01 - d00) * (1 - fy) + (d11 - d10) * fy, (d10 - d00) * (1 - fx) + (d11 - d01) * fx], axis=-1)
    return value.reshape(v, n), grad.reshape(v, n, 2)


def excesses(
    points: np.ndarray, extrinsic: np.ndarray, intrinsic: np.ndarray, distance: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """(h_ij [V,N] px with each vertex's worst view set to 0, the distance maps' gradients [V,N,2] at the
    projections; module doc) of points [N,3]."""
    px, depth = project_views(points, intrinsic, extrinsic)
    value, grad_px = bilinear_gradient(distance, px)
    excess = np.where(depth > 1e-12, np.maximum(value - margin, 0.0), 0.0)
    if len(excess) > 1:  # each vertex's worst view is left out
        np.put_along_axis(excess, np.argmax(excess, axis=0)[None], 0.0, axis=0)
    return excess, grad_px


def far_outside(
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    distance: np.ndarray,
    margin: float,
    faces: np.ndarray,
    excess: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """bool [N]: the vertices taken for covered (module doc): the patches (connected on the mesh
    ``faces``) of at least ``PATCH`` of the vertices whose h_ij exceeds ``REACH`` px in a view other
    than their worst, and every vertex within ``RINGS`` edges of them; ``excess``: :func:`excesses`
    at ``points``, when already known."""
    from scipy.sparse.csgraph import connected_components

    if excess is None:
        excess = excesses(points, extrinsic, intrinsic, distance, margin)
    far = excess[0].max(axis=0) > REACH
    if far.sum() < PATCH * len(points):
        return np.zeros(len(points), bool)
    adj = adjacency(faces, len(points))
    index = np.flatnonzero(far)
    _, label = connected_components(adj[index][:, index], directed=False)
    size = np.bincount(label)
    far = np.zeros(len(points), bool)
    far[index[size[label] >= PATCH * len(points)]] = True
    for _ in range(RINGS if far.any() else 0):
        far = far | (adj @ far.astype(np.float64) > 0)
    return far


def silhouette_term(
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    distance: np.ndarray,
    margin: float,
    weight: float,
    jacobians: bool = True,
    held: np.ndarray | None = None,
    excess: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[float, np.ndarray | None, np.ndarray | None, int]:
    """(E_o, its Gauss-Newton blocks [N,3,3], gradient [N,3], the number of (view, vertex) pairs
    counted with h_ij > 0) of points [N,3] (module doc); ``distance`` [V,h,w] from
    :func:`outline_distance`, cameras OpenCV camera-from-world, pixels at h x w; ``held`` bool [N]:
    the vertices the term holds (None: all); ``excess``: :func:`excesses` at ``points``, when already known."""
    excess, grad_px = excesses(points, extrinsic, intrinsic, distance, margin) if excess is None else excess
    if held is not None:
        excess = np.where(held[None], excess, 0.0)
    counted = excess > 0
    cost = 0.5 * weight * float(np.sum(excess * excess))
    if not jacobians:
        return cost, None, None, int(counted.sum())
    n = len(points)
    blocks = np.zeros((n, 3, 3))
    grad = np.zeros((n, 3))
    view, vertex = np.nonzero(counted)
    if len(view):  # the counted pairs only
        d_px = projection_jacobians(points, extrinsic, intrinsic, view, vertex)
        jac = np.einsum("ma,mad->md", grad_px[view, vertex], d_px)  # [M,3]
        h = excess[view, vertex]
        np.add.at(blocks, vertex, weight * jac[:, :, None] * jac[:, None, :])
        np.add.at(grad, vertex, (weight * h)[:, None] * jac)
    return cost, blocks, grad, int(counted.sum())
