"""texture=bake (the default): bake the frames into the template's UV layout (see bake.py).

Size: ``size`` (2048), capped by ``max_per_pixel`` for small frames (128 px crops bake at
512: a finer texture would only interpolate). Cameras: the solve's, at the geometry resolution
(its ``image_size`` attr, else twice the principal point), scaled to the frames' square crops;
the face mask: the uv stage's, over the same crops. Views the solve dropped (no inlier track left) are not used.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.geometry import vertex_normals
from vggtface.objio import mtl_bytes, obj_bytes
from vggtface.plugin import Inputs, Params, Plugin, Result

from .bake import bake_texture
from .gltf import glb_bytes


class BakeParams(Params):
    size: int = Field(2048, ge=16, le=8192, description="texture width and height (texels), at most the cap below")
    max_per_pixel: float = Field(
        4.0,
        ge=0.0,
        description="cap the size at the power of two reaching this many times the frames' crop size (finer only "
            "interpolates; 0 = no cap)",
    )
    max_views: int = Field(3, ge=1, le=16, description="candidate views per triangle (its best by angle and distance)")
    band: float = Field(
        0.3,
        ge=0.0,
        le=1.0,
        description="views within this relative weight of a texel's best view are blended (0 = best view only)",
    )
    zbuffer: int = Field(256, ge=32, le=4096, description="z-buffer size (px, long side) of the visibility test")
    depth_tolerance: float = Field(0.01, ge=0.0, le=0.5, description="relative depth margin of the visibility test")
    mask_threshold: float = Field(
        0.5, ge=0.0, le=1.0, description="face-mask level below which a view's pixel is not used"
    )
    balance: bool = Field(True, description="per-view colour gains that make overlapping views agree")
    fill: bool = Field(True, description="fill the texels no view sees from their neighbours in UV space (pull-push)")
    png_compression: int = Field(
        3, ge=0, le=9, description="PNG compression level of texture.png (0 = none, 9 = smallest, slowest)"
    )


def _image_size(attrs: dict[str, Any], intrinsic: np.ndarray) -> tuple[int, int]:
    size = attrs.get("image_size")
    if size is not None and len(size) == 2:
        return int(size[0]), int(size[1])
    return int(round(2 * intrinsic[0, 0, 2])), int(round(2 * intrinsic[0, 1, 2]))


def effective_size(size: int, max_per_pixel: float, crop: int) -> int:
    """``size``, capped at the power of two reaching ``max_per_pixel`` x ``crop`` (0: no cap)."""
    if max_per_pixel <= 0:
        return int(size)
    limit = 2 ** int(np.ceil(np.log2(max(max_per_pixel * crop, 16))))
    return int(min(size, limit))


def png_bytes(image: np.ndarray, compression: int = 3) -> bytes:
    """PNG bytes of an RGB u8 image (OpenCV's encoder)."""
    import cv2

    ok, buf = cv2.imencode(
        ".png", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
    )
    if not ok:  # pragma: no cover - OpenCV always encodes u8 RGB
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


class BakeTexture(Plugin):
    stage = "texture"
    name = "bake"
    version = "5"  # 5: mesh.glb in the mesh's own frame (was turned by view 0's rotation)
    Params = BakeParams
    summary = (
        "texture baked from the frames: z-buffer visibility, angle/distance/mask weights, banded blend, colour "
        "balance, pull-push fill"
    )

    def run(self, inputs: Inputs, params: BakeParams) -> Result:
        t0 = time.perf_counter()
        mesh, solve, frames, uv = inputs["mesh"], inputs["solve"], inputs["frames"], inputs["uv"]
        vertices = np.asarray(mesh["vertices"], dtype=np.float64)
        faces = np.asarray(mesh["faces"], dtype=np.int64)
        uvs = np.asarray(mesh["uvs"], dtype=np.float64)
        images = np.asarray(frames["images"])
        ext = np.asarray(
            mesh["extrinsic"] if "extrinsic" in mesh else solve["extrinsic"], dtype=np.float64
        )  # the mesh's frame
        intr = np.asarray(solve["intrinsic"], dtype=np.float64)
        if len(images) != len(ext):
            raise UserError(
                f"The frames have {len(images)} views but the solve {len(ext)}; re-run the stages after the frames "
                "changed."
            )
        w, h = _image_size(dict(getattr(solve, "attrs", {}) or {}), intr)
        s_img = images.shape[1]
        k = intr.copy()
        k[:, 0] *= images.shape[2] / w
        k[:, 1] *= s_img / h
        active = np.asarray(solve["inliers"], dtype=bool).any(1) if "inliers" in solve else np.ones(len(ext), bool)
        if not active.any():
            raise UserError(
                "No view of the solve keeps an inlier track; the texture cannot be baked (re-run the solve)."
            )
        masks = np.asarray(uv["mask"], dtype=np.float32) if "mask" in uv else None
        sel = np.flatnonzero(active)
        size = effective_size(params.size, params.max_per_pixel, s_img)
        t_read = time.perf_counter() - t0
        bake = bake_texture(
            vertices,
            faces,
            uvs,
            images[sel],
            ext[sel],
            k[sel],
            None if masks is None else masks[sel],
            size=size,
            max_views=params.max_views,
            band=params.band,
            zbuffer=params.zbuffer,
            depth_tolerance=params.depth_tolerance,
            mask_threshold=params.mask_threshold,
            balance=params.balance,
            fill=params.fill,
        )
        t1 = time.perf_counter()
        png = png_bytes(bake.texture, params.png_compression)
        obj_uvs = np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1)
        files = {
            "texture.png": png,
            "mesh.obj": obj_bytes(vertices, faces, obj_uvs, mtl="mesh.mtl"),
            "mesh.mtl": mtl_bytes("texture.png"),
            # the mesh stage's vertices as they are (mesh.ply's frame): the template frame is glTF's y up, +z
            "mesh.glb": glb_bytes(vertices, faces, uvs, png, normals=vertex_normals(vertices, faces)),
        }
        gains = np.ones((len(ext), 3), dtype=np.float32)
        gains[sel] = bake.gains
        stats = dict(bake.stats)
        stats["timing_s"] = {
            "read": round(t_read, 4),
            **stats.pop("seconds"),
            "files": round(time.perf_counter() - t1, 4),
        }
        warnings = []
        if stats["seen_share"] < 0.5:
            warnings.append(
                f"Only {100 * stats['seen_share']:.0f} % of the texture is seen by a view; the rest is filled from its "
                "neighbours."
            )
        return Result(
            arrays={"texture": bake.texture, "views": bake.views},
            attrs={
                **stats,
                "size": int(size),
                "views_used": [int(i) for i in sel],
                "gains": gains.round(4).tolist(),
                "file_bytes": {n: len(b) for n, b in files.items()},
                "warnings": warnings,
            },
            files=files,
        )
