"""A fusion plugin shipped as its own package: per-vertex median of the visible candidates."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from vggtface.errors import UserError
from vggtface.geometry import fill_from_template
from vggtface.plugin import Params, Plugin, Result


class MedianParams(Params):
    min_views: int = Field(1, ge=1, description="Views that must see a vertex for its median to be used.")


class MedianFusion(Plugin):
    stage = "fusion"
    name = "median"
    version = "0.2.0"  # 0.2.0: the template comes from the template stage (a fusion input), not the tracks
    Params = MedianParams
    summary = "per-vertex median of the visible per-view candidates (example third-party plugin)"

    def run(self, inputs, params: MedianParams) -> Result:
        tracks = inputs["tracks"]
        cand = tracks["points"].astype(np.float64)  # [V,N,3]
        vis = tracks["visible"]  # [V,N]
        seen = vis.sum(axis=0) >= params.min_views
        masked = np.where(vis[..., None], cand, np.nan)
        with np.errstate(all="ignore"):
            med = np.nanmedian(masked, axis=0)
        med[~seen] = 0.0
        if seen.sum() < 3:
            raise UserError(
                f"Only {int(seen.sum())} vertices are seen by at least fusion.min_views={params.min_views} views; "
                "lower fusion.min_views."
            )
        points = fill_from_template(med, seen, inputs["template"]["vertices"].astype(np.float64))
        return Result(
            arrays={"points": points.astype(np.float32), "seen": seen}, attrs={"vertices_seen": int(seen.sum())}
        )
