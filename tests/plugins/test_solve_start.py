"""The TopBA solvers' start check: a fused start that the views disagree with is replaced by
the best per-view candidate; a min-reprojection start is left alone."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.synth.problems import aligned_error_mm
from tests.helpers import solve_case
from vggtface.min_reprojection import min_reprojection_fusion
from vggtface.plugins.fusion.fusion import mean_fusion
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.start import checked_start, total_start_error


@pytest.fixture(scope="module")
def with_candidates():
    """A noise-free problem whose per-view candidates are the truth plus 1 mm, except one view's
    candidates of a patch of vertices, 8 cm off (a blob of wrong UVs); the start is their mean."""
    case = solve_case(views=10, rows=22, cols=18, noise_px=0.3, seed=2)
    p = case.problem
    rng = np.random.default_rng(5)
    cand = case.true_points[None] + rng.normal(scale=0.001, size=(p.num_views, p.num_points, 3))
    patch = np.flatnonzero(p.visible[3])[:60]
    cand[3, patch] += np.array([0.0, 0.0, 0.08])
    start, _ = mean_fusion(cand, p.visible)
    return case, p.with_(candidates=cand, points=start), patch


def test_a_start_pulled_by_a_wrong_candidate_moves_to_the_best_candidate(with_candidates):
    case, p, patch = with_candidates
    checked, moved = checked_start(p)
    assert moved >= len(patch)  # at least the pulled vertices
    assert np.all(total_start_error(checked, checked.points) <= total_start_error(p, p.points) + 1e-9)
    # the pulled vertices are now within the candidates' noise of the truth, not 8 cm / views away
    off = np.linalg.norm(checked.points[patch] - case.true_points[patch], axis=1)
    assert off.max() < 0.006 and np.linalg.norm(p.points[patch] - case.true_points[patch], axis=1).min() > 0.006
    assert p.points is not checked.points and not np.shares_memory(p.points, checked.points)


def test_a_min_reprojection_start_is_left_exactly_as_it_is(with_candidates):
    _, p, _ = with_candidates
    start, _ = min_reprojection_fusion(p.candidates, p.visible, p.tracks, p.intrinsic, p.extrinsic)
    checked, moved = checked_start(p.with_(points=start))
    assert moved == 0
    np.testing.assert_array_equal(checked.points, start)
    unknown = p.with_(candidates=None)
    result, moved = checked_start(unknown)
    assert result is unknown and moved == 0  # nothing known: nothing done


def test_ceres_topba_from_the_pulled_start_needs_the_check(with_candidates):
    case, p, patch = with_candidates
    kw = dict(min_inliers=50, lam=2.0)
    on = ceres_topba(p, CeresTopBAParams(**kw))
    off = ceres_topba(p, CeresTopBAParams(start_check=False, **kw))
    assert on.report["start_moved_to_candidate"] >= len(patch) and off.report["start_moved_to_candidate"] == 0
    err_on = aligned_error_mm(on.points, case.true_points)[patch].mean()
    err_off = aligned_error_mm(off.points, case.true_points)[patch].mean()
    assert err_on < 0.8 * err_off


def test_a_min_reprojection_fusion_artifact_skips_the_check(with_candidates, monkeypatch):
    from tests.doubles.artifact_double import ArtifactDouble
    from tests.doubles.solve_inputs import inputs_from_problem
    from vggtface.plugins.solve import start
    from vggtface.plugins.solve.problem import from_inputs

    _, p, _ = with_candidates
    inputs = inputs_from_problem(p)
    fused = {"points": p.points.astype(np.float32), "seen": p.seen}
    inputs["fusion"] = ArtifactDouble(fused, attrs={"plugin": "min-reprojection", "params": {"candidates": "visible"}})
    problem = from_inputs(inputs)
    assert problem.start_is_min_reprojection and problem.candidates.shape == p.candidates.shape
    monkeypatch.setattr(start, "min_reprojection_fusion", lambda *a, **k: pytest.fail("the check ran"))
    result, moved = checked_start(problem)
    assert result is problem and moved == 0
    for attrs in ({"plugin": "mean", "params": {}}, {"plugin": "min-reprojection", "params": {"candidates": "all"}}):
        inputs["fusion"] = ArtifactDouble(fused, attrs=attrs)
        assert not from_inputs(inputs).start_is_min_reprojection
