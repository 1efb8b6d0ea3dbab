"""The convergence report every solver writes into ``attrs['report']``, and its reprojection RMSE.

Costs in the report follow the Ceres convention (cost = 1/2 sum rho(||r||^2), robust_loss.py);
reprojection residuals in pixels.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vggtface.geometry import squared_reprojection_errors


def reprojection_rmse(points, intrinsic, extrinsic, tracks, mask) -> float:
    """Root mean squared reprojection error over ``mask`` (px); nan when empty."""
    if not mask.any():
        return float("nan")
    s = squared_reprojection_errors(points, intrinsic, extrinsic, tracks)[mask]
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
