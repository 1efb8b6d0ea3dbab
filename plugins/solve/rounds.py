"""The round loop every bundle-adjusting solver shares: gate, set up E, solve, re-gate.

A backend ``solve(objective, points, extrinsic, intrinsic) -> (points, extrinsic, intrinsic,
info)`` minimises the round's objective; ``info`` holds at least ``iterations`` and
``termination``. Round r > 0 re-rejects the tracks against round r-1's solution (the
reference's ``n_iters_topBA``), and for ``template-delta`` re-aligns the template.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from vggtface.geometry import apply_similarity, reprojection_errors, umeyama
from vggtface.progress import progress

from .eye_holes import EyeHoles, eye_slide, hole_distance
from .guard import guarded_solve
from .layout import eye_gain, shrink_layout, tangential_offsets
from .objective import Objective, make_objective
from .params import BundleParams, TopBAParams
from .problem import SolveProblem
from .refine import RefineSettings, refine_points, refinement_problems
from .silhouette import outline_distance, resampled_mask
from .report import make_report, reprojection_rmse
from .solution import Solution
from .start import checked_start
from .surface import SurfaceMaps
from .threads import blas_threads, opencv_threads
from .unfold import unfold

Backend = Callable[[Objective, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, dict]]


def follow_frame(start: np.ndarray, solved: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """Vertices outside the BA (``~moved``) keep their start relative to the solved ones: the
    similarity (Umeyama) from the start to the solution of the moved vertices carries them
    along (BA may change the frame's scale through the focal-distance ambiguity)."""
    if moved.sum() < 3 or moved.all():
        return solved
    s, r, t = umeyama(start[moved], solved[moved])
    out = solved.copy()
    out[~moved] = apply_similarity(start[~moved], s, r, t)
    return out


def adaptive_gate(problem: SolveProblem, factor: float, ceiling: float, floor: float = 2.0) -> float:
    """factor x the median start reprojection error of the visible tracks, in [floor, ceiling] px."""
    err = reprojection_errors(problem.points, problem.intrinsic, problem.extrinsic, problem.tracks)[problem.visible]
    err = err[np.isfinite(err)]
    if err.size == 0:
        return float(ceiling)
    return float(np.clip(factor * np.median(err), min(floor, ceiling), ceiling))


def solve_rounds(
    problem: SolveProblem,
    params: BundleParams,
    solver_name: str,
    backend: Backend,
    extra_report: dict | None = None,
    refine: RefineSettings | None = None,
) -> Solution:
    """Run ``params.rounds`` rounds of ``backend`` on the objective of ``params`` (objective.py)
    under the degeneracy guard (guard.py) and build the Solution with its report and last objective;
    ``refine``: the points refinement after the last round (refine.py), inside the guard, with the face masks'
    evidence (:func:`_mask_work`) computed once, when the refinement first asks for it."""
    evidence = _mask_work(problem, refine)
    return guarded_solve(
        problem,
        params,
        lambda p: _solve_rounds_once(problem, p, solver_name, backend, extra_report, refine, evidence),
    )


class MaskEvidence(NamedTuple):
    """What the face masks give the refinement: the outline distance [V,h,w] (silhouette.py) and the eye holes
    (eye_holes.py), each None where it takes no part."""

    outline: np.ndarray | None
    holes: EyeHoles | None


def _mask_work(problem: SolveProblem, refine: RefineSettings | None) -> Callable[[], MaskEvidence] | None:
    """The face masks' evidence (:class:`MaskEvidence`) as a call that computes it once and then returns the same
    (it depends on the masks alone, so the guard's second solve reuses it), or None where the refinement takes
    neither the silhouette term nor the eye holes."""
    if refine is None or not refine.active or problem.mask is None or problem.mask_method in ROUGH_MASKS:
        return None
    outline = refine.silhouette > 0
    holes = refine.eye_holes and _has_eye_rims(problem)
    if not (outline or holes):
        return None
    h, w = problem.image_size[1], problem.image_size[0]
    occluder = None if problem.occluder is None else np.asarray(problem.occluder)
    rims = (problem.uvs, problem.eye_rims) if holes else None
    return functools.cache(functools.partial(_mask_evidence, np.asarray(problem.mask), h, w, occluder, outline, rims))


def _mask_evidence(masks, h, w, occluder, outline: bool, rims) -> MaskEvidence:
    """:class:`MaskEvidence` of the masks at h x w: the outline distance (when ``outline``) and the eye holes (for
    the template's (uvs, eye rims), when given), with OpenCV on one thread, as the rest of the solve (threads.py)."""
    with opencv_threads(1):
        masks = np.stack([resampled_mask(m, h, w) for m in masks])  # once for both
        occluder = None if occluder is None else np.stack([resampled_mask(m, h, w) for m in occluder])
        holes = None
        if rims is not None:
            distance, has_hole = hole_distance(masks, h, w, occluder)
            holes = EyeHoles(distance, has_hole, rims[0], rims[1])
        return MaskEvidence(outline_distance(masks, h, w, occluder) if outline else None, holes)


def _solve_rounds_once(
    problem: SolveProblem,
    params: BundleParams,
    solver_name: str,
    backend: Backend,
    extra_report: dict | None,
    refine: RefineSettings | None = None,
    evidence: Callable[[], MaskEvidence] | None = None,
) -> Solution:
    t0 = time.perf_counter()
    c0 = time.process_time()
    held = getattr(backend, "holding_cameras", None) if getattr(params, "points_first", False) else None
    if held is not None:  # the points alone first (every camera held), then everything from there
        first = _solve_rounds_once(problem, params.model_copy(update={"points_first": False}), solver_name, held, None)
        problem = problem.with_(points=first.points)
        extra_report = {
            **(extra_report or {}),
            "points_first": {k: first.report[k] for k in ("rmse_px", "iterations", "seconds")},
        }
    pts, ext, intr = problem.points.copy(), problem.extrinsic.copy(), problem.intrinsic.copy()
    rounds: list[dict] = []
    lap = None
    obj = None
    for r in progress(range(params.rounds), "solve: rounds"):
        gate = params.regate if (r > 0 and params.regate > 0) else params.max_reproj_error
        if r == 0 and params.adaptive_gate > 0 and params.max_reproj_error > 0:
            gate = adaptive_gate(problem, params.adaptive_gate, params.max_reproj_error)
        obj = make_objective(problem, pts, ext, intr, params, lap, gate)
        lap = obj.lap
        c_init = obj.costs(pts, ext, intr)
        rmse0 = reprojection_rmse(pts, intr, ext, problem.tracks, obj.used)
        ts = time.perf_counter()
        start = pts
        pts, ext, intr, info = backend(obj, pts, ext, intr)
        if obj.lap is None:
            pts = follow_frame(start, pts, obj.used.any(0))
        solve_s = time.perf_counter() - ts
        rounds.append(
            {
                "round": r,
                "gate_px": gate,
                "tracks_used": int(obj.used.sum()),
                "views_used": int(obj.active.sum()),
                "vertices_with_tracks": int(obj.used.any(0).sum()),
                "mu": obj.mu,
                "costs_initial": c_init,
                "costs_final": obj.costs(pts, ext, intr),
                "rmse_px": {"before": rmse0, "after": reprojection_rmse(pts, intr, ext, problem.tracks, obj.used)},
                "solve_seconds": solve_s,
                **info,
            }
        )
    assert obj is not None
    report = make_report(
        solver_name,
        rounds[0]["costs_initial"],
        rounds[-1]["costs_final"],
        iterations=sum(int(r["iterations"]) for r in rounds),
        termination=rounds[-1]["termination"],
        rmse_before=rounds[0]["rmse_px"]["before"],
        rmse_after=rounds[-1]["rmse_px"]["after"],
        seconds=time.perf_counter() - t0,
        cpu_seconds=time.process_time() - c0,
        solve_seconds=sum(r["solve_seconds"] for r in rounds),
        rounds=rounds,
        tracks_used=int(obj.used.sum()),
        views_used=int(obj.active.sum()),
        **(extra_report or {}),
    )
    solution = Solution(pts, ext, intr, obj.used.copy(), report, obj)
    if refine is not None and refine.active:
        return _refined(problem, params, solution, refine, t0, evidence)
    return solution


DEPTH_LEFT_OUT = "no depth maps in the geometry artifact: the surface term was left out"
MASKS_LEFT_OUT = "no face masks from the uv stage: {} left out"
ROUGH_MASKS = ("ellipse",)
"""Mask methods whose masks are no outline of the face (an ellipse around the detected face): the
silhouette term would pull the mesh into their shape (bench README, fourteenth round), and they
have no eye holes."""
ROUGH_LEFT_OUT = "the uv stage's masks are ellipses around the detected face (uv.mask={}), not its outline: {} left out"
NO_EYE_REGIONS = (
    "the template has no eye regions (regions/left_eye, regions/right_eye) or no UVs: the eye holes were left out"
)
COVERED = (
    "{} vertices lie far outside the face masks in every view but one, taken for covered (hair or a hat that the "
    "masks cut out): the silhouette term left them alone"
)


def _mask_terms(settings: RefineSettings) -> str:
    """What the face masks feed, for the notes that say it was left out ('' when nothing)."""
    terms = ["the silhouette term"] if settings.silhouette > 0 else []
    terms += ["the eye holes"] if settings.eye_holes else []
    if not terms:
        return ""
    return " and ".join(terms) + (" was" if terms == ["the silhouette term"] else " were")


def _eyes_left_out(problem: SolveProblem, settings: RefineSettings) -> str:
    """Why the eye holes take no part although the settings ask for them ('' otherwise; missing or rough
    masks have their own note)."""
    if not settings.eye_holes or problem.mask is None or problem.mask_method in ROUGH_MASKS:
        return ""
    return "" if _has_eye_rims(problem) else NO_EYE_REGIONS


def _has_eye_rims(problem: SolveProblem) -> bool:
    """Whether the template gives the eye holes what they need: its UVs and its eye rims' vertices."""
    return problem.uvs is not None and problem.eye_rims is not None and len(problem.eye_rims) > 0


def _refined(
    problem: SolveProblem,
    params: BundleParams,
    solution: Solution,
    settings: RefineSettings,
    t0: float,
    evidence: Callable[[], MaskEvidence] | None,
) -> Solution:
    """The solution with its points refined (refine.py) when its guard lets them through; the
    report's ``refine`` entry either way, and a warning when the guard kept the solve's points;
    ``evidence`` gives the face masks' evidence (:func:`_mask_work`; None: neither silhouette nor eye holes)."""
    maps = None
    if settings.surface > 0 and problem.depth is not None:
        depth = np.asarray(problem.depth)
        if (depth > 0).any():
            maps = SurfaceMaps(depth, None if problem.depth_conf is None else np.asarray(problem.depth_conf))
    rough = problem.mask_method in ROUGH_MASKS
    outline, eyes = evidence() if evidence is not None else (None, None)
    terms = _mask_terms(settings)
    left_out = "; ".join(
        ([DEPTH_LEFT_OUT] if settings.surface > 0 and maps is None else [])
        + ([MASKS_LEFT_OUT.format(terms)] if terms and problem.mask is None else [])
        + ([ROUGH_LEFT_OUT.format(problem.mask_method, terms)] if terms and rough else [])
    )
    obj = solution.objective
    lap, target, mu = obj.lap, obj.target, obj.mu
    if lap is None:
        return solution
    eyes_left_out = _eyes_left_out(problem, settings)
    if eyes_left_out:
        left_out = "; ".join(([left_out] if left_out else []) + [eyes_left_out])
    if (
        maps is None
        and outline is None
        and eyes is None
        and settings.tangent_weight == 1.0
        and not settings.unfold
        and not settings.layout
    ):  # nothing the solve did not already minimise
        report = {
            **solution.report,
            "refine": {"surface": 0.0, "silhouette": 0.0, "note": left_out, "surface_pairs": 0},
        }
        return Solution(solution.points, solution.extrinsic, solution.intrinsic, solution.inliers, report, obj)
    after = eyes is not None or settings.layout  # what moves the points after the guard: unfolded once, after it
    with blas_threads(1):  # small products: OpenBLAS threads only wait for each other (threads.py)
        pts, entry = refine_points(
            solution.points,
            solution.extrinsic,
            solution.intrinsic,
            problem.tracks,
            solution.inliers,
            problem.faces,
            problem.template,
            problem.image_size,
            lap,
            target,
            mu,
            obj.loss,
            obj.loss_scale,
            replace(settings, unfold=False) if after else settings,
            maps,
            outline,
        )
    report = dict(solution.report)
    problems = (
        refinement_problems(
            solution.points, pts, solution.extrinsic, solution.intrinsic, problem.tracks, solution.inliers, entry
        )
        if params.guard
        else []
    )
    covered = entry.get("silhouette_vertices_covered", 0)
    if covered:
        left_out = "; ".join(([left_out] if left_out else []) + [COVERED.format(covered)])
    if left_out:
        entry["note"] = left_out
    if problems:
        entry["kept_solve_points"] = problems
        report["warnings"] = [
            *report.get("warnings", []),
            f"the refinement after the solve was undone ({'; '.join(problems)}); check the geometry's depth maps or "
            "set solve.surface=0"
            + (" (and the uv stage's face masks, or solve.silhouette=0)" if outline is not None else ""),
        ]
        kept = solution.points
        if settings.unfold:  # the folds of the solve's points are still untangled: that needs no depth
            kept, entry["unfold"] = unfold(
                kept, problem.faces, problem.template, solution.inliers.any(0), angle=settings.unfold_angle
            )
        report["refine"] = entry
        report["seconds"] = time.perf_counter() - t0
        return Solution(kept, solution.extrinsic, solution.intrinsic, solution.inliers, report, obj)
    if after:  # after the guard: the slide and the shrink go against tracks that share the UV network's error
        with blas_threads(1):
            pts = _after_guard(pts, problem, solution, settings, eyes, entry, report)
    report["refine"] = entry
    report["rmse_px"] = {
        **report["rmse_px"],
        "after": reprojection_rmse(pts, solution.intrinsic, solution.extrinsic, problem.tracks, solution.inliers),
    }
    report["seconds"] = time.perf_counter() - t0
    return Solution(pts, solution.extrinsic, solution.intrinsic, solution.inliers, report, obj)


def _after_guard(
    points: np.ndarray,
    problem: SolveProblem,
    solution: Solution,
    settings: RefineSettings,
    eyes: EyeHoles | None,
    entry: dict,
    report: dict,
) -> np.ndarray:
    """The refined points slid onto the eye holes (eye_holes.py; when ``eyes``), their layout shrunk towards the
    template's by what both the shape and the eyes' slide say slid (layout.py; when ``settings.layout``), then
    their folds untangled (when ``settings.unfold``: the refinement leaves that to here); the refinement's
    report ``entry`` takes the steps' entries, the ``report`` a warning for a failed slide."""
    pts = points
    seen = solution.inliers.any(0)
    evidence = 0.0  # a_eyes (layout.py): none without the eye holes
    if eyes is not None:
        cameras = (solution.extrinsic, solution.intrinsic)
        pts, entry["eyes"] = eye_slide(points, *cameras, problem.faces, problem.visible, eyes)
        if settings.layout and entry["eyes"]["moved"]:  # a slide left out moved nothing: a_eyes stays 0
            rims = eyes.rims[seen[eyes.rims]]
            before = tangential_offsets(points, problem.faces, problem.template, seen)[0][rims]
            evidence = eye_gain(pts[rims] - points[rims], before)
        if entry["eyes"].get("note"):
            entry["note"] = "; ".join(([entry["note"]] if entry.get("note") else []) + [entry["eyes"]["note"]])
        if entry["eyes"].get("failed"):
            report["warnings"] = [
                *report.get("warnings", []),
                f"{entry['eyes']['note']}; check the uv stage's face masks around the eyes or set "
                "solve.eye_holes=false",
            ]
    if settings.layout:
        pts, entry["layout"] = shrink_layout(pts, problem.faces, problem.template, seen, evidence)
    if settings.unfold:
        pts, entry["unfold"] = unfold(pts, problem.faces, problem.template, seen, angle=settings.unfold_angle)
    return pts


def solve_topba_rounds(problem: SolveProblem, params: TopBAParams, solver_name: str, backend: Backend) -> Solution:
    """``solve_rounds`` on the TopBA objective of ``params`` (the report records lam, laplacian and
    weights), from the checked start (start.py) when ``params.start_check``; shared by every
    solver of that objective."""
    refine = RefineSettings(
        params.surface,
        params.surface_scale,
        params.surface_degree,
        params.tangent_weight,
        params.refine_iterations,
        params.surface_adaptive,
        params.unfold,
        params.unfold_angle,
        params.surface_shift,
        params.surface_pairs == "facing",
        params.silhouette,
        params.silhouette_margin,
        params.eye_holes,
        params.layout,
        params.surface_per_view,
    )
    moved = 0
    if params.start_check:
        problem, moved = checked_start(problem)
    return solve_rounds(
        problem,
        params,
        solver_name,
        backend,
        extra_report={
            "lam": params.lam,
            "laplacian": params.laplacian,
            "weights": params.weights,
            "start_moved_to_candidate": moved,
        },
        refine=refine,
    )
