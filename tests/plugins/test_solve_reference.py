"""ceres-topba and joint-lm against an oracle that shares no objective code with it (tests/reference_topba.py:
its own Laplacian, projection, gate, alignment and weight), and the Laplacian on a mesh built
by hand."""

from __future__ import annotations

import numpy as np
import pytest

from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.joint_lm import JointLMParams, joint_lm
from vggtface.plugins.solve.laplacian import laplacian_matrix, laplacian_target
from vggtface.plugins.solve.problem import SolveProblem

from tests.reference_topba import dome_problem, rodrigues, solve_reference


@pytest.fixture(scope="module")
def dome():
    return dome_problem(seed=0)


# the uniform Laplacian flattens the dome into the focal/distance valley if the focal is free: held there
@pytest.mark.parametrize("solver", ["ceres-topba", "joint-lm"])
@pytest.mark.parametrize("laplacian, lam, refine_focal", [("template-delta", 1.0, True), ("uniform", 0.3, False)])
def test_topba_solvers_reach_the_optimum_of_an_independent_dense_least_squares(
    dome, solver, laplacian, lam, refine_focal
):
    d = dome
    ref = solve_reference(
        d["tracks"],
        d["visible"],
        d["points"],
        d["extrinsic"],
        d["intrinsic"],
        d["faces"],
        d["template"],
        lam,
        laplacian,
        gate=1e6,
        refine_focal=refine_focal,
    )
    problem = SolveProblem(
        tracks=d["tracks"],
        visible=d["visible"],
        points=d["points"],
        seen=d["visible"].any(0),
        extrinsic=d["extrinsic"],
        intrinsic=d["intrinsic"],
        faces=d["faces"],
        template=d["template"],
        image_size=d["image_size"],
    )
    explicit = dict(  # every parameter of the objective explicit: no dependence on defaults
        lam=lam,
        laplacian=laplacian,
        weights="uniform",
        loss="none",
        rounds=1,
        adaptive_gate=0.0,
        regate=0.0,
        max_reproj_error=1e6,
        min_inliers=1,
        shared_intrinsics=True,
        refine_focal=refine_focal,
        focal_prior=0.0,
        tolerance=1e-10,
        max_iterations=500,
        trust_region="dogleg",
        guard=False,
        focal_bound=0.5,  # no second solve, and a focal bound that stays inactive (the focal moves 1.5 %)
    )
    if solver == "ceres-topba":
        sol = ceres_topba(problem, CeresTopBAParams(**explicit, linear_solver="SPARSE_NORMAL_CHOLESKY"))
    else:
        sol = joint_lm(problem, JointLMParams(**explicit))
    np.testing.assert_array_equal(sol.inliers, ref.used)
    assert sol.report["rounds"][0]["mu"] == pytest.approx(ref.mu, rel=1e-9)
    mine = ref.energy(sol.points, sol.extrinsic, sol.intrinsic[0, 0, 0])  # E of ceres' solution, by the reference
    assert mine == pytest.approx(sol.report["costs"]["total"]["final"], rel=1e-6)  # the product's E is this E
    assert abs(mine - ref.cost) <= 1e-3 * ref.cost  # measured: 5e-11 relative
    assert ref.cost < 0.25 * ref.energy(d["points"], d["extrinsic"], d["intrinsic"][0, 0, 0])  # far from the start
    assert np.abs(sol.points - ref.points).max() * 1000 < 0.02  # mm on a 12 cm dome; measured 1e-4 .. 2e-3
    np.testing.assert_allclose(sol.intrinsic[:, 0, 0], ref.focal, rtol=1e-4)
    np.testing.assert_allclose(sol.extrinsic, ref.extrinsic, atol=1e-5)


def hexagon_fan():
    """Centre 0 and rim 1..6 on a unit hexagon; faces (0, i, i+1)."""
    ang = np.radians(60 * np.arange(6))
    verts = np.vstack([[0.0, 0.0, 0.2], np.stack([np.cos(ang), np.sin(ang), np.zeros(6)], 1)])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    return verts, faces


def test_uniform_laplacian_of_a_hexagon_fan_is_one_minus_the_ring_mean():
    verts, faces = hexagon_fan()
    got = laplacian_matrix(faces, 7).toarray()
    want = np.eye(7)
    want[0, 1:] = -1 / 6  # the centre: six neighbours
    for i in range(1, 7):  # a rim vertex: the centre and its two rim neighbours
        want[i, [0, 1 + i % 6, 1 + (i - 2) % 6]] = -1 / 3
    np.testing.assert_allclose(got, want, atol=1e-15)
    np.testing.assert_allclose((got @ verts)[0], [0.0, 0.0, 0.2], atol=1e-15)  # the apex above its ring's mean


def test_template_delta_target_is_the_laplacian_of_the_template_aligned_to_the_seen_points():
    verts, faces = hexagon_fan()
    lap = laplacian_matrix(faces, 7)
    scale, rot, shift = 0.37, rodrigues(np.array([0.3, -0.5, 0.9])), np.array([1.0, -2.0, 0.5])
    placed = scale * verts @ rot.T + shift  # the template moved by a known similarity
    points = placed.copy()
    points[4] += [0.3, -0.2, 0.4]  # a vertex outside the mask moves: it must not enter the alignment
    mask = np.ones(7, bool)
    mask[4] = False
    target = laplacian_target(lap, "template-delta", verts, points, mask)
    l_hand = np.eye(7)
    l_hand[0, 1:] = -1 / 6
    for i in range(1, 7):
        l_hand[i, [0, 1 + i % 6, 1 + (i - 2) % 6]] = -1 / 3
    np.testing.assert_allclose(target, l_hand @ placed, atol=1e-12)
    np.testing.assert_allclose(laplacian_target(lap, "uniform", verts, points, mask), 0.0)
