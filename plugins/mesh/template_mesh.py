"""mesh=template: the solved vertices connected by the template faces, named regions removed.

Drops the vertices of ``remove_regions`` (default the mouth interior, as the reference removes
its mouth-hole ring) and every face touching them, re-indexes the rest, and writes mesh.ply,
mesh.obj (per-vertex UVs; mesh.mtl) and the cameras as a COLMAP text model under cameras/.
The COLMAP image size is the solve's ``image_size`` attr ([w, h]) when present, else twice the
principal point. ``quality`` adds attrs['quality'] (quality.py: self-intersections and
non-manifold edges by pymeshlab, folds, degenerate faces, area and volume against the template)
and a warning per problem found.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.plugin import Inputs, Params, Plugin, Result


class TemplateMeshParams(Params):
    remove_regions: list[str] = Field(
        default_factory=lambda: ["mouth_interior"],
        description="template regions whose vertices (and faces touching them) are removed",
    )
    colmap: bool = Field(default=True, description="write the cameras as a COLMAP text model (cameras/)")
    colmap_points: bool = Field(
        default=True, description="add the kept vertices to the COLMAP model as points3D, observed where the solve kept their tracks"
    )
    quality: bool = Field(default=True, description="a quality report (pymeshlab: self-intersections, non-manifold edges; folds, degenerate faces, area and volume against the template)")


def remove_vertices(faces: np.ndarray, n_vertices: int, remove: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(kept vertex indices [K] i4, faces re-indexed to them [F',3] i4): faces with any
    removed corner are dropped; face order and orientation are kept."""
    drop = np.zeros(n_vertices, dtype=bool)
    drop[np.asarray(remove, dtype=np.int64)] = True
    kept = np.nonzero(~drop)[0]
    remap = np.full(n_vertices, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    f = np.asarray(faces, dtype=np.int64)
    keep_face = ~np.any(drop[f], axis=1)
    return kept.astype(np.int32), remap[f[keep_face]].astype(np.int32)


def image_size(attrs: Mapping[str, Any], intrinsic: np.ndarray) -> tuple[int, int]:
    """(width, height) from attrs['image_size'] or from the first principal point (2 cx, 2 cy)."""
    size = attrs.get("image_size") if attrs else None
    if size is not None and len(size) == 2:
        return int(size[0]), int(size[1])
    k = np.asarray(intrinsic, dtype=np.float64)[0]
    return int(round(2 * k[0, 2])), int(round(2 * k[1, 2]))


class TemplateMesh(Plugin):
    stage = "mesh"
    name = "template"
    version = "2"
    Params = TemplateMeshParams
    summary = "solved vertices + template faces, mouth interior removed; PLY/OBJ with UVs and a COLMAP text model"

    def run(self, inputs: Inputs, params: TemplateMeshParams) -> Result:
        from .colmap_export import colmap_text_model
        from .mesh_files import mtl_bytes, obj_bytes, ply_bytes

        solve, template = inputs["solve"], inputs["template"]
        points = np.asarray(solve["points"], dtype=np.float32)
        faces = np.asarray(template["faces"], dtype=np.int64)
        uvs = np.asarray(template["uvs"], dtype=np.float32)
        if len(points) != len(uvs):
            raise UserError(
                f"The solve has {len(points)} points but the template has {len(uvs)} vertices; re-run the stages after the template changed."
            )
        removed: list[np.ndarray] = []
        for name in params.remove_regions:
            key = f"regions/{name}"
            if key not in template:
                have = sorted(n.split("/", 1)[1] for n in _names(template) if n.startswith("regions/"))
                raise UserError(
                    f"The template has no region '{name}' (mesh.remove_regions); it has: {', '.join(have) or 'none'}."
                )
            removed.append(np.asarray(template[key], dtype=np.int64))
        remove = np.unique(np.concatenate(removed)) if removed else np.zeros(0, dtype=np.int64)
        kept, new_faces = remove_vertices(faces, len(points), remove)
        verts, kuvs = points[kept], uvs[kept]
        files = {
            "mesh.ply": ply_bytes(verts, new_faces, kuvs),
            "mesh.obj": obj_bytes(verts, new_faces, kuvs, mtl="mesh.mtl"),
            "mesh.mtl": mtl_bytes(),
        }
        attrs: dict[str, Any] = {
            "removed_regions": list(params.remove_regions),
            "n_removed_vertices": int(len(points) - len(kept)),
            "n_removed_faces": int(len(faces) - len(new_faces)),
        }
        if params.colmap:
            ext = np.asarray(solve["extrinsic"], dtype=np.float64)
            ks = np.asarray(solve["intrinsic"], dtype=np.float64)
            size = image_size(getattr(solve, "attrs", {}) or {}, ks)
            observed = None
            if params.colmap_points and "inliers" in solve:
                observed = np.asarray(solve["inliers"], dtype=bool)[:, kept]
            model = colmap_text_model(
                ext,
                ks,
                size,
                points=verts if params.colmap_points else None,
                observed=observed,
                names=(getattr(solve, "attrs", {}) or {}).get("image_names"),
            )
            files.update({f"cameras/{n}": b for n, b in model.items()})
            attrs["image_size"] = list(size)
        if params.quality:
            from .quality import quality_report, quality_warnings

            tmpl_v = np.asarray(template["vertices"], dtype=np.float64)[kept]
            attrs["quality"] = quality_report(verts, new_faces, tmpl_v)
            attrs["warnings"] = quality_warnings(attrs["quality"])
        return Result(
            arrays={"vertices": verts, "faces": new_faces, "uvs": kuvs, "kept": kept},
            attrs=attrs,
            files=files,
        )


def _names(artifact: Any) -> list[str]:
    names = getattr(artifact, "names", None)
    if callable(names):
        return list(names())
    return list(getattr(artifact, "keys", lambda: [])())
