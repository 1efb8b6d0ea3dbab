"""The min-reprojection rule: per template vertex, the per-view candidate point whose projection
into the views that see the vertex has the least total pixel error.

Shared by the ``min-reprojection`` fusion (the reference code's start) and the TopBA solvers'
start check. Cameras are OpenCV camera-from-world extrinsics [V,3,4] and pixel intrinsics
[V,3,3]; tracks are pixels.
"""

from __future__ import annotations

import numpy as np


def min_reprojection_fusion(
    candidates: np.ndarray,
    visible: np.ndarray,
    tracks: np.ndarray,
    intrinsics: np.ndarray,
    extrinsics: np.ndarray,
    only_visible: bool = True,
    chunk_elements: int = 1 << 18,
) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex, the candidate X_ij with the least sum over seeing views k of ||pi_k(X_ij) - q_kj||.

    candidates [V,N,3] (world), visible [V,N], tracks [V,N,2] (px), intrinsics [V,3,3],
    extrinsics [V,3,4]. ``only_visible`` restricts candidates to views that see the vertex
    (the reference also considers candidates from views that do not see it:
    ``only_visible=False``). Returns fused [N,3] float64 and seen [N].

    Only the candidates in the running are projected, by the projection matrices
    P_k = K_k [R_k|t_k] applied coordinate by coordinate (elementwise float64), in chunks of
    about ``chunk_elements`` (candidate, view) entries, so the temporaries stay a few MB whatever
    the number of views (no V x V x N array). The work is sum_j (candidates of j) x V. Ties go
    to the lowest view index.
    """
    v, n, _ = candidates.shape
    vis = np.asarray(visible, bool)
    proj = np.matmul(np.asarray(intrinsics, np.float64), np.asarray(extrinsics, np.float64))  # [V,3,4]
    weight = vis.T.astype(np.float64)  # [N, V]
    qx = np.asarray(tracks[..., 0], np.float64).T  # [N, V]
    qy = np.asarray(tracks[..., 1], np.float64).T
    cand = np.asarray(candidates)
    best = np.zeros(n, np.intp)
    per_vertex = max(1, int(vis.sum(axis=0).max()) if only_visible else v)
    step = max(1, int(chunk_elements) // max(per_vertex * v, 1))

    def row(x: np.ndarray, y: np.ndarray, z: np.ndarray, r: int) -> np.ndarray:
        out = x * proj[:, r, 0]
        out += y * proj[:, r, 1]
        out += z * proj[:, r, 2]
        out += proj[:, r, 3]
        return out  # [pair, view k]

    for s in range(0, n, step):
        stop = min(n, s + step)
        c = stop - s
        running = vis[:, s:stop] if only_visible else np.ones((v, c), bool)
        view_i, vert = np.nonzero(running)  # (candidate view, vertex in chunk) pairs
        if not len(vert):
            continue
        world = cand[view_i, s + vert].astype(np.float64)
        x, y, z = world[:, 0:1], world[:, 1:2], world[:, 2:3]
        depth = row(x, y, z, 2)
        depth[np.abs(depth) < 1e-12] = 1e-12
        du = row(x, y, z, 0)
        du /= depth
        du -= qx[s + vert]
        dv = row(x, y, z, 1)
        dv /= depth
        dv -= qy[s + vert]
        du *= du
        dv *= dv
        du += dv
        err = np.sqrt(du, out=du)
        total = np.full((v, c), np.inf)
        total[view_i, vert] = np.einsum("pk,pk->p", err, weight[s + vert])
        best[s:stop] = np.argmin(total, axis=0)
    fused = cand[best, np.arange(n)].astype(np.float64)
    return fused, vis.any(axis=0)
