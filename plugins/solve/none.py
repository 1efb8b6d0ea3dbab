"""solve=none (the paper's "w/o BA" ablation): the fused points and the backbone's cameras."""

from __future__ import annotations

import time

from vggtface.plugin import Params

from .base import SolverPlugin
from .objective import reprojection_cost
from .problem import SolveProblem
from .report import make_report, reprojection_rmse
from .solution import Solution


def no_solve(problem: SolveProblem) -> Solution:
    """Return the start unchanged; inliers = visible tracks; the report gives the start's costs."""
    t0 = time.perf_counter()
    mask = problem.visible
    cost = reprojection_cost(problem.points, problem.intrinsic, problem.extrinsic, problem.tracks, mask)
    rmse = reprojection_rmse(problem.points, problem.intrinsic, problem.extrinsic, problem.tracks, mask)
    report = make_report(
        "none",
        {"reprojection": cost},
        {"reprojection": cost},
        iterations=0,
        termination="not solved (solve=none)",
        rmse_before=rmse,
        rmse_after=rmse,
        seconds=time.perf_counter() - t0,
        tracks_used=int(mask.sum()),
    )
    return Solution(problem.points.copy(), problem.extrinsic.copy(), problem.intrinsic.copy(), mask.copy(), report)


class NoSolve(SolverPlugin):
    """w/o BA: keeps the fusion's points and the backbone's cameras."""

    name = "none"
    version = "2"
    Params = Params
    summary = "no refinement (w/o BA ablation): fused points, backbone cameras"

    def solve(self, problem: SolveProblem, params: Params) -> Solution:
        return no_solve(problem)
