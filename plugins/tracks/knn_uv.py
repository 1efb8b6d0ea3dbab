"""tracks=knn-uv: per view, the K masked pixels whose predicted UV is nearest each vertex UV.

For template vertex j with UV c_j and view i: the K nearest masked pixels k in UV space
(the UV and mask maps resampled to the backbone resolution h x w, as the reference does for
512 -> 518), with UVs u_k, pixel centres x_k (+0.5) and backbone points P_k, and weights
w_k = 1 / (|u_k - c_j| + eps), normalised.

- the 3D candidate X_ij = sum w_k P_k over the ``candidate_k`` (16) nearest pixels, the blend of
  their backbone points: the fusion's input, where more pixels average more of the backbone's
  per-pixel depth noise, while the track stays a fit over the K nearest;
- the track q_ij: with ``fit=affine`` (default) the weighted least-squares fit
  x_k ~ b + A (u_k - c_j), with a ridge ``ridge`` * tr(sum w d d^T) on the slopes, taken at the
  vertex UV: q_ij = b. Sub-pixel and unbiased where the neighbours lie on one side of c_j,
  which a blend is not (on a smooth noise-free UV map 0.001 px mean error against 0.1 px); a
  large ridge tends to the blend. ``fit=idw`` (the reference): q_ij = sum w_k x_k. The
  candidate stays a blend in both: a fit of the points extrapolates across depth edges
  (flying pixels) and leaves far outliers in the fused start.

The vertex counts as visible in view i when its K-th UV distance is below the
``percentile``-th percentile of that view's K-th distances (90; the reference's rule takes 70,
which leaves out 30 % of the vertices of every view, seen or not) and below
``max_distance_factor`` times the view's 20th-percentile distance (5; 0 = off, as the
reference): the 20th percentile is the UV footprint of a well-matched vertex, and in a side view
that sees less than 90 % of the face, this absolute gate drops the vertices hidden behind the
silhouette that the percentile alone admits.
"""

from __future__ import annotations

import os
from typing import Literal

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.geometry import DepthPointMap
from vggtface.plugin import Inputs, Params, Plugin, Result


class KnnUVParams(Params):
    k: int = Field(5, ge=1, le=64, description="Nearest masked pixels the track is fitted to, per vertex and view.")
    candidate_k: int = Field(
        16,
        ge=0,
        le=64,
        description="Nearest masked pixels whose backbone points are blended into the vertex's 3D candidate (the "
        "fusion's input); 0 = k (the reference).",
    )
    percentile: float = Field(
        90.0,
        gt=0.0,
        le=100.0,
        description="Visible when the K-th UV distance is below this percentile of the view's distances (the "
        "reference: 70).",
    )
    mask_threshold: float = Field(0.5, ge=0.0, lt=1.0, description="Pixels with a face mask above this are used.")
    eps: float = Field(1e-6, gt=0.0, description="Added to UV distances before inverting them into weights.")
    max_distance_factor: float = Field(
        5.0,
        ge=0.0,
        description="Also require the K-th UV distance below this multiple of the view's 20th-percentile distance (0 = "
            "off, the reference).",
    )
    fit: Literal["idw", "affine"] = Field(
        "affine",
        description="the track: idw = the inverse-UV-distance blend of the K neighbours' pixel centres (the "
            "reference); affine = their weighted "
        "affine fit over the UV offsets, taken at the vertex UV (sub-pixel, unbiased where the neighbours lie on one "
        "side)",
    )
    ridge: float = Field(
        0.01,
        ge=0.0,
        description="fit=affine: the slopes' ridge, relative to the neighbours' UV spread (large: towards the idw "
            "blend)",
    )
    resample: Literal["masked", "bilinear"] = Field(
        "masked",
        description="UV maps at another size than the depth: masked = bilinear over face pixels only; bilinear = the "
            "reference (blends in off-face UVs at the silhouette).",
    )


def resample(maps: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resampling of [V,hu,wu,C] or [V,hu,wu] maps to [V,h,w,...] (half-pixel centres)."""
    if maps.shape[1:3] == (height, width):
        return maps.astype(np.float32, copy=False)
    out = np.empty((len(maps), height, width) + maps.shape[3:], np.float32)
    for i, m in enumerate(maps):
        _resize(m, out[i])
    return out


def _resize(image: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``image`` [hu,wu] or [hu,wu,C] bilinearly resampled (OpenCV, half-pixel centres) into ``out``
    [h,w,...]; returns ``out``."""
    import cv2

    out[...] = cv2.resize(
        np.ascontiguousarray(image, dtype=np.float32), (out.shape[1], out.shape[0]), interpolation=cv2.INTER_LINEAR
    ).reshape(out.shape)
    return out


def resample_masked_uv(uv: np.ndarray, mask: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """UV [V,h,w,2] and mask [V,h,w] at the backbone resolution, the UV averaged over face pixels only.

    Plain bilinear resampling blends the face's UV with the UV predicted off the face at the
    silhouette, giving pixels a UV that belongs elsewhere on the face (a track tens of mm
    off). Resampling ``uv * mask`` and dividing by the resampled mask keeps only face UVs.
    """
    if uv.shape[1:3] == (height, width):
        return uv.astype(np.float32, copy=False), mask.astype(np.float32, copy=False)
    out_uv = np.empty((len(uv), height, width, 2), np.float32)
    out_mask = np.empty((len(uv), height, width), np.float32)
    for i in range(len(uv)):
        _masked_view(uv[i], mask[i], out_uv[i], out_mask[i])
    return out_uv, out_mask


def _masked_view(uv: np.ndarray, mask: np.ndarray, out_uv: np.ndarray, out_mask: np.ndarray) -> None:
    """One view of :func:`resample_masked_uv`, written into ``out_uv`` [h,w,2] and ``out_mask`` [h,w]."""
    m = np.asarray(mask, dtype=np.float32)
    _resize(m, out_mask)
    _resize(uv * m[..., None], out_uv)  # the resampled uv * mask, divided below by the resampled mask
    np.divide(out_uv, np.maximum(out_mask, 1e-6)[..., None], out=out_uv)


def _plain_view(uv: np.ndarray, mask: np.ndarray, out_uv: np.ndarray, out_mask: np.ndarray) -> None:
    """One view of :func:`resample` of the UV and the mask (the reference's bilinear)."""
    _resize(mask, out_mask)
    _resize(uv, out_uv)


def affine_at_query(offsets: np.ndarray, weight: np.ndarray, values: np.ndarray, ridge: float = 0.01) -> np.ndarray:
    """The weighted affine fits y ~ b + A d of the neighbours' values over their UV offsets d
    from the query, evaluated at the query (d = 0): b [N,C].

    offsets [N,K,2] (UV units), weight [N,K] (sums to 1), values [N,K,C]. The slopes carry a
    ridge of ``ridge`` x the offsets' weighted second moment (its trace), so that neighbours
    on a line in UV (too few, or a silhouette) fall back towards the weighted mean.
    """
    dx, dy = offsets[..., 0], offsets[..., 1]
    wx, wy = weight * dx, weight * dy
    s0, sx, sy = weight.sum(1), wx.sum(1), wy.sum(1)  # the 3 x 3 normal matrix [[s0 sx sy] [sx sxx sxy] [sy sxy syy]]
    sxx, sxy, syy = (wx * dx).sum(1), (wx * dy).sum(1), (wy * dy).sum(1)
    spread = sxx + syy + 1e-30
    sxx = sxx + ridge * spread
    syy = syy + ridge * spread
    # the intercept is the first row of the inverse (cofactors of the symmetric matrix) times the right-hand side
    c0, c1, c2 = sxx * syy - sxy * sxy, sy * sxy - sx * syy, sx * sxy - sy * sxx
    det = s0 * c0 + sx * c1 + sy * c2
    r0 = np.einsum("nk,nkc->nc", weight, values)
    r1 = np.einsum("nk,nkc->nc", wx, values)
    r2 = np.einsum("nk,nkc->nc", wy, values)
    return (c0[:, None] * r0 + c1[:, None] * r1 + c2[:, None] * r2) / det[:, None]


def knn_uv_tracks(
    template_uvs: np.ndarray,
    uv: np.ndarray,
    mask: np.ndarray,
    points: np.ndarray | DepthPointMap,
    params: KnnUVParams = KnnUVParams(),
    workers: int | None = None,
) -> dict[str, np.ndarray]:
    """Tracks for every vertex and view.

    template_uvs [N,2]; uv [V,hu,wu,2] and mask [V,hu,wu]; points [V,h,w,3] backbone world
    points, or a :class:`DepthPointMap` that unprojects only the neighbours' pixels (the same
    values, without the full maps). UV maps of another size than the points are resampled to
    h x w one view at a time (``params.resample``), so the resampled maps of all views never
    exist at once. Views run on ``workers`` threads (default: up to 4 cores); each view's
    result does not depend on it. Returns tracks [V,N,2] (pixels, +0.5 centres), visible
    [V,N], uv_distance [V,N] (the K-th UV distance), points [V,N,3].
    """
    from concurrent.futures import ThreadPoolExecutor

    from scipy.spatial import cKDTree  # imported here, once, before the threads start

    v, h, w = points.shape[:3]
    n = len(template_uvs)
    out = {
        "tracks": np.zeros((v, n, 2), np.float32),
        "visible": np.zeros((v, n), bool),
        "uv_distance": np.full((v, n), np.inf, np.float32),
        "points": np.zeros((v, n, 3), np.float32),
    }
    queries = np.asarray(template_uvs, np.float64)
    same_size = uv.shape[1:3] == (h, w)
    resample_view = _masked_view if params.resample == "masked" else _plain_view
    workers = max(1, min(v, workers or min(4, os.cpu_count() or 1)))
    scratch = [(np.empty((h, w, 2), np.float32), np.empty((h, w), np.float32)) for _ in range(workers)]

    def one(i: int, slot: int) -> None:
        if same_size:
            uv_i, mask_i = uv[i].astype(np.float32, copy=False), mask[i].astype(np.float32, copy=False)
        else:
            uv_i, mask_i = scratch[slot]
            resample_view(uv[i], mask[i], uv_i, mask_i)
        _view_tracks(queries, uv_i, mask_i, points, i, params, out, cKDTree)

    if workers == 1:
        for i in range(v):
            one(i, 0)
    else:
        with ThreadPoolExecutor(workers) as pool:  # cv2, the KD-tree and numpy release the GIL
            list(pool.map(lambda chunk: [one(i, chunk) for i in range(chunk, v, workers)], range(workers)))
    dist_k = out["uv_distance"]
    dist_k[~np.isfinite(dist_k)] = np.float32(np.finfo(np.float32).max)
    return out


def _view_tracks(
    queries: np.ndarray,
    uv: np.ndarray,
    mask: np.ndarray,
    points,
    i: int,
    params: KnnUVParams,
    out: dict[str, np.ndarray],
    kdtree,
) -> None:
    """View ``i`` of :func:`knn_uv_tracks` from its UV [h,w,2] and mask [h,w] at the points'
    resolution, written into row ``i`` of ``out``'s arrays; ``kdtree`` is scipy's cKDTree."""
    n, w, k = len(queries), mask.shape[1], params.k
    flat = np.flatnonzero(mask.reshape(-1) > params.mask_threshold)
    if len(flat) < k:
        return
    kc = min(params.candidate_k or k, len(flat))
    tree = kdtree(uv.reshape(-1, 2)[flat].astype(np.float64), balanced_tree=False, compact_nodes=False)
    dist, idx = tree.query(queries, k=max(k, kc))
    dist = dist.reshape(n, -1)
    pix = flat[idx.reshape(n, -1)]  # flat pixel index of each neighbour, nearest first
    inverse = 1.0 / (dist + params.eps)
    weight = inverse[:, :k] / inverse[:, :k].sum(axis=1, keepdims=True)
    centres = np.stack([pix[:, :k] % w + 0.5, pix[:, :k] // w + 0.5], axis=-1)  # pixel centres (+0.5)
    if params.fit == "affine":
        offsets = uv.reshape(-1, 2)[pix[:, :k]].astype(np.float64) - queries[:, None, :]
        out["tracks"][i] = affine_at_query(offsets, weight, centres, params.ridge)
    else:
        out["tracks"][i] = np.einsum("nk,nkc->nc", weight, centres)
    blended = pix[:, :kc]
    near = (points.at(i, blended) if isinstance(points, DepthPointMap) else points[i].reshape(-1, 3)[blended]).astype(
        np.float64
    )
    candidate_weight = inverse[:, :kc] / inverse[:, :kc].sum(axis=1, keepdims=True)
    out["points"][i] = np.einsum(
        "nk,nkc->nc", candidate_weight, near
    )  # a blend of real points: a fit extrapolates across depth edges
    dist_k = dist[:, k - 1].astype(np.float32)
    out["uv_distance"][i] = dist_k
    visible = dist_k < np.percentile(dist_k, params.percentile)
    if params.max_distance_factor > 0:
        footprint = np.percentile(dist_k, 20.0)  # the K-th distance of well-matched vertices
        visible &= dist_k < params.max_distance_factor * footprint
    out["visible"][i] = visible


class KnnUVTracks(Plugin):
    stage = "tracks"
    name = "knn-uv"
    version = "5"  # 2: no template copy in the artifact; 3: fit=affine; 4: percentile 90, gate 5; 5: candidate_k 16
    Params = KnnUVParams
    summary = (
        "K nearest masked pixels in UV space, a weighted affine fit at the vertex UV "
        "(fit=idw: the reference's inverse-distance blend)"
    )

    def run(self, inputs: Inputs, params: KnnUVParams) -> Result:
        template, geometry, uvart = inputs["template"], inputs["geometry"], inputs["uv"]
        recomputed = getattr(geometry, "recomputed", None)  # a store's Artifact; test doubles are dicts
        if recomputed is not None and recomputed("points"):  # only the neighbours' pixels are unprojected
            points = DepthPointMap(geometry["depth"], geometry["intrinsic"], geometry["extrinsic"])
        else:
            points = geometry["points"]
        _, h, w, _ = points.shape
        uv, mask = uvart["uv"], uvart["mask"]
        if uv.shape[0] != points.shape[0]:
            raise UserError(
                f"The uv artifact has {uv.shape[0]} views but the geometry artifact has {points.shape[0]}; re-run both "
                "stages on the same frames."
            )
        out = knn_uv_tracks(template["uvs"], uv, mask, points, params)
        seen = out["visible"].any(axis=0)
        attrs = {
            "image_size": [int(w), int(h)],
            "visible_per_view": out["visible"].sum(axis=1).tolist(),
            "vertices_seen": int(seen.sum()),
            "vertices_seen_by_fewer_than_two": int((out["visible"].sum(axis=0) < 2).sum()),
        }
        return Result(arrays=out, attrs=attrs)
