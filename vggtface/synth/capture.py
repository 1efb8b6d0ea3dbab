"""Synthetic captures with ground truth: make, write and load.

A capture is a template deformed into a ground-truth face (metres, about 15 cm wide), V phone
cameras around it and per-view rasterised depth, UV, coverage, triangle ids and shaded images.
World = view 0's camera frame (its extrinsic is [I|0]); cameras OpenCV camera-from-world;
intrinsics with pixel centres at +0.5, at ``size`` (the UV maps use the same camera scaled to
``uv_size``).

On disk (:func:`write_capture`): ``view_00.png`` ... (the shaded images), ``synthetic.npz``
(ground truth and per-view maps), ``capture.json`` (level, seed, views, sizes, units) and
``ground_truth.ply`` (the ground-truth mesh).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from vggtface.geometry import to_camera, vertex_normals
from vggtface.raster import rasterize

from .cameras import FOCAL_518, intrinsic_matrix, phone_cameras, rebase, scale_intrinsic
from .face import FaceFrame, face_frame, hotspots, metric_scale, person_deformation
from .shade import albedo, feature_colours, shade

LEVELS = ("none", "low", "typical", "hard", "stress")
FORMAT_VERSION = 1

CameraPath = Callable[[FaceFrame, int, np.random.Generator], tuple[np.ndarray, np.ndarray]]
"""(metric face frame, views, rng) -> (extrinsics [V,3,4] in the frame's coordinates, metres;
focal lengths [V] in pixels of a 518 px view): a capture geometry other than the phone sweep."""

Detail = Callable[[np.ndarray, np.ndarray, FaceFrame, np.random.Generator], np.ndarray]
"""(person vertices [N,3] metres, faces [F,3], metric face frame, rng) -> vertices [N,3] with
person-specific detail added (wrinkles, bumps: finer than the smooth person change)."""


@dataclass
class SyntheticCapture:
    """Ground truth and rendered maps of one synthetic capture (see module docstring).

    vertices_gt f8 [N,3] (metres, world = view 0), template_vertices f8 [N,3] (the metric
    template before the person-specific change, same frame), faces i4 [F,3], uvs f8 [N,2],
    extrinsic f8 [V,3,4], intrinsic f8 [V,3,3] (at ``size``), images u8 [V,size,size,3],
    depth f4 [V,size,size] (camera z, 0 = no surface), mask bool [V,size,size] (front-facing
    surface), tri_id i4 [V,size,size] (-1 = none), uv f4 [V,uv_size,uv_size,2] (0 = no surface),
    coverage bool [V,uv_size,uv_size] (front-facing surface), hotspots_uv f8 [K,2] (eyes/mouth),
    regions (name -> vertex indices), level (the noise level the capture was made for), seed,
    detail f8 [N] (metres each vertex was moved by the person-specific detail; None without it).
    """

    vertices_gt: np.ndarray
    template_vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    extrinsic: np.ndarray
    intrinsic: np.ndarray
    images: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    tri_id: np.ndarray
    uv: np.ndarray
    coverage: np.ndarray
    hotspots_uv: np.ndarray
    level: str = "typical"
    seed: int = 0
    template_scale: float = 1.0
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    template: dict = field(default_factory=dict)
    detail: np.ndarray | None = None
    """The template the capture was made from: ``{"config": {"plugin": ..., params...},
    "fingerprint": ...}`` (the template stage's fingerprint, a content identity); empty when
    unknown (captures written before it was recorded, or from arrays)."""

    @property
    def views(self) -> int:
        return int(self.extrinsic.shape[0])

    @property
    def size(self) -> int:
        return int(self.depth.shape[1])

    @property
    def uv_size(self) -> int:
        return int(self.uv.shape[1])

    def intrinsic_at(self, size: int) -> np.ndarray:
        """Intrinsics [V,3,3] of the same cameras at another square resolution."""
        return np.stack([scale_intrinsic(k, size / self.size) for k in self.intrinsic])


def make_capture(
    vertices: np.ndarray,
    faces: np.ndarray,
    uvs: np.ndarray,
    *,
    views: int = 16,
    level: str = "typical",
    seed: int = 0,
    size: int = 518,
    uv_size: int = 512,
    regions: dict[str, np.ndarray] | None = None,
    up: np.ndarray | None = None,
    shape_scale: float = 1.0,
    cameras: CameraPath | None = None,
    detail: Detail | None = None,
) -> SyntheticCapture:
    """Deform a template into a ground-truth face, place ``views`` phone cameras and render.

    vertices [N,3] (any unit: rescaled to a 15 cm wide face unless already 11-21 cm wide),
    faces [F,3], uvs [N,2] (template UV layout, v growing downwards), regions: optional named
    vertex index arrays (eye/mouth ones mark where UV errors grow), up: optional template up
    direction, shape_scale: how far the person departs from the template (1 = the usual 3 %
    stretch and 2 mm RMS of smooth change; 2 = twice as far). ``level`` is recorded as the capture's default noise
    level; ``seed`` fixes the
    face change, the cameras and the background. ``cameras`` replaces the phone sweep (each view
    then has its own focal length), ``detail`` adds fine person-specific detail; both draw from
    a generator of their own, so a capture without them is unchanged.
    """
    if level not in LEVELS:
        raise ValueError(f"unknown noise level {level!r}; choose one of {', '.join(LEVELS)}")
    if views < 1:
        raise ValueError("views must be at least 1")
    v0 = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int32)
    uv_v = np.asarray(uvs, dtype=np.float64)
    if v0.ndim != 2 or v0.shape[1] != 3 or uv_v.shape != (len(v0), 2):
        raise ValueError("vertices must be [N,3] and uvs [N,2] for the same N")
    rng = np.random.default_rng([int(seed), 7101])
    frame = face_frame(v0, f, uv_v, regions, up)
    s = metric_scale(frame)
    frame_m = type(frame)(frame.center * s, frame.right, frame.up, frame.front, frame.width * s, frame.height * s)
    template_m = v0 * s
    gt_m = person_deformation(template_m, frame_m, rng, stretch=0.03 * shape_scale, amplitude=0.002 * shape_scale)
    moved = None
    if detail is not None:
        plain = gt_m
        gt_m = np.asarray(detail(gt_m, f, frame_m, np.random.default_rng([int(seed), 7103])), dtype=np.float64)
        moved = np.linalg.norm(gt_m - plain, axis=1)
    if cameras is None:
        ext_t, _ = phone_cameras(frame_m, views, rng)
        focal_518 = np.full(views, FOCAL_518)
    else:
        made = cameras(frame_m, views, np.random.default_rng([int(seed), 7102]))
        ext_t, focal_518 = (np.asarray(a, dtype=np.float64) for a in made)
        if ext_t.shape != (views, 3, 4) or focal_518.shape != (views,):
            raise ValueError(f"cameras must give {views} extrinsics [V,3,4] and focals [V]")
    extrinsic, gt = rebase(ext_t, gt_m)
    _, template_w = rebase(ext_t, template_m)

    cr = np.cross(gt_m[f[:, 1]] - gt_m[f[:, 0]], gt_m[f[:, 2]] - gt_m[f[:, 0]])
    winding = 1.0 if float(cr.sum(0) @ frame.front) >= 0 else -1.0
    normals_w = winding * vertex_normals(gt, f)
    ks = np.stack([intrinsic_matrix(size, float(fo)) for fo in focal_518])
    hot, hot_mouth = hotspots(uv_v, f, regions)
    tint_v = feature_colours(uv_v, hot, hot_mouth)

    n_v = views
    images = np.zeros((n_v, size, size, 3), np.uint8)
    depth = np.zeros((n_v, size, size), np.float32)
    mask = np.zeros((n_v, size, size), bool)
    tri_id = np.zeros((n_v, size, size), np.int32)
    uv_maps = np.zeros((n_v, uv_size, uv_size, 2), np.float32)
    coverage = np.zeros((n_v, uv_size, uv_size), bool)
    for i in range(n_v):
        xc = to_camera(gt, extrinsic[i])
        fn = winding * np.cross(xc[f[:, 1]] - xc[f[:, 0]], xc[f[:, 2]] - xc[f[:, 0]])
        facing = np.einsum("fc,fc->f", fn, xc[f].mean(1)) < 0
        k = ks[i]
        r = rasterize(xc, f, k, size, size)
        depth[i] = r.depth
        tri_id[i] = r.tri
        mask[i] = r.covered & facing[np.maximum(r.tri, 0)]
        uv_full = r.interpolate(f, uv_v)
        tint = r.interpolate(f, tint_v)
        nc = r.interpolate(f, normals_w @ extrinsic[i, :, :3].T)
        nc /= np.maximum(np.linalg.norm(nc, axis=-1, keepdims=True), 1e-12)
        nc = np.where(mask[i][..., None], nc, -nc)  # back faces seen through holes: lit from inside
        images[i] = shade(nc, albedo(uv_full, tint), r.covered, rng)
        ru = rasterize(xc, f, scale_intrinsic(k, uv_size / size), uv_size, uv_size)
        uv_maps[i] = ru.interpolate(f, uv_v).astype(np.float32)
        coverage[i] = ru.covered & facing[np.maximum(ru.tri, 0)]

    regs = {str(n): np.asarray(ix, dtype=np.int64) for n, ix in (regions or {}).items()}
    return SyntheticCapture(
        vertices_gt=gt,
        template_vertices=template_w,
        faces=f,
        uvs=uv_v,
        extrinsic=extrinsic,
        intrinsic=ks,
        images=images,
        depth=depth,
        mask=mask,
        tri_id=tri_id,
        uv=uv_maps,
        coverage=coverage,
        hotspots_uv=hot,
        level=level,
        seed=int(seed),
        template_scale=float(s),
        regions=regs,
        detail=moved,
    )


_ARRAYS = (
    "vertices_gt",
    "template_vertices",
    "faces",
    "uvs",
    "extrinsic",
    "intrinsic",
    "depth",
    "mask",
    "tri_id",
    "uv",
    "coverage",
    "hotspots_uv",
)


def write_capture(capture: SyntheticCapture, out_dir: str | Path) -> Path:
    """Write the capture to ``out_dir`` (created): PNG views, synthetic.npz, capture.json and
    ground_truth.ply (the views of an earlier capture there beyond this one's count are
    removed, so the folder holds one capture). Returns the folder."""
    import trimesh
    from PIL import Image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("view_[0-9][0-9].png"):  # an earlier capture's views beyond this one's count
        if int(old.stem[5:]) >= capture.views:
            old.unlink()
    for i, img in enumerate(capture.images):
        Image.fromarray(img).save(out / f"view_{i:02d}.png", compress_level=1)
    arrays = {name: getattr(capture, name) for name in _ARRAYS}
    if capture.detail is not None:
        arrays["detail"] = capture.detail
    for name, idx in capture.regions.items():
        arrays[f"region__{name}"] = idx
    arrays["meta"] = np.array(
        json.dumps(
            {
                "level": capture.level,
                "seed": capture.seed,
                "template_scale": capture.template_scale,
                "format": FORMAT_VERSION,
                "template": capture.template,
            }
        )
    )
    np.savez_compressed(out / "synthetic.npz", **arrays)
    info = {
        "format": FORMAT_VERSION,
        "level": capture.level,
        "seed": capture.seed,
        "views": capture.views,
        "size": capture.size,
        "uv_size": capture.uv_size,
        "units": "metres",
        "world": "view 0 camera frame (extrinsic [I|0]); OpenCV camera-from-world; pixel centres at +0.5",
        "vertices": int(len(capture.vertices_gt)),
        "faces": int(len(capture.faces)),
        "template_scale": capture.template_scale,
        "template": capture.template,
    }
    (out / "capture.json").write_text(json.dumps(info, indent=2) + "\n")
    mesh = trimesh.Trimesh(capture.vertices_gt, capture.faces, process=False)
    mesh.export(out / "ground_truth.ply")
    return out


def load_capture(path: str | Path, images: bool = True) -> SyntheticCapture:
    """Read a capture written by :func:`write_capture` (``images=False`` skips the PNGs)."""
    folder = Path(path)
    npz_path = folder / "synthetic.npz"
    if not npz_path.is_file():
        raise FileNotFoundError(f"{npz_path} does not exist (write one with `vggtface synth {folder}`)")
    with np.load(npz_path, allow_pickle=False) as z:
        data = {name: z[name] for name in _ARRAYS}
        data["detail"] = z["detail"] if "detail" in z.files else None
        regions = {n[len("region__") :]: z[n] for n in z.files if n.startswith("region__")}
        meta = json.loads(str(z["meta"]))
    v = data["extrinsic"].shape[0]
    if images:
        from PIL import Image

        imgs = np.stack([np.asarray(Image.open(folder / f"view_{i:02d}.png").convert("RGB")) for i in range(v)])
    else:
        imgs = np.zeros((v, 0, 0, 3), np.uint8)
    return SyntheticCapture(
        images=imgs,
        level=meta["level"],
        seed=int(meta["seed"]),
        template_scale=float(meta["template_scale"]),
        regions=regions,
        template=dict(meta.get("template") or {}),
        **data,
    )
