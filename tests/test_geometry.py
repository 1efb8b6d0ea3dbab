"""Camera conventions: +0.5 pixel centres, OpenCV camera-from-world, Umeyama alignment."""

import numpy as np

from vggtface.geometry import (
    camera_centers,
    fill_from_template,
    half_edges,
    k_ring,
    look_at,
    pixel_centers,
    project,
    project_views,
    reprojection_errors,
    rotation_to_quaternion_xyzw,
    squared_reprojection_errors,
    umeyama,
    unproject_depth,
    vertex_normals,
)

K = np.array([[600.0, 0, 259.0], [0, 600.0, 259.0], [0, 0, 1]])


def test_pixel_centres_are_at_half_integers():
    c = pixel_centers(2, 3)
    assert c.shape == (2, 3, 2)
    np.testing.assert_array_equal(c[0, 0], [0.5, 0.5])
    np.testing.assert_array_equal(c[1, 2], [2.5, 1.5])


def test_principal_point_pixel_sees_the_optical_axis():
    e = np.eye(3, 4)
    depth = np.full((518, 518), 2.0)
    pts = unproject_depth(depth, K, e)
    # pixel (258, 258) has its centre at 258.5, half a pixel before cx = 259
    np.testing.assert_allclose(pts[258, 258], [-0.5 * 2 / 600, -0.5 * 2 / 600, 2.0], atol=1e-6)


def test_unproject_then_project_round_trips_pixel_centres():
    e = look_at(np.array([0.3, -0.1, -0.7]), np.zeros(3))
    depth = np.random.default_rng(0).uniform(0.5, 0.9, (20, 30))
    k = np.array([[50.0, 0, 15.0], [0, 50.0, 10.0], [0, 0, 1]])
    pts = unproject_depth(depth, k, e)
    px, z = project(pts.astype(np.float64), k, e)
    np.testing.assert_allclose(px, pixel_centers(20, 30), atol=1e-4)
    np.testing.assert_allclose(z, depth, rtol=1e-5)


def test_look_at_is_opencv_camera_from_world():
    e = look_at(np.array([0.0, 0.0, -1.0]), np.zeros(3))
    np.testing.assert_allclose(e, np.hstack([np.eye(3), [[0], [0], [1]]]), atol=1e-12)
    e = look_at(np.array([1.0, 0.0, 0.0]), np.zeros(3))
    np.testing.assert_allclose(camera_centers(e[None])[0], [1, 0, 0], atol=1e-12)
    _, z = project(np.zeros((1, 3)), K, e)
    assert z[0] > 0


def test_project_views_matches_single_view_projection():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(10, 3)) * 0.05
    es = np.stack([look_at(np.array([np.sin(a), 0, -np.cos(a)]) * 0.7, np.zeros(3)) for a in (0.0, 0.5, -0.8)])
    ks = np.stack([K] * 3)
    px, z = project_views(pts, ks, es)
    for i in range(3):
        p1, z1 = project(pts, ks[i], es[i])
        np.testing.assert_allclose(px[i], p1)
        np.testing.assert_allclose(z[i], z1)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(50, 3))
    a = rng.normal(size=(3, 3))
    r, _ = np.linalg.qr(a)
    if np.linalg.det(r) < 0:
        r[:, 0] *= -1
    y = 2.5 * x @ r.T + np.array([1.0, -2.0, 0.5])
    s, r2, t = umeyama(x, y)
    np.testing.assert_allclose([s], [2.5])
    np.testing.assert_allclose(r2, r, atol=1e-10)
    np.testing.assert_allclose(t, [1.0, -2.0, 0.5], atol=1e-10)


def test_fill_from_template_places_unknown_rows_exactly_under_a_similarity():
    rng = np.random.default_rng(3)
    template = rng.normal(size=(40, 3))
    truth = 0.1 * template + np.array([0, 0, 0.6])
    known = np.ones(40, bool)
    known[:7] = False
    start = truth.copy()
    start[~known] = 0.0
    filled = fill_from_template(start, known, template)
    np.testing.assert_allclose(filled, truth, atol=1e-12)


def test_quaternion_is_xyzw():
    a = 0.3
    r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_to_quaternion_xyzw(r), [0, 0, np.sin(a / 2), np.cos(a / 2)], atol=1e-12)


def test_rotation_from_vector_is_rodrigues_batched_and_exact_at_zero():
    from vggtface.geometry import rotation_from_vector, skew

    rng = np.random.default_rng(5)
    w = rng.normal(size=(20, 3))
    r = rotation_from_vector(w)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    # the axis is fixed, the angle is |w|
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, w), w, atol=1e-12)
    cos = (np.trace(r, axis1=1, axis2=2) - 1) / 2
    np.testing.assert_allclose(
        np.arccos(np.clip(cos, -1, 1)),
        np.minimum(np.linalg.norm(w, axis=1), 2 * np.pi - np.linalg.norm(w, axis=1)) % (2 * np.pi),
        atol=1e-9,
    )
    # a quarter turn about z
    np.testing.assert_allclose(rotation_from_vector([0, 0, np.pi / 2]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_array_equal(rotation_from_vector(np.zeros(3)), np.eye(3))
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)


def _skewed_views(rng, v: int, h: int, w: int):
    """Intrinsics with skew and an off-centre principal point, random look-at poses, depths 1-3."""
    k = np.tile(np.array([[90.0, 4.0, w / 2 - 0.1], [0.0, 80.0, h / 2 + 0.1], [0.0, 0.0, 1.0]]), (v, 1, 1))
    ext = np.stack([look_at(rng.normal(size=3) * 2, np.zeros(3)) for _ in range(v)])
    depth = rng.uniform(1.0, 3.0, size=(v, h, w)).astype(np.float32)
    return k, ext, depth


def test_unproject_depths_with_skew_projects_back_to_the_pixel_centres():
    from vggtface.geometry import project_views, unproject_depths

    rng = np.random.default_rng(8)
    v, h, w = 3, 5, 7
    k, ext, depth = _skewed_views(rng, v, h, w)
    pts = unproject_depths(depth, k, ext)
    assert pts.dtype == np.float32 and pts.shape == (v, h, w, 3)
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    for i in range(v):
        px, z = project_views(pts[i].reshape(-1, 3), k[i : i + 1], ext[i : i + 1])
        np.testing.assert_allclose(px[0], np.stack([cols, rows], -1).reshape(-1, 2), atol=2e-4)
        np.testing.assert_allclose(z[0], depth[i].reshape(-1), rtol=1e-6)


def test_depth_point_map_gives_the_unprojected_maps_bits_at_any_pixels():
    from vggtface.geometry import DepthPointMap, unproject_depths

    rng = np.random.default_rng(9)
    v, h, w = 3, 11, 13
    k, ext, depth = _skewed_views(rng, v, h, w)
    full = unproject_depths(depth, k, ext)
    lazy = DepthPointMap(depth, k, ext)
    assert lazy.shape == full.shape
    for i in range(v):
        flat = rng.integers(0, h * w, size=(40, 5))
        got = lazy.at(i, flat)
        assert got.dtype == np.float32 and got.shape == (40, 5, 3)
        # bit-identical: the store checks a recomputed point map by its checksum
        np.testing.assert_array_equal(got, full[i].reshape(-1, 3)[flat])


def test_reprojection_errors_are_pixel_distances_and_infinite_behind_the_camera():
    ext = np.stack([np.eye(3, 4), np.eye(3, 4)])
    ext[1, 2, 3] = -3.0  # view 1 sits in front of the points: they are behind it
    intr = np.stack([K, K])
    points = np.array([[0.0, 0.0, 2.0], [0.1, -0.2, 1.0]])
    px, _ = project_views(points, intr, ext)
    tracks = px + np.array([3.0, 4.0])
    err = reprojection_errors(points, intr, ext, tracks)
    np.testing.assert_allclose(err[0], [5.0, 5.0])
    assert np.isinf(err[1]).all()
    np.testing.assert_allclose(squared_reprojection_errors(points, intr, ext, tracks)[0], [25.0, 25.0])


def test_vertex_normals_weight_the_faces_by_area_and_follow_the_winding():
    # a fold along the y axis: a large face in z = 0 (normal +z) and a small one in x = 0 (normal +x)
    v = np.array([[0.0, 0, 0], [0, 1, 0], [2, 0, 0], [0, 0, 0.5]])
    f = np.array([[0, 2, 1], [0, 1, 3]])
    n = vertex_normals(v, f)
    big, small = np.array([0, 0, 2.0 * 1 / 2]), np.array([0.5 * 1 / 2, 0, 0])  # area vectors
    expect = (big + small) / np.linalg.norm(big + small)
    np.testing.assert_allclose(n[0], expect)
    np.testing.assert_allclose(n[2], [0, 0, 1])
    np.testing.assert_allclose(n[3], [1, 0, 0])
    np.testing.assert_allclose(vertex_normals(v, f[:, ::-1])[2], [0, 0, -1])


def test_half_edges_go_round_each_face_and_k_rings_grow_along_them():
    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 1, 4]], dtype=np.int32)  # a strip of three triangles
    e = half_edges(faces)
    assert e.dtype == np.int64
    assert e.tolist() == [[0, 1], [2, 1], [3, 1], [1, 2], [1, 3], [1, 4], [2, 0], [3, 2], [4, 3]]
    assert k_ring(faces, [0], 0, 5).tolist() == [0]
    assert k_ring(faces, [0], 1, 5).tolist() == [0, 1, 2]
    assert k_ring(faces, [0], 2, 5).tolist() == [0, 1, 2, 3, 4]
