"""A mesh quality report a user can act on: topology and self-intersections (pymeshlab), folds,
degenerate faces, and the area and volume against the template.

- non-manifold edges / vertices, boundary edges, holes, connected components: pymeshlab's
  topological measures;
- self-intersecting faces: pymeshlab's per-face self-intersection selection (indices kept);
- flipped faces: faces whose normal points against the same face of the template after a
  similarity alignment (a fold of the surface; the topology is the template's, so orientation is
  always consistent and only folds flip), with the share of the mesh's area they cover and the
  largest one's area over the median face's;
- degenerate faces: area below 1e-6 of the median face area, or an angle below 1 degree;
- area and volume ratios to the template similarity-aligned to the mesh (volume: signed volume
  of the surface closed by a fan to the centroid of its boundary, so it is defined for the open
  face mask; the ratios measure stretch and bulge, not the unknown scale).
Units: ratios and counts; areas in the mesh's units squared.

The fold warning (:func:`quality_warnings`) fires on a fold a user would see: flipped faces
covering more than ``FOLD_AREA_PERCENT`` of the area, one flipped face larger than
``FOLD_FACE_AREA`` median faces, or self-intersecting faces more than ``SELF_INTERSECTION_PERCENT``
of the faces. A few scattered slivers turned over by the noise of the tracks are listed in the
report but not warned about.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vggtface.geometry import apply_similarity, half_edges, umeyama

FOLD_AREA_PERCENT = 0.2
"""Flipped faces covering more than this share of the area (%) are a fold worth a warning."""
FOLD_FACE_AREA = 1.5
"""A flipped face larger than this many median faces is a fold worth a warning."""
SELF_INTERSECTION_PERCENT = 1.0
"""Self-intersecting faces more than this share of the faces (%) are worth a warning."""
FOLD_WARNING = "The mesh folds:"
"""How the fold warning begins."""


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _min_angle_deg(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    out = np.full(len(f), 180.0)
    for k in range(3):
        a, b, c = v[f[:, k]], v[f[:, (k + 1) % 3]], v[f[:, (k + 2) % 3]]
        e1, e2 = b - a, c - a
        cosang = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300
        )
        out = np.minimum(out, np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
    return out


def closed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Signed volume of the surface closed by a fan to the centroid of its boundary vertices
    (all vertices when it has no boundary)."""
    e = np.sort(half_edges(f), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    border = np.unique(uniq[counts == 1])
    c = v[border].mean(0) if len(border) else v.mean(0)
    a, b, d = v[f[:, 0]] - c, v[f[:, 1]] - c, v[f[:, 2]] - c
    return float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0)


def quality_report(
    vertices: np.ndarray, faces: np.ndarray, template: np.ndarray, max_listed: int = 50
) -> dict[str, Any]:
    """The report (JSON-serialisable) of a mesh against its template (same vertices and faces).

    vertices and template [N,3], faces [F,3]. Lists at most ``max_listed`` face indices per kind."""
    import pymeshlab

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    t = np.asarray(template, dtype=np.float64)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f.astype(np.int32)))
    topo = ms.get_topological_measures()
    ms.compute_selection_by_self_intersections_per_face()
    selfx = np.flatnonzero(ms.current_mesh().face_selection_array())
    s, r, tr = umeyama(t, v)
    ta = apply_similarity(t, s, r, tr)
    n_mesh, n_tmpl = _face_normals(v, f), _face_normals(ta, f)
    area = 0.5 * np.linalg.norm(n_mesh, axis=1)
    area_t = 0.5 * np.linalg.norm(n_tmpl, axis=1)
    cosn = np.einsum("ij,ij->i", n_mesh, n_tmpl) / np.maximum(2 * area * 2 * area_t, 1e-300)
    flipped = np.flatnonzero(cosn < 0)
    med = float(np.median(area)) if len(area) else 0.0
    degenerate = np.flatnonzero((area < 1e-6 * med) | (_min_angle_deg(v, f) < 1.0))
    vol, vol_t = closed_volume(v, f), closed_volume(ta, f)
    report = {
        "vertices": len(v),
        "faces": len(f),
        "non_manifold_edges": int(topo["non_two_manifold_edges"]),
        "non_manifold_vertices": int(topo["non_two_manifold_vertices"]),
        "boundary_edges": int(topo["boundary_edges"]),
        "holes": int(topo["number_holes"]),
        "components": int(topo["connected_components_number"]),
        "self_intersecting_faces": len(selfx),
        "flipped_faces": len(flipped),
        "flipped_area_percent": float(100.0 * area[flipped].sum() / max(float(area.sum()), 1e-300)),
        "largest_flipped_face": float(area[flipped].max() / med) if len(flipped) and med > 0 else 0.0,
        "degenerate_faces": len(degenerate),
        "area": float(area.sum()),
        "area_ratio": float(area.sum() / max(area_t.sum(), 1e-300)),
        "volume_ratio": float(vol / vol_t) if abs(vol_t) > 1e-300 else None,
        "listed": {
            "self_intersecting": [int(i) for i in selfx[:max_listed]],
            "flipped": [int(i) for i in flipped[:max_listed]],
            "degenerate": [int(i) for i in degenerate[:max_listed]],
        },
    }
    return report


def quality_warnings(report: dict[str, Any]) -> list[str]:
    """One line per problem worth acting on, naming what to try."""
    out = []
    folds = (
        report.get("flipped_area_percent", 100.0 if report["flipped_faces"] else 0.0) > FOLD_AREA_PERCENT
        or report.get("largest_flipped_face", 0.0) > FOLD_FACE_AREA
        or 100.0 * report["self_intersecting_faces"] > SELF_INTERSECTION_PERCENT * max(report["faces"], 1)
    )
    if folds:
        out.append(
            f"{FOLD_WARNING} {report['flipped_faces']} faces flipped against the template, "
            f"{report['self_intersecting_faces']} self-intersecting (check the tracks there: a fold this large is not "
            "a few slivers, which solve.unfold untangles; `vggtface inspect WS mesh` lists them)."
        )
    if report["non_manifold_edges"] or report["non_manifold_vertices"]:
        out.append(
            f"The mesh has {report['non_manifold_edges']} non-manifold edges and {report['non_manifold_vertices']} "
            "vertices (check mesh.remove_regions)."
        )
    if report["degenerate_faces"]:
        out.append(
            f"{report['degenerate_faces']} faces are degenerate (near-zero area or an angle under 1 degree; "
            "`vggtface report WS` lists them under Mesh quality): try more views or a larger solve.lam."
        )
    ratio = report.get("area_ratio")
    if ratio is not None and not 0.8 <= ratio <= 1.25:
        out.append(
            f"The mesh's area is {ratio:.2f} x the aligned template's: the shape is stretched or crumpled "
            "(`vggtface report WS` shows the per-vertex confidence and the tracks' overlays, to see where)."
        )
    return out
