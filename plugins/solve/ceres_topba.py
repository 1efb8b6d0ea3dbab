"""solve=ceres-topba (the default): Topology-Aware Bundle Adjustment with Ceres.

Minimises the TopBA objective (objective.py) over the cameras and all template vertices:
colmap's C++ reprojection costs (pycolmap's bundle adjuster problem) plus the Laplacian term as
*batched* Python cost functions: the rows of L are grouped into compact patches of about
``block_size`` vertices (speed only: one block per vertex is dominated by Python calls,
large patches couple more vertices and slow the Cholesky: ``vggtface bench synthetic`` times them); one residual block
per patch
holds the 3 x |patch| residuals
sqrt(mu) ((L p)_j - b_j) over the patch's 1-ring union, with a constant Jacobian
sqrt(mu) L[patch, k] (x) I3 per vertex k that is copied, not recomputed. This is exactly the
paper's squared-umbrella energy (or its template-delta form), with about N / block_size Python
calls per evaluation instead of N. Solved by ``pyceres.solve`` (releases the GIL; the
multithreaded ``CeresBundleAdjuster.solve`` deadlocks with Python costs) with
CGNR, conjugate gradients on the normal equations with a Jacobi preconditioner, stopped when
the linear residual has fallen by ``forcing``, inside a Levenberg-Marquardt trust region
(colmap_model.solver_options). The points are coupled by the Laplacian, so a Schur complement
does not apply, and a sparse Cholesky of the normal equations (``linear_solver=
SPARSE_NORMAL_CHOLESKY``, with a dogleg trust region) pays the fill-in of a 2-D mesh at every
step: CGNR reaches the same optimum in a fraction of the time (``vggtface bench synthetic``).
Vertices with fewer than two used tracks are parameters too, held by the Laplacian alone.
"""

from __future__ import annotations


import numpy as np
from pydantic import Field, model_validator


from .base import SolverPlugin
from .ceres_ba import ceres_availability
from .colmap_model import ITERATIVE_SOLVERS, build_bundle, run_solver, solver_options
from .laplacian import row_clusters
from .params import TrustRegionParams, TopBAParams, preset
from .objective import Objective
from .problem import SolveProblem
from .rounds import solve_topba_rounds
from .solution import Solution
from .threads import blas_threads


class CeresTopBAParams(TopBAParams, TrustRegionParams):
    tolerance: float = Field(
        2e-3,
        gt=0.0,
        description="relative cost change of a step at which the solver stops (the refinement after the solve moves "
        "the points on)",
    )
    block_size: int = Field(8, ge=1, le=4096, description="vertices per batched Laplacian residual block (speed only)")
    linear_solver: str = Field(
        "CGNR",
        pattern="^(SPARSE_NORMAL_CHOLESKY|SPARSE_SCHUR|ITERATIVE_SCHUR|CGNR)$",
        description="Ceres linear solver: CGNR (conjugate gradients, Jacobi-preconditioned) or a factorising one "
        "(SPARSE_NORMAL_CHOLESKY); ITERATIVE_SCHUR and CGNR need a levenberg-marquardt trust region",
    )
    forcing: float = Field(
        0.1,
        gt=0.0,
        lt=1.0,
        description="iterative linear solvers: each step's linear solve stops when its residual has fallen by this "
        "factor (Ceres eta)",
    )
    points_first: bool = Field(
        False,
        description="first solve the points alone with every camera held, then everything from there (the guard's "
        "fallback when a view is left behind: a start far from the template cannot drag the cameras)",
    )

    @model_validator(mode="after")
    def _iterative_needs_lm(self) -> "CeresTopBAParams":
        if self.linear_solver in ITERATIVE_SOLVERS and self.trust_region == "dogleg":
            raise ValueError(
                f"solve.linear_solver={self.linear_solver} needs solve.trust_region=levenberg-marquardt; dogleg needs "
                "a factorising solver"
            )
        return self


def _laplacian_cost_class():
    import pyceres

    class PatchLaplacian(pyceres.CostFunction):
        """Residuals sqrt(mu) (L[rows] @ P[cols] - b[rows]) (3 per row), constant Jacobian."""

        def __init__(self, rows_l: np.ndarray, target: np.ndarray, jac: list[np.ndarray]):
            super().__init__()
            self.l = rows_l  # dense [R, U] (scaled)
            self.b = target  # [R,3] (scaled)
            self.jac = jac  # U arrays, flat (3R*3)
            self.set_num_residuals(3 * rows_l.shape[0])
            self.set_parameter_block_sizes([3] * rows_l.shape[1])

        def Evaluate(self, parameters, residuals, jacobians):
            np.subtract(np.dot(self.l, np.array(parameters)), self.b, out=residuals.reshape(self.b.shape))
            if jacobians is not None:
                for jk, constant in zip(jacobians, self.jac):
                    if jk is not None:
                        jk[:] = constant
            return True

    return PatchLaplacian


def patch_matrices(lap, clusters: list[np.ndarray], scale: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For each row cluster of L: (rows [R], cols [U] = the union of the rows' patterns, sorted,
    dense scale * L[rows][:, cols] [R, U]); assembled for all clusters at once."""
    lap = lap.tocsr()
    n = lap.shape[0]
    sizes = np.array([len(c) for c in clusters])
    order = np.concatenate(clusters)
    cluster_of = np.empty(n, dtype=np.int64)
    cluster_of[order] = np.repeat(np.arange(len(clusters)), sizes)
    local_row = np.empty(n, dtype=np.int64)
    local_row[order] = np.arange(n) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    coo = lap.tocoo()
    key = cluster_of[coo.row] * n + coo.col
    ukeys = np.unique(key)
    ucluster = ukeys // n
    col_start = np.searchsorted(ucluster, np.arange(len(clusters)))
    col_count = np.diff(np.append(col_start, len(ukeys)))
    local_col = np.searchsorted(ukeys, key) - col_start[cluster_of[coo.row]]
    cells = sizes * col_count  # entries of each dense patch matrix
    cell_start = np.cumsum(cells) - cells
    flat = np.zeros(int(cells.sum()))
    c = cluster_of[coo.row]
    flat[cell_start[c] + local_row[coo.row] * col_count[c] + local_col] = scale * coo.data
    cols_all = ukeys % n
    return [
        (
            clusters[k],
            cols_all[col_start[k] : col_start[k] + col_count[k]],
            flat[cell_start[k] : cell_start[k] + cells[k]].reshape(sizes[k], col_count[k]),
        )
        for k in range(len(clusters))
    ]


class LaplacianBlocks:
    """The Laplacian residual blocks of one round added to a CeresBundle's problem."""

    def __init__(self, bundle, obj: Objective, points: np.ndarray, block_size: int):
        cls = _laplacian_cost_class()
        self.bundle = bundle
        self.own = np.array(points, dtype=np.float64, copy=True)  # blocks of vertices outside the BA
        root = np.sqrt(obj.mu)
        blocks = [b if b is not None else self.own[j] for j, b in enumerate(bundle.point_blocks())]
        self.costs = []
        eye = np.eye(3)
        target = root * obj.target
        for rows, cols, dense in patch_matrices(obj.lap, row_clusters(obj.lap, block_size), root):
            # d residual[3r+d] / d p_k[e] = dense[r, k] * delta(d, e), row-major per block
            jac = list((dense.T[:, :, None, None] * eye).reshape(len(cols), -1))
            cost = cls(dense, target[rows], jac)
            self.costs.append(cost)
            bundle.problem.add_residual_block(cost, None, [blocks[k] for k in cols])
        self.blocks = blocks

    def points(self, pts: np.ndarray) -> np.ndarray:
        out = pts.copy()
        out[~self.bundle.in_ba] = self.own[~self.bundle.in_ba]
        return out


def topba_backend(image_size: tuple[int, int], params: CeresTopBAParams, hold_cameras: bool = False):
    """A rounds backend: reprojection (C++) + batched Laplacian (Python) + focal prior, pyceres;
    ``hold_cameras``: the points alone (every camera constant). Its ``holding_cameras`` attribute is
    that points-only backend (``points_first``)."""

    def solve(obj: Objective, pts, ext, intr):
        bundle = build_bundle(obj, pts, ext, intr, image_size, hold_cameras)
        terms = LaplacianBlocks(bundle, obj, pts, params.block_size) if obj.lap is not None else None
        with blas_threads(1):
            options = solver_options(
                params.max_iterations, params.tolerance, params.linear_solver, 1, params.trust_region, params.forcing
            )
            info = run_solver(bundle, options)
        out = bundle.points(pts)
        if terms is not None:
            out = terms.points(out)
        e, k = bundle.cameras(ext, intr)
        if hold_cameras:
            e, k = ext, intr
        return out, e, k, info

    if not hold_cameras:
        solve.holding_cameras = topba_backend(image_size, params, True)
    return solve


def ceres_topba(problem: SolveProblem, params: CeresTopBAParams) -> Solution:
    """TopBA with Ceres (see the module doc)."""
    return solve_topba_rounds(problem, params, "ceres-topba", topba_backend(problem.image_size, params))


class CeresTopBA(SolverPlugin):
    """TopBA: bundle adjustment of cameras and all template vertices with the Laplacian term."""

    name = "ceres-topba"
    version = "22"  # raised whenever the same inputs solve to other points (the cache key; history: git log)
    Params = CeresTopBAParams
    summary = "Topology-Aware Bundle Adjustment (Ceres): cameras + all template vertices + Laplacian"

    def availability(self, params=None) -> str | None:
        return ceres_availability()

    def solve(self, problem: SolveProblem, params: CeresTopBAParams) -> Solution:
        return ceres_topba(problem, params)


PaperTopBAParams = preset(
    CeresTopBAParams,
    "PaperTopBAParams",
    "ceres-topba's parameters with the paper's formulation as defaults: the uniform Laplacian of the positions, a "
    "focal per view refined "
    "(exact sparse-Cholesky steps: that objective is stiff), and settings of its own, chosen on the benchmark families "
    "(`vggtface bench synthetic --variants`): "
    "a Laplacian of the positions penalises the face's own curvature, so lam 0.1; per-view focals are barely "
    "determined by a face's "
    "depth range, so a soft prior holds them (focal_prior 0.01); a Huber loss of 1 px and a second round, since a "
    "redescending loss "
    "lets the positions-Laplacian shrink the scene away from views it then stops paying for. No refinement after the "
    "solve "
    "(surface 0, no silhouette, no eye holes, no unfold): the paper's objective alone, solved to a relative cost "
    "change of 3e-4.",
    laplacian="uniform",
    shared_intrinsics=False,
    refine_focal=True,
    linear_solver="SPARSE_NORMAL_CHOLESKY",
    lam=0.1,
    focal_prior=0.01,
    loss="huber",
    loss_scale=1.0,
    rounds=2,
    surface=0.0,
    silhouette=0.0,
    eye_holes=False,
    layout=False,
    unfold=False,
    tolerance=3e-4,
)


class PaperTopBA(CeresTopBA):
    """TopBA as the paper formulates it: the umbrella Laplacian of the positions, a focal per view."""

    name = "topba-paper"
    Params = PaperTopBAParams
    summary = "TopBA (Ceres) with the paper's formulation: uniform Laplacian of the positions, one focal per view"
