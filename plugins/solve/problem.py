"""The solve problem assembled from the upstream artifacts, and the reference's track rejection.

Everything is float64 inside. Pixels at the geometry resolution (w x h) with centres at +0.5;
cameras OpenCV camera-from-world, world = view 0; lengths in the backbone's scale.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from vggtface.errors import UserError
from vggtface.geometry import reprojection_errors
from vggtface.plugin import Inputs


@dataclass
class SolveProblem:
    """Inputs of a solver.

    tracks [V,N,2] px; visible bool [V,N]; points [N,3] (start); seen bool [N];
    extrinsic [V,3,4]; intrinsic [V,3,3]; faces int [F,3]; template [N,3] (template vertices in
    their own frame and scale, used by ``laplacian=template-delta``); image_size (w, h);
    candidates [V,N,3] (the tracks' per-view 3D candidates the start was fused from; None when
    not known); start_is_min_reprojection: the start is already each vertex's best-reprojecting
    visible candidate (``fusion=min-reprojection``), so the start check has nothing to do;
    depth, depth_conf [V,h,w] the backbone's; mask [V,hu,wu] in [0,1] the uv stage's face masks
    (None when not known); occluder [V,hu,wu] in [0,1] its masks of what may hide the face (None
    when it gave none); mask_method: how the uv stage made its masks (``facer``, ``file``,
    ``ellipse``, ``none``; None when it does not say); uvs [N,2] the template's per-vertex UVs and
    eye_rims int [R] the vertices of its eye holes' rims (its ``left_eye`` and ``right_eye``
    regions), None when the template has none.
    """

    tracks: np.ndarray
    visible: np.ndarray
    points: np.ndarray
    seen: np.ndarray
    extrinsic: np.ndarray
    intrinsic: np.ndarray
    faces: np.ndarray
    template: np.ndarray
    image_size: tuple[int, int]
    candidates: np.ndarray | None = None
    start_is_min_reprojection: bool = False
    depth: np.ndarray | None = None
    depth_conf: np.ndarray | None = None
    mask: np.ndarray | None = None
    occluder: np.ndarray | None = None
    mask_method: str | None = None
    uvs: np.ndarray | None = None
    eye_rims: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.tracks = np.asarray(self.tracks, dtype=np.float64)
        self.visible = np.asarray(self.visible, dtype=bool)
        self.points = np.asarray(self.points, dtype=np.float64)
        self.seen = np.asarray(self.seen, dtype=bool)
        self.extrinsic = np.asarray(self.extrinsic, dtype=np.float64)
        self.intrinsic = np.asarray(self.intrinsic, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.template = np.asarray(self.template, dtype=np.float64)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if self.candidates is not None:
            self.candidates = np.asarray(self.candidates, dtype=np.float64)
        if self.uvs is not None:
            self.uvs = np.asarray(self.uvs, dtype=np.float64)
        if self.eye_rims is not None:
            self.eye_rims = np.asarray(self.eye_rims, dtype=np.int64)
        v, n = self.visible.shape
        if (self.uvs is not None and self.uvs.shape != (n, 2)) or (
            self.eye_rims is not None and len(self.eye_rims) and (self.eye_rims.min() < 0 or self.eye_rims.max() >= n)
        ):
            raise UserError(
                f"The template's UVs {list(self.uvs.shape) if self.uvs is not None else None} or eye regions do not "
                f"match its {n} vertices; re-run the template stage (vggtface stage run template)."
            )
        bad_candidates = self.candidates is not None and self.candidates.shape != (v, n, 3)
        if (
            self.tracks.shape != (v, n, 2)
            or self.points.shape != (n, 3)
            or self.extrinsic.shape != (v, 3, 4)
            or bad_candidates
        ):
            raise UserError(
                f"The solve inputs disagree in shape (tracks {list(self.tracks.shape)}, visible [{v},{n}], "
                f"points {list(self.points.shape)}, extrinsic {list(self.extrinsic.shape)}"
                + (f", candidates {list(self.candidates.shape)}" if self.candidates is not None else "")
                + "); re-run the tracks and fusion stages."
            )

    @property
    def num_views(self) -> int:
        return self.visible.shape[0]

    @property
    def num_points(self) -> int:
        return self.visible.shape[1]

    def with_(self, **changes: Any) -> "SolveProblem":
        return replace(self, **changes)


EYE_RIMS = ("left_eye", "right_eye")
"""The template regions whose vertices rim the eye holes (eye_holes.py)."""


def from_inputs(inputs: Inputs) -> SolveProblem:
    """Assemble the problem from the stage inputs (tracks, fusion, geometry, template, and uv for
    its face and occluder masks where given); the runner guarantees each is present."""
    tr, fu, ge, tmpl = inputs["tracks"], inputs["fusion"], inputs["geometry"], inputs["template"]
    template, faces = tmpl["vertices"], tmpl["faces"]
    depth_shape = ge.shape("depth")
    h, w = int(depth_shape[-2]), int(depth_shape[-1])
    seen = fu["seen"] if "seen" in fu else tr["visible"].any(0)
    uv = inputs.get("uv")
    rims = [np.asarray(tmpl[f"regions/{name}"]) for name in EYE_RIMS if f"regions/{name}" in tmpl]
    return SolveProblem(
        tracks=tr["tracks"],
        visible=tr["visible"],
        points=fu["points"],
        seen=seen,
        extrinsic=ge["extrinsic"],
        intrinsic=ge["intrinsic"],
        faces=faces,
        template=template,
        image_size=(w, h),
        candidates=tr["points"] if "points" in tr else None,
        start_is_min_reprojection=_fused_by_min_reprojection(fu),
        depth=ge["depth"],
        depth_conf=ge["depth_conf"] if "depth_conf" in ge else None,
        mask=uv["mask"] if uv is not None and "mask" in uv else None,
        occluder=uv["occluder"] if uv is not None and "occluder" in uv else None,
        mask_method=(getattr(uv, "attrs", None) or {}).get("mask") if uv is not None else None,
        uvs=tmpl["uvs"] if "uvs" in tmpl else None,
        eye_rims=np.concatenate(rims).astype(np.int64) if rims else None,
    )


def _fused_by_min_reprojection(fusion) -> bool:
    """Whether the fusion artifact is ``min-reprojection`` over the visible candidates."""
    attrs = getattr(fusion, "attrs", {}) or {}
    params = attrs.get("params") or {}
    return attrs.get("plugin") == "min-reprojection" and params.get("candidates", "visible") == "visible"


def reject_tracks(
    problem: SolveProblem,
    points: np.ndarray,
    intrinsic: np.ndarray,
    extrinsic: np.ndarray,
    max_reproj_error: float,
    min_inliers: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The reference's gate: keep visible tracks within ``max_reproj_error`` px of the projection
    of ``points``; a view with fewer than ``min_inliers`` kept tracks is dropped entirely.

    Returns (inliers bool [V,N], active_views bool [V]). ``max_reproj_error <= 0`` disables the gate.
    """
    mask = problem.visible.copy()
    if max_reproj_error > 0:
        err = reprojection_errors(points, intrinsic, extrinsic, problem.tracks)
        mask &= err < max_reproj_error
    active = mask.sum(1) >= min_inliers
    mask &= active[:, None]
    return mask, active


def check_solvable(problem: SolveProblem, inliers: np.ndarray, active: np.ndarray, param_hint: str) -> None:
    """Raise a UserError when fewer than two views keep tracks (a dropped view keeps its start
    camera; the gauge is then fixed by the first view left)."""
    if active.sum() < 2:
        raise UserError(
            f"Fewer than two views keep enough inlier tracks after rejection; lower solve.min_inliers "
            f"or raise solve.max_reproj_error ({param_hint})."
        )
