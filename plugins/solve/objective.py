"""The TopBA objective, set up identically for every joint solver (ceres-topba, joint-lm).

E = 1/2 sum_{ij used} rho(||pi(K_i, R_i, t_i, p_j) - q_ij||^2)           (px^2, robust_loss.py)
  + 1/2 mu sum_j ||(L p)_j - b_j||^2                                       (laplacian.py)
  + 1/2 sum_g ((f_g - f0_g) / sigma_g)^2                                   (focal prior, optional)
over the cameras of the active views (SIMPLE_PINHOLE: one focal, principal point fixed) and all
template vertices. Used tracks: the reference's gate (problem.reject_tracks) on vertices with
at least two inliers; a vertex's single track is not used (colmap's BA needs two). The Laplacian
term is there for the TopBA parameters (params.TopBAParams) with lam > 0. Gauge: colmap's
TWO_CAMS_FROM_WORLD (cameras.gauge_of).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vggtface.geometry import squared_reprojection_errors

from .cameras import focal_of, gauge_of
from .laplacian import laplacian_cost, laplacian_matrix, laplacian_target, laplacian_weight
from .params import BundleParams, TopBAParams
from .problem import SolveProblem, check_solvable, reject_tracks
from .robust_loss import rho


def reprojection_cost(points, intrinsic, extrinsic, tracks, mask, loss: str = "none", scale: float = 1.0) -> float:
    """1/2 sum over ``mask`` [V,N] of rho(squared reprojection error) (px^2)."""
    if not mask.any():
        return 0.0
    s = squared_reprojection_errors(points, intrinsic, extrinsic, tracks)[mask]
    return float(0.5 * rho(s, loss, scale).sum())


@dataclass
class Objective:
    """Everything that defines E for one round (see the module doc): the solver's parameters and
    what the round derived from them and from its start."""

    params: BundleParams
    tracks: np.ndarray  # [V,N,2]
    used: np.ndarray  # [V,N]
    active: np.ndarray  # [V]
    gauge: tuple[int, int, int]
    lap: object  # CSR [N,N] or None (no Laplacian term)
    target: np.ndarray  # [N,3]
    mu: float
    focal0: np.ndarray  # [V] prior means (backbone focal)

    @property
    def loss(self) -> str:
        return self.params.loss

    @property
    def loss_scale(self) -> float:
        return self.params.loss_scale

    @property
    def shared_intrinsics(self) -> bool:
        return self.params.shared_intrinsics

    @property
    def refine_focal(self) -> bool:
        return self.params.refine_focal

    @property
    def focal_prior(self) -> float:
        return self.params.focal_prior

    @property
    def focal_bound(self) -> float:
        """Hard bound on |f / f0 - 1| (Ceres solvers; 0 = none)."""
        return self.params.focal_bound

    def prior_groups(self) -> list[np.ndarray]:
        act = np.flatnonzero(self.active)
        return [act] if self.shared_intrinsics else [np.array([i]) for i in act]

    def prior_sigma(self, group: np.ndarray) -> tuple[float, float]:
        """(f0, sigma) of a focal group: sigma = focal_prior * f0 / sqrt(tracks of the group)."""
        f0 = float(np.median(self.focal0[group]))
        n = max(float(self.used[group].sum()), 1.0)
        return f0, self.focal_prior * f0 / np.sqrt(n)

    def costs(self, points: np.ndarray, extrinsic: np.ndarray, intrinsic: np.ndarray) -> dict[str, float]:
        out = {
            "reprojection": reprojection_cost(
                points, intrinsic, extrinsic, self.tracks, self.used, self.loss, self.loss_scale
            )
        }
        if self.lap is not None:
            out["laplacian"] = laplacian_cost(points, self.lap, self.target, self.mu)
        if self.focal_prior > 0 and self.refine_focal:
            f = focal_of(intrinsic)
            total = 0.0
            for g in self.prior_groups():
                f0, sigma = self.prior_sigma(g)
                total += 0.5 * ((f[g[0]] - f0) / sigma) ** 2
            out["focal_prior"] = float(total)
        return out


def make_objective(
    problem: SolveProblem,
    points: np.ndarray,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    params: BundleParams,
    lap=None,
    gate: float | None = None,
) -> Objective:
    """Gate the tracks against the given state (``gate`` px, default ``params.max_reproj_error``)
    and set up E; ``lap``: the Laplacian of an earlier round, reused."""
    gate = params.max_reproj_error if gate is None else gate
    inliers, active = reject_tracks(problem, points, intrinsic, extrinsic, gate, params.min_inliers)
    check_solvable(problem, inliers, active, f"{int(inliers.sum())} inlier tracks in {int(active.sum())} views")
    used = inliers & (inliers.sum(0) >= 2)[None, :]
    active = used.any(1)
    if active.sum() < 2:
        check_solvable(problem, used, active, "fewer than two views keep tracks of vertices seen twice")
    n = problem.num_points
    if isinstance(params, TopBAParams) and params.lam > 0:
        if lap is None:
            lap = laplacian_matrix(problem.faces, n, params.weights, problem.template)
        target = laplacian_target(lap, params.laplacian, problem.template, points, used.any(0))
        mu = laplacian_weight(params.lam, points, intrinsic, extrinsic, used)
    else:
        lap, target, mu = None, np.zeros((n, 3)), 0.0
    return Objective(
        params=params,
        tracks=problem.tracks,
        used=used,
        active=active,
        gauge=gauge_of(extrinsic, active),
        lap=lap,
        target=target,
        mu=mu,
        focal0=focal_of(problem.intrinsic),
    )
