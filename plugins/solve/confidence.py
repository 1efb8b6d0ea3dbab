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

Pure numpy/scipy; reads only the problem, the solution and the report's ``lam``/``laplacian``/
``weights``/``rounds[-1].mu``/``loss``/``loss_scale`` when present.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .laplacian import laplacian_matrix, laplacian_target
from .problem import SolveProblem
from .report import robust_rho, squared_reprojection

DEFAULT_LOSS = ("cauchy", 2.0)


def vertex_confidence(
    problem: SolveProblem,
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    inliers: np.ndarray,
    report: dict[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """The per-vertex arrays of the module doc: tracks_used, views_seen (i4 [N]), residual_px,
    laplacian_share, confidence (f4 [N])."""
    report = report or {}
    pts = np.asarray(points, dtype=np.float64)
    used = np.asarray(inliers, dtype=bool)
    n = pts.shape[0]
    s2 = squared_reprojection(pts, np.asarray(intrinsic, np.float64), np.asarray(extrinsic, np.float64), problem.tracks)
    s2 = np.where(used & np.isfinite(s2), s2, 0.0)
    tracks_used = used.sum(0)
    residual = np.sqrt(s2.sum(0) / np.maximum(tracks_used, 1))
    loss = str(report.get("loss", DEFAULT_LOSS[0]))
    scale = float(report.get("loss_scale", DEFAULT_LOSS[1]))
    if loss not in ("none", "huber", "cauchy", "soft-l1"):
        loss = "none"
    rho = np.where(used, robust_rho(s2, loss, scale), 0.0)
    e_rep = 0.5 * rho.sum(0)
    e_lap = np.zeros(n)
    lam = float(report.get("lam", 0.0) or 0.0)
    rounds = report.get("rounds") or []
    mu = float(rounds[-1].get("mu", 0.0) or 0.0) if rounds else 0.0
    if lam > 0 and mu > 0:
        lap = laplacian_matrix(problem.faces, n, str(report.get("weights", "uniform")), problem.template)
        target = laplacian_target(lap, str(report.get("laplacian", "uniform")), problem.template, pts, used.any(0))
        r = lap @ pts - target
        e_lap = 0.5 * mu * np.sum(r * r, axis=1)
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

