"""A solver's output and the solve stage's Result made from it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vggtface.plugin import Result

from .confidence import vertex_confidence
from .objective import Objective
from .problem import SolveProblem


@dataclass
class Solution:
    """points [N,3], extrinsic [V,3,4], intrinsic [V,3,3], inliers [V,N], the report, and the
    objective of the last round (None for a solver that minimises none)."""

    points: np.ndarray
    extrinsic: np.ndarray
    intrinsic: np.ndarray
    inliers: np.ndarray
    report: dict
    objective: Objective | None = None

    def to_result(self, problem: SolveProblem) -> Result:
        """The stage Result: float32 arrays with the per-vertex confidence (confidence.py) of the
        last round's objective; attrs report, image_size [w, h] and warnings."""
        return Result(
            arrays={
                "points": np.asarray(self.points, dtype=np.float32),
                "extrinsic": np.asarray(self.extrinsic, dtype=np.float32),
                "intrinsic": np.asarray(self.intrinsic, dtype=np.float32),
                "inliers": np.asarray(self.inliers, dtype=bool),
                **vertex_confidence(problem, self.points, self.extrinsic, self.intrinsic, self.inliers, self.objective),
            },
            attrs={
                "report": self.report,
                "image_size": [int(problem.image_size[0]), int(problem.image_size[1])],
                "warnings": list(self.report.get("warnings", [])),
            },
        )
