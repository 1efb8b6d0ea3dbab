"""solve=none and solve=ceres-ba on self-made problems with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from vggtface.geometry import apply_similarity, umeyama
from vggtface.errors import UserError
from vggtface.plugins.solve.ceres_ba import CeresBA, CeresBAParams, ceres_ba
from vggtface.plugins.solve.cameras import gauge_of
from vggtface.plugins.solve.none import NoSolve, no_solve
from vggtface.geometry import reprojection_errors
from vggtface.synth.problems import aligned_error_mm
from tests.helpers import solve_case
from tests.doubles.solve_inputs import inputs_from_problem
from vggtface.stages.solve import CONTRACT



@pytest.fixture(scope="module")
def exact():
    return solve_case(views=12, rows=26, cols=22, noise_px=0.0, seed=1)


def test_none_returns_the_start_and_reports_its_error(exact):
    p = exact.problem
    sol = no_solve(p)
    np.testing.assert_array_equal(sol.points, p.points)
    np.testing.assert_array_equal(sol.extrinsic, p.extrinsic)
    np.testing.assert_array_equal(sol.inliers, p.visible)
    r = sol.report
    assert r["iterations"] == 0 and r["rmse_px"]["before"] == r["rmse_px"]["after"] > 1.0
    res = NoSolve().run(inputs_from_problem(p), NoSolve.Params())
    CONTRACT.validate(res, inputs_from_problem(p), "none")
    assert res.attrs["image_size"] == [518, 518]


def test_ceres_ba_recovers_the_truth_without_noise(exact):
    p = exact.problem
    sol = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50))
    assert sol.report["views_used"] == p.num_views
    well = p.visible.sum(0) >= 2
    err = aligned_error_mm(sol.points, exact.true_points, well)
    assert err[well].max() < 1e-4  # mm
    # vertices without two tracks keep the fused start, carried by the similarity that moved
    # the solved vertices from their start (the gauge's scale may change)
    s, r, t = umeyama(p.points[well], sol.points[well])
    np.testing.assert_allclose(sol.points[~well], apply_similarity(p.points[~well], s, r, t), atol=1e-12)
    # gauge: view 0 is the world and stays fixed; the focal is recovered
    np.testing.assert_allclose(sol.extrinsic[0], p.extrinsic[0], atol=1e-12)
    np.testing.assert_allclose(sol.intrinsic[:, 0, 0], exact.true_intrinsic[:, 0, 0], rtol=1e-6)
    assert sol.report["rmse_px"]["after"] < 1e-6 < 1.0 < sol.report["rmse_px"]["before"]
    assert sol.report["costs"]["reprojection"]["final"] < 1e-9


def test_gauge_fixes_one_translation_coordinate_of_the_second_view(exact):
    p = exact.problem
    sol = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50))
    a, b, dim = gauge_of(p.extrinsic, np.ones(p.num_views, bool))
    assert (a, b) == (0, 1)
    assert sol.extrinsic[b, dim, 3] == pytest.approx(p.extrinsic[b, dim, 3], abs=1e-12)
    others = [d for d in range(3) if d != dim]
    assert np.abs(sol.extrinsic[b, others, 3] - p.extrinsic[b, others, 3]).max() > 1e-6


def test_rejection_gate_drops_outliers_and_weak_views():
    case = solve_case(views=10, rows=24, cols=20, noise_px=0.3, outlier_fraction=0.08, seed=2)
    p = case.problem
    sol = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50, max_reproj_error=15.0, adaptive_gate=0.0))
    # the gate: visible tracks within 15 px of the start's projection, on vertices with two of them
    gate = p.visible & (reprojection_errors(p.points, p.intrinsic, p.extrinsic, p.tracks) < 15.0)
    gate &= (gate.sum(0) >= 2)[None]
    np.testing.assert_array_equal(sol.inliers, gate)
    assert (sol.inliers & case.outliers).sum() < 0.1 * case.outliers.sum()
    assert sol.inliers.sum() > 0.8 * (p.visible & ~case.outliers).sum()
    # a view with too few visible tracks is dropped: no inliers, camera unchanged
    vis = p.visible.copy()
    vis[3] &= np.arange(p.num_points) < 20
    sol2 = ceres_ba(p.with_(visible=vis), CeresBAParams(refine_focal=True, min_inliers=50, max_reproj_error=15.0))
    assert not sol2.inliers[3].any()
    np.testing.assert_array_equal(sol2.extrinsic[3], p.extrinsic[3])
    assert sol2.report["views_used"] == p.num_views - 1


def test_rounds_rerejects_against_the_solution():
    case = solve_case(views=10, rows=24, cols=20, noise_px=0.3, outlier_fraction=0.05, start_rot_deg=1.5, seed=3)
    p = case.problem
    ref = dict(min_inliers=50, loss="none", shared_intrinsics=False, tolerance=1e-10, regate=0.0)
    one = ceres_ba(p, CeresBAParams(refine_focal=True, **ref, max_reproj_error=60.0, rounds=1))
    two = ceres_ba(p, CeresBAParams(refine_focal=True, **ref, max_reproj_error=8.0, rounds=2))
    assert len(two.report["rounds"]) == 2
    assert (two.inliers & case.outliers).sum() == 0 < (one.inliers & case.outliers).sum()
    well = p.visible.sum(0) >= 2
    assert (
        aligned_error_mm(two.points, case.true_points, well)[well].mean()
        < aligned_error_mm(one.points, case.true_points, well)[well].mean()
    )


def test_too_strict_gate_is_a_user_error(exact):
    with pytest.raises(UserError, match="min_inliers"):
        ceres_ba(exact.problem, CeresBAParams(refine_focal=True, min_inliers=100000))


def test_shared_intrinsics_and_focal_prior(exact):
    p = exact.problem
    shared = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50, shared_intrinsics=True))
    assert np.ptp(shared.intrinsic[:, 0, 0]) == 0.0
    assert shared.intrinsic[0, 0, 0] == pytest.approx(exact.true_intrinsic[0, 0, 0], rel=1e-6)
    # a strong prior keeps the focal near the start; the principal point never moves
    strong = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50, shared_intrinsics=False, focal_prior=1e-5))
    np.testing.assert_allclose(
        strong.intrinsic[:, 0, 0], 0.5 * (p.intrinsic[:, 0, 0] + p.intrinsic[:, 1, 1]), rtol=1e-4
    )
    np.testing.assert_allclose(strong.intrinsic[:, :2, 2], p.intrinsic[:, :2, 2])
    assert strong.report["costs"]["focal_prior"]["final"] > 0


def test_plugin_run_and_params(exact):
    p = exact.problem
    inputs = inputs_from_problem(p)
    res = CeresBA().run(inputs, CeresBAParams(refine_focal=True, min_inliers=50, loss="huber", loss_scale=3.0))
    CONTRACT.validate(res, inputs, "ceres-ba")
    rep = res.attrs["report"]
    assert rep["solver"] == "ceres-ba" and rep["seconds"] > 0 and rep["iterations"] > 0
    assert set(rep["costs"]) >= {"reprojection", "total"}
    assert res.arrays["points"].dtype == np.float32
    with pytest.raises(ValidationError, match="loss"):
        CeresBAParams(refine_focal=True, loss="l3")
    with pytest.raises(ValidationError, match="min_inliers"):
        CeresBAParams(refine_focal=True, min_inliers=-1)
    with pytest.raises(ValidationError):
        CeresBAParams(refine_focal=True, lamda=1.0)


def test_batched_projection_matches_single_view_projection(exact):
    from vggtface.geometry import project, project_views

    p = exact.problem
    b, zb = project_views(p.points, p.intrinsic, p.extrinsic)  # the solvers' batched path
    for i in range(len(p.extrinsic)):
        a, za = project(p.points, p.intrinsic[i], p.extrinsic[i])
        np.testing.assert_allclose(b[i], a, rtol=0, atol=1e-9)
        np.testing.assert_allclose(zb[i], za, rtol=0, atol=1e-12)


def test_adaptive_gate_scales_with_the_start_error():
    case = solve_case(views=10, rows=24, cols=20, noise_px=0.3, outlier_fraction=0.05, seed=8)
    p = case.problem
    err = reprojection_errors(p.points, p.intrinsic, p.extrinsic, p.tracks)[p.visible]
    sol = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50, adaptive_gate=2.0))
    gate = sol.report["rounds"][0]["gate_px"]
    assert gate == pytest.approx(float(np.clip(2.0 * np.median(err), 2.0, 8.0)))
    assert not (sol.inliers & (reprojection_errors(p.points, p.intrinsic, p.extrinsic, p.tracks) >= gate)).any()
    fixed = ceres_ba(p, CeresBAParams(refine_focal=True, min_inliers=50, adaptive_gate=0.0))  # the reference gate
    assert fixed.report["rounds"][0]["gate_px"] == 8.0
