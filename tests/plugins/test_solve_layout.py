"""The layout along the surface, shrunk towards the template's where the shape and the eyes say it slid (layout.py)."""

from __future__ import annotations

import numpy as np
import pytest
from vggtface.plugins.solve.layout import KAPPA, MAX_SHRINK, eye_gain, shape_gain, shrink_layout, tangential_offsets

from vggtface.evaluation import similarity_align
from vggtface.geometry import vertex_normals


def cap(n: int = 41) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points [n*n,3] m, faces, (u, v) [n*n,2]): a patch of a sphere of radius 0.1 m, 0.1 m across, facing -z."""
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, n), np.linspace(-0.5, 0.5, n))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    x, y = 0.1 * uv[:, 0], 0.1 * uv[:, 1]
    points = np.stack([x, y, -np.sqrt(0.1**2 - x**2 - y**2)], 1)
    return points, faces, uv


def person_and_slid():
    """The template (the cap); a person: the cap moved smoothly across and along the surface, the tangential RMS
    about as large as the normal one; and the person's points slid along the surface by three times as much, as
    tracks that share the UV network's error in every view put them."""
    template, faces, uv = cap()
    normals = vertex_normals(template, faces)
    bump = np.cos(np.pi * uv[:, 0]) * np.cos(np.pi * uv[:, 1]) - 0.4
    along = np.stack([np.sin(np.pi * uv[:, 1]), 0 * bump, 0 * bump], 1)
    person = template + 0.003 * bump[:, None] * normals + 0.003 * along
    slide = 0.009 * np.stack([np.sin(2 * np.pi * uv[:, 1]), np.sin(2 * np.pi * uv[:, 0]), 0 * bump], 1)
    n = vertex_normals(person, faces)
    slide -= np.einsum("ij,ij->i", slide, n)[:, None] * n
    return template, person, person + slide, faces


def test_the_gains_are_the_shares_of_the_tangential_offset_that_slid():
    assert shape_gain(1.0, 4.0, kappa=1.5) == pytest.approx(1.0 - 2.25 / 4.0)
    assert shape_gain(1.0, 2.0) == 0.0  # T / N = 1.41 < KAPPA: the person's own shape
    assert shape_gain(float("nan"), 1.0) == 0.0 and shape_gain(1.0, float("inf")) == 0.0
    assert shape_gain(0.0, 0.0) == 0.0  # the points are the template
    slide, offset = np.array([[0.001, 0.0, 0.0], [0.0, 0.002, 0.0]]), np.array([[0.002, 0.0, 0.0], [0.0, 0.004, 0.0]])
    assert eye_gain(slide, offset) == pytest.approx(0.25)  # mean |s|^2 / mean |t|^2
    assert eye_gain(slide[:0], offset[:0]) == 0.0 and eye_gain(slide, 0 * offset) == 0.0
    assert eye_gain(10 * slide, offset) == 1.0


def test_the_offsets_split_across_and_along_the_surface():
    template, person, slid, faces = person_and_slid()
    seen = np.ones(len(template), bool)
    tangential, normal_ms, tangential_ms = tangential_offsets(slid, faces, template, seen)
    np.testing.assert_allclose(np.einsum("ij,ij->i", tangential, vertex_normals(slid, faces)), 0.0, atol=1e-15)
    assert tangential_ms == pytest.approx(np.mean(np.sum(tangential**2, axis=1)))
    assert np.sqrt(tangential_ms / normal_ms) > KAPPA > 1.0  # slid: more along the surface than the shape gives
    _, normal_ms, tangential_ms = tangential_offsets(person, faces, template, seen)
    assert np.sqrt(tangential_ms / normal_ms) < KAPPA


def test_a_person_stays_and_a_shared_slide_is_partly_taken_back_where_the_eyes_agree():
    template, person, slid, faces = person_and_slid()
    seen = np.ones(len(template), bool)
    kept, entry = shrink_layout(person, faces, template, seen, eyes=1.0)
    assert entry["gain"] == 0.0 and entry["ratio"] < KAPPA
    np.testing.assert_array_equal(kept, person)  # the tracks are right: nothing moves, whatever the eyes say
    moved, entry = shrink_layout(slid, faces, template, seen, eyes=1.0)
    assert entry["gain"] == MAX_SHRINK and entry["shape_gain"] > MAX_SHRINK and entry["ratio"] > KAPPA
    before, after = (np.linalg.norm(similarity_align(q, person) - person, axis=1).mean() for q in (slid, moved))
    assert after < 0.8 * before
    normals = vertex_normals(slid, faces)
    assert np.abs(np.einsum("ij,ij->i", moved - slid, normals)).max() < 1e-12  # along the surface only
    # the smaller of the two gains: the eyes say a tenth slid
    tenth, entry = shrink_layout(slid, faces, template, seen, eyes=0.1)
    assert entry["gain"] == pytest.approx(0.1)
    np.testing.assert_allclose(tenth - slid, 0.25 * (moved - slid), atol=1e-15)
    # no evidence at the eyes, or too few seen vertices: nothing moves
    same, entry = shrink_layout(slid, faces, template, seen, eyes=0.0)
    assert entry["gain"] == 0.0 and np.array_equal(same, slid)
    few = np.zeros(len(template), bool)
    few[:2] = True
    same, entry = shrink_layout(slid, faces, template, few, eyes=1.0)
    assert entry["gain"] == 0.0 and np.array_equal(same, slid)


def cap_problem(points: np.ndarray, template: np.ndarray, faces: np.ndarray):
    """The cap 0.5 m in front of three cameras, with exact tracks of ``points`` in every view (as tracks that
    share the UV network's error in every view alike), the solve's params without depth or masks."""
    from vggtface.plugins.solve.ceres_topba import CeresTopBAParams
    from vggtface.plugins.solve.problem import SolveProblem

    from vggtface.geometry import look_at, project_views

    size, f = 512, 1500.0
    intrinsic = np.tile(np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]]), (3, 1, 1))
    middle = np.array([0.0, 0.0, -0.085])  # the cameras 0.5 m from the cap's middle, looking at it
    yawed = (middle - 0.5 * np.array([np.sin(y), 0.0, np.cos(y)]) for y in (-0.3, 0, 0.3))
    extrinsic = np.stack([look_at(centre, middle) for centre in yawed])
    px, _ = project_views(points, intrinsic, extrinsic)
    problem = SolveProblem(
        tracks=px, visible=np.ones(px.shape[:2], bool), points=points, seen=np.ones(len(points), bool),
        extrinsic=extrinsic, intrinsic=intrinsic, faces=faces, template=template, image_size=(size, size),
    )  # fmt: skip
    return problem, CeresTopBAParams(min_inliers=10, surface=0.0, refine_focal=False, shared_intrinsics=False)


def test_without_the_eye_holes_the_solve_leaves_the_layout_alone():
    from vggtface.plugins.solve.ceres_topba import ceres_topba

    template, person, slid, faces = person_and_slid()
    problem, params = cap_problem(slid, template, faces)  # no masks: no eye holes
    assert params.layout
    on, off = ceres_topba(problem, params), ceres_topba(problem, params.model_copy(update={"layout": False}))
    layout = on.report["refine"]["layout"]
    assert layout["shape_gain"] > 0.0 and layout["eye_gain"] == 0.0 and layout["gain"] == 0.0
    assert "layout" not in off.report["refine"] and not on.report.get("warnings")
    np.testing.assert_array_equal(on.points, off.points)
