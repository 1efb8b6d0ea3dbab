"""The silhouette term of the refinement: no vertex far outside the face mask of any view but its worst."""

from __future__ import annotations

import numpy as np
import pytest
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, ceres_topba
from vggtface.plugins.solve.laplacian import laplacian_matrix
from vggtface.plugins.solve.problem import from_inputs
from vggtface.plugins.solve.refine import RefineSettings, refine_points
from vggtface.plugins.solve.silhouette import (
    BOX_MARGIN,
    REACH,
    close_octagon,
    far_outside,
    outline_distance,
    pixel_distance,
    silhouette_term,
)

from tests.doubles.solve_inputs import inputs_from_problem
from tests.helpers import solve_case
from vggtface.geometry import to_camera
from vggtface.raster import rasterize


def test_the_outline_distance_is_the_distance_to_the_face_its_holes_inside():
    mask = np.zeros((40, 40), np.float32)
    mask[10:30, 10:30] = 1.0
    mask[18:22, 18:22] = 0.0  # an eye: enclosed by the face, so inside
    d = outline_distance(mask[None], 40, 40)[0]
    assert d.dtype == np.float32 and d.shape == (40, 40)
    assert (d[10:30, 10:30] == 0).all()
    assert d[5, 20] == pytest.approx(5.0) and d[20, 36] == pytest.approx(7.0)
    assert d[2, 2] == pytest.approx(np.hypot(8.0, 8.0), abs=1e-4)
    # a view where the parser found no face gives no evidence, and a mask of ones (uv.mask=none) none either
    assert not outline_distance(np.zeros((1, 40, 40), np.float32), 40, 40).any()
    assert not outline_distance(np.ones((1, 40, 40), np.float32), 40, 40).any()
    # a mask at half the resolution is resampled first: the same square, pixel centres at +0.5
    half = outline_distance(mask[None, ::2, ::2], 40, 40)[0]
    assert (half[11:29, 11:29] == 0).all() and half[5, 20] == pytest.approx(5.0, abs=1.0)


def test_what_the_occluder_mask_covers_is_inside():
    """A fringe: the parser calls the top of the forehead hair, so the face mask stops below it."""
    mask = np.zeros((60, 60), np.float32)
    mask[10:50, 10:50] = 1.0
    occluder = np.zeros_like(mask)
    occluder[0:25, 5:55] = 1.0  # the hair over the forehead and above it
    fringe = mask.copy()
    fringe[10:25] = 0.0
    without = outline_distance(fringe[None], 60, 60)[0]
    assert without[12, 30] == pytest.approx(13.0)  # the covered forehead lies outside the face alone
    joined = outline_distance(fringe[None], 60, 60, occluder[None])[0]
    assert (joined[0:50, 10:50] == 0).all() and joined[42, 56] == pytest.approx(7.0)
    # the occluder alone is no face: a view whose face mask is empty gives no evidence however much hair it has
    assert not outline_distance(np.zeros((1, 60, 60), np.float32), 60, 60, occluder[None]).any()


def test_a_hole_joined_to_the_background_by_a_thin_gap_is_still_inside():
    """Glasses: the parser leaves out the lenses and the arms, which join the eye to the background."""
    mask = np.zeros((120, 120), np.float32)
    mask[20:100, 20:100] = 1.0
    mask[45:60, 35:55] = 0.0  # a lens
    mask[50:54, 0:35] = 0.0  # its arm, 4 px wide, out to the background
    d = outline_distance(mask[None], 120, 120)[0]
    assert (d[45:60, 35:55] == 0).all() and (d[50:54, 20:35] == 0).all()
    assert d[60, 5] == pytest.approx(15.0)  # the outline itself stays where it was
    # a wide gap is the face's own outline: a notch cut 40 px wide stays outside
    notch = mask.copy()
    notch[20:70, 40:80] = 0.0
    assert outline_distance(notch[None], 120, 120)[0][30, 60] == pytest.approx(20.0, abs=0.5)


def test_the_distances_are_exact_and_do_not_depend_on_opencvs_threads():
    """OpenCV's exact transform rounds differently with its thread count (by about 1e-5 px on an
    ellipse); the solve must not: the outline and the holes' distances are the same bits on 1 and 4
    threads, and each distance is the square root of an integer, as between pixel centres."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    from vggtface.plugins.solve.eye_holes import hole_distance

    yy, xx = np.mgrid[:300, :300]
    ellipse = ((yy - 150) / 110.0) ** 2 + ((xx - 150) / 80.0) ** 2 <= 1
    face = ellipse.astype(np.float32)
    face[120:135, 110:140] = 0.0  # an eye
    threads = cv2.getNumThreads()
    try:
        runs = []
        for n in (1, 4):
            cv2.setNumThreads(n)
            runs.append((outline_distance(face[None], 300, 300)[0], hole_distance(face[None], 300, 300)[0][0]))
    finally:
        cv2.setNumThreads(threads)
    (outline_1, holes_1), (outline_4, holes_4) = runs
    assert np.array_equal(outline_1, outline_4) and np.array_equal(holes_1, holes_4)
    box = (slice(40 - BOX_MARGIN, 261 + BOX_MARGIN), slice(70 - BOX_MARGIN, 231 + BOX_MARGIN))  # exact there
    exact = distance_transform_edt(~ellipse)
    assert np.abs(outline_1 - exact)[box].max() < 1e-4  # convex: the closing adds nothing
    assert np.array_equal(pixel_distance((~ellipse).astype(np.uint8))[box], outline_1[box])
    squared = outline_1[box].astype(np.float64) ** 2
    assert np.abs(squared - np.rint(squared)).max() < 1e-3


def test_the_outline_distance_is_exact_near_the_face_and_an_upper_bound_beyond():
    """The transform covers the face's box and ``BOX_MARGIN`` px around it; beyond, the distance goes
    on from the box's nearest pixel: never below the exact distance, equal on the box, and rising by
    1 px per px straight out from a side of the box."""
    from scipy.ndimage import distance_transform_edt

    yy, xx = np.mgrid[:400, :300]
    disc = np.hypot(yy - 150.0, xx - 120.0) <= 40.0  # its box: rows 110-190, columns 80-160
    d = outline_distance(disc.astype(np.float32)[None], 400, 300)[0]
    exact = distance_transform_edt(~disc)
    near = np.zeros_like(disc)
    near[110 - BOX_MARGIN : 191 + BOX_MARGIN, 80 - BOX_MARGIN : 161 + BOX_MARGIN] = True
    assert np.abs(d - exact)[near].max() < 1e-4
    assert (d >= exact - 1e-4).all() and (d[~near] > exact[~near] + 0.5).any()
    row = 150  # straight right of the box: the box's edge value plus the way out
    edge = 160 + BOX_MARGIN
    np.testing.assert_allclose(d[row, edge + 1 :], d[row, edge] + np.arange(1, 300 - edge), atol=1e-4)
    corner = (110 - BOX_MARGIN - 30, 80 - BOX_MARGIN - 40)  # above left: along the diagonal from the corner
    assert d[corner] == pytest.approx(d[110 - BOX_MARGIN, 80 - BOX_MARGIN] + 50.0, abs=1e-3)


def test_the_octagon_closes_as_the_disc_does_within_a_pixel():
    """The closing stands in for a disc's: gaps narrower than its diameter close along the axes and the
    diagonals, wider ones stay open, and on a face with notches of several widths the outline distances
    of the two closings differ by at most 1 px."""
    import cv2

    r = 12
    sums = np.add.outer(np.arange(160), np.arange(160))  # x + y
    for gap, sealed in ((21, True), (28, False)):
        across = np.zeros((160, 160), np.uint8)  # two slabs, the gap between them along x
        across[40:120, 30:70] = across[40:120, 70 + gap : 150] = 1
        diagonal = np.zeros((160, 160), np.uint8)  # two slabs, the gap between them along x = y
        diagonal[(sums > 60) & (sums < 150)] = 1
        diagonal[(sums > 150 + gap * np.sqrt(2.0)) & (sums < 260)] = 1
        mid = int(round((150 + gap / np.sqrt(2.0)) / 2))
        assert bool(close_octagon(across, r)[80, 70 + gap // 2]) == sealed
        assert bool(close_octagon(diagonal, r)[mid, mid]) == sealed
    face = np.zeros((200, 200), np.uint8)
    face[30:170, 30:170] = 1
    for x0, width in ((40, 6), (70, 14), (100, 34), (150, 8)):
        face[30:80, x0 : x0 + width] = 0  # notches from the top, sealed below 24 px
    face[100:110, 20:60] = 0  # a slit from the side
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    by_disc = cv2.morphologyEx(np.pad(face, r + 1), cv2.MORPH_CLOSE, disc)[r + 1 : -r - 1, r + 1 : -r - 1]
    by_octagon = close_octagon(face, r)
    assert (by_octagon >= face).all() and by_octagon[50, 43] and by_octagon[105, 40] and not by_octagon[50, 117]
    d_disc = cv2.distanceTransform(1 - by_disc, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_octagon = cv2.distanceTransform(1 - by_octagon, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert (by_octagon != by_disc).any() and np.abs(d_disc - d_octagon).max() <= 1.0


def ramp_views(views: int = 3):
    """Cameras at the origin looking down +z, 100 px focal, and outline distances max(0, x - 50) px."""
    ext = np.zeros((views, 3, 4))
    ext[:, :, :3] = np.eye(3)
    ext[:, 2, 3] = 0.0
    k = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
    intr = np.repeat(k[None], views, 0)
    xs = np.arange(100) + 0.5
    dist = np.repeat(np.maximum(0.0, xs - 50.0)[None, None].repeat(100, 1), views, 0).astype(np.float32)
    return ext, intr, dist


def test_the_silhouette_terms_gradient_is_its_cost_derivative():
    ext, intr, dist = ramp_views(3)
    ext[1, 0, 3] = 0.05  # the views differ, so that each vertex's worst one is a single view
    ext[2, 0, 3] = -0.05
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(0.12, 0.3, 20), rng.uniform(-0.2, 0.2, 20), rng.uniform(1.0, 1.5, 20)])
    cost, blocks, grad, counted = silhouette_term(pts, ext, intr, dist, margin=2.0, weight=3.0)
    assert counted == 2 * 20  # every vertex lies outside in all three views; its worst is left out
    eps = 1e-6
    numeric = np.zeros_like(pts)
    for j in range(len(pts)):
        for a in range(3):
            q = pts.copy()
            q[j, a] += eps
            numeric[j, a] = (silhouette_term(q, ext, intr, dist, 2.0, 3.0, jacobians=False)[0] - cost) / eps
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-6)
    # the Gauss-Newton blocks are w J^T J of the excesses' rows
    assert np.all(np.linalg.eigvalsh(blocks) >= -1e-9)


def test_a_vertex_outside_in_one_view_only_costs_nothing_and_in_two_the_lesser():
    ext, intr, dist = ramp_views(2)
    ext[1, 0, 3] = -0.1  # view 1 sees the point 10 px further to the left
    # x = 0.3 at depth 1: px 80 in view 0 (30 px outside), 70 in view 1 (20 px outside)
    pts = np.array([[0.3, 0.0, 1.0], [0.12, 0.0, 1.0]])  # the second: 12 px out in view 0, 2 in view 1
    cost, _, _, counted = silhouette_term(pts, ext, intr, dist, margin=0.0, weight=1.0, jacobians=False)
    assert counted == 2
    assert cost == pytest.approx(0.5 * (20.0**2 + 2.0**2), rel=1e-6)
    cost_margin, _, _, counted_margin = silhouette_term(pts, ext, intr, dist, margin=5.0, weight=1.0, jacobians=False)
    assert counted_margin == 1 and cost_margin == pytest.approx(0.5 * 15.0**2, rel=1e-6)
    behind = pts * np.array([1.0, 1.0, -1.0])  # behind the cameras: no projection, no cost
    assert silhouette_term(behind, ext, intr, dist, 0.0, 1.0, jacobians=False)[0] == 0.0


def test_vertices_far_outside_in_all_views_but_their_worst_and_their_neighbours_are_taken_for_covered(monkeypatch):
    import vggtface.plugins.solve.silhouette as silhouette

    assert (REACH, silhouette.RINGS) == (20.0, 6)
    ext, intr, dist = ramp_views(2)
    ext[1, 0, 3] = -0.12
    # a strip of two rows of 10 vertices 5 px apart; beyond the 5 px margin in view 1 (view 0, 12 px further
    # out, is each vertex's worst), column k lies 5 k - 17 px out: 23 and 28 px for the last two columns
    k = np.arange(10)
    pts = np.concatenate([np.column_stack([0.05 * k, np.full(10, y), np.ones(10)]) for y in (0.0, 0.01)])
    faces = np.array([f for c in range(9) for f in ([c, c + 1, 10 + c], [c + 1, 11 + c, 10 + c])])
    monkeypatch.setattr(silhouette, "RINGS", 1)
    far = far_outside(pts, ext, intr, dist, 5.0, faces)
    np.testing.assert_array_equal(far, np.tile(k >= 7, 2))  # the columns beyond 20 px, and one ring more
    cost, _, grad, counted = silhouette_term(pts, ext, intr, dist, 5.0, 1.0, held=~far)
    assert counted == 2 * 3 and cost == pytest.approx(2 * 0.5 * (3.0**2 + 8.0**2 + 13.0**2), rel=1e-6)
    assert not grad[far].any() and grad[~far].any()
    # the four vertices beyond the reach are a fifth of the strip: below a patch of a quarter, the solve's own error
    assert silhouette.PATCH == 0.01
    monkeypatch.setattr(silhouette, "PATCH", 0.25)
    assert not far_outside(pts, ext, intr, dist, 5.0, faces).any()
    monkeypatch.setattr(silhouette, "PATCH", 0.2)
    assert far_outside(pts, ext, intr, dist, 5.0, faces).sum() == 6
    # the strip 10 px further in (its outermost column 18 px out): nothing taken for covered, however wide the rings
    monkeypatch.setattr(silhouette, "RINGS", 50)
    assert not far_outside(pts - [0.1, 0.0, 0.0], ext, intr, dist, 5.0, faces).any()


def boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Vertices on an edge that only one face has."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    return np.unique(uniq[count == 1])


@pytest.fixture(scope="module")
def leaning_rim():
    """A mesh whose rim no track reaches, pushed 4 % outward from the face's centre (like a UV error every
    view shares, which the Laplacian's target keeps), and each view's true coverage as its face mask."""
    case = solve_case(views=6, rows=24, cols=20, noise_px=0.3, seed=3, size=256)
    p = case.problem
    w, h = p.image_size
    cams = [to_camera(case.true_points, e) for e in case.true_extrinsic]
    masks = np.stack([rasterize(c, p.faces, k, h, w).depth > 0 for c, k in zip(cams, case.true_intrinsic)])
    masks = masks.astype(np.float32)
    rim = boundary_vertices(p.faces)
    centre = case.true_points.mean(0)
    leaning = case.true_points.copy()
    leaning[rim] = centre + 1.04 * (case.true_points[rim] - centre)
    visible = p.visible.copy()
    visible[:, rim] = False
    return case, p.with_(mask=masks, visible=visible), rim, leaning


def refine_from(case, problem, rim, start, silhouette: float):
    lap = laplacian_matrix(problem.faces, problem.num_points)
    target = lap @ start  # the prior holds the leaning rim, as a shared UV error's tracks would
    outline = outline_distance(problem.mask, problem.image_size[1], problem.image_size[0])
    return refine_points(
        start,
        case.true_extrinsic,
        case.true_intrinsic,
        problem.tracks,
        problem.visible,
        problem.faces,
        problem.template,
        problem.image_size,
        lap,
        target,
        1e4,
        "cauchy",
        2.0,
        RefineSettings(silhouette=silhouette, silhouette_margin=1.0, iterations=8),
        None,
        outline,
    )


def test_the_silhouette_term_pulls_a_rim_no_track_reaches_back_inside_the_masks(leaning_rim):
    case, problem, rim, leaning = leaning_rim
    outline = outline_distance(problem.mask, problem.image_size[1], problem.image_size[0])
    assert silhouette_term(leaning, case.true_extrinsic, case.true_intrinsic, outline, 1.0, 1.0)[3] > 100
    off, report_off = refine_from(case, problem, rim, leaning, 0.0)
    on, report_on = refine_from(case, problem, rim, leaning, 10.0)
    err_before = np.linalg.norm(leaning[rim] - case.true_points[rim], axis=1).mean()
    err_off = np.linalg.norm(off[rim] - case.true_points[rim], axis=1).mean()
    err_on = np.linalg.norm(on[rim] - case.true_points[rim], axis=1).mean()
    assert err_off > 0.8 * err_before  # without it, nothing moves the rim
    assert err_on < 0.5 * err_off
    outside = report_on["silhouette_pairs_outside"]
    assert outside["after"] < 0.5 * outside["before"]
    assert report_on["costs_final"]["silhouette"] < report_on["costs_initial"]["silhouette"]
    assert report_off["silhouette"] == 0.0 and "silhouette" not in report_off["costs_final"]


def test_the_plugin_reads_the_uv_stages_masks_and_goes_without_them(leaning_rim):
    _case, problem, _rim, _leaning = leaning_rim
    read = from_inputs(inputs_from_problem(problem))
    np.testing.assert_array_equal(read.mask, problem.mask)
    assert from_inputs(inputs_from_problem(problem.with_(mask=None))).mask is None
    with_masks = ceres_topba(problem, CeresTopBAParams(min_inliers=50))
    without = ceres_topba(problem.with_(mask=None), CeresTopBAParams(min_inliers=50))
    assert with_masks.report["refine"]["silhouette"] == 10.0
    assert without.report["refine"]["silhouette"] == 0.0
    assert "no face masks" in without.report["refine"]["note"] and "no face masks" not in with_masks.report[
        "refine"
    ].get("note", "")
    assert not with_masks.report.get("warnings")
    # masks that are ellipses around the face (uv.mask=ellipse) are no outline: the term stays out, and says so
    ellipses = problem.with_(mask_method="ellipse")
    assert from_inputs(inputs_from_problem(ellipses)).mask_method == "ellipse"
    rough = ceres_topba(ellipses, CeresTopBAParams(min_inliers=50))
    assert rough.report["refine"]["silhouette"] == 0.0 and "uv.mask=ellipse" in rough.report["refine"]["note"]
    assert "no face masks" not in rough.report["refine"]["note"]
    np.testing.assert_allclose(rough.points, without.points)
    # with the surface term off, a run without masks says only what it lacks
    bare = ceres_topba(problem.with_(mask=None), CeresTopBAParams(min_inliers=50, surface=0.0, unfold=False))
    assert bare.report["refine"]["note"] == (
        "no face masks from the uv stage: the silhouette term and the eye holes were left out"
    )
    alone = ceres_topba(
        problem.with_(mask=None), CeresTopBAParams(min_inliers=50, surface=0.0, unfold=False, eye_holes=False)
    )
    assert alone.report["refine"]["note"] == "no face masks from the uv stage: the silhouette term was left out"


@pytest.fixture(scope="module")
def fringe():
    """The true mesh as the start, its top quarter (in every view's image) hidden under a fringe: no track
    reaches it and the face masks stop below it; the occluder masks cover it."""
    case = solve_case(views=6, rows=24, cols=20, noise_px=0.3, seed=3, size=256)
    p = case.problem
    w, h = p.image_size
    cams = [to_camera(case.true_points, e) for e in case.true_extrinsic]
    pixels = np.stack([c[:, :2] / c[:, 2:] @ k[:2, :2].T + k[:2, 2] for c, k in zip(cams, case.true_intrinsic)])
    covered = [rasterize(c, p.faces, k, h, w) for c, k in zip(cams, case.true_intrinsic)]
    masks, occluders, hidden = [], [], np.zeros(p.num_points, bool)
    for i, r in enumerate(covered):
        face = r.depth > 0
        rows = np.nonzero(face.any(1))[0]
        cut = rows[0] + 0.3 * (rows[-1] - rows[0])  # image row above which the hair covers the face
        hair = np.zeros_like(face)
        hair[: int(cut)] = True
        masks.append(face & ~hair)
        occluders.append(hair)
        hidden |= pixels[i, :, 1] < cut
    visible = p.visible & ~hidden[None]
    problem = p.with_(mask=np.stack(masks).astype(np.float32), visible=visible)
    return case, problem, np.stack(occluders).astype(np.float32), np.nonzero(hidden)[0]


def test_a_forehead_under_a_fringe_stays_where_it_is(fringe, monkeypatch):
    """With the occluder masks nothing pulls it; with the face masks alone, it is taken for covered."""
    import vggtface.plugins.solve.silhouette as silhouette

    case, problem, occluder, hidden = fringe
    assert len(hidden) > 50
    lap = laplacian_matrix(problem.faces, problem.num_points)

    def refined(occ):
        outline = outline_distance(problem.mask, problem.image_size[1], problem.image_size[0], occ)
        out, report = refine_points(
            case.true_points, case.true_extrinsic, case.true_intrinsic, problem.tracks, problem.visible,
            problem.faces, problem.template, problem.image_size, lap, lap @ case.true_points, 1e4, "cauchy", 2.0,
            RefineSettings(silhouette=10.0, silhouette_margin=1.0, iterations=8), None, outline,
        )
        return np.linalg.norm(out[hidden] - case.true_points[hidden], axis=1).mean(), report

    scale = np.linalg.norm(np.ptp(case.true_points, axis=0))
    kept, report_kept = refined(occluder)
    assert report_kept["silhouette_pairs_outside"]["before"] == 0 and report_kept["silhouette_vertices_covered"] == 0
    assert kept < 0.005 * scale
    covered, report_covered = refined(None)  # the face masks alone: the forehead lies far outside them
    assert report_covered["silhouette_vertices_covered"] >= len(hidden)
    assert covered < 0.005 * scale
    # the plugin says what it took for covered without it
    with_occluder = ceres_topba(problem.with_(occluder=occluder), CeresTopBAParams(min_inliers=50))
    face_only = ceres_topba(problem, CeresTopBAParams(min_inliers=50))
    assert "taken for covered" not in with_occluder.report["refine"].get("note", "")
    n_covered = face_only.report["refine"]["silhouette_vertices_covered"]
    assert n_covered > 50 and f"; {n_covered} vertices lie far outside" in face_only.report["refine"]["note"]
    monkeypatch.setattr(silhouette, "REACH", np.inf)  # without that: pulled down onto the skin
    pulled, report_pulled = refined(None)
    assert report_pulled["silhouette_pairs_outside"]["before"] > 100
    assert report_pulled["silhouette_vertices_covered"] == 0
    assert pulled > 0.05 * scale and pulled > 10 * max(kept, covered)
    # the plugin reads the occluder from the uv stage
    read = from_inputs(inputs_from_problem(problem.with_(occluder=occluder)))
    np.testing.assert_array_equal(read.occluder, occluder)
    assert from_inputs(inputs_from_problem(problem)).occluder is None


def test_the_solves_outline_is_the_masks_own_computed_once_and_leaves_opencv_as_it_was(leaning_rim, monkeypatch):
    """The solve's mask evidence (rounds._mask_work): the outline distance of the masks, computed at the first call
    with OpenCV on one thread and the same array at the next (the guard's second solve), None where no term is
    taken, and OpenCV's thread count restored afterwards."""
    import cv2

    from vggtface.plugins.solve import rounds
    from vggtface.plugins.solve.rounds import _mask_work

    _case, problem, _rim, _leaning = leaning_rim
    settings = RefineSettings(silhouette=10.0)
    before = cv2.getNumThreads()
    seen_threads = []
    outline = rounds.outline_distance

    def recorded(*args):
        seen_threads.append(cv2.getNumThreads())
        return outline(*args)

    monkeypatch.setattr(rounds, "outline_distance", recorded)
    cv2.setNumThreads(2)
    try:
        work = _mask_work(problem, settings)
        got = work().outline
        assert work().outline is got and work().holes is None  # once; the eye holes are not asked for
        assert seen_threads == [1] and cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
    expected = outline_distance(problem.mask, problem.image_size[1], problem.image_size[0])
    assert got.dtype == np.float32 and got.shape == expected.shape and expected.max() > 10.0
    np.testing.assert_array_equal(got, expected)
    assert _mask_work(problem, RefineSettings(silhouette=0.0)) is None
    assert _mask_work(problem.with_(mask=None), settings) is None
    assert _mask_work(problem.with_(mask_method="ellipse"), settings) is None
    assert _mask_work(problem, None) is None
