"""Per-vertex confidence of the solve (plugins/solve/confidence.py): on a problem with two
patches of known larger error, an occluded patch whose template is wrong there and a patch of
biased UV tracks, the confidence ranks both below the rest; the arrays reach the solve artifact."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vggtface.synth.problems import aligned_error_mm
from tests.helpers import solve_case
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.confidence import vertex_confidence
from vggtface.stages import STAGES


@pytest.fixture(scope="module")
def solved():
    case = solve_case(views=8, rows=16, cols=14, noise_px=0.5, seed=1)
    p, true = case.problem, case.true_points
    centre = true.mean(0)
    occ = np.argsort(np.linalg.norm(true - (0.6 * true[np.argmax(true[:, 0])] + 0.4 * centre), axis=1))[:12]
    bad = np.argsort(np.linalg.norm(true - (0.6 * true[np.argmin(true[:, 0])] + 0.4 * centre), axis=1))[:12]
    visible = p.visible.copy()
    visible[1:, occ] = False  # one view at most: no used track (the solve needs two)
    template = p.template.copy()
    template[occ, 2] += 0.004  # the template is 4 mm off there: the Laplacian carries it in
    tracks = p.tracks.copy()
    tracks[::2][:, bad] += np.array([5.0, -3.0])  # half the views see the patch 6 px off (passes the gate)
    problem = p.with_(visible=visible, tracks=tracks, template=template)
    sol = ceres_topba(
        problem, CeresTopBAParams(min_inliers=10, refine_focal=True, tolerance=1e-5)
    )  # the case perturbs the start focal; converged
    conf = vertex_confidence(problem, sol.points, sol.extrinsic, sol.intrinsic, sol.inliers, sol.objective)
    err = aligned_error_mm(sol.points, true)
    rest = np.setdiff1d(np.arange(p.num_points), np.r_[occ, bad])
    return problem, sol, conf, err, occ, bad, rest


def test_patches_with_a_larger_error_rank_below_the_rest(solved):
    problem, sol, conf, err, occ, bad, rest = solved
    # the premise: both patches are worse than the rest
    assert err[occ].mean() > 1.3 * err[rest].mean() and err[bad].mean() > 1.1 * err[rest].mean()
    c = conf["confidence"]
    assert 0.0 <= c.min() and c.max() <= 1.0
    assert np.all(c[occ] == 0.0)  # no track holds them
    assert conf["laplacian_share"][occ].min() == 1.0 and conf["tracks_used"][occ].max() == 0
    # the biased patch: larger residuals, so below three quarters of the rest
    assert np.median(conf["residual_px"][bad]) > 2 * np.median(conf["residual_px"][rest])
    assert np.median(c[bad]) < np.percentile(c[rest], 25)
    # ranked as a detector of the two patches: area under the ROC curve
    worse = np.zeros(len(c), bool)
    worse[np.r_[occ, bad]] = True
    auc = (c[~worse][:, None] > c[worse][None, :]).mean() + 0.5 * (c[~worse][:, None] == c[worse][None, :]).mean()
    assert auc > 0.9


def test_components_follow_their_definitions(solved):
    problem, sol, conf, *_ = solved
    used = sol.inliers
    assert np.array_equal(conf["tracks_used"], used.sum(0)) and np.array_equal(
        conf["views_seen"], problem.visible.sum(0)
    )
    from vggtface.geometry import project_views

    px, _ = project_views(sol.points, sol.intrinsic, sol.extrinsic)
    j = int(np.argmax(used.sum(0)))
    r = np.linalg.norm(px[used[:, j], j] - problem.tracks[used[:, j], j], axis=1)
    assert conf["residual_px"][j] == pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-4)
    n = int(used[:, j].sum())
    assert conf["confidence"][j] == pytest.approx(
        (1 - 0.5 ** (n - 1)) / (1 + (conf["residual_px"][j] / 2.0) ** 2), rel=1e-4
    )
    share = conf["laplacian_share"][used.any(0)]
    assert 0.0 < share.mean() < 1.0


def test_the_solve_result_carries_the_confidence_arrays(solved):
    problem, sol, conf, *_ = solved
    result = sol.to_result(problem)
    for name in ("tracks_used", "views_seen", "residual_px", "laplacian_share", "confidence"):
        spec = STAGES["solve"].arrays[name]
        assert result.arrays[name].dtype == np.dtype(spec.dtype) and result.arrays[name].shape == (problem.num_points,)
        np.testing.assert_array_equal(result.arrays[name], conf[name])


def test_the_laplacian_share_and_the_fit_are_those_of_the_last_rounds_objective(solved):
    problem, sol, conf, *_ = solved
    obj = sol.objective
    used = sol.inliers
    j = int(np.argmax(used.sum(0)))
    # the share: the vertex's own row of the term the round minimised (its target b, its mu)
    r = obj.lap @ sol.points - obj.target
    e_lap = 0.5 * obj.mu * np.sum(r[j] ** 2)
    from vggtface.geometry import squared_reprojection_errors

    s = squared_reprojection_errors(sol.points, sol.intrinsic, sol.extrinsic, problem.tracks)[used[:, j], j]
    a2 = obj.loss_scale**2
    e_rep = 0.5 * np.sum(a2 * np.log1p(s / a2))  # the default loss: Cauchy
    assert conf["laplacian_share"][j] == pytest.approx(e_lap / (e_lap + e_rep), rel=1e-4)
    # a solve with a 1 px loss scale: its fit halves at 1 px, not at the default 2 px
    one_px = dataclasses.replace(obj, params=obj.params.model_copy(update={"loss_scale": 1.0}))
    c1 = vertex_confidence(problem, sol.points, sol.extrinsic, sol.intrinsic, used, one_px)
    n = int(used[:, j].sum())
    assert c1["confidence"][j] == pytest.approx((1 - 0.5 ** (n - 1)) / (1 + c1["residual_px"][j] ** 2), rel=1e-4)
    assert (c1["confidence"] <= conf["confidence"]).all() and (c1["confidence"] < conf["confidence"]).any()


def test_a_solve_without_an_objective_has_no_laplacian_share(solved):
    problem, sol, conf, *_ = solved
    bare = vertex_confidence(problem, sol.points, sol.extrinsic, sol.intrinsic, sol.inliers, None)
    assert np.all(bare["laplacian_share"] == 0.0)
    np.testing.assert_array_equal(bare["confidence"], conf["confidence"])  # the default 2 px scale either way
