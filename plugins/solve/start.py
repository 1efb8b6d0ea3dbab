"""The start check of the TopBA solvers: each seen vertex starts from the better of its fused
point and its best per-view candidate.

For vertex j seen by views k (visible v_kj), with tracks q_kj and projections pi_k, the total
start error of a point X is E_j(X) = sum_k v_kj ||pi_k(X) - q_kj|| (pixels). The fused start
P_j is replaced by the candidate X_ij of a seeing view i with the least E_j (the
min-reprojection rule) when E_j(X_ij) < E_j(P_j). After ``fusion=min-reprojection`` the start
already is that candidate and nothing changes; after a fusion that blends in outliers (the
mean) the first gate is then measured from a start the views agree with, so good tracks are
not rejected for a bad start.
"""

from __future__ import annotations

import numpy as np

from vggtface.geometry import reprojection_errors
from vggtface.min_reprojection import min_reprojection_fusion

from .problem import SolveProblem


def total_start_error(problem: SolveProblem, points: np.ndarray) -> np.ndarray:
    """E_j [N] (px): the summed reprojection error of ``points`` [N,3] over the views that see each vertex."""
    err = reprojection_errors(points, problem.intrinsic, problem.extrinsic, problem.tracks)
    return np.where(problem.visible, err, 0.0).sum(axis=0)


def checked_start(problem: SolveProblem) -> tuple[SolveProblem, int]:
    """(the problem with the checked start, how many vertices were moved to a candidate)."""
    if problem.candidates is None or problem.start_is_min_reprojection:
        return problem, 0
    best, _ = min_reprojection_fusion(
        problem.candidates, problem.visible, problem.tracks, problem.intrinsic, problem.extrinsic
    )
    better = (
        problem.seen
        & problem.visible.any(axis=0)
        & (total_start_error(problem, best) < total_start_error(problem, problem.points))
    )
    if not better.any():
        return problem, 0
    points = problem.points.copy()
    points[better] = best[better]
    return problem.with_(points=points), int(better.sum())
