"""solve=alternating: the reference implementation's scheme, as a baseline.

Each round: (1) pycolmap bundle adjustment of the cameras and the vertices with two inlier
tracks (exactly ``ceres-ba``: per-view focal, 8 px gate, 256 inliers per view by default);
(2) a Laplacian-regularised fit of the whole template to the BA points in the "large steps"
parameterisation (Nicolet et al. 2021): u = (I + lambda_M L_c) x with the combinatorial uniform
Laplacian L_c = D - A and lambda_M = 19, minimising
    weight_points * mean over BA vertices ||x_j - p_j||^2 + weight_laplacian * mean ||L_c x||^2
with Adam whose second moment is the maximum over all entries ("uniform" Adam), lr 1e-2
cosine-annealed to 3e-3, ``steps`` iterations, from the template aligned (Umeyama) to the BA
points. Gradients are analytic (the loss is quadratic), (I + lambda_M L_c) is solved with a
sparse LU. The fit runs in a normalised scale (median depth of the points in view 0 = 1, like
VGGT's normalised scenes), since Adam's step size is absolute. The next round starts from the
fitted vertices and the BA cameras.
"""

from __future__ import annotations

import time

import numpy as np
from pydantic import Field


from .base import SolverPlugin
from .ceres_ba import CeresBAParams, ceres_availability, ceres_ba
from .params import preset
from .laplacian import adjacency, aligned_template
from .objective import reprojection_cost
from .problem import SolveProblem
from .report import reprojection_rmse
from .solution import Solution


class _AlternatingFields(CeresBAParams):
    weight_points: float = Field(
        10000.0, gt=0.0, description="weight of the data term of the template fit (the reference: 10000)"
    )
    weight_laplacian: float = Field(
        3000.0, ge=0.0, description="weight of the Laplacian term of the template fit (the reference: 3000)"
    )
    steps: int = Field(400, ge=1, le=100000, description="Adam steps of the template fit (the reference: 400)")
    smoothing: float = Field(
        19.0,
        ge=0.0,
        description="large-steps parameterisation weight lambda_M in u = (I + lambda_M L) x (the reference: 19)",
    )
    lr: float = Field(
        1e-2, gt=0.0, description="Adam learning rate, cosine-annealed to 0.3 x (the reference: 1e-2 -> 3e-3)"
    )


AlternatingParams = preset(
    _AlternatingFields,
    "AlternatingParams",
    "The reference scheme's defaults: plain squared loss, a focal per view, converged BA, fixed later gates, the focal "
    "unbounded; a degenerate solve is reported, not repaired (it is the baseline).",
    loss="none",
    shared_intrinsics=False,
    refine_focal=True,
    tolerance=1e-10,
    regate=0.0,
    guard=False,
    focal_bound=0.0,
)


def combinatorial_laplacian(faces: np.ndarray, n: int):
    """L_c = D - A (CSR [N,N]) of the mesh's vertex adjacency."""
    import scipy.sparse as sp

    a = adjacency(faces, n)
    deg = np.asarray(a.sum(1)).ravel()
    return (sp.diags(deg) - a).tocsr()


def largesteps_fit(
    targets: np.ndarray,
    mask: np.ndarray,
    template: np.ndarray,
    faces: np.ndarray,
    weight_points: float = 10000.0,
    weight_laplacian: float = 3000.0,
    steps: int = 400,
    smoothing: float = 19.0,
    lr: float = 1e-2,
) -> tuple[np.ndarray, dict]:
    """Fit the template [N,3] to ``targets`` at ``mask`` (see the module doc); returns (x, info)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    n = len(template)
    lc = combinatorial_laplacian(faces, n)
    m = (sp.identity(n, format="csc") + smoothing * lc).tocsc()
    lu = splu(m)
    x0 = aligned_template(template, targets, mask)
    u = m @ x0
    g1 = np.zeros_like(u)
    g2 = np.zeros_like(u)
    b1, b2, eps = 0.9, 0.999, 1e-8
    nm = max(int(mask.sum()), 1)
    tgt = np.where(mask[:, None], targets, 0.0)
    wp = 2.0 * weight_points / (3.0 * nm)
    wl = 2.0 * weight_laplacian / (3.0 * n)
    lr_min = 0.3 * lr
    losses = []
    x = x0
    for k in range(steps):
        x = lu.solve(u)
        lx = lc @ x
        res = np.where(mask[:, None], x - tgt, 0.0)
        losses.append(0.5 * wp * float(np.sum(res * res)) + 0.5 * wl * float(np.sum(lx * lx)))
        grad_x = wp * res + wl * (lc.T @ lx)
        grad_u = lu.solve(grad_x)  # M is symmetric
        g1 = b1 * g1 + (1 - b1) * grad_u
        g2 = b2 * g2 + (1 - b2) * grad_u * grad_u
        m1 = g1 / (1 - b1 ** (k + 1))
        m2 = g2 / (1 - b2 ** (k + 1))
        step_lr = lr_min + 0.5 * (lr - lr_min) * (1 + np.cos(np.pi * k / steps))
        u = u - step_lr * m1 / (eps + np.sqrt(m2).max())
    x = lu.solve(u)
    return x, {"loss_initial": losses[0], "loss_final": losses[-1], "steps": steps}


def alternating(problem: SolveProblem, params: AlternatingParams) -> Solution:
    """BA, then the large-steps template fit, ``rounds`` times (see the module doc)."""
    t0 = time.perf_counter()
    cur = problem
    ba_params = CeresBAParams(**{k: getattr(params, k) for k in CeresBAParams.model_fields if k != "rounds"}, rounds=1)
    reports = []
    sol = None
    for _ in range(params.rounds):
        sol = ceres_ba(cur, ba_params)
        moved = sol.inliers.sum(0) >= 2
        # normalised scale for the fit: median depth of the BA points in view 0 = 1
        z = sol.points[moved, 2] if moved.any() else sol.points[:, 2]
        scale = float(np.median(np.abs(z))) or 1.0
        fitted, info = largesteps_fit(
            sol.points / scale,
            moved,
            problem.template,
            problem.faces,
            params.weight_points,
            params.weight_laplacian,
            params.steps,
            params.smoothing,
            params.lr,
        )
        fitted = fitted * scale
        reports.append({"ba": sol.report, "fit": info, "vertices_fitted_to": int(moved.sum())})
        sol = Solution(fitted, sol.extrinsic, sol.intrinsic, sol.inliers, sol.report, sol.objective)
        cur = problem.with_(points=fitted, extrinsic=sol.extrinsic, intrinsic=sol.intrinsic)
    assert sol is not None
    first, last = reports[0]["ba"], reports[-1]["ba"]
    # the reprojection error of the returned (fitted) vertices, over the last BA's tracks
    rep_final = reprojection_cost(
        sol.points, sol.intrinsic, sol.extrinsic, problem.tracks, sol.inliers, params.loss, params.loss_scale
    )
    rmse_final = reprojection_rmse(sol.points, sol.intrinsic, sol.extrinsic, problem.tracks, sol.inliers)
    report = dict(last)
    report.update(
        {
            "solver": "alternating",
            "costs": {
                "reprojection": {"initial": first["costs"]["reprojection"]["initial"], "final": rep_final},
                "fit": {"initial": reports[0]["fit"]["loss_initial"], "final": reports[-1]["fit"]["loss_final"]},
            },
            "iterations": int(sum(r["ba"]["iterations"] for r in reports)),
            "rmse_px": {"before": first["rmse_px"]["before"], "after": rmse_final},
            "rmse_px_ba_points": last["rmse_px"]["after"],
            "seconds": time.perf_counter() - t0,
            "rounds": reports,
        }
    )
    report["costs"]["total"] = {
        "initial": report["costs"]["reprojection"]["initial"],
        "final": report["costs"]["reprojection"]["final"],
    }
    return Solution(sol.points, sol.extrinsic, sol.intrinsic, sol.inliers, report, sol.objective)


class Alternating(SolverPlugin):
    """The reference's scheme: pycolmap BA of seen points, then a large-steps template fit."""

    name = "alternating"
    version = "3"
    Params = AlternatingParams
    summary = "reference baseline: pycolmap BA, then a large-steps Laplacian template fit (alternated)"

    def availability(self, params=None) -> str | None:
        return ceres_availability()

    def solve(self, problem: SolveProblem, params: AlternatingParams) -> Solution:
        return alternating(problem, params)
