"""solve=alternating (the reference's BA + large-steps template fit)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from vggtface.plugins.solve.alternating import (
    Alternating,
    AlternatingParams,
    alternating,
    combinatorial_laplacian,
    largesteps_fit,
)
from vggtface.synth.problems import aligned_error_mm, face_surface
from tests.helpers import solve_case
from tests.doubles.solve_inputs import inputs_from_problem
from vggtface.stages.solve import CONTRACT


def test_largesteps_fit_follows_the_points_and_fills_the_rest():
    verts, faces = face_surface(60, 50)
    rng = np.random.default_rng(0)
    target = verts + 0.002 * np.sin(verts @ rng.normal(size=(3, 3)) * 30)  # a smooth change, metres
    template = verts * 1.1 + 0.01  # another scale and place: the fit aligns it first
    mask = rng.random(len(verts)) > 0.15
    fit, info = largesteps_fit(target / 0.6, mask, template, faces)
    fit = fit * 0.6
    err = np.linalg.norm(fit - target, axis=1) * 1000
    start = aligned_error_mm(template, target)
    assert info["loss_final"] < 0.5 * info["loss_initial"]
    assert err[mask].mean() < 0.5 * start[mask].mean()
    assert err[~mask].mean() < start[~mask].mean()
    lc = combinatorial_laplacian(faces, len(verts))
    np.testing.assert_allclose(np.asarray(lc.sum(1)).ravel(), 0.0)


def test_alternating_runs_rounds_and_keeps_the_ba_cameras():
    case = solve_case(views=10, rows=24, cols=20, noise_px=0.3, seed=7)
    p = case.problem
    params = AlternatingParams(min_inliers=50, rounds=2, steps=200)
    sol = alternating(p, params)
    assert len(sol.report["rounds"]) == 2 and sol.report["solver"] == "alternating"
    well = p.visible.sum(0) >= 2
    err = aligned_error_mm(sol.points, case.true_points, well)
    start = aligned_error_mm(p.points, case.true_points, well)
    assert err.mean() < start.mean()
    res = Alternating().run(inputs_from_problem(p), params)
    CONTRACT.validate(res, inputs_from_problem(p), "alternating")
    with pytest.raises(ValidationError, match="steps"):
        AlternatingParams(steps=0)
