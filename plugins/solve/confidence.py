"""Per-vertex confidence of a solve: which vertices the data pins down, and how well.

For vertex j, with the solution's used tracks ``inliers[:, j]``:

- ``tracks_used`` i4: tracks the solve kept (one per view at most);
- ``views_seen`` i4: views whose tracks call it visible (before the gate);
- ``residual_px`` f4: RMS final reprojection error of its used tracks (px at the geometry
  resolution; 0 when it has none);
- ``laplacian_share`` f4 in [0,1]: the Laplacian's part of the vertex's cost,
  E_lap,j / (E_lap,j + E_rep,j), with E_rep,j = 1/2 sum_i rho(r_ij^2) over its used tracks and
  E_lap,j = 1/2 mu ||(L p)_j - b_j||^2 (its own row of the term; 1 for a vertex without
  tracks; 0 when the solve has no Laplacian term);
- ``confidence`` f4 in [0,1] = support * fit:
  support = 1 - 2^-(tracks_used - 1) for tracks_used >= 1, else 0 (two tracks, the least that
  fixes a point, give 1/2; each further track halves the rest: 3/4, 7/8, ...);
  fit = 1 / (1 + (residual_px / scale)^2) (scale: the robust loss scale, default 2 px; a vertex
  whose tracks disagree by the loss scale gets half).
  So 1 means: many tracks agree to well under the loss scale; 0 means: no track holds the
  vertex, its position is the template's and its neighbours' (``laplacian_share`` 1). The
  cost share is reported but left out of the product: a vertex that fits its tracks exactly has
  almost no reprojection cost, so a large share there does not mean it is poorly determined.

The loss, its scale, L, b and mu are those of the objective the solve's last round minimised
(objective.py); a solve without one (``none``) has no Laplacian term and the bundle parameters'
default loss scale. Pure numpy.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import squared_reprojection_errors

from .objective import Objective
from .params import BundleParams
from .problem import SolveProblem
from .robust_loss import rho


def vertex_confidence(
    problem: SolveProblem,
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    inliers: np.ndarray,
    objective: Objective | None = None,
) -> dict[str, np.ndarray]:
    """The per-vertex arrays of the module doc: tracks_used, views_seen (i4 [N]), residual_px,
    laplacian_share, confidence (f4 [N]); ``objective``: the last round's (None: no solve)."""
    pts = np.asarray(points, dtype=np.float64)
    used = np.asarray(inliers, dtype=bool)
    n = pts.shape[0]
    s2 = squared_reprojection_errors(
        pts, np.asarray(intrinsic, np.float64), np.asarray(extrinsic, np.float64), problem.tracks
    )
    s2 = np.where(used & np.isfinite(s2), s2, 0.0)
    tracks_used = used.sum(0)
    residual = np.sqrt(s2.sum(0) / np.maximum(tracks_used, 1))
    scale = objective.loss_scale if objective is not None else BundleParams.model_fields["loss_scale"].default
    if objective is not None and objective.lap is not None and objective.mu > 0:
        e_rep = 0.5 * np.where(used, rho(s2, objective.loss, scale), 0.0).sum(0)
        r = objective.lap @ pts - objective.target
        e_lap = 0.5 * objective.mu * np.sum(r * r, axis=1)
        share = np.where(tracks_used > 0, e_lap / np.maximum(e_lap + e_rep, 1e-300), 1.0)
        share = np.where((tracks_used > 0) & (e_lap + e_rep <= 0), 0.0, share)
    else:
        share = np.zeros(n)
    support = np.where(tracks_used >= 1, 1.0 - np.exp2(-(tracks_used - 1.0)), 0.0)
    fit = 1.0 / (1.0 + (residual / scale) ** 2)
    conf = np.clip(support * fit, 0.0, 1.0)
    return {
        "tracks_used": tracks_used.astype(np.int32),
        "views_seen": problem.visible.sum(0).astype(np.int32),
        "residual_px": residual.astype(np.float32),
        "laplacian_share": np.clip(share, 0.0, 1.0).astype(np.float32),
        "confidence": conf.astype(np.float32),
    }
