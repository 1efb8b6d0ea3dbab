"""The eye holes of the face masks: the eyes' rims slid along the surface onto them.

A face parser leaves the eyes out of the face mask (vggtface/masks/labels.py), so the mask of
view i has a hole where each eye opens, and the template's eye rims R (its ``left_eye`` and
``right_eye`` regions) project onto the holes' boundary, whatever error the UV network makes in
every view alike. With S_i(u) the signed distance (px, pixel centres at +0.5, negative inside a
hole) from pixel u to the boundary of view i's holes (the background that the image border does
not reach, the mask resampled to the geometry resolution and cut at 0.5; a hole that touches the
occluder mask, a lens of glasses, is left out), a field of shifts in the template's UV atlas

    delta(u) = sum_k phi_k(u) c_k      (c_k in UV units)

with phi_k Gaussians on a ``GRID`` x ``GRID`` lattice over the atlas' bounding box (their width
the lattice spacing), slides vertex j along the solved surface to p_j + T_j delta(u_j), T_j =
dp/du the mesh's UV Jacobian at j (area-weighted over its faces). The field and an offset o_i
per view (a mask eroded or dilated all round) minimise

    E = sum_(i,j) huber(S_i(pi_i(p_j + T_j delta(u_j))) - o_i) + 1/2 RIDGE |c|^2 + 1/2 OFFSET_RIDGE |o|^2

over the pairs of a rim vertex j and a view i in which j is tracked (visible), faces the camera and
projects within ``GATE`` px of a hole's boundary (Huber scale ``HUBER`` px; Gauss-Newton,
``ITERATIONS`` steps). Each vertex then moves by T_j w_j delta(u_j) with w_j = exp(-d_j^2 /
(2 REACH^2)), d_j the UV distance from u_j to the nearest rim vertex: the holes are evidence
near the eyes only. The displacement is averaged ``SMOOTHING`` times with its 1-ring mean (half
each). Where fewer than ``MIN_PAIRS`` pairs are found, the fit does not lower E, or the field
would move a vertex by more than ``MAX_SHIFT`` in UV, the points are left as they are and the
report says why (the last two are failures, which the solve warns of). The solve slides the
refined points once its guard has kept them (the slide goes against tracks that share the UV
network's error), then untangles their folds (unfold.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vggtface.geometry import camera_centers, project_views, vertex_normals

from .laplacian import adjacency
from .silhouette import (
    THRESHOLD,
    bilinear_gradient,
    border_background,
    pixel_distance,
    projection_jacobians,
    resampled_mask,
)

GRID = 6
"""Gaussians per side of the field's lattice over the UV atlas."""
RIDGE = 1e6
"""px^2 per UV^2: a shift of 1e-3 of the atlas costs as much as a hole boundary 1 px off."""
OFFSET_RIDGE = 1.0
"""Per px^2 of a view's offset: the offsets are nearly free."""
HUBER = 2.0
"""Scale (px) of the Huber loss on the distances to the holes' boundary."""
GATE = 12.0
"""Pairs projecting farther than this (px) from any hole's boundary are left out (the eye hidden, or no hole)."""
ITERATIONS = 6
"""Gauss-Newton steps of the field's fit."""
FAR = 1e3
"""S_i (px) where no hole is within reach (the pairs there are beyond GATE)."""
REACH = 0.045
"""UV distance over which the field's evidence fades from the eye rims (the width of w_j)."""
SMOOTHING = 6
"""Passes of the slide's 1-ring averaging (half each): the eye region slides without folding its triangles."""
BASIS_FLOOR = 1e-3
"""Gaussians below this at every rim vertex take no part in the fit."""
FADE_FLOOR = 1e-4
"""Vertices whose fade w_j is below this do not move."""
MIN_PAIRS = 20
"""Fewer (rim vertex, view) pairs near a hole than this are no evidence of where the eyes lie."""
MAX_SHIFT = 0.02
"""UV: a field that moves a vertex farther is no misplacement of the eyes (a parse that cut into them)."""


@dataclass
class EyeHoles:
    """The evidence of the eye holes: ``distance`` [V,h,w] float32 S_i (px, module doc), ``has_hole``
    bool [V] (views without a hole take no part), the template's ``uvs`` [N,2] and its eye rims'
    vertex indices ``rims`` [R]."""

    distance: np.ndarray
    has_hole: np.ndarray
    uvs: np.ndarray
    rims: np.ndarray


def hole_distance(
    masks: np.ndarray, height: int, width: int, occluder: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(S [V,h,w] float32, has_hole bool [V]): the signed distance (px, module doc) to the boundary
    of the holes of face masks [V,hu,wu] in [0,1], resampled bilinearly (half-pixel centres) to
    h x w; holes that touch the occluder masks [V,hu,wu] (cut at 0.5) are left out."""
    import cv2

    out = np.full((len(masks), height, width), FAR, np.float32)
    has = np.zeros(len(masks), bool)
    for i, mask in enumerate(masks):
        background = resampled_mask(mask, height, width) <= THRESHOLD
        hole = (background & ~border_background(background.astype(np.uint8))).astype(np.uint8)
        if occluder is not None and hole.any():
            occluded = resampled_mask(occluder[i], height, width) > THRESHOLD
            near = cv2.dilate(occluded.astype(np.uint8), np.ones((3, 3), np.uint8))
            _, label = cv2.connectedComponents(hole, connectivity=8)
            touching = np.unique(label[(near > 0) & (hole > 0)])
            hole[np.isin(label, touching[touching > 0])] = 0
        if not cv2.countNonZero(hole):
            continue
        has[i] = True
        x, y, bw, bh = cv2.boundingRect(hole)
        pad = int(np.ceil(GATE)) + 2  # beyond GATE of every hole nothing is read: FAR stands there
        y0, y1 = max(y - pad, 0), min(y + bh + pad, height)
        x0, x1 = max(x - pad, 0), min(x + bw + pad, width)
        box = np.ascontiguousarray(hole[y0:y1, x0:x1])
        inside, outside = pixel_distance(box), pixel_distance(1 - box)
        out[i, y0:y1, x0:x1] = np.where(box > 0, 0.5 - inside, outside - 0.5)
    return out, has


def uv_jacobian(points: np.ndarray, faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """dp/du [N,3,2] per vertex: each face's linear map from its UV triangle to its 3D one,
    area-weighted over the vertex's faces (0 for a face degenerate in UV)."""
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    e1, e2 = points[f[:, 1]] - points[f[:, 0]], points[f[:, 2]] - points[f[:, 0]]
    d1, d2 = uvs[f[:, 1]] - uvs[f[:, 0]], uvs[f[:, 2]] - uvs[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    inv_det = np.divide(1.0, det, out=np.zeros_like(det), where=np.abs(det) > 1e-14)
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    # [e1 e2] [d1 d2]^-1, the inverse written out: its columns are (d2[1], -d1[1]) and (-d2[0], d1[0]) / det
    du = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv_det[:, None]
    dv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv_det[:, None]
    per_face = np.concatenate([du, dv], axis=1) * area[:, None]  # [F,6]: d/du xyz, d/dv xyz
    incidence = sp.csr_matrix(
        (np.ones(f.size), (f.ravel(), np.repeat(np.arange(len(f)), 3))), shape=(len(points), len(f))
    )
    total = incidence @ area
    out = (incidence @ per_face) / np.maximum(total, 1e-300)[:, None]
    return np.stack([out[:, :3], out[:, 3:]], axis=-1)


def field_basis(uvs: np.ndarray, span: tuple[np.ndarray, np.ndarray], grid: int = GRID) -> np.ndarray:
    """phi [N,grid^2]: the field's Gaussians at UVs [N,2] (module doc), the lattice over span (lo, hi)."""
    lo, hi = span
    g = np.linspace(0.0, 1.0, grid)
    cx, cy = np.meshgrid(lo[0] + g * (hi[0] - lo[0]), lo[1] + g * (hi[1] - lo[1]))
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    width = float(np.mean(hi - lo)) / (grid - 1)
    return np.exp(-0.5 * np.sum((uvs[:, None] - centres[None]) ** 2, axis=-1) / width**2)


def _pairs(points, extrinsic, intrinsic, jacobian, phi, c, holes: EyeHoles, candidates):
    """(view [M], vertex [M], S at the pairs [M], its gradients [M,2], the slid points [R,3]) of the
    pairs within GATE px of a hole's boundary, the rims slid by the field c."""
    q = points + np.einsum("rij,rj->ri", jacobian, phi @ c)
    px, depth = project_views(q, intrinsic, extrinsic)
    value, grad = bilinear_gradient(holes.distance, px)
    view, vertex = np.nonzero(candidates & (depth > 1e-12) & (np.abs(value) < GATE))
    return view, vertex, value[view, vertex], grad[view, vertex], q


def _energy(residual: np.ndarray, c: np.ndarray, offset: np.ndarray) -> float:
    """E (module doc) at the pairs' residuals (px), the field c and the offsets."""
    a = np.abs(residual)
    huber = np.where(a <= HUBER, 0.5 * a * a, HUBER * (a - 0.5 * HUBER))
    return float(huber.sum() + 0.5 * RIDGE * np.sum(c * c) + 0.5 * OFFSET_RIDGE * np.sum(offset * offset))


def fit_field(
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    jacobian: np.ndarray,
    phi: np.ndarray,
    holes: EyeHoles,
    candidates: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """(c [K,2], offsets o [V] px, a summary: ``pairs``, E and the median |S - o| px before and
    after) minimising E (module doc) for the rim vertices' points [R,3], UV Jacobians [R,3,2] and
    bases phi [R,K]; ``candidates`` bool [V,R]: the pairs that may count (seen, facing the camera)."""
    n_views, k = len(extrinsic), phi.shape[1]
    c = np.zeros((k, 2))
    offset = np.zeros(n_views)
    prior = np.concatenate([np.full(2 * k, RIDGE), np.full(n_views, OFFSET_RIDGE)])
    view, vertex, value, grad, q = _pairs(points, extrinsic, intrinsic, jacobian, phi, c, holes, candidates)
    summary = {"pairs": len(view), "energy_before": _energy(value, c, offset)}
    summary["median_px_before"] = float(np.median(np.abs(value))) if len(view) else 0.0
    if len(view) < MIN_PAIRS:
        return c, offset, summary
    for _ in range(ITERATIONS):
        m = len(view)
        d_px = projection_jacobians(q, extrinsic, intrinsic, view, vertex)
        slide = np.einsum("ma,mab,mbc->mc", grad, d_px, jacobian[vertex])
        design = np.zeros((m, 2 * k + n_views))
        design[:, : 2 * k] = (slide[:, None, :] * phi[vertex][:, :, None]).reshape(m, 2 * k)
        design[np.arange(m), 2 * k + view] = -1.0
        residual = value - offset[view]
        weight = np.minimum(1.0, HUBER / np.maximum(np.abs(residual), 1e-12))
        params = np.concatenate([c.ravel(), offset])
        normal = design.T @ (weight[:, None] * design) + np.diag(prior)
        params = params - np.linalg.solve(normal, design.T @ (weight * residual) + prior * params)
        c, offset = params[: 2 * k].reshape(k, 2), params[2 * k :]
        view, vertex, value, grad, q = _pairs(points, extrinsic, intrinsic, jacobian, phi, c, holes, candidates)
        if len(view) < MIN_PAIRS:
            break
    residual = value - offset[view]
    summary.update(
        pairs=len(view),
        energy_after=_energy(residual, c, offset),
        median_px_after=float(np.median(np.abs(residual))) if len(view) else 0.0,
    )
    return c, offset, summary


def eye_slide(
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    faces: np.ndarray,
    visible: np.ndarray,
    holes: EyeHoles,
) -> tuple[np.ndarray, dict]:
    """(points [N,3] slid along their surface by the eye holes' field, the report entry: ``failed`` where the
    fit failed or its field is implausible, ``note`` where anything was left out) (module doc);
    ``visible`` bool [V,N] the tracks' visibility (a rejected track still says its vertex is seen), cameras
    OpenCV camera-from-world, pixels at the geometry resolution."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    uvs = np.asarray(holes.uvs, dtype=np.float64)
    rims = np.asarray(holes.rims, dtype=np.int64)
    report: dict = {"pairs": 0, "views": 0, "shift_max_uv": 0.0, "moved": 0}
    jac = uv_jacobian(p, faces, uvs)
    span = (uvs.min(axis=0), uvs.max(axis=0))
    normals = vertex_normals(p, faces)[rims]
    centres = camera_centers(extrinsic)
    facing = np.einsum("rj,vrj->vr", normals, centres[:, None, :] - p[rims][None]) > 0
    candidates = visible[:, rims] & facing & holes.has_hole[:, None]
    phi = field_basis(uvs[rims], span)
    reaching = phi.max(axis=0) > BASIS_FLOOR  # the others are all but free of evidence: the ridge keeps them at 0
    c, offset, fit = fit_field(p[rims], extrinsic, intrinsic, jac[rims], phi[:, reaching], holes, candidates)
    report.update(fit, views=int(candidates.any(axis=1).sum()))
    if fit["pairs"] < MIN_PAIRS:
        report["note"] = (
            f"{fit['pairs']} eye-rim projections near the masks' eye holes (fewer than {MIN_PAIRS}): "
            "the eye holes were left out"
        )
        return p, report
    if not fit["energy_after"] <= fit["energy_before"]:  # a fit that did not converge (or NaN) moves nothing
        report.update(failed=True, note="the eye holes' fit did not lower its cost: the eye holes were left out")
        return p, report
    reach, _ = cKDTree(uvs[rims]).query(uvs)
    fade = np.exp(-0.5 * (reach / REACH) ** 2)
    near = np.flatnonzero(fade > FADE_FLOOR)
    delta = np.zeros_like(uvs)
    delta[near] = fade[near, None] * (field_basis(uvs[near], span)[:, reaching] @ c)
    shift = float(np.max(np.linalg.norm(delta, axis=1)))
    report.update(shift_max_uv=shift, offsets_px=[round(float(o), 3) for o in offset])
    if not np.isfinite(shift) or shift > MAX_SHIFT:
        report["failed"] = True
        report["note"] = (
            f"the eye holes' field would move a vertex {shift:.3g} of the UV atlas (over {MAX_SHIFT}): "
            "the eye holes were left out"
        )
        return p, report
    move = np.einsum("nij,nj->ni", jac, delta)
    adj = adjacency(faces, len(p))
    degree = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)
    for _ in range(SMOOTHING):
        move = 0.5 * move + 0.5 * (adj @ move) / degree[:, None]
    report["moved"] = int((np.linalg.norm(move, axis=1) > 1e-12).sum())
    return p + move, report
