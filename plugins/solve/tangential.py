"""The Laplacian with a tangential weight: triangles stay unfolded, the surface keeps its detail.

The TopBA Laplacian term penalises ||(L p)_j - b_j||^2 the same in every direction. Its
component along the surface normal is the person's shape (a bump, a wrinkle); its components in
the tangent plane move vertices along the surface, which changes no shape but folds triangles
when noisy tracks pull neighbours past each other. So the refinement weighs them apart:

    E_L = 1/2 mu sum_j || M_j ((L p)_j - b_j) ||^2,   M_j = I + (sqrt(t) - 1) (I - n_j n_j^T)

with n_j the unit vertex normal of the template aligned (similarity) to the points, ``t`` the
tangential weight (1: the isotropic term; t > 1 stiffens the tangential part only). M_j^T M_j =
I + (t - 1) (I - n_j n_j^T), so the term's Hessian is mu L^T W L (x per vertex) with
W_j = I + (t - 1) (I - n_j n_j^T): linear in p, a constant Jacobian.
"""

from __future__ import annotations

import numpy as np


def tangential_weights(normals: np.ndarray, t: float) -> np.ndarray:
    """W_j = I + (t - 1) (I - n_j n_j^T) [N,3,3] for unit normals [N,3]."""
    eye = np.eye(3)[None]
    return eye + (t - 1.0) * (eye - normals[:, :, None] * normals[:, None, :])


def apply_weights(w: np.ndarray | None, x: np.ndarray) -> np.ndarray:
    """W_j x_j for x [N,3] (W None: the identity)."""
    return x if w is None else np.einsum("nij,nj->ni", w, x)


def tangential_cost(points: np.ndarray, lap, target: np.ndarray, mu: float, w: np.ndarray | None) -> float:
    """E_L = 1/2 mu sum_j r_j^T W_j r_j, r = L p - b."""
    r = lap @ np.asarray(points, dtype=np.float64) - target
    return float(0.5 * mu * np.sum(r * apply_weights(w, r)))


def tangential_gradient(points: np.ndarray, lap, target: np.ndarray, mu: float, w: np.ndarray | None) -> np.ndarray:
    """dE_L/dp [N,3] = mu L^T (W (L p - b))."""
    r = lap @ np.asarray(points, dtype=np.float64) - target
    return mu * (lap.T @ apply_weights(w, r))


def tangential_hessian_product(x: np.ndarray, lap, lap_t, mu: float, w: np.ndarray | None) -> np.ndarray:
    """mu L^T W L x for x [N,3] (``lap_t``: L^T, precomputed as CSR)."""
    return mu * (lap_t @ apply_weights(w, lap @ x))
