"""solve=none (the paper's "w/o BA" ablation): the fused points and the backbone's cameras."""

from __future__ import annotations

import time
from typing import Mapping

from vggtface.plugin import Params, Plugin, Result

from .objective import reprojection_cost
from .problem import SolveProblem, from_inputs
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


class NoSolve(Plugin):
    """w/o BA: keeps the fusion's points and the backbone's cameras."""

    stage = "solve"
    name = "none"
    version = "2"
    Params = Params
    summary = "no refinement (w/o BA ablation): fused points, backbone cameras"

    def run(self, inputs: Mapping[str, object], params: Params) -> Result:
        problem = from_inputs(inputs)
        return no_solve(problem).to_result(problem)
