"""The dense surface term and the tangential Laplacian of the refinement after the solve."""

from __future__ import annotations

import numpy as np
import pytest
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.laplacian import (
    aligned_template,
    laplacian_matrix,
    laplacian_target,
)
from vggtface.plugins.solve.problem import from_inputs
from vggtface.plugins.solve.refine import RefineSettings, refine_points
from vggtface.plugins.solve.surface import SurfaceMaps, linearise, robust_fit
from vggtface.plugins.solve.tangential import tangential_cost, tangential_weights
from vggtface.plugins.solve.unfold import tilted, unfold

from tests.doubles.solve_inputs import inputs_from_problem
from tests.helpers import solve_case
from vggtface.geometry import project_views, to_camera, vertex_normals
from vggtface.raster import rasterize
from vggtface.synth.problems import aligned_error_mm

COMMON = {"min_inliers": 50}


def depth_maps(case, errors: np.ndarray | None = None) -> np.ndarray:
    """The true surface's camera depth in every view [V,h,w], times (1 + a + b x + c y) per view."""
    p = case.problem
    w, h = p.image_size
    yy, xx = np.meshgrid((np.arange(h) + 0.5) / h * 2 - 1, (np.arange(w) + 0.5) / w * 2 - 1, indexing="ij")
    out = np.zeros((p.num_views, h, w))
    for i in range(p.num_views):
        d = rasterize(
            to_camera(case.true_points, case.true_extrinsic[i]), p.faces, case.true_intrinsic[i], h, w
        ).depth.astype(np.float64)
        if errors is not None:
            a, b, c = errors[i]
            d = np.where(d > 0, d * (1.0 + a + b * xx + c * yy), 0.0)
        out[i] = d
    return out


def flattened(depth: np.ndarray, k) -> np.ndarray:
    """Each view's depth [V,h,w] with its relief compressed by k (a scalar or one per view) towards its
    median depth m: m + (1 - k) (z - m) where positive."""
    ks = np.broadcast_to(np.asarray(k, dtype=np.float64), (len(depth),))
    out = np.zeros_like(depth)
    for i, d in enumerate(depth):
        m = float(np.median(d[d > 0]))
        out[i] = np.where(d > 0, m + (1.0 - ks[i]) * (d - m), 0.0)
    return out


def linearised_at_truth(
    case, depth: np.ndarray, shift: bool = False, used=None, faces=None, untracked: bool = False
):
    """The surface term linearised at the true points and cameras over the visible pairs (or ``used``),
    degree 1."""
    p = case.problem
    return linearise(
        SurfaceMaps(depth),
        case.true_points,
        p.faces if faces is None else faces,
        case.true_extrinsic,
        case.true_intrinsic,
        p.visible if used is None else used,
        p.image_size,
        gamma=1.0,
        scale=1.0,
        degree=1,
        shift=shift,
        untracked=untracked,
    )


@pytest.fixture(scope="module")
def shifted():
    """Noisy tracks shifted by 1.5 px per view (an error reprojection half absorbs into the
    cameras), and the true surface's depth with a per-view scale and tilt of 1 %."""
    case = solve_case(views=8, rows=30, cols=26, noise_px=1.0, seed=5, size=256)
    rng = np.random.default_rng(0)
    errors = rng.normal(0.0, 0.01, (case.problem.num_views, 3))
    shift = rng.normal(0.0, 1.5, (case.problem.num_views, 1, 2))
    problem = case.problem.with_(tracks=case.problem.tracks + shift, depth=depth_maps(case, errors))
    return case, problem, errors


def test_each_views_depth_scale_and_tilt_are_fitted_away(shifted):
    case, problem, errors = shifted
    used = problem.visible
    lin = linearised_at_truth(case, problem.depth)
    # the correction undoes a scale and tilt of 1 % to first order (1 / (1 + e) - 1 is -e + e^2 ...)
    np.testing.assert_allclose(lin.correction, -errors, atol=1.5e-3)
    assert len(lin.vertex) > 0.8 * used.sum()
    # scene units (m): the corrected depth surface is the true one (but at the silhouettes, where
    # the bilinear depth mixes the surface with what is behind it)
    assert np.percentile(np.abs(lin.residual), 95) < 2e-4


def test_the_surface_term_pulls_the_solve_onto_the_depth_surface(shifted):
    case, problem, _ = shifted
    off = ceres_topba(problem, CeresTopBAParams(surface=0.0, unfold=False, **COMMON))
    on = ceres_topba(problem, CeresTopBAParams(surface=1.0, surface_shift=False, unfold=False, **COMMON))
    e_off = aligned_error_mm(off.points, case.true_points).mean()
    e_on = aligned_error_mm(on.points, case.true_points).mean()
    assert e_on < 0.9 * e_off
    # the depth's relief is exact here: the views that take a shift (where it fits the solve's mesh
    # better) must not lose the term's gain
    shifted_sol = ceres_topba(problem, CeresTopBAParams(surface=1.0, surface_shift=True, unfold=False, **COMMON))
    assert aligned_error_mm(shifted_sol.points, case.true_points).mean() < 1.01 * e_on
    refine = on.report["refine"]
    assert refine["surface_pairs"] > 1000 and refine["costs_final"]["surface"] < refine["costs_initial"]["surface"]
    assert not on.report.get("warnings")
    np.testing.assert_array_equal(on.extrinsic, off.extrinsic)  # the refinement holds the cameras


def test_depth_maps_that_are_not_the_captures_are_undone_with_a_warning(shifted):
    """Each view given another view's depth map: the refinement is undone, the solve's points kept."""
    _case, problem, _ = shifted
    off = ceres_topba(problem, CeresTopBAParams(surface=0.0, unfold=False, **COMMON))
    swapped = problem.with_(depth=np.roll(problem.depth, 1, axis=0))
    wrong = ceres_topba(swapped, CeresTopBAParams(surface=1.0, unfold=False, **COMMON))
    np.testing.assert_array_equal(wrong.points, off.points)
    assert any("refinement after the solve was undone" in w and "depth" in w for w in wrong.report["warnings"])
    assert wrong.report["refine"]["kept_solve_points"]


def test_depth_maps_in_other_units_than_the_cameras_refine_the_same_mesh(shifted):
    """Every depth map 1.5x deeper (the solved scene's scale drifted from the backbone's depth
    units): each view's scale takes up the common factor, the mesh is the same, no warning."""
    _case, problem, _ = shifted
    params = CeresTopBAParams(surface=1.0, unfold=False, **COMMON)
    good = ceres_topba(problem, params)
    deeper = ceres_topba(problem.with_(depth=problem.depth * 1.5), params)
    np.testing.assert_allclose(deeper.points, good.points, atol=1e-9)
    assert not deeper.report.get("warnings") and not deeper.report["refine"]["depth_off_scale"]
    common = deeper.report["refine"]["depth_common_scale"]
    assert common == pytest.approx(good.report["refine"]["depth_common_scale"] / 1.5, rel=1e-6)


def test_an_undone_refinement_still_untangles_the_folds(crumpled):
    """With the refinement undone (half the views' depth maps twice as deep as the others'), the
    solve's points come back with their folds against the template untangled, as the refinement
    leaves them."""
    depth = depth_maps(crumpled)
    depth[::2] *= 2.0
    swapped = crumpled.problem.with_(depth=depth)
    plain = ceres_topba(swapped, CeresTopBAParams(surface=1.0, unfold=False, **COMMON))
    kept = ceres_topba(swapped, CeresTopBAParams(surface=1.0, unfold=True, **COMMON))
    assert kept.report["refine"]["kept_solve_points"]
    entry = kept.report["refine"]["unfold"]
    assert entry["folded_before"] > 0 and entry["folded_after"] < entry["folded_before"]
    angle = CeresTopBAParams().unfold_angle
    unfolded, _ = unfold(plain.points, swapped.faces, swapped.template, plain.inliers.any(0), angle=angle)
    np.testing.assert_array_equal(kept.points, unfolded)


def test_without_depth_maps_the_surface_term_is_left_out_and_said_so(shifted):
    _case, problem, _ = shifted
    sol = ceres_topba(problem.with_(depth=None), CeresTopBAParams(surface=1.0, unfold=False, **COMMON))
    assert "no depth maps" in sol.report["refine"]["note"] and sol.report["refine"]["surface_pairs"] == 0


def test_the_plugin_reads_the_geometrys_depth_maps(shifted):
    _case, problem, _ = shifted
    read = from_inputs(inputs_from_problem(problem))
    np.testing.assert_array_equal(read.depth, problem.depth.astype(np.float32))


def test_the_tangential_weight_stiffens_only_the_tangent_plane():
    n = np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]])
    w = tangential_weights(n, 9.0)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", w, n), n)  # the normal part is left as it is
    tangent = np.array([[1.0, 0.0, 0.0], [0.8, -0.6, 0.0]])
    np.testing.assert_allclose(np.einsum("nij,nj->ni", w, tangent), 9.0 * tangent)
    np.testing.assert_allclose(tangential_weights(n, 1.0), np.repeat(np.eye(3)[None], 2, 0))
    lap = laplacian_matrix(np.array([[0, 1, 2]]), 3)
    pts = np.zeros((3, 3))
    pts[0] = [0.0, 0.0, 1.0]  # vertex 0 off its ring's plane along the normal
    flat = np.zeros((3, 3))
    normals = np.repeat(np.array([[0.0, 0.0, 1.0]]), 3, 0)
    assert tangential_cost(pts, lap, flat, 1.0, tangential_weights(normals, 9.0)) == pytest.approx(
        tangential_cost(pts, lap, flat, 1.0, None)
    )


def test_the_refinement_without_its_terms_keeps_the_solves_optimum(shifted):
    _case, problem, _ = shifted
    sol = ceres_topba(problem.with_(depth=None), CeresTopBAParams(tolerance=1e-12, unfold=False, **COMMON))
    lap = laplacian_matrix(problem.faces, problem.num_points)
    used = sol.inliers
    target = laplacian_target(lap, "template-delta", problem.template, problem.points, used.any(0))
    # the solve's own target: aligned at the start of its round (the start check leaves this start as it is)
    mu = sol.report["rounds"][-1]["mu"]
    pts, report = refine_points(
        sol.points,
        sol.extrinsic,
        sol.intrinsic,
        problem.tracks,
        used,
        problem.faces,
        problem.template,
        problem.image_size,
        lap,
        target,
        mu,
        "cauchy",
        2.0,
        RefineSettings(tangent_weight=1.0 + 1e-9, iterations=3),
        None,
    )  # the solve's own objective
    assert np.abs(pts - sol.points).max() * 1000 < 0.01  # mm
    assert report["costs_final"]["reprojection"] <= report["costs_initial"]["reprojection"] * (1 + 1e-6)


@pytest.fixture(scope="module")
def crumpled():
    """Tracks 4 px off on a fine mesh seen by 6 views: the noise turns triangles over."""
    return solve_case(views=6, rows=50, cols=44, noise_px=4.0, seed=2, size=256)


def flipped_against(points: np.ndarray, truth: np.ndarray, faces: np.ndarray) -> int:
    def normals(v):
        return np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])

    return int((np.einsum("ij,ij->i", normals(points), normals(truth)) < 0).sum())


def test_a_large_tangential_weight_unfolds_noisy_triangles(crumpled):
    p = crumpled.problem
    # the solve run to 3e-4: at the default 1e-3 it stops after 5 of these 19 iterations, with 4 faces flipped either
    # way
    plain = ceres_topba(p, CeresTopBAParams(unfold=False, tolerance=3e-4, **COMMON))
    stiff = ceres_topba(p, CeresTopBAParams(tangent_weight=10.0, unfold=False, tolerance=3e-4, **COMMON))
    assert flipped_against(plain.points, crumpled.true_points, p.faces) > 0
    assert flipped_against(stiff.points, crumpled.true_points, p.faces) < flipped_against(
        plain.points, crumpled.true_points, p.faces
    )
    e_plain = aligned_error_mm(plain.points, crumpled.true_points)
    e_stiff = aligned_error_mm(stiff.points, crumpled.true_points)
    assert e_stiff.mean() <= 1.05 * e_plain.mean()


def test_the_unfold_untangles_folds_along_the_surface(crumpled):
    p = crumpled.problem
    plain = ceres_topba(p, CeresTopBAParams(unfold=False, **COMMON))
    untangled = ceres_topba(p, CeresTopBAParams(unfold=True, **COMMON))
    before = flipped_against(plain.points, crumpled.true_points, p.faces)
    after = flipped_against(untangled.points, crumpled.true_points, p.faces)
    entry = untangled.report["refine"]["unfold"]
    assert before > 0 and after <= 0.3 * before and entry["folded_after"] < entry["folded_before"]
    mask = plain.inliers.any(0)
    angle = CeresTopBAParams().unfold_angle
    np.testing.assert_array_equal(untangled.points, unfold(plain.points, p.faces, p.template, mask, angle=angle)[0])
    slid, slid_entry = unfold(plain.points, p.faces, p.template, mask, angle=angle, local_passes=0, patch_passes=0)
    assert slid_entry["local_passes"] == 0 and entry["local_passes"] > 0  # the tangential passes leave folds here
    assert entry["folded_after"] < slid_entry["folded_after"]
    assert after <= flipped_against(slid, crumpled.true_points, p.faces)
    moved = slid - plain.points
    normals = vertex_normals(aligned_template(p.template, plain.points, mask), p.faces)
    along = np.abs(np.einsum("ij,ij->i", moved, normals))
    assert (
        along.max() < 1e-9 + 1e-6 * np.linalg.norm(moved, axis=1).max()
    )  # the tangential passes slide the vertices, they do not push the surface
    assert 0 < entry["vertices_moved_locally"] < 0.5 * entry["vertices_moved"]  # the local passes: those left
    assert (
        aligned_error_mm(untangled.points, crumpled.true_points).mean()
        <= 1.02 * aligned_error_mm(plain.points, crumpled.true_points).mean()
    )
    np.testing.assert_array_equal(untangled.extrinsic, plain.extrinsic)


def test_passes_that_no_longer_untangle_are_cut_short(crumpled, monkeypatch):
    """On the crumpled mesh the tangential and local passes leave a fold that the patch pass undoes:
    after STALL passes without fewer folded faces each kind ends, and the patch pass still finishes."""
    import vggtface.plugins.solve.unfold as unfold_module

    p = crumpled.problem
    plain = ceres_topba(p, CeresTopBAParams(unfold=False, **COMMON))
    mask, angle = plain.inliers.any(0), CeresTopBAParams().unfold_angle
    _, short = unfold(plain.points, p.faces, p.template, mask, angle=angle)
    monkeypatch.setattr(unfold_module, "STALL", 10**6)
    _, full = unfold(plain.points, p.faces, p.template, mask, angle=angle)
    assert full["passes"] == full["local_passes"] == unfold_module.PASSES and full["patch_passes"] > 0
    assert short["passes"] < 0.5 * unfold_module.PASSES and short["local_passes"] < 0.5 * unfold_module.PASSES
    assert short["folded_after"] <= full["folded_after"] and short["folded_before"] == full["folded_before"] > 0


def test_one_view_whose_depth_is_off_the_cameras_scale_takes_no_part(shifted):
    """One depth map 50 % too deep (a blurred frame's) leaves the surface term; the others refine the
    mesh as before, without a warning."""
    case, problem, _ = shifted
    params = CeresTopBAParams(surface=1.0, unfold=False, **COMMON)
    good = ceres_topba(problem, params)
    depth = problem.depth.copy()
    depth[2] *= 1.5
    one_off = ceres_topba(problem.with_(depth=depth), params)
    refine = one_off.report["refine"]
    assert list(refine["depth_off_scale"]) == [2] and 2 not in refine["surface_views"]
    assert len(refine["surface_views"]) == problem.num_views - 1
    assert not one_off.report.get("warnings")
    e_good = aligned_error_mm(good.points, case.true_points).mean()
    e_off = aligned_error_mm(one_off.points, case.true_points).mean()
    off = ceres_topba(problem, CeresTopBAParams(surface=0.0, unfold=False, **COMMON))
    assert e_off < 1.1 * e_good and e_off < aligned_error_mm(off.points, case.true_points).mean()


def test_the_unfold_angle_also_takes_slivers_nearly_turned_over():
    """A vertex slid almost onto its neighbour's edge and lifted a little: its thin faces stand
    nearly upright (more than 60 degrees from the template's) without turning over. The default
    unfold (folded faces only) leaves them; ``angle`` 60 slides the vertex back, along the plane."""
    xs, ys = np.meshgrid(np.arange(5.0), np.arange(5.0))
    flat = np.stack([xs.ravel(), ys.ravel(), np.zeros(25)], axis=1)
    quads = [(r * 5 + c, r * 5 + c + 1, r * 5 + c + 6, r * 5 + c + 5) for r in range(4) for c in range(4)]
    faces = np.array([t for a, b, d, e in quads for t in ((a, b, d), (a, d, e))])
    points = flat.copy()
    points[12] = [2.97, 2.0, 0.1]  # slid 0.97 towards vertex 13, 0.1 up
    ref = np.cross(flat[faces[:, 1]] - flat[faces[:, 0]], flat[faces[:, 2]] - flat[faces[:, 0]])
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    tilted_faces = tilted(points, faces, ref, 60.0)
    assert tilted_faces.any() and not tilted(points, faces, ref, 90.0).any()
    same, entry = unfold(points, faces, flat)
    np.testing.assert_array_equal(same, points)
    assert entry["folded_before"] == 0
    moved, entry = unfold(points, faces, flat, angle=60.0)
    assert entry["folded_before"] == int(tilted_faces.sum()) and entry["folded_after"] == 0
    assert not tilted(moved, faces, ref, 60.0).any()
    np.testing.assert_allclose(moved[:, 2], points[:, 2])  # along the plane: the heights stay



def grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n grid of unit spacing (vertices [n*n,3], z = 0) and its triangles, normals +z."""
    xs, ys = np.meshgrid(np.arange(float(n)), np.arange(float(n)))
    flat = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    quads = [(r * n + c, r * n + c + 1, r * n + c + n + 1, r * n + c + n) for r in range(n - 1) for c in range(n - 1)]
    return flat, np.array([t for a, b, d, e in quads for t in ((a, b, d), (a, d, e))])


def test_the_patch_pass_puts_a_scrambled_patch_back_where_the_template_moved_by_its_anchors_does():
    """The points are the (curved) template moved by a similarity; a patch of them is scrambled. Its
    anchors fit that similarity exactly, so the residual is zero and the patch comes back exactly."""
    from scipy.spatial.transform import Rotation

    from vggtface.plugins.solve.laplacian import adjacency
    from vggtface.geometry import k_ring
    from vggtface.plugins.solve.unfold import patch_targets, patch_weights

    template, faces = grid(9)
    template[:, 2] = 0.1 * np.sin(template[:, 0]) * np.cos(0.7 * template[:, 1])
    rot = Rotation.from_euler("xyz", [15.0, -40.0, 70.0], degrees=True).as_matrix()
    truth = 1.3 * template @ rot.T + [0.2, -3.0, 1.0]
    ring = adjacency(faces, len(template))
    region = np.zeros(len(template), bool)
    region[k_ring(faces, [4 * 9 + 4, 2 * 9 + 6], 1, len(template))] = True  # two patches: a vertex, its 6 neighbours
    points = truth.copy()
    points[region] += np.random.default_rng(0).normal(0.0, 0.5, (region.sum(), 3))
    target, patch, placed = patch_targets(points, template, ring, region, patch_weights(template, faces, ring))
    np.testing.assert_allclose(target, truth[region], atol=1e-9)
    assert len(placed) == 2 and placed.all() and np.bincount(patch).tolist() == [7, 7]
    whole = np.ones(len(template), bool)  # no anchor: nothing places it, and the points stay
    target, patch, placed = patch_targets(points, template, ring, whole, patch_weights(template, faces, ring))
    assert placed.tolist() == [False]
    np.testing.assert_array_equal(target, points)


def test_the_patch_pass_untangles_a_mirrored_cluster_the_other_passes_cannot_see_from_inside():
    """A 5 x 5 block of a bumped grid mirrored in x: every face inside turned over, and each inner
    vertex still at its ring's mean and symmetric in its ring (neither the sliding nor the local pass
    moves it). The patch pass alone untangles it: the template's layout comes back in the plane, the
    heights inside are harmonic between the anchors', and nothing away from the block moves."""
    flat, faces = grid(13)
    points = flat.copy()
    points[:, 2] = 0.8 * np.exp(-((flat[:, 0] - 6) ** 2 + (flat[:, 1] - 6) ** 2) / 8)
    block = (np.abs(flat[:, 0] - 6) <= 2) & (np.abs(flat[:, 1] - 6) <= 2)
    points[block, 0] = 12 - points[block, 0]
    ref = np.tile([0.0, 0.0, 1.0], (len(faces), 1))
    assert tilted(points, faces, ref, 90.0).sum() >= 32
    out, entry = unfold(points, faces, flat, passes=0, local_passes=0)
    assert entry["folded_after"] == 0 and entry["patch_passes"] == 1 and entry["vertices_patched"] > block.sum()
    assert not tilted(out, faces, ref, 90.0).any()
    np.testing.assert_allclose(out[:, :2], flat[:, :2], atol=1e-9)
    far = (np.abs(flat[:, 0] - 6) > 4) | (np.abs(flat[:, 1] - 6) > 4)
    np.testing.assert_array_equal(out[far], points[far])
    moved = np.any(out != points, axis=1)
    around = points[~moved & ~far, 2]  # the anchors and what the patch did not reach
    assert around.min() - 1e-12 <= out[block, 2].min() and out[block, 2].max() <= around.max() + 1e-12


def test_a_patch_whose_solve_is_not_finite_is_not_placed(monkeypatch):
    """A harmonic solve that returns NaN (an ill-posed system) places nothing: the patch keeps its
    points and says it was not placed, and the unfold keeps the other passes' points."""
    import scipy.sparse.linalg

    from vggtface.plugins.solve.laplacian import adjacency
    from vggtface.geometry import k_ring
    from vggtface.plugins.solve.unfold import patch_targets, patch_weights

    flat, faces = grid(13)
    points = flat.copy()
    block = (np.abs(flat[:, 0] - 6) <= 2) & (np.abs(flat[:, 1] - 6) <= 2)
    points[block, 0] = 12 - points[block, 0]
    monkeypatch.setattr(scipy.sparse.linalg, "spsolve", lambda a, b: np.full(b.shape, np.nan))
    ring = adjacency(faces, len(flat))
    region = np.zeros(len(flat), bool)
    region[k_ring(faces, np.flatnonzero(block), 1, len(flat))] = True
    target, _, placed = patch_targets(points, flat, ring, region, patch_weights(flat, faces, ring))
    assert placed.tolist() == [False]
    np.testing.assert_array_equal(target, points[region])
    out, entry = unfold(points, faces, flat, passes=0, local_passes=0)
    np.testing.assert_array_equal(out, points)
    assert entry["patch_passes"] == 0 and entry["folded_after"] == entry["folded_before"] > 0


def test_a_patch_that_would_leave_more_folds_is_not_kept(monkeypatch):
    """The patch pass keeps a patch only where it leaves fewer of its faces folded: a patch that turns
    its region over is undone, and the points are the other passes' own."""
    import vggtface.plugins.solve.unfold as unfold_module

    flat, faces = grid(13)
    points = flat.copy()
    block = (np.abs(flat[:, 0] - 6) <= 2) & (np.abs(flat[:, 1] - 6) <= 2)
    points[block, 0] = 12 - points[block, 0]

    def mirrored(pts, aligned, ring, region, weights):
        out = aligned[region].copy()
        out[:, 0] = 12 - out[:, 0]
        return out, np.zeros(len(out), dtype=np.int64), np.array([True])

    monkeypatch.setattr(unfold_module, "patch_targets", mirrored)
    out, entry = unfold(points, faces, flat, passes=0, local_passes=0)
    np.testing.assert_array_equal(out, points)
    assert entry["patch_passes"] == 0 and entry["vertices_patched"] == 0 and entry["folded_after"] > 0


def test_the_local_pass_puts_a_vertex_where_its_template_star_does():
    """A template star moved by a similarity (scale 1.7, a rotation, a shift): the local target of
    its centre is the centre's image under that similarity, wherever the centre is now."""
    from scipy.spatial.transform import Rotation

    from vggtface.plugins.solve.laplacian import adjacency
    from vggtface.plugins.solve.unfold import ring_similarity_targets

    angles = np.linspace(0.0, 2.0 * np.pi, 7)[:-1]
    star = np.vstack([[0.1, -0.2, 0.05], np.stack([np.cos(angles), 0.8 * np.sin(angles), 0.1 * angles], 1)])
    faces = np.array([[0, k + 1, (k + 1) % 6 + 1] for k in range(6)])
    rot = Rotation.from_euler("xyz", [20.0, -35.0, 50.0], degrees=True).as_matrix()
    moved = 1.7 * star @ rot.T + [0.3, -1.0, 2.0]
    moved[0] = [5.0, 5.0, 5.0]  # the centre thrown away: only its neighbours count
    ring = adjacency(faces, 7)
    target = ring_similarity_targets(moved, star, ring, np.asarray(ring.sum(1)).ravel(), np.array([0]))
    np.testing.assert_allclose(target[0], 1.7 * rot @ star[0] + [0.3, -1.0, 2.0], atol=1e-12)


def test_the_local_pass_leaves_a_vertex_whose_ring_is_a_line():
    """An ear: a vertex with two neighbours only. The similarity of a 2-point ring leaves the rotation
    about its line open, so the local target is the vertex itself (finite, unmoved)."""
    from vggtface.plugins.solve.laplacian import adjacency
    from vggtface.plugins.solve.unfold import ring_similarity_targets

    template = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [1.5, 1.0, 0.0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])  # vertex 0's ring: 1 and 2; vertex 3's: 1 and 2
    points = template + [[0.0, 0.0, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.2, -0.1, 0.0]]
    ring = adjacency(faces, 4)
    target = ring_similarity_targets(points, template, ring, np.asarray(ring.sum(1)).ravel(), np.array([0, 3, 1]))
    np.testing.assert_array_equal(target[:2], points[[0, 3]])
    assert np.isfinite(target).all() and not np.allclose(target[2], points[1])  # vertex 1 has three neighbours


def test_a_relief_compressed_towards_its_median_depth_is_undone_by_the_shift():
    """Each view's depth map with its relief compressed towards its median depth m (D = m + (1 - k)(z - m),
    k 10-30 %, as a network that flattens faces gives): a scale and tilt cannot undo it, a scale and a
    shift can (z = D / (1 - k) - m k / (1 - k): a = k / (1 - k), o = -k / (1 - k))."""
    case = solve_case(views=6, rows=30, cols=26, noise_px=0.5, seed=3, size=256)
    problem = case.problem
    k = np.linspace(0.1, 0.3, problem.num_views)
    flat = flattened(depth_maps(case), k)

    plain, shifted_fit = linearised_at_truth(case, flat), linearised_at_truth(case, flat, shift=True)
    assert shifted_fit.shift_views.all() and plain.shift_views is None
    assert np.percentile(np.abs(shifted_fit.residual), 95) < 2e-4 < np.percentile(np.abs(plain.residual), 95)
    np.testing.assert_allclose(shifted_fit.correction[:, 0], k / (1 - k), rtol=0.05)
    np.testing.assert_allclose(shifted_fit.correction[:, -1], -k / (1 - k), rtol=0.05)
    np.testing.assert_allclose(shifted_fit.correction[:, 1:3], 0.0, atol=2e-3)  # no tilt in the error


def test_the_solve_with_the_shift_follows_a_flattened_depth_less():
    """Noisy tracks, and depth maps whose relief is compressed by 30 % towards their median: with the
    shift the refinement keeps the relief the tracks give (the report says which model it fitted)."""
    case = solve_case(views=6, rows=30, cols=26, noise_px=2.0, seed=4, size=256)
    problem = case.problem.with_(depth=flattened(depth_maps(case), 0.3))
    plain = ceres_topba(problem, CeresTopBAParams(surface=1.0, surface_shift=False, unfold=False, **COMMON))
    shifted_sol = ceres_topba(problem, CeresTopBAParams(surface=1.0, unfold=False, **COMMON))  # the default
    assert plain.report["refine"]["surface_shift"] is False and shifted_sol.report["refine"]["surface_shift"] is True
    assert plain.report["refine"]["depth_shift_views"] == []
    assert shifted_sol.report["refine"]["depth_shift_views"] == list(range(problem.num_views))
    e_plain = aligned_error_mm(plain.points, case.true_points).mean()
    e_shift = aligned_error_mm(shifted_sol.points, case.true_points).mean()
    assert e_shift < 0.7 * e_plain


def test_a_view_whose_shift_explains_nothing_keeps_none():
    """Depth maps with a per-view scale and per-pixel noise (0.3 %), nothing a shift could explain: no view
    lowers its misfit by the required share with one, so none takes one and the fit is the scale alone."""
    case = solve_case(views=6, rows=30, cols=26, noise_px=0.0, seed=3, size=256)
    problem = case.problem
    scales = np.linspace(-0.02, 0.02, problem.num_views)
    depth = depth_maps(case, np.column_stack([scales, np.zeros((problem.num_views, 2))]))
    depth *= 1.0 + 0.003 * np.random.default_rng(1).normal(size=depth.shape)
    lin = linearised_at_truth(case, depth, shift=True)
    assert not lin.shift_views.any()
    np.testing.assert_array_equal(lin.correction[:, -1], 0.0)
    np.testing.assert_allclose(lin.correction[:, 0], 1.0 / (1.0 + scales) - 1.0, atol=1e-3)


def thinned(visible: np.ndarray) -> np.ndarray:
    """``visible`` [V,N] with each vertex's tracks kept in every other view (by the parity of view + vertex)."""
    v, n = visible.shape
    return visible & ((np.arange(v)[:, None] + np.arange(n)[None, :]) % 2 == 0)


def test_the_views_a_vertex_has_no_track_in_join_the_surface_term_where_it_faces_them(shifted):
    """Half of each vertex's tracks left out: the facing pairs bring back nearly all the views that see it, on
    the depth surface, whichever way the faces wind; the views' corrections are the tracked pairs' alone."""
    case, problem, _ = shifted
    few = thinned(problem.visible)
    tracked = linearised_at_truth(case, problem.depth, used=few)
    both = linearised_at_truth(case, problem.depth, used=few, untracked=True)
    np.testing.assert_array_equal(both.correction, tracked.correction)
    assert tracked.tracked.all() and both.tracked.sum() == len(tracked.vertex)
    back = ~both.tracked
    left_out = problem.visible & ~few
    assert left_out[both.view[back], both.vertex[back]].sum() > 0.85 * left_out.sum()
    assert np.percentile(np.abs(both.residual[back]), 95) < 3e-4  # scene units (m), as the tracked pairs'
    # normals turned inwards
    rewound = linearised_at_truth(case, problem.depth, used=few, faces=problem.faces[:, ::-1], untracked=True)
    np.testing.assert_array_equal(rewound.view, both.view)
    np.testing.assert_array_equal(rewound.vertex, both.vertex)


def test_a_vertex_hidden_behind_an_occluder_takes_no_untracked_pair(shifted):
    """The left quarter of the face in view 0's depth map 15 % nearer the camera (something in front of the
    face): no untracked pair of view 0 lands in it, while the view keeps its untracked pairs elsewhere."""
    case, problem, _ = shifted
    depth = problem.depth.copy()
    px, _ = project_views(case.true_points, case.true_intrinsic[:1], case.true_extrinsic[:1])
    x0, y0 = px[0].min(axis=0)
    x1, y1 = px[0].max(axis=0)
    left = x0 + 0.25 * (x1 - x0)
    depth[0, int(y0) : int(y1) + 1, int(x0) : int(left)] *= 0.85
    lin = linearised_at_truth(case, depth, used=thinned(problem.visible), untracked=True)
    mine = (lin.view == 0) & ~lin.tracked
    assert lin.views[0] and mine.sum() > 50
    assert (px[0, lin.vertex[mine], 0] > left - 1).all()


def test_the_facing_pairs_refine_a_mesh_with_few_tracks_closer_to_the_truth(shifted):
    case, problem, _ = shifted
    few = problem.with_(visible=thinned(problem.visible))
    errors = {}
    for pairs in ("tracked", "facing"):
        sol = ceres_topba(few, CeresTopBAParams(surface=1.0, surface_pairs=pairs, unfold=False, **COMMON))
        errors[pairs] = aligned_error_mm(sol.points, case.true_points).mean()
        assert not sol.report.get("warnings")
        assert (sol.report["refine"]["surface_pairs_untracked"] > 1000) == (pairs == "facing")
    assert errors["facing"] < 0.98 * errors["tracked"]


def test_row_entries_are_the_rows_of_the_sparse_matrix_in_storage_order():
    import scipy.sparse as sp

    from vggtface.plugins.solve.unfold import row_entries, row_sums

    rng = np.random.default_rng(5)
    m = sp.random(40, 30, density=0.2, random_state=6, format="csr")
    rows = np.array([7, 3, 3, 39, 0])  # unsorted, repeated
    owner, cols, value = row_entries(m, rows)
    sub = m[rows].tocoo()
    np.testing.assert_array_equal(owner, sub.row)
    np.testing.assert_array_equal(cols, sub.col)
    np.testing.assert_array_equal(value, sub.data)
    x = rng.normal(size=(30, 3))
    np.testing.assert_array_equal(row_sums(owner, value, x[cols], len(rows)), m[rows] @ x)


def test_the_robust_fit_recovers_a_view_correction_past_gross_outliers():
    """A scale, tilt and shift correction from 3000 pairs, 5 % of them 0.5 off (a depth edge, a
    hand): the Cauchy reweighting recovers the coefficients to within the noise, where plain
    least squares is pulled by the outliers."""
    rng = np.random.default_rng(4)
    n = 3000
    basis = np.stack([np.ones(n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), 0.01 * rng.normal(size=n)], axis=1)
    truth = np.array([0.02, 0.01, -0.005, 0.3])
    target = basis @ truth + 0.002 * rng.normal(size=n)
    target[:150] += 0.5
    coef = robust_fit(basis, target)
    assert np.abs(coef[:3] - truth[:3]).max() < 5e-4 and abs(coef[3] - truth[3]) < 0.05
    plain = np.linalg.lstsq(basis, target, rcond=None)[0]
    assert abs(plain[0] - truth[0]) > 0.02
