"""Each view's surface weight from its own depth map's residual scale (refine.py, ``per_view``)."""

from __future__ import annotations

import numpy as np
import pytest
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.refine import MIN_VIEW_PAIRS, RATIO_CLIP, RefineSettings, _residual_scales, _weight_ratios
from vggtface.plugins.solve.surface import SurfaceLinearisation, view_weights

from tests.helpers import solve_case
from tests.plugins.test_solve_surface import COMMON, depth_maps
from vggtface.synth.problems import aligned_error_mm


def test_each_views_factor_is_the_inverse_of_its_depths_variance_clipped():
    sigma_views = np.array([1.0, 2.0, np.nan, 0.01, 50.0])
    per_view = _weight_ratios(1.0, 1.5, sigma_views, RefineSettings(per_view=True))
    # a view without enough pairs takes the pooled scale; the clip holds both ends
    np.testing.assert_allclose(per_view, [1.0, 0.25, 1.0 / 1.5**2, RATIO_CLIP, 1.0 / RATIO_CLIP])
    pooled = _weight_ratios(1.0, 1.5, sigma_views, RefineSettings(per_view=False))
    np.testing.assert_allclose(pooled, np.full(5, 1.0 / 1.5**2))
    fixed = _weight_ratios(1.0, 1.5, sigma_views, RefineSettings(per_view=True, adaptive=False))
    np.testing.assert_array_equal(fixed, np.ones(5))


def test_a_weight_per_view_is_taken_at_each_pairs_view():
    view = np.array([2, 0, 0, 1])
    np.testing.assert_array_equal(view_weights(np.array([0.1, 0.2, 0.3]), view), [0.3, 0.1, 0.1, 0.2])
    assert view_weights(0.4, view) == 0.4


def test_the_depth_scale_of_each_view_is_the_robust_scale_of_its_tracked_pairs_in_pixels():
    """Three views, cameras at the origin looking down z with f = 100 px, the points at z = 2
    (50 px per scene unit): each view's scale is 1.4826 x the median of its tracked pairs'
    |r| x 50; a view with fewer than MIN_VIEW_PAIRS tracked pairs has none (NaN), and the
    untracked pairs count nowhere."""
    rng = np.random.default_rng(3)
    n_views = 3
    points = np.column_stack([rng.uniform(-0.1, 0.1, (40, 2)), np.full(40, 2.0)])
    extrinsic = np.tile(np.hstack([np.eye(3), np.zeros((3, 1))]), (n_views, 1, 1))
    intrinsic = np.tile(np.array([[100.0, 0, 64], [0, 100.0, 64], [0, 0, 1]]), (n_views, 1, 1))
    counts = (MIN_VIEW_PAIRS + 10, MIN_VIEW_PAIRS, MIN_VIEW_PAIRS - 1)
    scales = (0.01, 0.03, 0.02)  # scene units
    view = np.concatenate([np.full(c, i) for i, c in enumerate(counts)] + [np.zeros(20, int)])
    vertex = rng.integers(0, len(points), len(view))
    residual = np.concatenate([rng.normal(0.0, s, c) for s, c in zip(scales, counts)] + [np.full(20, 5.0)])
    tracked = np.concatenate([np.ones(sum(counts), bool), np.zeros(20, bool)])
    lin = SurfaceLinearisation(
        view, vertex, residual, np.ones(len(view)), np.zeros((40, 3)), np.zeros((n_views, 3)),
        np.ones(n_views, bool), np.zeros((len(view), 3)), np.zeros(len(view)), 0.0, tracked=tracked,
    )
    px = points[:, :2] / 2.0 * 100.0 + 64.0
    tracks = np.broadcast_to(px, (n_views, 40, 2)).copy()
    used = np.ones((n_views, 40), bool)
    sigma_t, sigma_d, sigma_views, dist = _residual_scales(points, extrinsic, intrinsic, tracks, used, lin)
    assert sigma_t == pytest.approx(0.0, abs=1e-9)  # the tracks are exact
    np.testing.assert_allclose(dist, np.abs(residual) * 50.0)
    for i in range(2):
        expected = 1.4826 * np.median(np.abs(residual[view == i][: counts[i]]) * 50.0)
        assert sigma_views[i] == pytest.approx(expected, rel=1e-12)
    assert np.isnan(sigma_views[2])
    assert sigma_d == pytest.approx(1.4826 * np.median(dist[tracked]), rel=1e-12)


@pytest.fixture(scope="module")
def two_rough_views():
    """Eight views with exact-shape depth up to a per-view scale and tilt of 1 %, and noisy tracks;
    views 1 and 5 have their depth roughened by 3 % noise per pixel (a blurred or badly lit
    frame's): the tilt cannot take it up."""
    case = solve_case(views=8, rows=30, cols=26, noise_px=1.0, seed=5, size=256)
    rng = np.random.default_rng(0)
    errors = rng.normal(0.0, 0.01, (case.problem.num_views, 3))
    depth = depth_maps(case, errors)
    for i in (1, 5):
        depth[i] = np.where(depth[i] > 0, depth[i] * (1.0 + rng.normal(0.0, 0.03, depth[i].shape)), 0.0)
    return case, case.problem.with_(depth=depth)


def test_the_rough_views_count_for_less_and_the_mesh_is_closer_to_the_truth(two_rough_views):
    case, problem = two_rough_views
    kwargs = dict(surface=1.0, unfold=False, layout=False, eye_holes=False, **COMMON)
    own = ceres_topba(problem, CeresTopBAParams(surface_per_view=True, **kwargs))
    pooled = ceres_topba(problem, CeresTopBAParams(surface_per_view=False, **kwargs))
    weights = np.array(own.report["refine"]["surface_weights"])
    smooth = np.delete(weights, [1, 5])
    assert weights[[1, 5]].max() < 0.3 * smooth.min()
    assert len(set(pooled.report["refine"]["surface_weights"])) == 1
    sigma = own.report["refine"]["sigma_depth_views_px"]
    assert min(sigma[1], sigma[5]) > 2.0 * max(s for i, s in enumerate(sigma) if i not in (1, 5))
    e_own = aligned_error_mm(own.points, case.true_points).mean()
    e_pooled = aligned_error_mm(pooled.points, case.true_points).mean()
    assert e_own < 0.95 * e_pooled
    assert not own.report.get("warnings")
