"""Costs, reprojection RMSE and the convergence report every solver writes into ``attrs['report']``.

Costs follow the Ceres convention: cost = 1/2 * sum rho(||r||^2); reprojection residuals in
pixels, robust loss ``rho`` with its scale in pixels (Huber: quadratic below ``scale``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vggtface.geometry import project_views


def robust_rho(s: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """Ceres' rho(s) for squared residual norms ``s`` (px^2): none, huber, cauchy, soft-l1."""
    s = np.asarray(s, dtype=np.float64)
    if loss in ("none", "trivial") or scale <= 0:
        return s
    a2 = scale * scale
    if loss == "huber":
        return np.where(s <= a2, s, 2.0 * scale * np.sqrt(np.maximum(s, 0)) - a2)
    if loss == "cauchy":
        return a2 * np.log1p(s / a2)
    if loss == "soft-l1":
        return 2.0 * a2 * (np.sqrt(1.0 + s / a2) - 1.0)
    raise ValueError(f"unknown loss {loss!r}")


def robust_weight(s: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """rho'(s) of :func:`robust_rho` (the reweighting of a Gauss-Newton step): none, huber, cauchy."""
    s = np.asarray(s, dtype=np.float64)
    if loss in ("none", "trivial") or scale <= 0:
        return np.ones_like(s)
    a2 = scale * scale
    if loss == "huber":
        return np.where(s <= a2, 1.0, scale / np.sqrt(np.maximum(s, a2)))
    if loss == "cauchy":
        return 1.0 / (1.0 + s / a2)
    raise ValueError(f"unknown loss {loss!r}")


def squared_reprojection(points: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray, tracks: np.ndarray) -> np.ndarray:
    """||pi(K_i, [R|t]_i, p_j) - q_ij||^2 [V,N] in px^2 (inf behind a camera)."""
    px, z = project_views(points, intrinsic, extrinsic)
    s = np.sum((px - tracks) ** 2, axis=-1)
    return np.where(z > 0, s, np.inf)


def reprojection_cost(points, intrinsic, extrinsic, tracks, mask, loss: str = "none", scale: float = 1.0) -> float:
    """1/2 sum over ``mask`` of rho(squared reprojection error)."""
    if not mask.any():
        return 0.0
    s = squared_reprojection(points, intrinsic, extrinsic, tracks)[mask]
    return float(0.5 * robust_rho(s, loss, scale).sum())


def reprojection_rmse(points, intrinsic, extrinsic, tracks, mask) -> float:
    """Root mean squared reprojection error over ``mask`` (px); nan when empty."""
    if not mask.any():
        return float("nan")
    s = squared_reprojection(points, intrinsic, extrinsic, tracks)[mask]
    return float(np.sqrt(np.mean(s)))


def make_report(
    solver: str,
    costs_initial: dict[str, float],
    costs_final: dict[str, float],
    iterations: int,
    termination: str,
    rmse_before: float,
    rmse_after: float,
    seconds: float,
    **extra: Any,
) -> dict[str, Any]:
    """The report dict (JSON-serialisable): costs per term initial/final, iterations, termination,
    reprojection RMSE before/after (px), seconds, plus solver-specific extras."""
    terms = sorted(set(costs_initial) | set(costs_final))
    costs = {t: {"initial": float(costs_initial.get(t, 0.0)), "final": float(costs_final.get(t, 0.0))} for t in terms}
    costs["total"] = {
        "initial": float(sum(costs_initial.values())),
        "final": float(sum(costs_final.values())),
    }

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not np.isfinite(v):
            return None
        return v

    return clean(
        {
            "solver": solver,
            "costs": costs,
            "iterations": int(iterations),
            "termination": str(termination),
            "rmse_px": {"before": rmse_before, "after": rmse_after},
            "seconds": float(seconds),
            **extra,
        }
    )
