"""The robust loss kernels of the reprojection term, in Ceres' convention.

For a squared residual norm s (px^2) and the loss scale a (px) a term costs 1/2 rho(s):
- ``none``: rho(s) = s, rho'(s) = 1;
- ``huber``: rho(s) = s for s <= a^2, else 2 a sqrt(s) - a^2; rho'(s) = min(1, a / sqrt(s));
- ``cauchy``: rho(s) = a^2 log(1 + s / a^2), rho'(s) = 1 / (1 + s / a^2).
rho' is the weight of iteratively reweighted least squares (same stationary points).
"""

from __future__ import annotations

import numpy as np


def rho(s: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """rho(s) of squared residual norms ``s`` (px^2) for the loss ``loss`` with scale ``scale`` (px)."""
    s = np.asarray(s, dtype=np.float64)
    if loss == "none":
        return s
    a2 = scale * scale
    if loss == "huber":
        return np.where(s <= a2, s, 2.0 * scale * np.sqrt(np.maximum(s, 0)) - a2)
    if loss == "cauchy":
        return a2 * np.log1p(s / a2)
    raise ValueError(f"unknown loss {loss!r}")


def rho_prime(s: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """rho'(s) = d rho / d s of squared residual norms ``s`` (px^2): the IRLS weights."""
    if loss == "none":
        return np.ones_like(s)
    a2 = scale * scale
    if loss == "huber":
        return np.where(s <= a2, 1.0, scale / np.sqrt(np.maximum(s, a2)))
    if loss == "cauchy":
        return 1.0 / (1.0 + s / a2)
    raise ValueError(f"unknown loss {loss!r}")
