"""The dense surface term: the mesh lies on the surface the backbone's depth maps agree on.

For a vertex p_j whose track in view i is used, with the view's camera (R_i, t_i, K_i, centre
C_i), its camera depth z_ij = (R_i p_j + t_i)_z, its projection u_ij and the view's depth map D_i
(camera z, the backbone's units), the depth map's surface point on the vertex's ray is

    Y_ij = C_i + (p_j - C_i) D'_i(u_ij) / z_ij,    D'_i(u) = D_i(u) (1 + a_i + b_i x + c_i y)

with (x, y) the pixel in [-1, 1] over the image. The correction (a_i, b_i, c_i) (``degree`` 1;
0: a_i alone, a per-view depth scale; 2: also x^2, y^2, xy; with ``shift``, also a shift o_i m_i
added to D', m_i the view's median depth: depth known up to an affine map, as a network's is;
a view keeps its shift only where it lowers the first fit's robust misfit by more than
``SHIFT_GAIN``, since a shift frees the relief's scale from the depth) is
each view's own: first fitted by iteratively reweighted least squares to z_ij / D_i(u_ij) - 1
over the view's tracked pairs, then solved
with the points (refine.py): a depth map's scale and tilt relative to the tracks' reconstruction
are its own errors, what the term keeps is its shape beyond them. The term is

    E_s = 1/2 sum_ij gamma_i s_ij^2 rho_c(r_ij^2),   r_ij = n_j . (p_j - Y_ij)   (scene units)

a point-to-plane distance along the mesh's vertex normal n_j (area-weighted, recomputed at each
linearisation, Y_ij held: an ICP step), s_ij = f_i / z_ij the pixels per scene unit at the vertex,
rho_c Cauchy of scale ``scale`` px. So the weight gamma_i is dimensionless: a vertex d scene units
off view i's depth surface costs like d s sqrt(gamma_i) px of reprojection error on one track (the
refinement sets each view's gamma_i from the tracks' and that depth map's residual scales, refine.py;
one number is the same weight for every view). Pairs (i, j)
used: the solve's used tracks whose projection falls inside the image with a positive depth on all
four bilinear neighbours, the vertex facing the view (|cos| of its normal against the ray above
``MIN_FACING``), the depth confidence there at least half the view's median over its pairs (where
the backbone gives one; flying pixels at silhouettes have low confidence), and |r| s below ``GATE``
px after the correction. With ``untracked``, also every pair (i, j) without a used track where
the vertex faces the camera (n_j . (C_i - p_j) / |C_i - p_j| above ``MIN_FACING``; the tracks'
percentile visibility rule leaves out some views that see the vertex, most often at the sides
of the face), under the same tests, and within ``GATE`` px of the corrected depth along its ray
(a vertex hidden behind something nearer is not; the normal's side is the one the tracked pairs
face, whichever way the faces wind); each view's correction is still fitted on its tracked pairs
alone, which a vertex's own track places. A view takes no part when it has too few tracked pairs
to fit its correction, or when its first fitted scale is off the views' common scale (their
median, the solved scene's scale against the backbone's depth units) by more than
``MAX_SCALE_OFF`` (a depth map inconsistent with the others, e.g. a motion-blurred frame's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vggtface.geometry import camera_centers, vertex_normals

MIN_FACING = 0.1
"""Pairs whose ray meets the vertex normal at a |cosine| below this (grazing) are not used; a pair without a used
track also needs the normal turned towards the camera."""
GATE = 10.0
"""Pairs farther than this (px at the face) from the corrected depth surface are not used."""
MAX_SCALE_OFF = 0.2
"""A view whose first fitted depth scale is off the views' common one by more than this (relative) takes no part."""
SHIFT_GAIN = 0.1
"""A view's depth shift is kept only if it lowers the robust misfit of the view's first fit by more than this
(relative); otherwise the view's shift stays 0 and its depth keeps the relief's scale."""
CONF_FLOOR = 0.5
"""Pairs whose depth confidence is below this fraction of the view's median are not used."""


def view_weights(gamma: float | np.ndarray, view: np.ndarray) -> float | np.ndarray:
    """Each pair's surface weight, from the pairs' views ``view`` [M]: ``gamma`` itself when it is
    one number, ``gamma[view]`` [M] when it holds one weight per view [V]."""
    g = np.asarray(gamma, dtype=np.float64)
    return g[view] if g.ndim else float(g)


def cauchy_costs(r_px2: np.ndarray, scale: float) -> np.ndarray:
    """Each pair's cost before its weight, 1/2 a^2 log(1 + r^2 / a^2) [M], of squared distances
    ``r_px2`` [M] (px^2 at the face) under the Cauchy loss of scale a = ``scale`` px."""
    a2 = scale * scale
    return 0.5 * a2 * np.log1p(r_px2 / a2)


def bilinear_cell(maps: np.ndarray, view: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, ...]:
    """The four neighbours (d00, d01, d10, d11: top left, top right, bottom left, bottom right;
    float64 [M]) of maps [V,h,w] at pixel positions px [M,2] (+0.5 centres) in views ``view`` [M],
    and the fractions (fx, fy) [M] across them; positions outside the image are clamped (callers
    mask them)."""
    _, h, w = maps.shape
    x = np.clip(px[:, 0] - 0.5, 0.0, w - 1.001)
    y = np.clip(px[:, 1] - 0.5, 0.0, h - 1.001)
    x0, y0 = x.astype(np.int64), y.astype(np.int64)
    flat = maps.reshape(-1)
    i00 = (view * h + y0) * w + x0
    d00, d01, d10, d11 = (flat[i].astype(np.float64) for i in (i00, i00 + 1, i00 + w, i00 + w + 1))
    return d00, d01, d10, d11, x - x0, y - y0


def bilinear(maps: np.ndarray, view: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values [M] float64, all four neighbours positive [M]) of maps [V,h,w] at pixel positions
    px [M,2] (+0.5 centres) in views ``view`` [M] (:func:`bilinear_cell`)."""
    d00, d01, d10, d11, fx, fy = bilinear_cell(maps, view, px)
    value = (d00 * (1 - fx) + d01 * fx) * (1 - fy) + (d10 * (1 - fx) + d11 * fx) * fy
    return value, (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)


def relative_scales(scale_offsets: np.ndarray, views: np.ndarray) -> np.ndarray:
    """Each view's depth scale relative to the views' common one: (1 + a_i) / (1 + median a) - 1
    [V], the median over ``views`` [V] bool. The common part is the solved scene's scale against
    the backbone's depth units (the bundle adjustment's gauge), not an error of any one depth map."""
    common = 1.0 + float(np.median(scale_offsets[views])) if views.any() else 1.0
    return (1.0 + scale_offsets) / max(common, 1e-12) - 1.0


def correction_basis(
    px: np.ndarray, image_size: tuple[int, int], degree: int, shift: np.ndarray | None = None
) -> np.ndarray:
    """The per-view correction's polynomial basis [M,k] at pixels px [M,2] (k = 1, 3 or 6), and the
    shift column [M] last when given (:func:`shift_column`)."""
    x = 2.0 * px[:, 0] / image_size[0] - 1.0
    y = 2.0 * px[:, 1] / image_size[1] - 1.0
    cols = [np.ones_like(x)]
    if degree >= 1:
        cols += [x, y]
    if degree >= 2:
        cols += [x * x, y * y, x * y]
    if shift is not None:
        cols.append(shift)
    return np.stack(cols, axis=1)


def misfit(basis: np.ndarray, target: np.ndarray, coef: np.ndarray) -> float:
    """Robust scale (1.4826 x median absolute residual) of basis @ coef - target."""
    return 1.4826 * float(np.median(np.abs(basis @ coef - target)))


def robust_fit(basis: np.ndarray, target: np.ndarray, rounds: int = 4) -> np.ndarray:
    """Coefficients c minimising sum w (basis c - target)^2, reweighted ``rounds`` times with a
    Cauchy weight w = 1 / (1 + (r / (2.5 s))^2) at the residuals' MAD scale s. Each round solves
    the k x k normal equations (k <= 7 columns) by least squares."""
    w = np.ones(len(target))
    coef = np.zeros(basis.shape[1])
    for _ in range(rounds):
        weighted = basis * w[:, None]
        coef = np.linalg.lstsq(weighted.T @ basis, weighted.T @ target, rcond=None)[0]
        r = basis @ coef - target
        scale = 1.4826 * float(np.median(np.abs(r))) + 1e-12
        w = 1.0 / (1.0 + (r / (2.5 * scale)) ** 2)
    return coef


@dataclass
class SurfaceMaps:
    """The backbone's depth maps [V,h,w] (camera z) and their confidence [V,h,w] (or None)."""

    depth: np.ndarray
    conf: np.ndarray | None = None
    _reference: np.ndarray | None = None

    def reference_depth(self) -> np.ndarray:
        """Each view's median positive depth [V] over every 4th pixel in each direction (the scale of its
        shift column, which any fixed value per view would do; computed once)."""
        if self._reference is None:
            flat = self.depth[:, ::4, ::4].reshape(len(self.depth), -1).astype(np.float64)
            ref = np.array([np.median(row[row > 0]) if (row > 0).any() else 1.0 for row in flat])
            self._reference = ref
        return self._reference


def shift_column(
    maps: SurfaceMaps, view: np.ndarray, depth: np.ndarray, kept: np.ndarray | None = None
) -> np.ndarray:
    """m_i / D_i(u) [M] at the pairs (m_i: the view's median depth; 0 where D is not positive, and in
    the views not ``kept`` [V] when given): the basis column of a depth shift,
    D' = D (1 + ... + o m / D) = D (1 + ...) + o m."""
    column = np.where(depth > 0, maps.reference_depth()[view] / np.where(depth > 0, depth, 1.0), 0.0)
    return column if kept is None else np.where(kept[view], column, 0.0)


def scale_offsets(correction: np.ndarray, shift: bool) -> np.ndarray:
    """Each view's depth scale offset [V] at its median depth: a_i, plus o_i with a shift (the two are
    nearly one where the face's relief is small against its distance)."""
    return correction[:, 0] + (correction[:, -1] if shift else 0.0)


@dataclass
class SurfaceLinearisation:
    """The term at one state: pairs (view, vertex) [M] (view-major: each view's pairs contiguous),
    residuals r [M] (scene units), weights gamma s^2 rho_c'(r^2 s^2) [M], the vertex normals [N,3],
    the per-view corrections [V,k], the views that take part [V], the correction basis at the pairs
    [M,k], dr/d(correction) / basis [M] (scene units: dr/dc_i = dr_dc * basis), the cost E_s, and the
    first fit's scale relative to the views' common one (:func:`relative_scales`) of each view left out
    for it (``MAX_SCALE_OFF``; NaN for the others) [V], which views kept their shift [V] (with a shift),
    and which pairs have a used track [M]."""

    view: np.ndarray
    vertex: np.ndarray
    residual: np.ndarray
    weight: np.ndarray
    normals: np.ndarray
    correction: np.ndarray
    views: np.ndarray
    basis: np.ndarray
    dr_dc: np.ndarray
    cost: float
    off_scale: np.ndarray | None = None
    shift_views: np.ndarray | None = None
    tracked: np.ndarray | None = None


def linearise(
    maps: SurfaceMaps,
    points: np.ndarray,
    faces: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    used: np.ndarray,
    image_size: tuple[int, int],
    gamma: float | np.ndarray,
    scale: float,
    degree: int,
    correction: np.ndarray | None = None,
    views: np.ndarray | None = None,
    shift: bool = False,
    shift_views: np.ndarray | None = None,
    untracked: bool = False,
) -> SurfaceLinearisation:
    """The surface term's pairs, residuals, IRLS weights and corrections at ``points`` (module doc);
    ``correction`` [V,k] and ``views`` [V] given: those are used instead of fitting them;
    ``untracked``: also the pairs without a used track where the vertex faces the view."""
    used = np.asarray(used, bool)
    view, vertex = np.nonzero(np.ones_like(used) if untracked else used)  # view-major: each view's pairs contiguous
    tracked = used[view, vertex]
    normals = vertex_normals(points, faces)
    rot, trans = extrinsic[:, :, :3], extrinsic[:, :, 3]
    cam = (np.matmul(points[None], np.transpose(rot, (0, 2, 1))) + trans[:, None, :])[view, vertex]
    focal = 0.5 * (intrinsic[:, 0, 0] + intrinsic[:, 1, 1])
    z = cam[:, 2]
    zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
    px = focal[view, None] * cam[:, :2] / zs[:, None] + intrinsic[view, :2, 2]
    w, h = image_size
    inside = (z > 0) & (px[:, 0] > 0.5) & (px[:, 1] > 0.5) & (px[:, 0] < w - 0.5) & (px[:, 1] < h - 0.5)
    centre_of_view = camera_centers(extrinsic)
    ray = points[vertex] - centre_of_view[view]
    cos = np.einsum("mk,mk->m", ray, normals[vertex]) / np.maximum(np.linalg.norm(ray, axis=1), 1e-300)
    # a track's pair takes either side (the vertex normal of a noisy mesh may flip); an untracked pair must face the
    # camera, the side the tracked pairs face (the faces' winding may turn the normals either way)
    towards = -cos if not tracked.any() or np.median(cos[tracked]) <= 0 else cos
    # the pairs that pass the geometric tests go on (the same order: each view's pairs stay contiguous)
    candidate = np.flatnonzero(inside & (np.where(tracked, np.abs(cos), towards) > MIN_FACING))
    view, vertex, tracked, z, zs, px, ray = (a[candidate] for a in (view, vertex, tracked, z, zs, px, ray))
    p = points[vertex]
    f = focal[view]
    centre = centre_of_view[view]
    depth, keep = bilinear(maps.depth, view, px)
    conf = bilinear(maps.conf, view, px)[0] if maps.conf is not None else None
    v = extrinsic.shape[0]
    shifted = np.full(v, bool(shift)) if shift_views is None else np.asarray(shift_views, bool).copy()
    basis = correction_basis(px, image_size, degree, shift_column(maps, view, depth, shifted) if shift else None)
    fit = correction is None
    coef = np.zeros((v, basis.shape[1])) if fit else np.asarray(correction, dtype=np.float64)
    taking_part = np.ones(v, bool) if views is None else np.asarray(views, bool).copy()
    off_scale = np.full(v, np.nan)
    bounds = np.searchsorted(view, np.arange(v + 1))
    for i in range(v):
        pairs = slice(bounds[i], bounds[i + 1])
        sel = keep[pairs]  # a view into keep: the confidence floor below drops the pairs in place
        if conf is not None and sel.any():
            sel &= conf[pairs] >= CONF_FLOOR * float(np.median(conf[pairs][sel]))
        fitted = sel & tracked[pairs]  # the pairs that fit the view's correction
        if not taking_part[i] or fitted.sum() < 10 * basis.shape[1]:
            taking_part[i] = False  # too few pairs to fit the view's correction: the view takes no part
            keep[pairs] = False
            continue
        if fit:
            b = basis[pairs][fitted]
            target = z[pairs][fitted] / depth[pairs][fitted] - 1.0
            coef[i] = robust_fit(b, target)
            if shift:
                plain = np.append(robust_fit(b[:, :-1], target), 0.0)
                ratio = misfit(b, target, plain) / max(misfit(b, target, coef[i]), 1e-300)
                if ratio < 1.0 + SHIFT_GAIN:  # the shift explains too little of the view's misfit
                    coef[i], shifted[i] = plain, False
    if fit and taking_part.any():
        off = relative_scales(scale_offsets(coef, shift), taking_part)
        for i in np.flatnonzero(taking_part & (np.abs(off) > MAX_SCALE_OFF)):
            off_scale[i] = off[i]  # a depth map that far off the other views' scale is not this capture's
            taking_part[i] = False
            keep[bounds[i] : bounds[i + 1]] = False
            coef[i] = 0.0
    if shift:
        basis[~shifted[view], -1] = 0.0  # a view that declined its shift in the fit keeps o = 0 in the solve
    corrected = depth * (1.0 + np.einsum("mk,mk->m", basis, coef[view]))
    y = centre + ray * (corrected / zs)[:, None]
    r = np.einsum("mk,mk->m", normals[vertex], p - y)
    dr_dc = -np.einsum("mk,mk->m", normals[vertex], ray) * depth / zs
    s = f / zs
    r_px = r * s
    keep &= np.abs(r_px) < GATE
    # an untracked pair also lies on the depth surface along its ray (hidden behind it, it would not)
    keep &= tracked | (np.abs(z - corrected) * s < GATE)
    r_px2 = np.where(keep, r_px * r_px, 0.0)
    a2 = scale * scale
    g = view_weights(gamma, view)
    weight = np.where(keep, g * s * s / (1.0 + r_px2 / a2), 0.0)
    cost = float(np.sum(np.where(keep, g * cauchy_costs(r_px2, scale), 0.0)))
    return SurfaceLinearisation(
        view[keep],
        vertex[keep],
        r[keep],
        weight[keep],
        normals,
        coef,
        taking_part,
        basis[keep],
        dr_dc[keep],
        cost,
        off_scale,
        shifted if shift else None,
        tracked[keep],
    )


def surface_cost(
    maps: SurfaceMaps,
    lin: SurfaceLinearisation,
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    image_size: tuple[int, int],
    gamma: float | np.ndarray,
    scale: float,
    degree: int,
    correction: np.ndarray | None = None,
    shift: bool = False,
) -> float:
    """E_s at ``points`` with the pairs and normals of ``lin`` held and its corrections (or
    ``correction`` [V,k]) (the step test)."""
    correction = lin.correction if correction is None else correction
    view, vertex = lin.view, lin.vertex
    rot, trans = extrinsic[view, :, :3], extrinsic[view, :, 3]
    p = points[vertex]
    cam = np.einsum("mij,mj->mi", rot, p) + trans
    zs = np.where(np.abs(cam[:, 2]) < 1e-12, 1e-12, cam[:, 2])
    f = 0.5 * (intrinsic[view, 0, 0] + intrinsic[view, 1, 1])
    px = f[:, None] * cam[:, :2] / zs[:, None] + intrinsic[view, :2, 2]
    depth, _ = bilinear(maps.depth, view, px)
    column = shift_column(maps, view, depth, lin.shift_views) if shift else None
    basis = correction_basis(px, image_size, degree, column)
    corrected = depth * (1.0 + np.einsum("mk,mk->m", basis, correction[view]))
    centre = camera_centers(extrinsic)[view]
    y = centre + (p - centre) * (corrected / zs)[:, None]
    r_px = np.einsum("mk,mk->m", lin.normals[vertex], p - y) * f / zs
    return float(np.sum(view_weights(gamma, view) * cauchy_costs(r_px * r_px, scale)))
