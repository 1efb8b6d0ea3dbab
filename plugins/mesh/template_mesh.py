"""mesh=template: the solved vertices connected by the template faces, named regions removed.

Drops the vertices of ``remove_regions`` (default the mouth interior, as the reference removes
its mouth-hole ring) and every face touching them, re-indexes the rest, and writes mesh.ply,
mesh.obj (per-vertex UVs; mesh.mtl) and the cameras as a COLMAP text model under cameras/.
The COLMAP image size is the solve's ``image_size`` attr ([w, h]) when present, else twice the
principal point; the frames the model names are written beside it (``images/view_000.jpg`` ...,
JPEG quality 95, the frames stage's crops resized to that size, the resolution the cameras belong to;
the exact pixels stay in the frames artifact), so COLMAP's
GUI (image path ``images/``, import ``cameras/``) and nerfstudio (``--colmap-path cameras``) open
the store's ``files/`` folder as it is.

``frame`` chooses the coordinates of everything written: ``template`` (the default) is the
solved shape similarity-aligned (Umeyama over the kept vertices) to the template, so the mesh is
in the template's metres and orientation, comparable across captures; the cameras are moved with
it (R' = R_c R^T, t' = s t_c - R' t for x' = s R x + t, intrinsics unchanged). ``camera`` keeps
the solve's frame: view 0's camera coordinates at the backbone's arbitrary scale. ``quality`` adds attrs['quality']
(quality.py: self-intersections and
non-manifold edges by pymeshlab, folds, degenerate faces, area and volume against the template)
and a warning per problem found.
"""

from __future__ import annotations

from typing import Any, Literal, Mapping

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.geometry import apply_similarity, umeyama
from vggtface.objio import mtl_bytes, obj_bytes
from vggtface.plugin import Inputs, Params, Plugin, Result
from vggtface.plyio import ply_bytes

from .colmap_export import colmap_text_model
from .quality import quality_report, quality_warnings


class TemplateMeshParams(Params):
    remove_regions: list[str] = Field(
        default_factory=lambda: ["mouth_interior"],
        description="template regions whose vertices (and faces touching them) are removed",
    )
    colmap: bool = Field(default=True, description="write the cameras as a COLMAP text model (cameras/)")
    colmap_points: bool = Field(
        default=True,
        description="add the kept vertices to the COLMAP model as points3D, observed where the solve kept their tracks",
    )
    frame: Literal["template", "camera"] = Field(
        default="template",
        description="coordinates of the mesh and cameras: template (similarity-aligned to the template, its metres) or "
        "camera (view 0's camera frame, the backbone's scale)",
    )
    quality: bool = Field(
        default=True,
        description="a quality report (pymeshlab: self-intersections, non-manifold edges; folds, degenerate faces, "
        "area and volume against the template)",
    )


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
    version = "6"  # raised whenever the same inputs give another mesh or report (the cache key; history: git log)
    Params = TemplateMeshParams
    summary = "solved vertices + template faces, mouth interior removed; PLY/OBJ with UVs and a COLMAP text model"

    def run(self, inputs: Inputs, params: TemplateMeshParams) -> Result:
        solve, template = inputs["solve"], inputs["template"]
        points = np.asarray(solve["points"], dtype=np.float32)
        faces = np.asarray(template["faces"], dtype=np.int64)
        uvs = np.asarray(template["uvs"], dtype=np.float32)
        if len(points) != len(uvs):
            raise UserError(
                f"The solve has {len(points)} points but the template has {len(uvs)} vertices; re-run the stages after "
                "the template changed."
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
        ext = np.asarray(solve["extrinsic"], dtype=np.float64)
        similarity = None
        if params.frame == "template":
            tmpl = np.asarray(template["vertices"], dtype=np.float64)[kept]
            sc, rot, tr = umeyama(verts.astype(np.float64), tmpl)
            verts = apply_similarity(verts, sc, rot, tr).astype(np.float32)
            ext = move_cameras(ext, sc, rot, tr)
            similarity = {"scale": float(sc), "rotation": rot.tolist(), "translation": tr.tolist()}
        files = {
            "mesh.ply": ply_bytes(verts, new_faces, uvs=kuvs),
            "mesh.obj": obj_bytes(verts, new_faces, kuvs, mtl="mesh.mtl"),
            "mesh.mtl": mtl_bytes(),
        }
        attrs: dict[str, Any] = {
            "removed_regions": list(params.remove_regions),
            "n_removed_vertices": int(len(points) - len(kept)),
            "n_removed_faces": int(len(faces) - len(new_faces)),
            "frame": params.frame,
            "similarity": similarity,  # x_template = scale * rotation @ x_solve + translation (frame=template)
        }
        if params.colmap:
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
            frames = inputs.get("frames") if hasattr(inputs, "get") else None
            if frames is not None:
                names = (getattr(solve, "attrs", {}) or {}).get("image_names") or [
                    f"view_{i:03d}.jpg" for i in range(len(ext))
                ]
                files.update(frame_files(np.asarray(frames["images"]), size, names))
        if params.quality:
            tmpl_v = np.asarray(template["vertices"], dtype=np.float64)[kept]
            attrs["quality"] = quality_report(verts, new_faces, tmpl_v)
            attrs["warnings"] = quality_warnings(attrs["quality"])
        return Result(
            arrays={
                "vertices": verts,
                "faces": new_faces,
                "uvs": kuvs,
                "kept": kept,
                "extrinsic": ext.astype(np.float32),
            },
            attrs=attrs,
            files=files,
        )


def move_cameras(extrinsic: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Camera-from-world [V,3,4] for the world x' = scale R x + t: R_c R^T and
    scale t_c - R_c R^T t (camera coordinates scaled by ``scale``, so projections are unchanged)."""
    e = np.asarray(extrinsic, dtype=np.float64)
    r_new = e[:, :, :3] @ np.asarray(rotation).T
    t_new = scale * e[:, :, 3] - r_new @ np.asarray(translation)
    return np.concatenate([r_new, t_new[..., None]], axis=2)


JPEG_QUALITY = 95


def frame_files(images: np.ndarray, size: tuple[int, int], names: list[str]) -> dict[str, bytes]:
    """``images/<name>`` -> the encoded bytes of each frame u8 [V,S,S,3] resized to ``size`` (w, h):
    JPEG (quality 95; smaller and faster to encode than PNG) for a ``.jpg`` or ``.jpeg`` name,
    else PNG."""
    import io

    from PIL import Image

    out = {}
    for img, name in zip(images, names):
        pil = Image.fromarray(np.asarray(img, dtype=np.uint8))
        if pil.size != tuple(size):
            pil = pil.resize(tuple(int(x) for x in size), Image.Resampling.BILINEAR)
        buf = io.BytesIO()
        if name.lower().endswith((".jpg", ".jpeg")):
            pil.save(buf, format="JPEG", quality=JPEG_QUALITY)
        else:
            pil.save(buf, format="PNG", compress_level=1)
        out[f"images/{name}"] = buf.getvalue()
    return out


def _names(artifact: Any) -> list[str]:
    names = getattr(artifact, "names", None)
    if callable(names):
        return list(names())
    return list(getattr(artifact, "keys", lambda: [])())
