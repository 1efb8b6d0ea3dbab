"""ceres-topba and joint-lm: the oracle test (same optimum), truth recovery, ablations, params."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from vggtface.plugins.solve.ceres_ba import CeresBAParams, ceres_ba
from vggtface.plugins.solve.ceres_topba import CeresTopBA, CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.joint_lm import JointLM, JointLMParams, joint_lm
from vggtface.plugins.solve.laplacian import laplacian_matrix, row_clusters
from vggtface.synth.problems import aligned_error_mm
from tests.helpers import solve_case
from tests.doubles.solve_inputs import inputs_from_problem
from vggtface.stages.solve import CONTRACT


COMMON = dict(min_inliers=50, shared_intrinsics=True)


@pytest.fixture(scope="module")
def noisy():
    return solve_case(views=10, rows=24, cols=20, noise_px=0.5, outlier_fraction=0.03, seed=4)


@pytest.fixture(scope="module")
def exact():
    return solve_case(views=12, rows=26, cols=22, noise_px=0.0, seed=1)


@pytest.mark.parametrize(
    "extra",
    [
        dict(laplacian="template-delta", lam=0.1, loss="huber", loss_scale=2.0, tolerance=1e-10),
        dict(
            laplacian="uniform",
            lam=1.0,
            loss="none",
            shared_intrinsics=False,
            focal_prior=0.05,
            rounds=2,
            tolerance=1e-10,
        ),
    ],
)
def test_ceres_topba_and_joint_lm_reach_the_same_optimum(noisy, extra):
    kw = {**COMMON, **extra}
    a = ceres_topba(noisy.problem, CeresTopBAParams(refine_focal=True, **kw, block_size=8))
    b = joint_lm(noisy.problem, JointLMParams(refine_focal=True, **kw))
    fa, fb = a.report["costs"]["total"]["final"], b.report["costs"]["total"]["final"]
    assert abs(fa - fb) <= 1e-3 * fb
    assert np.abs(a.points - b.points).max() * 1000 <= 0.05  # mm
    np.testing.assert_allclose(a.intrinsic, b.intrinsic, rtol=1e-3)  # focal: the flat focal/distance valley
    assert a.report["costs"]["laplacian"]["final"] > 0
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_default_tolerance_agrees_on_the_cost(noisy):
    # one refined focal: free per-view focals would leave the focal/distance valley flatter still (lam 2: lam 1.5 leaves
    # it
    # flatter too, 0.55 mm)
    a = ceres_topba(noisy.problem, CeresTopBAParams(refine_focal=True, shared_intrinsics=True, min_inliers=50, lam=2.0))
    b = joint_lm(noisy.problem, JointLMParams(refine_focal=True, shared_intrinsics=True, min_inliers=50, lam=2.0))
    assert CeresTopBAParams().tolerance == 2e-3 and JointLMParams().tolerance == 3e-4
    fa, fb = a.report["costs"]["total"]["final"], b.report["costs"]["total"]["final"]
    assert abs(fa - fb) <= 1e-3 * fb
    # the shape agrees; the points as they lie, within the flat focal/scale valley, where each solver's stop differs
    assert aligned_error_mm(a.points, b.points).max() <= 0.1
    assert np.abs(a.points - b.points).max() * 1000 <= 1.0


def test_noise_free_topba_recovers_the_truth_and_fills_weakly_seen_vertices(exact):
    p = exact.problem
    well = p.visible.sum(0) >= 2
    sol = ceres_topba(p, CeresTopBAParams(refine_focal=True, **COMMON, lam=0.1))
    err = aligned_error_mm(sol.points, exact.true_points, well)
    assert err[well].mean() <= 0.3 and err[well].max() <= 0.3
    ba = ceres_ba(p, CeresBAParams(refine_focal=True, **COMMON))
    err_ba = aligned_error_mm(ba.points, exact.true_points, well)
    # vertices seen by fewer than two views: held by the Laplacian, far better than the start
    assert err[~well].mean() < 0.5 * err_ba[~well].mean()
    assert sol.report["rmse_px"]["after"] < 0.05


def test_lambda_zero_is_the_ceres_ba_ablation(exact):
    p = exact.problem
    a = ceres_topba(p, CeresTopBAParams(refine_focal=True, **COMMON, lam=0.0))
    b = ceres_ba(p, CeresBAParams(refine_focal=True, **COMMON))
    np.testing.assert_allclose(a.points, b.points, atol=1e-9)
    assert "laplacian" not in a.report["costs"]


def test_lambda_is_free_of_scene_scale_and_image_size():
    case = solve_case(views=8, rows=20, cols=16, noise_px=0.5, seed=5)
    p = case.problem
    params = JointLMParams(
        refine_focal=True, **COMMON, lam=0.5, laplacian="uniform", loss="none", max_reproj_error=0.0, rounds=1
    )
    base = joint_lm(p, params)
    k = 7.0  # scene scale
    ext = p.extrinsic.copy()
    ext[:, :, 3] *= k
    scaled = joint_lm(p.with_(points=p.points * k, extrinsic=ext, template=p.template * 3.0), params)
    np.testing.assert_allclose(scaled.points / k, base.points, atol=1e-7)
    z = 2.0  # image size
    intr = p.intrinsic.copy()
    intr[:, :2] *= z
    big = joint_lm(p.with_(tracks=p.tracks * z, intrinsic=intr, image_size=(1036, 1036)), params)
    np.testing.assert_allclose(big.points, base.points, atol=1e-7)


def test_row_clusters_partition_every_row_once():
    case = solve_case(views=4, rows=16, cols=14, seed=6)
    lap = laplacian_matrix(case.problem.faces, case.problem.num_points)
    groups = row_clusters(lap, 8)
    allrows = np.sort(np.concatenate(groups))
    np.testing.assert_array_equal(allrows, np.arange(case.problem.num_points))
    assert max(len(g) for g in groups) <= 8
    # uniform Laplacian I - D^-1 A: rows sum to zero, diagonal one, off-diagonals -1/degree (D - A fails this)
    np.testing.assert_allclose(np.asarray(lap.sum(1)).ravel(), 0.0, atol=1e-12)
    dense = lap.toarray()
    np.testing.assert_allclose(np.diag(dense), 1.0, atol=1e-12)
    off = dense - np.diag(np.diag(dense))
    degree = (off != 0).sum(1)
    assert degree.min() >= 2
    np.testing.assert_allclose(off[off != 0], (-1.0 / np.repeat(degree, degree))[:], atol=1e-12)


def test_plugins_run_validate_and_reject_bad_params(exact):
    inputs = inputs_from_problem(exact.problem)
    for plugin, params in (
        (CeresTopBA(), CeresTopBAParams(refine_focal=True, **COMMON)),
        (JointLM(), JointLMParams(refine_focal=True, **COMMON)),
    ):
        res = plugin.run(inputs, params)
        CONTRACT.validate(res, inputs, plugin.name)
        rep = res.attrs["report"]
        assert rep["solver"] == plugin.name
        assert rep["costs"]["total"]["final"] < rep["costs"]["total"]["initial"]
        assert {"reprojection", "laplacian"} <= set(rep["costs"])
        assert rep["termination"].startswith("CONVERGENCE")
        assert res.attrs["image_size"] == [518, 518]
    with pytest.raises(ValidationError, match="laplacian"):
        CeresTopBAParams(refine_focal=True, laplacian="cotan")
    with pytest.raises(ValidationError, match="lam"):
        JointLMParams(refine_focal=True, lam=-1.0)
    with pytest.raises(ValidationError, match="linear_solver"):
        CeresTopBAParams(refine_focal=True, linear_solver="DENSE_SCHUR")


def test_patch_matrices_are_the_laplacian_rows_on_their_column_union():
    from vggtface.plugins.solve.ceres_topba import patch_matrices
    from vggtface.plugins.solve.laplacian import laplacian_matrix, row_clusters
    from vggtface.plugins.template.procedural import face_surface

    verts, faces = face_surface()[:2]
    lap = laplacian_matrix(np.asarray(faces), len(verts)).tocsr()
    clusters = row_clusters(lap, 4)
    got = patch_matrices(lap, clusters, 2.5)
    assert len(got) == len(clusters)
    covered = np.concatenate([rows for rows, _, _ in got])
    np.testing.assert_array_equal(np.sort(covered), np.arange(len(verts)))
    for rows, cols, dense in got[:: max(1, len(got) // 50)]:
        union = np.unique(lap[rows].indices)
        np.testing.assert_array_equal(cols, union)
        np.testing.assert_allclose(dense, 2.5 * lap[rows][:, cols].toarray(), rtol=0, atol=1e-15)


@pytest.mark.parametrize("solver", ["ceres-topba", "joint-lm"])
def test_dogleg_and_levenberg_marquardt_reach_the_same_optimum(noisy, solver):
    fn, pcls = (ceres_topba, CeresTopBAParams) if solver == "ceres-topba" else (joint_lm, JointLMParams)
    kw = dict(**COMMON, lam=0.3, tolerance=1e-10)
    if solver == "ceres-topba":
        kw["linear_solver"] = "SPARSE_NORMAL_CHOLESKY"  # dogleg needs a factorising solver
    a = fn(noisy.problem, pcls(**kw, trust_region="dogleg"))
    b = fn(noisy.problem, pcls(**kw, trust_region="levenberg-marquardt"))
    fa, fb = a.report["costs"]["total"]["final"], b.report["costs"]["total"]["final"]
    assert abs(fa - fb) <= 1e-6 * fb
    assert np.abs(a.points - b.points).max() * 1000 <= 0.05  # mm


def test_iterative_linear_solvers_need_levenberg_marquardt():
    from vggtface.plugins.solve.colmap_model import resolve_trust_region

    with pytest.raises(ValidationError, match="trust_region=levenberg-marquardt"):
        CeresTopBAParams(refine_focal=True, linear_solver="CGNR", trust_region="dogleg")
    default = CeresTopBAParams()
    assert (default.linear_solver, default.trust_region) == ("CGNR", "auto")
    assert resolve_trust_region("auto", "CGNR") == "levenberg-marquardt"
    assert resolve_trust_region("auto", "SPARSE_NORMAL_CHOLESKY") == "dogleg"
    assert resolve_trust_region("levenberg-marquardt", "SPARSE_NORMAL_CHOLESKY") == "levenberg-marquardt"


def test_cgnr_default_reaches_the_cholesky_optimum(noisy):
    """The default inexact (CGNR) steps end where exact sparse-Cholesky steps end."""
    kw = dict(**COMMON, lam=0.3, tolerance=1e-10)
    exact = ceres_topba(noisy.problem, CeresTopBAParams(**kw, linear_solver="SPARSE_NORMAL_CHOLESKY"))
    cg = ceres_topba(noisy.problem, CeresTopBAParams(**kw))
    assert cg.report["rounds"][0]["linear_solver"] == "CGNR"
    fe, fc = exact.report["costs"]["total"]["final"], cg.report["costs"]["total"]["final"]
    assert abs(fe - fc) <= 1e-5 * fe
    assert np.abs(exact.points - cg.points).max() * 1000 <= 0.05  # mm


def test_topba_paper_is_ceres_topba_with_the_papers_settings(noisy):
    from vggtface.plugins.solve.ceres_topba import PaperTopBAParams
    from vggtface.registry import load

    plugin = load("solve", "topba-paper")
    assert plugin.Params is PaperTopBAParams
    p = PaperTopBAParams(min_inliers=50)
    assert (p.laplacian, p.shared_intrinsics, p.linear_solver, p.lam) == (
        "uniform",
        False,
        "SPARSE_NORMAL_CHOLESKY",
        0.1,
    )
    assert (p.focal_prior, p.loss, p.loss_scale, p.rounds, p.tolerance) == (0.01, "huber", 1.0, 2, 3e-4)
    a = ceres_topba(noisy.problem, p)
    b = ceres_topba(
        noisy.problem,
        CeresTopBAParams(
            refine_focal=True,
            min_inliers=50,
            laplacian="uniform",
            shared_intrinsics=False,
            linear_solver="SPARSE_NORMAL_CHOLESKY",
            lam=0.1,
            focal_prior=0.01,
            loss="huber",
            loss_scale=1.0,
            rounds=2,
            tolerance=3e-4,
        ),
    )
    np.testing.assert_array_equal(a.points, b.points)


def test_every_round_records_its_cost_after_each_iteration(noisy):
    """The report's per-iteration costs (the report page plots them) run from Ceres' initial
    to its final cost, one entry per iteration at least."""
    sol = ceres_topba(noisy.problem, CeresTopBAParams(refine_focal=True, min_inliers=50, rounds=2))
    for r in sol.report["rounds"]:
        hist = r["cost_history"]
        assert len(hist) >= 2 and len(hist) >= r["iterations"]
        assert hist[0] == pytest.approx(r["ceres_initial_cost"]) and hist[-1] == pytest.approx(r["ceres_final_cost"])
        assert hist[-1] < hist[0]
