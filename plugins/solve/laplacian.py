"""The Laplacian term of TopBA over the template topology, and its scale-free weight.

Term: 1/2 * mu * sum_j ||(L p)_j - b_j||^2 with
- ``uniform`` (the paper): (L p)_j = p_j - mean of its 1-ring, b = 0;
- ``template-delta``: the same operator on the displacement from the template aligned
  (similarity, Umeyama) to the current points, b = L T_aligned: keeps the template's shape where
  tracks are missing instead of flattening it;
- ``cotangent`` weights (optional, with either variant): cotangent-weighted ring means
  (clamped at zero), computed on the template.
The weight mu = lambda * s^2 * n_obs: s = pixels per world unit at the face (median focal / median
depth of the start points), n_obs = mean number of used tracks per vertex. So lambda is
dimensionless: a Laplacian residual of d world units costs like d*s*sqrt(lambda) px on every
track of the vertex; it does not change with the scene's arbitrary scale, the image size or
the number of views.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import apply_similarity, project_views, umeyama


def adjacency(faces: np.ndarray, n: int):
    """Symmetric 0/1 vertex adjacency (scipy CSR [N,N]) from triangles [F,3]."""
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    a.data[:] = 1.0
    return a


def cotangent_weights(vertices: np.ndarray, faces: np.ndarray):
    """Cotangent edge weights (CSR [N,N], symmetric, clamped at >= 0) of a triangle mesh."""
    import scipy.sparse as sp

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = f[:, (k + 1) % 3], f[:, (k + 2) % 3], f[:, k]
        e1, e2 = v[i] - v[o], v[j] - v[o]
        cot = np.einsum("ij,ij->i", e1, e2) / np.maximum(np.linalg.norm(np.cross(e1, e2), axis=1), 1e-30)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]
    w = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    w.data = np.maximum(w.data, 0.0)
    w.eliminate_zeros()
    return w


def laplacian_matrix(faces: np.ndarray, n: int, weights: str = "uniform", vertices: np.ndarray | None = None):
    """L = I - D^-1 W (CSR [N,N]); rows of isolated vertices are zero."""
    import scipy.sparse as sp

    if weights == "uniform":
        w = adjacency(faces, n)
    elif weights == "cotangent":
        if vertices is None:
            raise ValueError("cotangent weights need the template vertices")
        w = cotangent_weights(vertices, faces)
        # vertices whose cotangent weights all vanish fall back to uniform weights
        deg = np.asarray(w.sum(1)).ravel()
        if (deg <= 0).any():
            a = adjacency(faces, n)
            fix = sp.diags((deg <= 0).astype(np.float64))
            w = w + fix @ a
    else:
        raise ValueError(f"unknown Laplacian weights {weights!r}")
    deg = np.asarray(w.sum(1)).ravel()
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1e-300), 0.0)
    lap = sp.identity(n, format="csr") - sp.diags(inv) @ w
    lap = lap.tocsr()
    # isolated vertices: zero row (no constraint)
    iso = deg <= 0
    if iso.any():
        lap = sp.diags((~iso).astype(np.float64)) @ lap
    return lap.tocsr()


def aligned_template(template: np.ndarray, points: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The template [N,3] similarity-aligned (Umeyama) to ``points`` over ``mask``."""
    m = np.ones(len(points), bool) if mask is None else mask
    s, r, t = umeyama(template[m], points[m])
    return apply_similarity(template, s, r, t)


def laplacian_target(
    lap, variant: str, template: np.ndarray, points: np.ndarray, mask: np.ndarray | None
) -> np.ndarray:
    """b [N,3]: zero for ``uniform``, L @ aligned template for ``template-delta``."""
    if variant == "uniform":
        return np.zeros((lap.shape[0], 3))
    if variant == "template-delta":
        return lap @ aligned_template(template, points, mask)
    raise ValueError(f"unknown Laplacian variant {variant!r}")


def pixels_per_unit(points: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray, mask: np.ndarray) -> float:
    """Median focal / median camera depth of the points over the used tracks (px per world unit)."""
    _, z = project_views(points, intrinsic, extrinsic)
    zs = z[mask & (z > 0)]
    f = np.median(0.5 * (intrinsic[:, 0, 0] + intrinsic[:, 1, 1]))
    return float(f / np.median(zs)) if zs.size else float(f / np.median(np.abs(z)))


def laplacian_weight(lam: float, points, intrinsic, extrinsic, used: np.ndarray) -> float:
    """mu = lambda * s^2 * mean tracks per vertex (see the module doc)."""
    s = pixels_per_unit(points, intrinsic, extrinsic, used)
    n_obs = max(float(used.sum()) / max(used.shape[1], 1), 1.0)
    return float(lam * s * s * n_obs)


def laplacian_cost(points: np.ndarray, lap, target: np.ndarray, mu: float) -> float:
    """1/2 mu sum_j ||(L p)_j - b_j||^2."""
    r = lap @ np.asarray(points, dtype=np.float64) - target
    return float(0.5 * mu * np.sum(r * r))


def row_clusters(lap, size: int) -> list[np.ndarray]:
    """Partition the rows of L into compact groups of about ``size`` vertices (breadth-first
    region growing on L's pattern), so one Ceres residual block covers a small mesh patch."""
    lap = lap.tocsr()
    n = lap.shape[0]
    indptr, indices = lap.indptr, lap.indices
    assigned = np.zeros(n, bool)
    clusters: list[np.ndarray] = []
    for seed in range(n):
        if assigned[seed]:
            continue
        group = [seed]
        assigned[seed] = True
        head = 0
        while head < len(group) and len(group) < size:
            v = group[head]
            head += 1
            for u in indices[indptr[v] : indptr[v + 1]]:
                if not assigned[u]:
                    assigned[u] = True
                    group.append(int(u))
                    if len(group) >= size:
                        break
        clusters.append(np.asarray(group, dtype=np.int64))
    return clusters
