"""Folded triangles untangled, the surface's shape left as it is where it can be.

A face is folded when its normal points against the same face of the template similarity-aligned
(Umeyama) to the points over ``mask`` (the mesh stage's criterion: the topology is the
template's, so only folds turn a face over); with ``angle`` below 90 degrees, also when it is
tilted more than ``angle`` from it (a sliver nearly turned over). Three kinds of pass, each moving
the vertices j of the faces still folded (the third, also the rings around them):

1. tangential (up to ``passes``):  p_j <- p_j + (I - n_j n_j^T) (c_j - p_j)
   with n_j the aligned template's unit vertex normal and c_j the mean of its 1-ring neighbours
   (for a vertex on the mesh's boundary, the mean of its two boundary neighbours): the tangential
   part of one umbrella-smoothing step, so the vertex slides along the surface back among its
   neighbours and the surface does not move along its normal;
2. local (up to ``passes`` more, for what the first left):  p_j <- m_j + s_j R_j (T_j - t_j)
   with T the aligned template, t_j and m_j the means of j's 1-ring in T and in the points, and
   (s_j, R_j) the similarity (Umeyama) that best maps T's 1-ring onto the points' 1-ring: the
   vertex goes where the template's own star, fitted to its neighbours, puts it. This undoes a
   fold the ring mean cannot (a vertex the template puts far from its neighbours' mean, most often
   on the boundary), at the cost of the vertex's offset along the normal;
3. patch (k = 1 .. ``PATCH_RINGS``, for what the first two left): the vertices of the faces still
   folded, grown by k rings, form patches; each patch P, with A its anchors (the vertices next to
   P outside it), becomes the template's patch placed by the similarity S_P (Umeyama) that best
   maps the template's anchors onto the points' anchors, plus a harmonic residual:
   p_i <- S_P(T_i) + r_i for i in P, with  sum_{k ~ i} w_ik (r_i - r_k) = 0  and
   r_a = p_a - S_P(T_a) on the anchors, w the template's cotangent weights (clamped at 0, plus
   ``FLOOR`` times their mean on every edge, so that each patch stays connected): the patch takes
   the template's shape, bent to meet the points around it without a seam, the bend spread over
   the template's surface rather than crowded into its slivers.
   Each patch is kept only where it leaves fewer of its faces folded. This undoes a cluster of
   folds whose 1-rings are themselves folded.

Passes stop when no fold is left, and passes of the first two kinds once ``STALL`` of them in a row
have not left fewer faces folded than the fewest so far (the faces left then are the next kind's).
Lengths in the points' units.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import half_edges, k_ring, umeyama, vertex_normals

from .laplacian import adjacency, aligned_template, cotangent_weights

PASSES = 60
"""Passes of each kind at most (each moves the vertices of the faces still folded)."""

STALL = 10
"""Passes of one kind in a row that leave no fewer faces folded than the fewest so far end that kind."""

PATCH_RINGS = 4
"""Patch passes at most: pass k grows the folded faces' vertices by k rings."""

FLOOR = 1e-3
"""The patch's edge weight added to the cotangent weight, in units of their mean."""


def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals [F,3] (the cross product of two edges, by the faces' winding)."""
    return np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])


def tilted(points: np.ndarray, faces: np.ndarray, reference: np.ndarray, angle: float) -> np.ndarray:
    """Faces [F] bool whose normal is more than ``angle`` degrees from the unit ``reference`` normals
    [F,3] (90: those that point against them, folded)."""
    normals = face_normals(points, faces)
    limit = 0.0 if angle >= 90.0 else np.cos(np.radians(angle)) * np.linalg.norm(normals, axis=1)
    return np.einsum("ij,ij->i", normals, reference) <= limit


def boundary_adjacency(faces: np.ndarray, n: int):
    """(CSR [N,N] adjacency along the mesh's boundary edges, bool [N] on the boundary)."""
    import scipy.sparse as sp

    edges = np.sort(half_edges(faces), axis=1)
    keys, counts = np.unique(edges[:, 0] * n + edges[:, 1], return_counts=True)  # one integer per edge
    once = keys[counts == 1]
    rim = np.stack([once // n, once % n], axis=1)
    on = np.zeros(n, bool)
    on[rim.ravel()] = True
    adj = sp.coo_matrix(
        (np.ones(2 * len(rim)), (np.r_[rim[:, 0], rim[:, 1]], np.r_[rim[:, 1], rim[:, 0]])), shape=(n, n)
    ).tocsr()
    return adj, on


def row_entries(csr, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(owner [E]: the position in ``rows`` of each entry, column [E], value [E]) of the stored entries of
    the CSR matrix's ``rows``, row by row in storage order (``csr[rows].tocoo()`` without building it)."""
    start, stop = csr.indptr[rows], csr.indptr[np.asarray(rows) + 1]
    count = stop - start
    owner = np.repeat(np.arange(len(count)), count)
    at = np.repeat(start - (np.cumsum(count) - count), count) + np.arange(int(count.sum()))
    return owner, csr.indices[at], csr.data[at]


def row_sums(owner: np.ndarray, weight: np.ndarray, values: np.ndarray, rows: int) -> np.ndarray:
    """[rows, C]: for each row, the sum over its entries of weight * values [E, C] (with :func:`row_entries`'
    owner and value, and values = x[column]: ``csr[rows] @ x``, summed in the same order)."""
    out = np.empty((rows, values.shape[1]))
    for k in range(values.shape[1]):
        out[:, k] = np.bincount(owner, weights=weight * values[:, k], minlength=rows)
    return out


def ring_similarity_targets(
    points: np.ndarray, aligned: np.ndarray, ring, degree: np.ndarray, sel: np.ndarray
) -> np.ndarray:
    """m_j + s_j R_j (T_j - t_j) [len(sel),3] for the vertices ``sel`` (the local pass of the module
    doc; ``ring``: 0/1 adjacency CSR, ``degree``: its row sums). A vertex whose neighbours lie on a
    line in the template or in the points (two neighbours, or a degenerate ring) leaves the rotation
    about that line open: it keeps its position."""
    rows, cols, value = row_entries(ring, sel)
    count = np.maximum(degree[sel], 1)[:, None]
    m = row_sums(rows, value, points[cols], len(sel)) / count
    t = row_sums(rows, value, aligned[cols], len(sel)) / count
    a = aligned[cols] - t[rows]
    b = points[cols] - m[rows]
    cov = np.zeros((len(sel), 3, 3))
    np.add.at(cov, rows, a[:, :, None] * b[:, None, :])  # sum_k a_k b_k^T
    spread = np.bincount(rows, weights=np.einsum("ij,ij->i", a, a), minlength=len(sel))
    u, sig, vt = np.linalg.svd(cov)
    sign = np.ones((len(sel), 3))
    sign[:, 2] = np.sign(np.linalg.det(u @ vt))
    rot = np.einsum("nji,nj,nkj->nik", vt, sign, u)  # V diag(sign) U^T: a -> b
    scale = (sig * sign).sum(1) / np.maximum(spread, 1e-300)
    target = m + scale[:, None] * np.einsum("nij,nj->ni", rot, aligned[sel] - t)
    open_rotation = sig[:, 1] <= 1e-9 * np.maximum(sig[:, 0], 1e-300)
    target[open_rotation] = points[sel[open_rotation]]
    return target


def patch_weights(template: np.ndarray, faces: np.ndarray, ring):
    """w (CSR [N,N], symmetric, > 0 on every edge of ``ring``): the template's cotangent weights
    clamped at 0 plus ``FLOOR`` times their mean (module doc)."""
    cot = cotangent_weights(template, faces)
    return (cot + (FLOOR * cot.data.mean()) * ring).tocsr()


def patch_targets(
    points: np.ndarray, aligned: np.ndarray, ring, region: np.ndarray, weights
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S_P(T_i) + r_i [region.sum(),3] for the vertices of ``region`` (bool [N]) in index order,
    their patch [region.sum()], placed bool [patches]) (the patch pass of the module doc; a patch is
    a connected piece of ``region``; ``ring``: 0/1 adjacency CSR; ``weights``: the harmonic
    residual's edge weights, CSR [N,N] on ``ring``'s edges, e.g. :func:`patch_weights`). A patch
    with fewer than three anchors (a whole piece of the mesh, or one pinned by one or two vertices)
    is not placed: nothing fixes its similarity, and its targets are its points; nor is a patch whose
    placement is not finite."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import spsolve

    inside = np.flatnonzero(region)
    rows_in = ring[inside]
    within = rows_in[:, inside]
    count, label = connected_components(within, directed=False)
    anchor = ((ring @ region.astype(np.float64)) > 0) & ~region
    outside = np.flatnonzero(anchor)
    edges = rows_in[:, outside].tocoo()  # patch vertex -> anchor, one row per edge
    patch = label[edges.row]
    scale = np.ones(count)
    rotation = np.tile(np.eye(3), (count, 1, 1))
    shift = np.zeros((count, 3))
    placed = np.zeros(count, bool)
    for c in range(count):
        mine = outside[np.unique(edges.col[patch == c])]
        if len(mine) >= 3:
            scale[c], rotation[c], shift[c] = umeyama(aligned[mine], points[mine])
            placed[c] = True

    def moved(vertices: np.ndarray, patches: np.ndarray) -> np.ndarray:
        rotated = np.einsum("nij,nj->ni", rotation[patches], aligned[vertices])
        return scale[patches, None] * rotated + shift[patches]

    w_in = weights[inside]
    w_edge = np.asarray(w_in[edges.row, outside[edges.col]]).ravel()
    residual = points[outside[edges.col]] - moved(outside[edges.col], patch)  # r_a, per edge
    pull = np.zeros((len(inside), 3))
    np.add.at(pull, edges.row, w_edge[:, None] * residual)
    degree = np.asarray(w_in.sum(1)).ravel()
    harmonic = (sp.diags(degree) - w_in[:, inside]).tocsr()
    solved = placed[label]  # the patches are not adjacent: each one's system stands alone
    target = points[inside].copy()
    if solved.any():
        rows = np.flatnonzero(solved)
        r = spsolve(harmonic[rows][:, rows].tocsc(), pull[rows]).reshape(len(rows), 3)
        target[rows] = moved(inside[rows], label[rows]) + r
    broken = np.bincount(label, weights=(~np.isfinite(target).all(axis=1)).astype(np.float64), minlength=count) > 0
    target[broken[label]] = points[inside[broken[label]]]  # a placement that is not finite is not made
    return target, label, placed & ~broken


def patch_folds(
    points: np.ndarray,
    faces: np.ndarray,
    aligned: np.ndarray,
    ring,
    reference: np.ndarray,
    folded: np.ndarray,
    angle: float,
    passes: int,
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """(points [N,3], folded faces bool [F], passes that kept a patch, vertices patched bool [N]) after
    up to ``passes`` patch passes (module doc, 3.) on ``points`` whose faces ``folded`` are still
    folded against the unit ``reference`` normals [F,3] of the ``aligned`` template."""
    n = len(points)
    p = points.copy()
    folded = folded.copy()
    patched = np.zeros(n, bool)
    kept = 0
    weights = patch_weights(aligned, faces, ring) if folded.any() else None
    for rings in range(1, passes + 1):
        if not folded.any():
            break
        inside = k_ring(faces, np.unique(faces[folded]), rings, n).astype(np.int64)
        region = np.zeros(n, bool)
        region[inside] = True
        target, label, placed = patch_targets(p, aligned, ring, region, weights)
        trial = p.copy()
        trial[inside] = target
        of_patch = np.full(n, -1)
        of_patch[inside] = label
        face_patch = of_patch[faces].max(axis=1)  # a face touches one patch at most (patches are not adjacent)
        near = face_patch >= 0
        now = tilted(trial, faces[near], reference[near], angle)
        fewer = np.bincount(face_patch[near], weights=folded[near].astype(np.float64) - now, minlength=len(placed))
        taken = placed & (fewer > 0)  # each patch kept only where it leaves fewer of its faces folded
        if not taken.any():
            continue
        chosen = inside[taken[label]]
        p[chosen] = trial[chosen]
        folded[near] = np.where(taken[face_patch[near]], now, folded[near])
        patched[chosen] = True
        kept += 1
    return p, folded, kept, patched


def unfold(
    points: np.ndarray,
    faces: np.ndarray,
    template: np.ndarray,
    mask: np.ndarray | None = None,
    passes: int | None = None,
    angle: float = 90.0,
    local_passes: int | None = None,
    patch_passes: int | None = None,
) -> tuple[np.ndarray, dict]:
    """(points [N,3] with their folds untangled, {"folded_before", "folded_after", "passes",
    "local_passes", "patch_passes", "vertices_moved", "vertices_moved_locally", "vertices_patched"})
    (module doc; ``passes``, ``local_passes``: at most this many of each kind, default ``PASSES``;
    ``patch_passes``: at most this many, default ``PATCH_RINGS``; "patch_passes" counts those that
    kept a patch)."""
    import scipy.sparse as sp

    limit = {
        "tangential": PASSES if passes is None else passes,
        "local": PASSES if local_passes is None else local_passes,
    }
    p = np.array(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(p)
    aligned = aligned_template(np.asarray(template, dtype=np.float64), p, mask)
    reference = face_normals(aligned, f)
    reference /= np.maximum(np.linalg.norm(reference, axis=1, keepdims=True), 1e-300)
    folded = tilted(p, f, reference, angle)
    before = int(folded.sum())
    if not before:
        return p, {
            "folded_before": 0,
            "folded_after": 0,
            "passes": 0,
            "local_passes": 0,
            "patch_passes": 0,
            "vertices_moved": 0,
            "vertices_moved_locally": 0,
            "vertices_patched": 0,
        }
    normals = vertex_normals(aligned, f)
    ring = adjacency(f, n)
    degree = np.asarray(ring.sum(1)).ravel()
    rim, on_rim = boundary_adjacency(f, n)
    rim_degree = np.asarray(rim.sum(1)).ravel()
    incidence = sp.csr_matrix((np.ones(f.size), (f.ravel(), np.repeat(np.arange(len(f)), 3))), shape=(n, len(f)))
    moved = {"tangential": np.zeros(n, bool), "local": np.zeros(n, bool)}
    done = {"tangential": 0, "local": 0}
    for kind in ("tangential", "local"):
        fewest, stalled = int(folded.sum()), 0
        while folded.any() and done[kind] < limit[kind] and stalled < STALL:
            sel = np.unique(f[folded].ravel())
            if kind == "tangential":
                owner, cols, value = row_entries(ring, sel)
                centre = row_sums(owner, value, p[cols], len(sel)) / np.maximum(degree[sel], 1)[:, None]
                edge = np.flatnonzero(on_rim[sel])
                owner, cols, value = row_entries(rim, sel[edge])
                rim_count = np.maximum(rim_degree[sel[edge]], 1)[:, None]
                centre[edge] = row_sums(owner, value, p[cols], len(edge)) / rim_count
                step = centre - p[sel]
                step -= np.einsum("ij,ij->i", step, normals[sel])[:, None] * normals[sel]
                p[sel] += step
            else:
                p[sel] = ring_similarity_targets(p, aligned, ring, degree, sel)
            moved[kind][sel] = True
            done[kind] += 1
            touched = np.unique(row_entries(incidence, sel)[1])  # only these faces' normals changed
            folded[touched] = tilted(p, f[touched], reference[touched], angle)
            count = int(folded.sum())
            fewest, stalled = (count, 0) if count < fewest else (fewest, stalled + 1)
    rings = PATCH_RINGS if patch_passes is None else patch_passes
    p, folded, kept, patched = patch_folds(p, f, aligned, ring, reference, folded, angle, rings)
    return p, {
        "folded_before": before,
        "folded_after": int(folded.sum()),
        "passes": done["tangential"],
        "local_passes": done["local"],
        "patch_passes": kept,
        "vertices_moved": int((moved["tangential"] | moved["local"] | patched).sum()),
        "vertices_moved_locally": int(moved["local"].sum()),
        "vertices_patched": int(patched.sum()),
    }
