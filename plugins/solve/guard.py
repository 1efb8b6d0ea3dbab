"""The degeneracy guard of every bundle-adjusting solver: no collapsed mesh without a word.

A solution is degenerate when
- a point, a camera or a cost is not finite;
- the mesh collapsed or blew up relative to the cameras: its size ratio
  rho = median distance of the points from their median / median distance of the active camera
  centres from it changed by more than 1.5x from the start's (a free focal lets a
  positions-Laplacian win by shrinking the face into the focal/distance valley);
- the whole scene collapsed or blew up: the points' RMS radius changed by more than 10x from
  the start's in the world frame (view 0's camera), cameras and points together (a
  redescending loss lets a positions-Laplacian shrink everything towards view 0 while the
  tracks of the views it leaves behind stop costing);
- the mesh's size in one view's image changed by more than 1.5x (``SIZE_RATIO_LIMIT``): the
  view's focal times that radius over its distance from the view's camera centre, after / before,
  for each active view (its tracks pin that apparent size; the scene drawn towards the other
  cameras leaves one view, often view 0 whose camera is the gauge, seeing a shrunken face);
- a focal moved ``focal_bound`` (relative) from its start or more: the backbone's focal of its
  view, or their median for one shared focal (the Ceres solvers hold it within that bound, so
  reaching the bound is the sign; a held focal cannot move);
- the minimiser stopped without converging (Ceres NO_CONVERGENCE, iteration cap).
Then the solve runs again with the focal held at the backbone's (which closes the valley); if
that is degenerate too (or the focal was held already), with the points solved first with every
camera held (``points_first``, where the solver has it: a start far from the template then
cannot drag the cameras); and, where the focal was refined, with the focal held and a squared loss
(a redescending loss such as Cauchy lets a positions-Laplacian collapse the mesh, since the data
term saturates). If all fail, the least degenerate result is kept. Either way the report gets a
``guard`` entry and the artifact a ``warnings`` sentence that the CLI prints.

One shared focal (``shared_intrinsics``) for views whose backbone focals differ by more than
``SHARED_SPREAD`` (separate cameras, a zoom, face crops at other distances) is not a degenerate
solve but a camera model that cannot fit: the solution carries a warning that says so.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from vggtface.errors import UserError
from vggtface.geometry import camera_centers

from .cameras import focal_of, start_intrinsics
from .params import BundleParams
from .problem import SolveProblem
from .solution import Solution

SIZE_RATIO_LIMIT = 1.5
SCALE_LIMIT = 10.0
SHARED_SPREAD = 0.1
"""Backbone focals farther than this (relative) from their median are not one camera's."""


def rms_radius(points: np.ndarray) -> float:
    """RMS distance of the points from their centroid (world units)."""
    return float(np.sqrt(np.mean(np.sum((points - points.mean(0)) ** 2, axis=1))))


def robust_radius(points: np.ndarray) -> float:
    """Median distance of the points from their coordinate-wise median (world units): a start
    whose few vertices were pulled far off by a wrong candidate keeps its size."""
    return float(np.median(np.linalg.norm(points - np.median(points, axis=0), axis=1)))


def size_ratio(points: np.ndarray, extrinsic: np.ndarray, active: np.ndarray) -> float:
    """Robust radius of the points about their median / median camera-centre distance to it."""
    dist = np.linalg.norm(camera_centers(extrinsic[active]) - np.median(points, axis=0), axis=1)
    return robust_radius(points) / max(float(np.median(dist)), 1e-300)


def apparent_sizes(points: np.ndarray, extrinsic: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """The mesh's size in each view's image [V] (px): focal x robust radius of the points about
    their median / the camera centre's distance to it."""
    dist = np.linalg.norm(camera_centers(extrinsic) - np.median(points, axis=0), axis=1)
    return np.abs(focal_of(intrinsic)) * robust_radius(points) / np.maximum(dist, 1e-300)


def degeneracy(problem: SolveProblem, solution: Solution, focal_bound: float, shared: bool = False) -> list[str]:
    """Why ``solution`` is degenerate (one short clause each), or [] (see the module doc);
    ``shared``: the solve held one focal for all views (started at the backbone's median)."""
    reasons: list[str] = []
    arrays = (solution.points, solution.extrinsic, solution.intrinsic)
    if not all(np.isfinite(a).all() for a in arrays):
        return ["non-finite points or cameras"]
    final = solution.report.get("costs", {}).get("total", {}).get("final")
    if final is None or not np.isfinite(final):
        reasons.append("a non-finite final cost")
    active = solution.inliers.any(1)
    if active.sum() < 1:
        active = np.ones(problem.num_views, bool)
    before = size_ratio(problem.points, problem.extrinsic, active)
    after = size_ratio(solution.points, solution.extrinsic, active)
    change = after / max(before, 1e-300)
    if not (1.0 / SIZE_RATIO_LIMIT <= change <= SIZE_RATIO_LIMIT):
        reasons.append(
            f"the mesh {'shrank' if change < 1 else 'grew'} to {change:.2g}x its start size relative to the cameras"
        )
    views = np.flatnonzero(active)
    apparent = apparent_sizes(solution.points, solution.extrinsic[views], solution.intrinsic[views]) / np.maximum(
        apparent_sizes(problem.points, problem.extrinsic[views], problem.intrinsic[views]), 1e-300
    )
    worst = int(np.argmax(np.abs(np.log(np.maximum(apparent, 1e-300)))))
    if not (1.0 / SIZE_RATIO_LIMIT <= apparent[worst] <= SIZE_RATIO_LIMIT):
        reasons.append(
            f"the mesh {'shrank' if apparent[worst] < 1 else 'grew'} to {apparent[worst]:.2g}x its start size in view "
            f"{views[worst]}'s image"
        )
    scale = rms_radius(solution.points) / max(rms_radius(problem.points), 1e-300)
    if not (1.0 / SCALE_LIMIT <= scale <= SCALE_LIMIT):
        reasons.append(
            f"the scene {'shrank' if scale < 1 else 'grew'} to {scale:.2g}x its start size, cameras and mesh together"
        )
    f0 = focal_of(start_intrinsics(problem.intrinsic, active, shared))[active]
    drift = float(np.max(np.abs(focal_of(solution.intrinsic)[active] / f0 - 1.0)))
    if focal_bound > 0 and drift > 0.98 * focal_bound:
        start = "the backbone's median" if shared else "the backbone's"
        reasons.append(f"the focal moved {100 * drift:.0f} % from {start} (bound {100 * focal_bound:.0f} %)")
    stops = [str(r.get("termination", "")) for r in solution.report.get("rounds", [])] or [
        str(solution.report.get("termination", ""))
    ]
    if any(t.startswith("NO_CONVERGENCE") for t in stops):
        reasons.append(f"the minimiser stopped without converging after {solution.report.get('iterations')} iterations")
    return reasons


def shared_focal_warning(problem: SolveProblem, params: BundleParams) -> str | None:
    """The warning of one shared focal for views whose backbone focals are not one camera's
    (farther than SHARED_SPREAD from their median), or None."""
    if not params.shared_intrinsics:
        return None
    f = focal_of(problem.intrinsic)
    f = f[np.isfinite(f) & (f > 0)]
    if len(f) < 2 or float(np.max(np.abs(f / np.median(f) - 1.0))) <= SHARED_SPREAD:
        return None
    return (
        f"solve.shared_intrinsics=true holds one focal for views whose backbone focals range from {f.min():.0f} to "
        f"{f.max():.0f} px (separate cameras or a zoom); set solve.shared_intrinsics=false to keep each view's"
    )


def guarded_solve(problem: SolveProblem, params: BundleParams, solve: Callable[[BundleParams], Solution]) -> Solution:
    """``solve(params)``, checked (see the module doc); on a degenerate result solved again with
    the focal held."""
    solution = _guarded(problem, params, solve)
    warning = shared_focal_warning(problem, params)
    if warning is None:
        return solution
    report = {**solution.report, "warnings": [*solution.report.get("warnings", []), warning]}
    return Solution(
        solution.points, solution.extrinsic, solution.intrinsic, solution.inliers, report, solution.objective
    )


def _guarded(problem: SolveProblem, params: BundleParams, solve: Callable[[BundleParams], Solution]) -> Solution:
    try:
        first: Solution | None = solve(params)
    except (UserError, RuntimeError) as exc:  # a later round found nothing left after a degenerate one, or Ceres failed
        if not params.guard or not params.refine_focal:
            raise
        first, failure = None, exc
    if first is not None:
        reasons = degeneracy(problem, first, params.focal_bound, params.shared_intrinsics)
    else:
        reasons = [f"a round failed ({failure})"]
    if not reasons:
        return first
    fallbacks = _fallbacks(params)
    if not params.guard or not fallbacks:
        return _with_guard(
            first,
            reasons,
            None,
            f"the solve is degenerate ({'; '.join(reasons)}); see the solve report's 'guard' entry",
        )
    reasons2: list[str] = reasons
    keep = first
    for change, how in fallbacks:
        try:
            second = solve(params.model_copy(update=change))
        except (UserError, RuntimeError):
            continue
        reasons2 = degeneracy(problem, second, params.focal_bound, params.shared_intrinsics)
        if not reasons2:
            return _with_guard(
                second, reasons, [], f"the first solve was degenerate ({'; '.join(reasons)}); solved again {how}", how
            )
        keep = second if keep is None or len(reasons2) <= len(reasons) else keep
    if keep is None:
        if isinstance(failure, UserError):
            raise failure
        raise UserError(
            f"The solve failed even with the focal held ({failure}); the geometry stage's cameras are not usable "
            "(check its focal lengths)."
        ) from failure
    return _with_guard(
        keep,
        reasons,
        reasons2,
        f"the solve is degenerate ({'; '.join(reasons2)}) even when solved again "
        f"{' / '.join(how for _, how in fallbacks)}; check the geometry and uv inputs",
    )


def _fallbacks(params: BundleParams) -> list[tuple[dict, str]]:
    """The guard's changed parameters to solve again with, in order, and how each is said."""
    out: list[tuple[dict, str]] = []
    if params.refine_focal:
        out.append(({"refine_focal": False}, "with the focal held at the backbone's"))
    if "points_first" in type(params).model_fields and not getattr(params, "points_first"):
        out.append(({"refine_focal": False, "points_first": True}, "with the points solved first, every camera held"))
    if params.refine_focal:
        out.append(({"refine_focal": False, "loss": "none"}, "with the focal held and a squared loss"))
    return out


def _with_guard(
    solution: Solution, first: list[str], fallback: list[str] | None, warning: str, how: str | None = None
) -> Solution:
    report = dict(solution.report)
    report["guard"] = {
        "first_attempt": first,
        "fallback": (how or "focal held") if fallback is not None else None,
        "fallback_problems": fallback,
    }
    report["warnings"] = [warning, *report.get("warnings", [])]  # the degenerate solve first: it is the headline
    return Solution(
        solution.points, solution.extrinsic, solution.intrinsic, solution.inliers, report, solution.objective
    )
