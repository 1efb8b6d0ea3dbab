"""Mesh evaluation against a ground truth: alignment, per-vertex error and chamfer, in mm.

Alignment: a similarity (scale, rotation, translation; Umeyama) of the predicted vertices onto
corresponding ground-truth vertices when both meshes are known to share the template: the same
vertex count and the same faces (``index``), the ``kept`` array of the mesh artifact the file
was written into with a ground truth of the template's vertex count whose faces hold every
predicted face mapped through ``kept`` (or a ground truth in a mesh artifact of the same
template), or equal per-vertex UVs under which the faces agree likewise (``uv``). Otherwise
(a scan, another topology) a similarity ICP (point-to-plane, trimmed) onto the ground-truth
surface from principal-axes starts, and no per-vertex error.

Distances are exact point-to-triangle distances, with candidate triangles from scipy cKDTrees
on the triangle centroids (one per radius class) and a bound that proves no other triangle is
closer (see :class:`SurfaceQuery`; trimesh.proximity is not used: it needs rtree).
Chamfer uses area-uniform surface samples (seeded) of each mesh against the other's surface,
both ways. Lengths are in mm assuming the ground truth is in metres (``gt_unit_m`` says
otherwise).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vggtface.geometry import apply_similarity, half_edges, rotation_from_vector, umeyama
from vggtface.errors import UserError

Similarity = tuple[float, np.ndarray, np.ndarray]


# --- geometry kernels ----------------------------------------------------------------------


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest points [M,3] on triangles (a, b, c) [M,3] each to points p [M,3] (row-wise),
    by the Voronoi-region tests of the triangle's vertices, edges and face."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4

    def ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
        return num / np.where(np.abs(den) < 1e-300, 1.0, den)

    t_ab = ratio(d1, d1 - d3)[:, None]
    t_ac = ratio(d2, d2 - d6)[:, None]
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))[:, None]
    denom = va + vb + vc
    v_in = ratio(vb, denom)[:, None]
    w_in = ratio(vc, denom)[:, None]
    conds = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    choices = [a, b, a + t_ab * ab, c, a + t_ac * ac, b + t_bc * (c - b)]
    out = a + v_in * ab + w_in * ac
    for cond, val in zip(reversed(conds), reversed(choices)):
        out = np.where(cond[:, None], val, out)
    return out


class SurfaceQuery:
    """Exact closest points on a fixed triangle mesh, for many queries (trees built once).

    Triangles are grouped by circumscribing radius (factors of two of the median), each group
    with a cKDTree on its centroids. A query first checks the ``k`` nearest centroids of every
    group; the answer is proven exact when, in every group, the k-th centroid distance minus
    the group's largest radius is no less than the best distance found (no other triangle can
    be closer). The few points that fail the proof get a ball query of all centroids within
    (best distance + radius), which cannot miss the closest triangle.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, k: int = 8):
        from scipy.spatial import cKDTree

        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if len(f) == 0:
            raise ValueError("the mesh has no faces")
        self.tri = v[f]  # [F,3,3]
        cen = self.tri.mean(axis=1)
        rad = np.linalg.norm(self.tri - cen[:, None], axis=2).max(axis=1)
        base = max(float(np.median(rad)), 1e-300)
        level = np.floor(np.log2(np.maximum(rad / base, 1.0))).astype(np.int64)
        self.groups = []
        for lv in np.unique(level):
            ids = np.nonzero(level == lv)[0]
            self.groups.append((ids, cKDTree(cen[ids]), float(rad[ids].max()) * (1 + 1e-9) + 1e-12))
        self.k = k

    def _pairs(self, p: np.ndarray, owner: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Best (point, squared distance, triangle) per owner over candidate pairs."""
        t = self.tri[cand]
        q = closest_point_on_triangles(p[owner], t[:, 0], t[:, 1], t[:, 2])
        d2 = np.sum((q - p[owner]) ** 2, axis=1)
        order = np.lexsort((d2, owner))  # by owner, nearest first
        first = order[np.searchsorted(owner[order], np.arange(len(p)))]
        return q[first], d2[first], cand[first]

    def closest(
        self, points: np.ndarray, chunk: int = 8192, exact: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(closest points [M,3], distances [M], triangle index [M]) for points [M,3]; float64.

        ``exact=False`` skips the proof (the best of the k nearest centroids per group: exact
        for points near a regular mesh, an upper bound otherwise; used inside ICP).
        """
        p_all = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out_p = np.empty_like(p_all)
        out_d2 = np.empty(len(p_all))
        out_f = np.empty(len(p_all), dtype=np.int64)
        for s in range(0, len(p_all), chunk):
            p = p_all[s : s + chunk]
            owners, cands, bounds = [], [], []
            for ids, tree, r in self.groups:
                k = min(self.k, len(ids))
                dk, ik = tree.query(p, k=k)
                dk, ik = dk.reshape(len(p), k), ik.reshape(len(p), k)
                owners.append(np.repeat(np.arange(len(p)), k))
                cands.append(ids[ik].ravel())
                bounds.append(np.full(len(p), np.inf) if k == len(ids) else dk[:, -1] - r)
            q, d2, tri = self._pairs(p, np.concatenate(owners), np.concatenate(cands))
            unproven = np.nonzero(np.sqrt(d2) > np.min(bounds, axis=0))[0] if exact else np.zeros(0, dtype=np.int64)
            if len(unproven):
                pu, du = p[unproven], np.sqrt(d2[unproven])
                owners, cands = [], []
                for ids, tree, r in self.groups:
                    lists = tree.query_ball_point(pu, du + r)
                    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
                    owners.append(np.repeat(np.arange(len(pu)), counts))
                    cands.append(
                        ids[np.fromiter((i for x in lists for i in x), dtype=np.int64, count=int(counts.sum()))]
                    )
                owners.append(np.arange(len(pu)))  # keep the current best as a candidate
                cands.append(tri[unproven])
                q2, d22, tri2 = self._pairs(pu, np.concatenate(owners), np.concatenate(cands))
                q[unproven], d2[unproven], tri[unproven] = q2, d22, tri2
            out_p[s : s + chunk], out_d2[s : s + chunk], out_f[s : s + chunk] = q, d2, tri
        return out_p, np.sqrt(out_d2), out_f


def closest_points_on_mesh(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(closest points [M,3], distances [M], triangle index [M]) of points [M,3] on a triangle
    mesh; exact, float64 (see :class:`SurfaceQuery`)."""
    return SurfaceQuery(vertices, faces).closest(points)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``count`` area-uniform random points [count,3] on a triangle mesh (seeded)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(f), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s1 = np.sqrt(r1)
    w = np.stack([1 - s1, s1 * (1 - r2), s1 * r2], axis=1)
    return np.einsum("mk,mkj->mj", w, tri[pick])


def _stats(d: np.ndarray) -> dict[str, float]:
    d = np.asarray(d, dtype=np.float64)
    return {
        "mean": float(d.mean()),
        "median": float(np.median(d)),
        "std": float(d.std()),
        "rmse": float(np.sqrt(np.mean(d**2))),
        "max": float(d.max()),
    }


# --- public array-level API ----------------------------------------------------------------


def similarity_transform(pred: np.ndarray, gt: np.ndarray, weights: np.ndarray | None = None) -> Similarity:
    """The least-squares similarity (s, R, t) with s R pred + t ~ gt for corresponding points
    pred, gt [N,3] (Umeyama)."""
    return umeyama(pred, gt, weights)


def similarity_align(pred: np.ndarray, gt: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """pred [N,3] moved onto corresponding gt [N,3] by the least-squares similarity (f8)."""
    return apply_similarity(pred, *similarity_transform(pred, gt, weights))


def per_vertex_error_mm(pred: np.ndarray, gt: np.ndarray, *, align: bool = True, gt_unit_m: float = 1.0) -> np.ndarray:
    """Distances [N] in mm between corresponding vertices, after a similarity alignment of
    pred onto gt (``align=False``: as given). ``gt_unit_m``: metres per ground-truth unit."""
    p = similarity_align(pred, gt) if align else np.asarray(pred, dtype=np.float64)
    return np.linalg.norm(p - np.asarray(gt, dtype=np.float64), axis=1) * 1000.0 * gt_unit_m


def flipped_faces(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces [F] (bool) whose normal points against the same face of the ground truth: pred and
    gt [N,3] are corresponding vertices, already aligned (a similarity keeps orientation), faces
    [F,3] index both. A face of zero area on either side counts as flipped (a fold's edge)."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n_p = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    n_g = np.cross(g[f[:, 1]] - g[f[:, 0]], g[f[:, 2]] - g[f[:, 0]])
    return np.einsum("ij,ij->i", n_p, n_g) <= 0.0


def folded_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces [F] (bool) folded against a neighbour: a face whose normal points against that of a
    face sharing one of its edges (their dot product <= 0; a face of zero area counts)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    edges = np.sort(half_edges(f), axis=1)
    owner = np.tile(np.arange(len(f)), 3)
    key = edges[:, 0] * (int(f.max(initial=0)) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    shared = key[order][1:] == key[order][:-1]  # an interior edge: two faces in a row of the sorted keys
    a, b = owner[order][:-1][shared], owner[order][1:][shared]
    against = np.einsum("ij,ij->i", normals[a], normals[b]) <= 0.0
    out = np.zeros(len(f), dtype=bool)
    out[a[against]] = True
    out[b[against]] = True
    return out


def chamfer_mm(
    pred_vertices: np.ndarray,
    pred_faces: np.ndarray,
    gt_vertices: np.ndarray,
    gt_faces: np.ndarray,
    *,
    samples: int = 20000,
    seed: int = 0,
    gt_unit_m: float = 1.0,
) -> dict[str, float]:
    """Chamfer distance in mm between two (already aligned) surfaces.

    ``samples`` area-uniform points on each surface, exact distances to the other surface.
    Returns floats: ``mean`` (the symmetric chamfer, the average of the two directions' means),
    ``median``, ``std`` (of both directions' distances together), and per direction
    ``pred_to_gt_{mean,median,std,rmse,max}`` and ``gt_to_pred_{...}``.
    """
    k = 1000.0 * gt_unit_m
    ps = sample_surface(pred_vertices, pred_faces, samples, seed)
    gs = sample_surface(gt_vertices, gt_faces, samples, seed + 1)
    d_pg = closest_points_on_mesh(ps, gt_vertices, gt_faces)[1] * k
    d_gp = closest_points_on_mesh(gs, pred_vertices, pred_faces)[1] * k
    both = _stats(np.concatenate([d_pg, d_gp]))
    out = {"mean": both["mean"], "median": both["median"], "std": both["std"]}
    for name, d in (("pred_to_gt", d_pg), ("gt_to_pred", d_gp)):
        out.update({f"{name}_{key}": val for key, val in _stats(d).items()})
    return out


def _rotation_starts(src: np.ndarray, dst: np.ndarray) -> list[Similarity]:
    """Similarity guesses mapping src's principal axes onto dst's (4 proper sign choices)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    us = np.linalg.svd(src - ms, full_matrices=False)[2].T
    ud = np.linalg.svd(dst - md, full_matrices=False)[2].T
    s = float(np.sqrt(((dst - md) ** 2).sum(1).mean() / max(((src - ms) ** 2).sum(1).mean(), 1e-300)))
    out = []
    for signs in ([1, 1], [1, -1], [-1, 1], [-1, -1]):
        d = np.diag([signs[0], signs[1], 1.0])
        r = ud @ d @ us.T
        if np.linalg.det(r) < 0:
            d[2, 2] = -1.0
            r = ud @ d @ us.T
        out.append((s, r, md - s * r @ ms))
    return out


def icp_align(
    pred_points: np.ndarray,
    gt_vertices: np.ndarray,
    gt_faces: np.ndarray,
    *,
    init: Similarity | None = None,
    scale: bool = True,
    iterations: int = 40,
    max_points: int = 2000,
    trim: float = 0.9,
    tol: float = 1e-5,
) -> tuple[np.ndarray, Similarity, float]:
    """Similarity ICP of points onto a surface: point-to-plane Gauss-Newton steps against the
    closest points on the triangles (exact, see the module docstring); rigid first (scale
    from the start), then with the scale free. Each step fits the ``trim`` fraction of points
    closest to the surface (outliers and parts the ground truth lacks do not pull).

    Without ``init`` it starts from the 4 principal-axes alignments and keeps the best. At most
    ``max_points`` points (evenly strided) drive the fit. Returns (all points aligned [N,3],
    (s, R, t), RMS closest-point distance of the trimmed fraction, in ground-truth units).
    """
    src_all = np.asarray(pred_points, dtype=np.float64)
    src = src_all[:: max(1, int(np.ceil(len(src_all) / max_points)))]
    gv = np.asarray(gt_vertices, dtype=np.float64)
    gf = np.asarray(gt_faces, dtype=np.int64)
    tri = gv[gf]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    starts = [init] if init is not None else _rotation_starts(src, gv[np.unique(gf)])
    surface = SurfaceQuery(gv, gf)

    def run(sim: Similarity, iters: int, joint: bool) -> tuple[Similarity, float]:
        s, r, t = sim[0], np.asarray(sim[1], dtype=np.float64), np.asarray(sim[2], dtype=np.float64)
        prev = np.inf
        rms = np.inf
        for _ in range(iters + 1):
            moved = apply_similarity(src, s, r, t)
            target, dist, face = surface.closest(moved, exact=False)
            sel = dist <= np.quantile(dist, trim) if trim < 1.0 else np.ones(len(dist), dtype=bool)
            rms = float(np.sqrt(np.mean(dist[sel] ** 2)))
            if rms < 1e-15 or (np.isfinite(prev) and prev - rms <= tol * prev):
                break
            prev = rms
            moved, target, n = moved[sel], target[sel], normals[face[sel]]
            c = moved.mean(axis=0)
            x = moved - c
            # point-to-plane Gauss-Newton step: rotation (3), [scale about the centroid (1)], shift (3)
            cols = [np.cross(x, n)] + ([np.einsum("ij,ij->i", x, n)[:, None]] if joint else []) + [n]
            step = np.linalg.lstsq(np.concatenate(cols, axis=1), -np.einsum("ij,ij->i", moved - target, n), rcond=None)[
                0
            ]
            ds = 1.0 + step[3] if joint else 1.0
            r_inc = rotation_from_vector(step[:3])
            s, r, t = ds * s, r_inc @ r, ds * r_inc @ (t - c) + c + step[-3:]
        return (s, r, t), rms

    # rigid fits (scale from the principal-axes start) pick the start; then scale joins in,
    # which is well conditioned only near the solution (far from it, shrinking fits a patch)
    best = min((run(st, 4, False) for st in starts), key=lambda x: x[1])
    sim, rms = run(best[0], iterations, False)
    if scale:
        joint, jrms = run(sim, iterations, True)
        if 0.5 < joint[0] / sim[0] < 2.0 and jrms <= rms:
            sim, rms = joint, jrms
    return apply_similarity(src_all, *sim), sim, rms


# --- files ---------------------------------------------------------------------------------


_GIVE_A_MESH = "give a mesh file (.ply, .obj, .glb or .npz)"


def load_mesh(path: str | Path) -> dict[str, np.ndarray | None]:
    """vertices [N,3] f8, faces [F,3] i8 and per-vertex uvs [N,2] (or None) of a PLY/OBJ/...
    (trimesh, vertex order kept) or an .npz with ``vertices``, ``faces`` (and ``uvs``).

    A folder, an unreadable file, non-finite vertices or faces indexing no vertex are a
    :class:`UserError` naming the file."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"The mesh file {p} is a folder; {_GIVE_A_MESH}.")
    if not p.is_file():
        raise UserError(f"The mesh file {p} does not exist.")
    if p.suffix.lower() == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                if "vertices" not in z or "faces" not in z:
                    raise UserError(f"The mesh file {p} must hold arrays 'vertices' and 'faces'.")
                uv = np.asarray(z["uvs"], dtype=np.float64) if "uvs" in z else None
                v, f = np.asarray(z["vertices"], dtype=np.float64), np.asarray(z["faces"], dtype=np.int64)
        except UserError:
            raise
        except Exception as exc:  # not an npz, object arrays, wrong dtypes
            raise UserError(f"The mesh file {p} could not be read ({exc}); {_GIVE_A_MESH}.") from None
    else:
        import trimesh

        try:
            kw = {"maintain_order": True} if p.suffix.lower() == ".obj" else {}
            mesh = trimesh.load(str(p), process=False, force="mesh", **kw)
        except Exception as exc:  # trimesh raises many types on bad files
            raise UserError(f"The mesh file {p} could not be read ({exc}); {_GIVE_A_MESH}.") from None
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        uv = getattr(mesh.visual, "uv", None)
        uv = np.asarray(uv, dtype=np.float64) if uv is not None and len(uv) == len(v) else None
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(v) == 0 or len(f) == 0:
        raise UserError(f"The mesh file {p} holds no triangles (vertices {list(v.shape)}, faces {list(f.shape)}).")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise UserError(
            f"The mesh file {p} has {int(bad.sum())} of {len(v)} vertices with non-finite coordinates "
            f"(NaN or infinity, first vertex {int(np.flatnonzero(bad)[0])}); fix or re-export the mesh."
        )
    if f.min() < 0 or f.max() >= len(v):
        wrong = int(f.max() if f.max() >= len(v) else f.min())
        raise UserError(f"The mesh file {p} has faces that name vertex {wrong} of {len(v)}; the file is damaged.")
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    if not area > 0:
        raise UserError(f"The mesh file {p} has no surface: its {len(f)} faces have zero area (its vertices lie on "
                        f"one point or one line); fix or re-export the mesh.")
    if uv is not None and (uv.shape != (len(v), 2) or not np.isfinite(uv).all()):
        uv = None  # unusable UVs only rule out the uv correspondence
    return {"vertices": v, "faces": f, "uvs": uv}


GT_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Units a ground-truth mesh may be given in (``vggtface eval --gt-unit``): metres per unit."""

FACE_EXTENT_M = (0.02, 3.0)
"""Bounding-box diagonals (metres) a face, head or body scan can have; outside: a wrong unit."""


def unit_warning(gt_vertices: np.ndarray, gt_unit_m: float = 1.0) -> str | None:
    """A warning when the ground truth's bounding-box diagonal, read in ``gt_unit_m`` metres per
    unit, is no size a face can have (a scan in millimetres read as metres), else None."""
    v = np.asarray(gt_vertices, dtype=np.float64)
    extent = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) * gt_unit_m
    low, high = FACE_EXTENT_M
    if low <= extent <= high:
        return None
    read = next((name for name, m in GT_UNITS.items() if m == gt_unit_m), f"{gt_unit_m} m")
    likely = min(GT_UNITS, key=lambda name: abs(np.log(extent / gt_unit_m * GT_UNITS[name] / 0.25)))
    return (f"the ground truth, its coordinates read in {read} (--gt-unit), spans {extent:.3g} m across, which is no "
            f"face's size (about 0.25 m): if they are in {likely}, give --gt-unit {likely}, else every error in mm "
            f"is off by the ratio of the two units")


def match_by_uv(pred_uvs: np.ndarray, gt_uvs: np.ndarray, tol: float = 1e-5) -> np.ndarray | None:
    """For each predicted vertex the ground-truth vertex with the same UV, or None when some
    predicted UV has no match within ``tol`` or two share one."""
    from scipy.spatial import cKDTree

    d, idx = cKDTree(np.asarray(gt_uvs, dtype=np.float64)).query(np.asarray(pred_uvs, dtype=np.float64))
    if np.any(d > tol) or len(np.unique(idx)) != len(idx):
        return None
    return idx.astype(np.int64)


def artifact_info(mesh_path: str | Path) -> dict[str, Any] | None:
    """What the mesh artifact a mesh file was written into (``<ws>/mesh/<fingerprint>.zarr/
    files/mesh.ply``) says of its template: ``kept`` (template index of each vertex, i8),
    ``n_template`` (the template's vertex count, when recorded) and ``template`` (the template
    stage's fingerprint, when recorded); None when the file is not in a readable mesh store."""
    p = Path(mesh_path).resolve()
    store = p.parent.parent
    if p.parent.name != "files" or store.suffix != ".zarr" or not (store / "kept").exists():
        return None
    try:
        import zarr

        group = zarr.open_group(str(store), mode="r")
        kept = np.asarray(group["kept"][...], dtype=np.int64).reshape(-1)
        attrs = dict(group.attrs)
    except Exception:  # not a readable store: no correspondence from it
        return None
    removed = attrs.get("n_removed_vertices")
    inputs = attrs.get("inputs") if isinstance(attrs.get("inputs"), dict) else {}
    template = inputs.get("template")
    return {
        "kept": kept,
        "n_template": len(kept) + int(removed) if isinstance(removed, int) else None,
        "template": template if isinstance(template, str) else None,
    }


def artifact_kept(mesh_path: str | Path) -> np.ndarray | None:
    """The ``kept`` array of the mesh artifact a mesh file was written into, or None."""
    info = artifact_info(mesh_path)
    return None if info is None else info["kept"]


def faces_agree(pred_faces: np.ndarray, match: np.ndarray, gt_faces: np.ndarray) -> bool:
    """Whether every predicted face, its corners mapped to ground-truth vertices by ``match``,
    is a face of the ground truth: the two meshes then share the template's connectivity, so
    the vertex pairs are correspondences and not an accident of the index ranges."""
    mapped = np.asarray(match, dtype=np.int64)[np.asarray(pred_faces, dtype=np.int64)]
    if len(np.unique(match)) != len(match):
        return False
    rows = np.sort(np.concatenate([mapped, np.asarray(gt_faces, dtype=np.int64)]), axis=1)  # corner order free
    _, label = np.unique(rows, axis=0, return_inverse=True)
    label = label.reshape(-1)
    return bool(np.isin(label[: len(mapped)], label[len(mapped) :]).all())


def _same_faces(pred_faces: np.ndarray, gt_faces: np.ndarray, n: int) -> bool:
    """Whether two meshes of ``n`` vertices have the same faces (corner order free)."""
    return len(pred_faces) == len(gt_faces) and faces_agree(pred_faces, np.arange(n), gt_faces)


def _kept_match(
    pred_info: dict[str, Any] | None,
    gt_info: dict[str, Any] | None,
    pf: np.ndarray,
    gf: np.ndarray,
    n_pred: int,
    n_gt: int,
) -> np.ndarray | None:
    """Ground-truth vertex of each predicted vertex through the mesh artifacts' ``kept`` arrays,
    or None unless the meshes are known to share the template: a ground truth of the template's
    vertex count (when the store records it) whose faces hold the predicted faces, or a ground
    truth in a mesh store of the same template fingerprint."""
    if pred_info is None or len(pred_info["kept"]) != n_pred:
        return None
    kept = pred_info["kept"]
    if gt_info is not None and len(gt_info["kept"]) == n_gt:
        if pred_info["template"] is None or pred_info["template"] != gt_info["template"]:
            return None
        position = np.full(max(int(kept.max(initial=0)), int(gt_info["kept"].max(initial=0))) + 1, -1, dtype=np.int64)
        position[gt_info["kept"]] = np.arange(n_gt)
        match = position[kept]
        if (match < 0).any():
            return None  # the ground truth's store removed vertices this one kept: no pair for them
        return match if faces_agree(pf, match, gf) else None
    if pred_info["n_template"] is not None and pred_info["n_template"] != n_gt:
        return None
    if len(kept) and (kept.min() < 0 or kept.max() >= n_gt):
        return None
    return kept if faces_agree(pf, kept, gf) else None


def _submesh_faces(faces: np.ndarray, n: int, keep: np.ndarray) -> np.ndarray:
    """Faces of a mesh whose corners are all in ``keep`` (indices into the full mesh)."""
    member = np.zeros(n, dtype=bool)
    member[keep] = True
    return faces[np.all(member[faces], axis=1)]


def evaluate(
    mesh_path: str | Path,
    gt_path: str | Path,
    *,
    correspondence: str = "auto",
    pred_indices: np.ndarray | None = None,
    gt_unit_m: float = 1.0,
    samples: int = 20000,
    seed: int = 0,
    return_errors: bool = False,
) -> dict[str, Any]:
    """Align a predicted mesh to a ground-truth mesh and measure it, lengths in mm.

    correspondence: ``index`` (same vertex order; ``auto`` takes it only when the faces are
    the same too), ``kept`` (the file lies in a mesh artifact of this toolkit whose ``kept``
    array maps its vertices to the template's, and the ground truth is that template's
    topology: its faces hold every mapped face), ``uv`` (equal per-vertex UVs on the same
    faces, e.g. our mesh with the mouth removed against a full-topology ground truth with
    UVs), ``icp`` (none: a scan or another topology), or ``auto`` (the first of these that
    applies). ``pred_indices`` [N'] (e.g. the mesh artifact's ``kept``) gives the ground-truth
    vertex of each predicted vertex directly (correspondence "given"). With correspondences the chamfer compares against
    the ground-truth faces over
    the matched vertices only (so removed regions do not count as missing surface).

    Returns a flat, JSON-serialisable dict: ``correspondence``, vertex counts, ``scale`` (of
    the alignment), ``per_vertex_{mean,median,std,rmse,max}_mm``, ``flipped_faces_percent``
    (faces whose normal points against the ground truth's) and ``flipped_faces_gt_folded_percent``
    (those of them that the ground truth folds against a neighbour: :func:`folded_faces`), with
    correspondences; or
    ``icp_rms_mm``, and ``chamfer_*_mm`` (see :func:`chamfer_mm`). ``return_errors`` adds
    ``per_vertex_errors_mm`` (array [N'], None for icp).
    """
    pred = load_mesh(mesh_path)
    gt = load_mesh(gt_path)
    pv, pf, gv, gf = pred["vertices"], pred["faces"], gt["vertices"], gt["faces"]
    mode = correspondence
    match: np.ndarray | None = None
    if mode not in ("auto", "index", "kept", "uv", "icp"):
        raise UserError(f"Unknown correspondence '{correspondence}'; use auto, index, kept, uv or icp.")
    if pred_indices is not None:
        match = np.asarray(pred_indices, dtype=np.int64).reshape(-1)
        if len(match) != len(pv) or (len(match) and (match.min() < 0 or match.max() >= len(gv))):
            raise UserError(
                f"The vertex indices given for {mesh_path} must be {len(pv)} indices into the {len(gv)} vertices of "
                f"{gt_path}."
            )
        mode = "given"
    elif mode == "index":
        if len(pv) != len(gv):
            raise UserError(
                f"correspondence 'index' needs equal vertex counts, but {mesh_path} has {len(pv)} "
                f"and {gt_path} has {len(gv)}."
            )
        match = np.arange(len(pv))
    elif mode == "auto" and len(pv) == len(gv) and _same_faces(pf, gf, len(gv)):
        match, mode = np.arange(len(pv)), "index"
    if mode in ("auto", "kept") and match is None:
        found = _kept_match(artifact_info(mesh_path), artifact_info(gt_path), pf, gf, len(pv), len(gv))
        if found is not None:
            match, mode = found, "kept"
        elif mode == "kept":
            raise UserError(
                f"correspondence 'kept': {mesh_path} is not a mesh file inside a mesh artifact whose 'kept' maps its "
                f"faces onto faces of {gt_path} ({len(gv)} vertices), so the two do not share the template; "
                "use correspondence icp."
            )
    if mode in ("auto", "uv") and match is None:
        if pred["uvs"] is not None and gt["uvs"] is not None:
            match = match_by_uv(pred["uvs"], gt["uvs"])
            if match is not None and not faces_agree(pf, match, gf):
                match = None  # equal UVs on another connectivity (e.g. a subdivided scan): not the same vertices
        if match is not None:
            mode = "uv"
        elif mode == "uv":
            raise UserError(
                f"correspondence 'uv': the UVs of {mesh_path} do not all match UVs of {gt_path} on the same faces."
            )
        else:
            mode = "icp"
    out: dict[str, Any] = {
        "correspondence": mode,
        "n_pred_vertices": int(len(pv)),
        "n_gt_vertices": int(len(gv)),
        "n_matched": int(len(match)) if match is not None else 0,
    }
    errors = None
    if match is not None:
        sim = similarity_transform(pv, gv[match])
        aligned = apply_similarity(pv, *sim)
        errors = np.linalg.norm(aligned - gv[match], axis=1) * 1000.0 * gt_unit_m
        gt_faces_eval = gf if mode == "index" else _submesh_faces(gf, len(gv), match)
        out["scale"] = float(sim[0])
        out.update({f"per_vertex_{k}_mm": v for k, v in _stats(errors).items()})
        if len(pf):
            flipped = flipped_faces(aligned, gv[match], pf)
            out["flipped_faces_percent"] = float(100.0 * flipped.mean())
            out["flipped_faces_gt_folded_percent"] = float(100.0 * (flipped & folded_faces(gv[match], pf)).mean())
    else:
        aligned, sim, rms = icp_align(pv, gv, gf)
        gt_faces_eval = gf
        out["scale"] = float(sim[0])
        out["icp_rms_mm"] = rms * 1000.0 * gt_unit_m
    chamfer = chamfer_mm(aligned, pf, gv, gt_faces_eval, samples=samples, seed=seed, gt_unit_m=gt_unit_m)
    out.update({f"chamfer_{k}_mm": v for k, v in chamfer.items()})
    out["chamfer_method"] = f"{samples} area-uniform samples per surface, exact point-to-triangle distances, both ways"
    if return_errors:
        out["per_vertex_errors_mm"] = errors
    return out
