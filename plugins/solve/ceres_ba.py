"""solve=ceres-ba (the paper's "w/o Laplacian" ablation): pycolmap bundle adjustment.

Cameras (SIMPLE_PINHOLE, focal refined, principal point fixed) and the vertices with at least
two inlier tracks are refined against the tracks; tracks farther than ``max_reproj_error`` px
from the start's projection are rejected and views with fewer than ``min_inliers`` are dropped,
as the reference does. Vertices left without two tracks keep their fused start relative to the
solved vertices (moved by the similarity that maps the start of the solved ones to their solution).
Gauge: view 0's pose and the scale (one translation coordinate of the next view) are fixed.
"""

from __future__ import annotations

import importlib.util

from pydantic import Field

from vggtface.errors import UserError

from .base import SolverPlugin
from .colmap_model import build_bundle, run_solver, solver_options
from .params import BundleParams, TrustRegionParams
from .problem import SolveProblem
from .rounds import solve_rounds
from .solution import Solution


class CeresBAParams(BundleParams, TrustRegionParams):
    threads: int = Field(1, ge=1, le=64, description="Ceres threads (1 is fastest for a face-sized problem)")


def ceres_availability() -> str | None:
    """Why pycolmap/pyceres solvers cannot run here, or None."""
    for mod in ("pycolmap", "pyceres"):
        if importlib.util.find_spec(mod) is None:
            return f"the Python package '{mod}' is missing; install it with `pip install pycolmap pyceres`."
    return None


def ceres_backend(
    image_size: tuple[int, int],
    linear_solver: str = "SPARSE_SCHUR",
    threads: int = 1,
    max_iterations: int = 100,
    tolerance: float = 1e-10,
    trust_region: str = "auto",
):
    """A rounds backend: colmap's reprojection costs (+ focal prior) solved by pyceres; vertices
    outside the BA keep their start."""

    def solve(obj, pts, ext, intr):
        bundle = build_bundle(obj, pts, ext, intr, image_size)
        info = run_solver(bundle, solver_options(max_iterations, tolerance, linear_solver, threads, trust_region))
        ext2, intr2 = bundle.cameras(ext, intr)
        return bundle.points(pts), ext2, intr2, info

    return solve


def ceres_ba(problem: SolveProblem, params: CeresBAParams) -> Solution:
    """The w/o-Laplacian bundle adjustment (see the module doc)."""
    backend = ceres_backend(
        problem.image_size, "SPARSE_SCHUR", params.threads, params.max_iterations, params.tolerance, params.trust_region
    )
    return solve_rounds(problem, params, "ceres-ba", backend)


class CeresBA(SolverPlugin):
    """pycolmap BA of cameras and seen vertices (w/o Laplacian ablation)."""

    name = "ceres-ba"
    version = "6"  # 6: the guard's per-view size test; 5: a focal per view by default
    Params = CeresBAParams
    summary = "pycolmap bundle adjustment of cameras and seen vertices (w/o Laplacian ablation)"

    def availability(self, params=None) -> str | None:
        return ceres_availability()

    def solve(self, problem: SolveProblem, params: CeresBAParams) -> Solution:
        return ceres_ba(problem, params)


__all__ = ["CeresBA", "CeresBAParams", "ceres_ba", "ceres_backend", "UserError"]
