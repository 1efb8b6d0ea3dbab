"""fusion: one starting point per template vertex from its per-view candidates.

``mean`` (the paper): the visibility-weighted mean of the candidates X_ij.
``min-reprojection`` (the reference code): the candidate whose reprojection into the views
that see the vertex has the least total pixel error (:mod:`vggtface.min_reprojection`).
A vertex seen by no view starts from the template similarity-aligned (Umeyama) to the
seen vertices' fused points, never from the origin.
"""

from __future__ import annotations

from typing import Literal, Mapping

import numpy as np
from pydantic import Field

from vggtface.geometry import fill_from_template
from vggtface.errors import UserError
from vggtface.min_reprojection import min_reprojection_fusion
from vggtface.plugin import Params, Plugin, Result


def mean_fusion(candidates: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Visibility-weighted mean [N,3] of candidates [V,N,3]; and seen [N]."""
    w = visible.astype(np.float64)
    count = w.sum(axis=0)
    seen = count > 0
    fused = np.einsum("vn,vnc->nc", w, candidates.astype(np.float64)) / np.maximum(count, 1.0)[:, None]
    return fused, seen


class MeanParams(Params):
    pass


class MinReprojectionParams(Params):
    candidates: Literal["visible", "all"] = Field(
        "visible", description="Choose among the candidates of views that see the vertex, or all views (the reference)."
    )


class _FusionBase(Plugin):
    stage = "fusion"
    version = "1"

    def fuse(self, inputs: Mapping[str, object], params: Params) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def run(self, inputs: Mapping[str, object], params: Params) -> Result:
        fused, seen = self.fuse(inputs, params)
        template_vertices = inputs["template"]["vertices"].astype(np.float64)
        if seen.sum() < 3:
            raise UserError(
                f"Only {int(seen.sum())} template vertices were seen by any view, too few to place the template; check "
                "the uv masks (vggtface inspect WS uv --export DIR) or lower tracks.mask_threshold."
            )
        points = fill_from_template(fused, seen, template_vertices)
        attrs = {"vertices_seen": int(seen.sum()), "vertices_unseen": int((~seen).sum())}
        return Result(arrays={"points": points.astype(np.float32), "seen": seen}, attrs=attrs)


class MeanFusion(_FusionBase):
    name = "mean"
    Params = MeanParams
    summary = "visibility-weighted mean of the per-view candidates (the paper)"

    def fuse(self, inputs, params):
        t = inputs["tracks"]
        return mean_fusion(t["points"], t["visible"])


class MinReprojectionFusion(_FusionBase):
    name = "min-reprojection"
    Params = MinReprojectionParams
    summary = "per-view candidate with the least total reprojection error (the reference code)"

    def fuse(self, inputs, params):
        t, g = inputs["tracks"], inputs["geometry"]
        return min_reprojection_fusion(
            t["points"],
            t["visible"],
            t["tracks"],
            g["intrinsic"],
            g["extrinsic"],
            only_visible=params.candidates == "visible",
        )
