"""Folded triangles untangled in the surface's tangent plane, the surface's shape left as it is.

A face is folded when its normal points against the same face of the template similarity-aligned
(Umeyama) to the points over ``mask`` (the mesh stage's criterion: the topology is the
template's, so only folds turn a face over); with ``angle`` below 90 degrees, also when it is
tilted more than ``angle`` from it (a sliver nearly turned over). Each pass moves every vertex j of a folded face by

    p_j <- p_j + (I - n_j n_j^T) (c_j - p_j)

with n_j the aligned template's unit vertex normal and c_j the mean of its 1-ring neighbours
(for a vertex on the mesh's boundary, the mean of its two boundary neighbours): the tangential
part of one umbrella-smoothing step, so the vertex slides along the surface back among its
neighbours and the surface does not move along its normal. Passes repeat while folds are left,
at most ``passes`` times. Lengths in the points' units.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import vertex_normals

from .laplacian import adjacency, aligned_template

PASSES = 60
"""Passes of the unfold at most (each moves the vertices of the faces still folded)."""


def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals [F,3] (the cross product of two edges, by the faces' winding)."""
    return np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])


def tilted(points: np.ndarray, faces: np.ndarray, reference: np.ndarray, angle: float) -> np.ndarray:
    """Faces [F] bool whose normal is more than ``angle`` degrees from the unit ``reference`` normals
    [F,3] (90: those that point against them, folded)."""
    normals = face_normals(points, faces)
    limit = 0.0 if angle >= 90.0 else np.cos(np.radians(angle)) * np.linalg.norm(normals, axis=1)
    return np.einsum("ij,ij->i", normals, reference) < limit


def boundary_adjacency(faces: np.ndarray, n: int):
    """(CSR [N,N] adjacency along the mesh's boundary edges, bool [N] on the boundary)."""
    import scipy.sparse as sp

    f = np.asarray(faces, dtype=np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    rim = uniq[counts == 1]
    on = np.zeros(n, bool)
    on[rim.ravel()] = True
    adj = sp.coo_matrix(
        (np.ones(2 * len(rim)), (np.r_[rim[:, 0], rim[:, 1]], np.r_[rim[:, 1], rim[:, 0]])), shape=(n, n)
    ).tocsr()
    return adj, on


def unfold(
    points: np.ndarray,
    faces: np.ndarray,
    template: np.ndarray,
    mask: np.ndarray | None = None,
    passes: int | None = None,
    angle: float = 90.0,
) -> tuple[np.ndarray, dict]:
    """(points [N,3] with their folds untangled, {"folded_before", "folded_after", "passes",
    "vertices_moved"}) (module doc)."""
    passes = PASSES if passes is None else passes
    p = np.array(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(p)
    aligned = aligned_template(np.asarray(template, dtype=np.float64), p, mask)
    reference = face_normals(aligned, f)
    reference /= np.maximum(np.linalg.norm(reference, axis=1, keepdims=True), 1e-300)
    folded = tilted(p, f, reference, angle)
    before = int(folded.sum())
    if not before:
        return p, {"folded_before": 0, "folded_after": 0, "passes": 0, "vertices_moved": 0}
    normals = vertex_normals(aligned, f)
    ring = adjacency(f, n)
    degree = np.asarray(ring.sum(1)).ravel()
    rim, on_rim = boundary_adjacency(f, n)
    rim_degree = np.asarray(rim.sum(1)).ravel()
    moved = np.zeros(n, bool)
    done = 0
    while folded.any() and done < passes:
        sel = np.unique(f[folded].ravel())
        centre = (ring[sel] @ p) / np.maximum(degree[sel], 1)[:, None]
        edge = on_rim[sel]
        centre[edge] = (rim[sel[edge]] @ p) / np.maximum(rim_degree[sel[edge]], 1)[:, None]
        step = centre - p[sel]
        step -= np.einsum("ij,ij->i", step, normals[sel])[:, None] * normals[sel]
        p[sel] += step
        moved[sel] = True
        done += 1
        changed = np.zeros(n, bool)
        changed[sel] = True
        touched = changed[f].any(axis=1)  # only these faces' normals changed
        folded[touched] = tilted(p, f[touched], reference[touched], angle)
    return p, {
        "folded_before": before,
        "folded_after": int(folded.sum()),
        "passes": done,
        "vertices_moved": int(moved.sum()),
    }
