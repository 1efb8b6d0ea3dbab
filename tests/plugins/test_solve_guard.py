"""The degeneracy guard: a collapsed or drifting solve is detected, solved again, and reported."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import solve_case
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, PaperTopBAParams, ceres_topba, topba_backend
from vggtface.plugins.solve.guard import _guarded, degeneracy, size_ratio
from vggtface.plugins.solve.objective import make_objective
from vggtface.plugins.solve.none import no_solve
from vggtface.plugins.solve.solution import Solution


@pytest.fixture(scope="module")
def noisy():
    return solve_case(views=10, rows=24, cols=20, noise_px=0.5, outlier_fraction=0.03, seed=4)


def _like(problem, **changes) -> Solution:
    base = dict(
        points=problem.points.copy(),
        extrinsic=problem.extrinsic.copy(),
        intrinsic=problem.intrinsic.copy(),
        inliers=problem.visible.copy(),
        report={"costs": {"total": {"final": 1.0}}, "termination": "CONVERGENCE", "iterations": 3},
    )
    base.update(changes)
    return Solution(**base)


def test_degeneracy_names_each_failure(noisy):
    p = noisy.problem
    assert degeneracy(p, _like(p), 0.25) == []
    shrunk = p.points.mean(0) + 0.1 * (p.points - p.points.mean(0))
    assert any("shrank to 0.1x" in r for r in degeneracy(p, _like(p, points=shrunk), 0.25))
    k = p.intrinsic.copy()
    k[:, :2, :2] *= 1.4
    assert any("focal moved 40 %" in r for r in degeneracy(p, _like(p, intrinsic=k), 0.25))
    nan = p.points.copy()
    nan[3] = np.nan
    assert degeneracy(p, _like(p, points=nan), 0.25) == ["non-finite points or cameras"]
    stuck = _like(
        p,
        report={
            "costs": {"total": {"final": None}},
            "rounds": [{"termination": "NO_CONVERGENCE: Maximum number of iterations"}],
            "iterations": 100,
        },
    )
    reasons = degeneracy(p, stuck, 0.25)
    assert "a non-finite final cost" in reasons and any("without converging after 100" in r for r in reasons)
    assert size_ratio(shrunk, p.extrinsic, np.ones(p.num_views, bool)) == pytest.approx(
        0.1 * size_ratio(p.points, p.extrinsic, np.ones(p.num_views, bool)), rel=0.05
    )


def test_a_scene_shrunk_with_its_cameras_is_degenerate_though_its_size_ratio_holds(noisy):
    """Points and cameras scaled together towards view 0 (a redescending loss's collapse): the
    size relative to the cameras is unchanged, the scene's own size is not."""
    p = noisy.problem
    ext = p.extrinsic.copy()
    ext[:, :, 3] *= 0.004  # world scaled by 0.004 about the origin: X' = s X, t' = s t
    collapsed = _like(p, points=0.004 * p.points, extrinsic=ext)
    active = np.ones(p.num_views, bool)
    assert size_ratio(collapsed.points, ext, active) == pytest.approx(
        size_ratio(p.points, p.extrinsic, active), rel=1e-9
    )
    assert degeneracy(p, collapsed, 0.25) == ["the scene shrank to 0.004x its start size, cameras and mesh together"]
    ext[:, :, 3] *= 0.25 / 0.004
    assert (
        degeneracy(p, _like(p, points=0.25 * p.points, extrinsic=ext), 0.25) == []
    )  # a gauge drift of 4x is not a collapse


def test_paper_formulation_with_a_redescending_loss_is_caught_and_repaired(noisy):
    """The uniform Laplacian of the positions with Cauchy and free focals collapses the mesh
    (the data term saturates); the guard solves again and the result keeps its size."""
    p = noisy.problem
    params = dict(min_inliers=50, loss="cauchy", lam=1.0, rounds=1, tolerance=1e-10, focal_prior=0.0)
    raw = ceres_topba(p, PaperTopBAParams(**params, guard=False))
    assert degeneracy(p, raw, 0.25), "the unguarded paper formulation no longer collapses here: pick another case"
    assert raw.report["warnings"] and "degenerate" in raw.report["warnings"][0]
    fixed = ceres_topba(p, PaperTopBAParams(**params))
    assert fixed.report["guard"]["first_attempt"] and fixed.report["guard"]["fallback_problems"] == []
    assert degeneracy(p, fixed, 0.25) == []
    assert "solved again" in fixed.report["warnings"][0]
    attrs = fixed.to_result(p).attrs
    assert attrs["warnings"] == fixed.report["warnings"]
    ratio = size_ratio(fixed.points, fixed.extrinsic, fixed.inliers.any(1)) / size_ratio(
        p.points, p.extrinsic, fixed.inliers.any(1)
    )
    assert 0.8 < ratio < 1.25


def test_a_healthy_default_solve_has_no_warning(noisy):
    sol = ceres_topba(noisy.problem, CeresTopBAParams(min_inliers=50))
    assert "guard" not in sol.report and sol.to_result(noisy.problem).attrs["warnings"] == []
    assert no_solve(noisy.problem).report.get("warnings", []) == []


def test_ceres_holds_the_focal_within_its_bound(noisy):
    """The paper's free per-view focals run down the focal/distance valley; the Ceres solvers
    stop them at focal_bound, and the guard names it."""
    from vggtface.plugins.solve.cameras import focal_of

    p = noisy.problem
    sol = ceres_topba(p, PaperTopBAParams(min_inliers=50, loss="none", guard=False, focal_bound=0.1, focal_prior=0.0))
    drift = np.abs(focal_of(sol.intrinsic) / focal_of(p.intrinsic) - 1.0)
    assert drift.max() == pytest.approx(0.1, abs=1e-6)
    assert any("focal moved 10 %" in r for r in degeneracy(p, sol, 0.1))


def test_a_negative_backbone_focal_is_one_sentence_not_a_ceres_traceback(noisy):
    from vggtface.errors import UserError

    p = noisy.problem
    k = p.intrinsic.copy()
    k[:, 0, 0] *= -1.0
    k[:, 1, 1] *= -1.0
    try:
        sol = ceres_topba(p.with_(intrinsic=k), CeresTopBAParams(min_inliers=50))
    except UserError as exc:
        assert "\n" not in str(exc)
    else:
        assert sol.report["warnings"], "a solve from negative focals must not pass silently"


def _mixed_focals(case, factors):
    """The case seen by cameras whose focal lengths differ (separate cameras or a zoom): the
    tracks re-projected with each view's own focal (the case's noise and outliers kept), and the
    backbone's focals (3 % off) scaled alike."""
    from vggtface.geometry import project_views

    p = case.problem
    k_true = case.true_intrinsic.copy()
    k_true[:, 0, 0] *= factors
    k_true[:, 1, 1] *= factors
    noise = p.tracks - project_views(case.true_points, case.true_intrinsic, case.true_extrinsic)[0]
    tracks = project_views(case.true_points, k_true, case.true_extrinsic)[0] + noise
    k0 = p.intrinsic.copy()
    k0[:, 0, 0] *= factors
    k0[:, 1, 1] *= factors
    return p.with_(tracks=tracks, intrinsic=k0)


def test_views_with_different_focals_solve_without_a_warning_and_keep_their_focals(noisy):
    """Backbone focals from 0.7x to 1.4x on one capture: the default keeps each view's (no
    warning: nothing is wrong); one shared focal forced on them is named in a warning, not
    called degenerate, and costs accuracy."""
    from vggtface.synth.problems import aligned_error_mm
    from vggtface.plugins.solve.cameras import focal_of
    from vggtface.plugins.solve.guard import shared_focal_warning

    factors = np.linspace(0.7, 1.4, noisy.problem.num_views)
    p = _mixed_focals(noisy, factors)
    sol = ceres_topba(p, CeresTopBAParams(min_inliers=50))
    assert "guard" not in sol.report and sol.report.get("warnings", []) == []
    np.testing.assert_allclose(focal_of(sol.intrinsic), focal_of(p.intrinsic), rtol=1e-9)
    err = aligned_error_mm(sol.points, noisy.true_points).mean()
    shared = ceres_topba(p, CeresTopBAParams(min_inliers=50, shared_intrinsics=True))
    assert [w for w in shared.report["warnings"] if "solve.shared_intrinsics=true" in w]
    assert not any("degenerate" in w for w in shared.report["warnings"])
    assert aligned_error_mm(shared.points, noisy.true_points).mean() > 2.0 * err
    # one camera: sharing its focal is fine
    assert shared_focal_warning(noisy.problem, CeresTopBAParams(shared_intrinsics=True)) is None
    # a focal per view refined under the paper's prior: no warning either
    paper = ceres_topba(p, PaperTopBAParams(min_inliers=50))
    assert paper.report.get("warnings", []) == []


def test_a_shared_focal_that_runs_to_its_bound_is_still_degenerate(noisy):
    """The focal check of a shared focal starts from the backbone's median, so sharing alone is no
    drift, and a shared focal that moved 40 % from it still is."""
    p = noisy.problem
    from vggtface.plugins.solve.cameras import start_intrinsics

    k = start_intrinsics(p.intrinsic, np.ones(p.num_views, bool), True)
    assert degeneracy(p, _like(p, intrinsic=k), 0.25, shared=True) == []
    k[:, :2, :2] *= 1.4
    reasons = degeneracy(p, _like(p, intrinsic=k), 0.25, shared=True)
    assert any("focal moved 40 % from the backbone's median" in r for r in reasons)


def test_a_scene_shrunk_in_front_of_view_0_is_degenerate_and_a_sound_one_is_not(noisy):
    """The scene drawn to a third of its size towards view 0's centre with every camera but view 0's
    (the median size relative to the cameras holds): view 0 sees a face a third of its size."""
    p = noisy.problem
    centre = p.points.mean(0)

    def scaled(f):
        ext = p.extrinsic.copy()
        c = np.einsum("vji,vj->vi", ext[:, :, :3], -ext[:, :, 3])
        moved = centre + f * (c - centre)
        moved[0] = c[0]
        ext[:, :, 3] = -np.einsum("vij,vj->vi", ext[:, :, :3], moved)
        return _like(p, points=centre + f * (p.points - centre), extrinsic=ext)

    assert any("to 0.33x its start size in view 0's image" in r for r in degeneracy(p, scaled(1 / 3), 0.25))
    assert degeneracy(p, scaled(0.8), 0.25) == []


def test_the_guard_solves_a_collapsed_scene_again_with_the_points_first(noisy):
    """With the focal held (the default), the fallback is the points-first solve; its result is kept and said."""
    p = noisy.problem
    asked = []

    def solve(params):
        asked.append(params)
        centre = p.points.mean(0)
        f = 1.0 if params.points_first else 0.2
        return _like(p, points=centre + f * (p.points - centre))

    out = _guarded(p, CeresTopBAParams(), solve)
    assert [a.points_first for a in asked] == [False, True] and not asked[1].refine_focal
    assert out.report["guard"]["fallback"] == "with the points solved first, every camera held"
    assert "solved again with the points solved first" in out.report["warnings"][0]
    np.testing.assert_allclose(out.points, p.points)


def test_the_points_first_pass_moves_only_the_points(noisy):
    p = noisy.problem
    params = CeresTopBAParams()
    obj = make_objective(p, p.points, p.extrinsic, p.intrinsic, params, None, params.max_reproj_error)
    held = topba_backend(p.image_size, params).holding_cameras
    pts, ext, intr, _ = held(obj, p.points.copy(), p.extrinsic.copy(), p.intrinsic.copy())
    np.testing.assert_array_equal(ext, p.extrinsic)
    np.testing.assert_array_equal(intr, p.intrinsic)
    before = sum(obj.costs(p.points, p.extrinsic, p.intrinsic).values())
    assert sum(obj.costs(pts, ext, intr).values()) < 0.5 * before
    sol = ceres_topba(p, CeresTopBAParams(points_first=True))
    assert sol.report["points_first"]["rmse_px"]["after"] < sol.report["points_first"]["rmse_px"]["before"]
    assert not sol.report.get("warnings")
