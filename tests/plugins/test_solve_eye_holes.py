"""The eye holes of the face masks slide the eye region along the surface onto them (eye_holes.py)."""

from __future__ import annotations

import numpy as np
import pytest
import vggtface.plugins.solve.eye_holes as eye_holes
from vggtface.plugins.solve.ceres_topba import CeresTopBAParams, PaperTopBAParams
from vggtface.plugins.solve.eye_holes import EyeHoles, eye_slide, hole_distance, uv_jacobian
from vggtface.plugins.solve.layout import MAX_SHRINK
from vggtface.plugins.solve.problem import from_inputs
from vggtface.plugins.solve.refine import RefineSettings
from vggtface.plugins.solve.rounds import NO_EYE_REGIONS, _eyes_left_out, _mask_work

from tests.doubles.solve_inputs import inputs_from_problem
from tests.helpers import solve_case
from vggtface.geometry import look_at, project_views, vertex_normals


def test_the_hole_distance_is_signed_and_ignores_the_background_the_border_reaches():
    mask = np.ones((64, 64), np.float32)
    mask[20:26, 30:40] = 0.0  # an eye: 6 rows x 10 columns enclosed by the face
    mask[:, :5] = 0.0  # background along the image border: no hole
    s, has = hole_distance(mask[None], 64, 64)
    s = s[0]
    assert has.tolist() == [True] and s.dtype == np.float32
    assert s[22, 34] == pytest.approx(-2.5)  # 3 px from the nearest face pixel, less half a pixel
    assert s[23, 45] == pytest.approx(5.5)  # 6 px right of the hole's last column
    assert s[23, 2] == eye_holes.FAR and s[60, 60] == eye_holes.FAR  # beyond reach of every hole
    # a view without a hole (the eyes closed, or a mask of ones) takes no part
    s, has = hole_distance(np.stack([np.ones((64, 64), np.float32), mask]), 64, 64)
    assert has.tolist() == [False, True] and (s[0] == eye_holes.FAR).all()
    # a hole that an occluder touches (a lens of glasses) is left out
    occluder = np.zeros_like(mask)
    occluder[18:20, 28:42] = 1.0
    s, has = hole_distance(mask[None], 64, 64, occluder[None])
    assert has.tolist() == [False]
    # a mask at another resolution is resampled first (half-pixel centres)
    s, has = hole_distance(mask[None, ::2, ::2], 64, 64)
    assert has.tolist() == [True] and s[0, 23, 34] < -1.0 and s[0, 23, 45] == pytest.approx(5.5, abs=1.0)


def test_the_uv_jacobian_of_a_linear_map_is_the_map():
    u, v = np.meshgrid(np.linspace(0.2, 0.8, 7), np.linspace(0.3, 0.7, 5))
    uvs = np.stack([u.ravel(), v.ravel()], 1)
    faces = grid_faces(5, 7)
    a = np.array([[0.2, 0.01], [-0.03, 0.15], [0.05, 0.02]])
    jac = uv_jacobian(uvs @ a.T + [1.0, 2.0, 3.0], faces, uvs)
    np.testing.assert_allclose(jac, np.broadcast_to(a, jac.shape), atol=1e-12)


def grid_faces(rows: int, cols: int) -> np.ndarray:
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])


@pytest.fixture(scope="module")
def slid_eye():
    """A flat face 15 cm across at 0.5 m in front of three cameras; its 'eye' a ring of vertices of radius 0.06
    in UV. The masks' holes are the true ring's projections; the points are the true ones slid along the
    surface by 0.008 UV (1.2 mm, 4-5 px), as tracks that share a UV error in every view put them."""
    n = 61
    u, v = np.meshgrid(np.linspace(0.2, 0.8, n), np.linspace(0.2, 0.8, n))
    uvs = np.stack([u.ravel(), v.ravel()], 1)
    faces = grid_faces(n, n)

    def surface(q):
        return np.stack([(q[:, 0] - 0.5) * 0.15, (q[:, 1] - 0.5) * 0.15, np.full(len(q), 0.5)], 1)

    true = surface(uvs)
    if vertex_normals(true, faces)[:, 2].mean() > 0:  # the face looks towards the cameras (-z)
        faces = faces[:, [0, 2, 1]]
    centre = np.array([0.55, 0.45])
    radius = np.linalg.norm(uvs - centre, axis=1)
    rims = np.flatnonzero(np.abs(radius - 0.06) < 0.006)
    size, f = 512, 1500.0
    intrinsic = np.tile(np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]]), (3, 1, 1))
    pivot = np.array([0.0, 0.0, 0.5])  # the cameras 0.5 m from the face's middle, looking at it
    yawed = (pivot - 0.5 * np.array([np.sin(y), 0.0, np.cos(y)]) for y in (-0.15, 0, 0.15))
    extrinsic = np.stack([look_at(centre, pivot) for centre in yawed])
    # the hole of each view: the pixels whose ray meets the surface within the true ring
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    masks = np.ones((3, size, size), np.float32)
    for i in range(3):
        rot, t = extrinsic[i, :, :3], extrinsic[i, :, 3]
        rays = np.stack([(xs - size / 2) / f, (ys - size / 2) / f, np.ones_like(xs)], -1) @ rot  # world directions
        origin = -rot.T @ t
        depth = (0.5 - origin[2]) / rays[..., 2]
        hit = origin + depth[..., None] * rays
        q = np.stack([hit[..., 0] / 0.15 + 0.5, hit[..., 1] / 0.15 + 0.5], -1)
        masks[i][np.linalg.norm(q - centre, axis=-1) < 0.06] = 0.0
    slid = surface(uvs + [0.008, -0.004])
    return true, slid, faces, uvs, rims, extrinsic, intrinsic, masks


def test_the_eye_rims_slide_back_onto_the_holes_and_the_far_face_stays(slid_eye):
    true, slid, faces, uvs, rims, extrinsic, intrinsic, masks = slid_eye
    distance, has = hole_distance(masks, 512, 512)
    visible = np.ones((3, len(true)), bool)
    out, report = eye_slide(slid, extrinsic, intrinsic, faces, visible, EyeHoles(distance, has, uvs, rims))
    before = np.linalg.norm(slid[rims] - true[rims], axis=1).mean()
    after = np.linalg.norm(out[rims] - true[rims], axis=1).mean()
    assert after < 0.25 * before
    assert report["pairs"] > 100 and report["views"] == 3 and report["moved"] > 0 and "note" not in report
    assert report["median_px_after"] < 0.5 * report["median_px_before"]  # the rim a band of +-2.7 px about the hole
    assert report["energy_after"] < report["energy_before"]
    np.testing.assert_allclose(out[:, 2], 0.5, atol=1e-9)  # along the surface: the plane stays the plane
    far = np.linalg.norm(uvs - [0.55, 0.45], axis=1) > 0.06 + 4 * eye_holes.REACH
    assert far.any() and np.abs(out[far] - slid[far]).max() < 1e-3 * np.abs(slid[far] - true[far]).max()
    # where the points are right, the holes leave them there
    kept, _ = eye_slide(true, extrinsic, intrinsic, faces, visible, EyeHoles(distance, has, uvs, rims))
    assert np.linalg.norm(kept[rims] - true[rims], axis=1).mean() < 0.1 * before


def test_the_eye_holes_leave_the_points_alone_where_their_evidence_is_missing_or_implausible(slid_eye, monkeypatch):
    true, slid, faces, uvs, rims, extrinsic, intrinsic, masks = slid_eye
    distance, has = hole_distance(masks, 512, 512)
    hidden = np.zeros((3, len(true)), bool)  # no view sees the rims
    out, report = eye_slide(slid, extrinsic, intrinsic, faces, hidden, EyeHoles(distance, has, uvs, rims))
    np.testing.assert_array_equal(out, slid)
    assert report["pairs"] == 0 and "fewer than" in report["note"] and "eye holes were left out" in report["note"]
    assert "failed" not in report  # no evidence is no failure: masks without eye holes are common
    monkeypatch.setattr(eye_holes, "MAX_SHIFT", 1e-4)  # a field larger than any misplacement of the eyes
    visible = np.ones((3, len(true)), bool)
    out, report = eye_slide(slid, extrinsic, intrinsic, faces, visible, EyeHoles(distance, has, uvs, rims))
    np.testing.assert_array_equal(out, slid)
    assert report["shift_max_uv"] > 1e-4 and "would move a vertex" in report["note"] and report["failed"]


def test_the_solve_takes_the_eye_regions_from_the_template_and_says_when_it_goes_without():
    case = solve_case(views=3, rows=12, cols=10, noise_px=0.3, seed=1, size=128)
    p = case.problem.with_(mask=np.ones((3, 128, 128), np.float32))
    rims = np.arange(5, 15)
    uvs = np.random.default_rng(0).random((p.num_points, 2))
    read = from_inputs(inputs_from_problem(p.with_(uvs=uvs, eye_rims=rims)))
    np.testing.assert_array_equal(np.sort(read.eye_rims), rims)
    assert read.uvs.shape == (p.num_points, 2)
    assert from_inputs(inputs_from_problem(p)).eye_rims is None
    on = RefineSettings(eye_holes=True)
    work = _mask_work(read, on)  # the holes are computed, the outline only when asked for
    holes = work().holes
    assert isinstance(holes, EyeHoles) and work().outline is None and not holes.has_hole.any()
    assert _eyes_left_out(read, on) == ""
    assert _mask_work(p, on) is None and _eyes_left_out(p, on) == NO_EYE_REGIONS  # no eye regions
    assert _mask_work(read.with_(mask=None), on) is None and _eyes_left_out(read.with_(mask=None), on) == ""
    assert _mask_work(read.with_(mask_method="ellipse"), on) is None  # the masks' own note says so
    assert _eyes_left_out(read.with_(mask_method="ellipse"), on) == ""
    assert _mask_work(read, RefineSettings()) is None
    assert CeresTopBAParams().eye_holes and not PaperTopBAParams().eye_holes


def slid_problem(slid_eye):
    """The slid rims' scene as a solve problem: exact tracks of the slid points (every view shares the slide,
    as the UV network's error), the masks' true holes; and the default solve's params without depth."""
    from vggtface.plugins.solve.problem import SolveProblem

    true, slid, faces, uvs, rims, extrinsic, intrinsic, masks = slid_eye
    px, _ = project_views(slid, intrinsic, extrinsic)
    problem = SolveProblem(
        tracks=px, visible=np.ones(px.shape[:2], bool), points=slid, seen=np.ones(len(slid), bool),
        extrinsic=extrinsic, intrinsic=intrinsic, faces=faces, template=true, image_size=(512, 512),
        mask=masks, uvs=uvs, eye_rims=rims,
    )  # fmt: skip
    return problem, CeresTopBAParams(min_inliers=10, surface=0.0, refine_focal=False, shared_intrinsics=False)


def test_the_default_solve_slides_the_eyes_after_its_guard_and_reports_it(slid_eye):
    """Through ceres-topba: the rims' tracks share the slide (every view alike), the masks' holes do not."""
    from vggtface.plugins.solve.ceres_topba import ceres_topba

    true, slid, faces, uvs, rims, extrinsic, intrinsic, masks = slid_eye
    problem, params = slid_problem(slid_eye)
    sol = ceres_topba(problem, params)
    eyes = sol.report["refine"]["eyes"]
    assert eyes["pairs"] > 100 and eyes["moved"] > 0 and not sol.report.get("warnings")
    layout = sol.report["refine"]["layout"]  # the slide is evidence for the layout's shrink (layout.py)
    assert layout["eye_gain"] > 0 and layout["gain"] == min(layout["shape_gain"], layout["eye_gain"], MAX_SHRINK)
    before = np.linalg.norm(slid[rims] - true[rims], axis=1).mean()
    assert np.linalg.norm(sol.points[rims] - true[rims], axis=1).mean() < 0.5 * before
    off = ceres_topba(problem, params.model_copy(update={"eye_holes": False}))
    assert "eyes" not in off.report["refine"]
    assert np.linalg.norm(off.points[rims] - true[rims], axis=1).mean() > 0.8 * before


def test_a_failed_eye_fit_warns_and_leaves_the_refined_points(slid_eye, monkeypatch):
    from vggtface.plugins.solve.ceres_topba import ceres_topba

    true, slid, faces, uvs, rims, extrinsic, intrinsic, masks = slid_eye
    problem, params = slid_problem(slid_eye)
    monkeypatch.setattr(eye_holes, "MAX_SHIFT", 1e-5)
    failed = ceres_topba(problem, params)
    warnings = failed.report.get("warnings", [])
    assert len(warnings) == 1 and "would move a vertex" in warnings[0] and "solve.eye_holes=false" in warnings[0]
    off = ceres_topba(problem, params.model_copy(update={"eye_holes": False}))
    np.testing.assert_allclose(failed.points, off.points, atol=1e-12)
    assert not off.report.get("warnings")
