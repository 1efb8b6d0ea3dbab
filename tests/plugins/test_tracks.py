"""tracks=knn-uv on maps with known answers."""

import numpy as np
import pytest

from vggtface.plugins.tracks.knn_uv import KnnUVParams, knn_uv_tracks, resample


def linear_uv(h, w):
    ys, xs = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    return np.stack([xs / w, ys / h], -1).astype(np.float32)


def test_k1_query_at_a_pixel_centre_gives_that_pixel_and_its_point():
    h, w = 12, 16
    uv = linear_uv(h, w)[None]
    mask = np.ones((1, h, w), np.float32)
    pts = np.random.default_rng(0).normal(size=(1, h, w, 3)).astype(np.float32)
    q = np.array([[3.5 / w, 5.5 / h], [10.5 / w, 0.5 / h]])
    out = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(k=1, candidate_k=0, percentile=100))
    np.testing.assert_allclose(out["tracks"][0], [[3.5, 5.5], [10.5, 0.5]], atol=1e-5)
    np.testing.assert_allclose(out["points"][0, 0], pts[0, 5, 3], atol=1e-6)
    np.testing.assert_allclose(out["points"][0, 1], pts[0, 0, 10], atol=1e-6)


def test_k4_query_between_four_centres_blends_to_the_midpoint():
    h, w = 10, 10
    uv = linear_uv(h, w)[None]
    mask = np.ones((1, h, w), np.float32)
    pts = np.zeros((1, h, w, 3), np.float32)
    pts[0, ..., 0] = np.arange(w)[None, :]
    q = np.array([[4.0 / w, 6.0 / h]])  # between centres 3.5/4.5 and 5.5/6.5
    out = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(k=4, candidate_k=0, percentile=100))
    np.testing.assert_allclose(out["tracks"][0, 0], [4.0, 6.0], atol=1e-5)
    np.testing.assert_allclose(out["points"][0, 0, 0], 3.5, atol=1e-5)


def _idw_blend(q, uv, values, count):
    """The inverse-UV-distance blend of the ``count`` nearest pixels' values, by brute force (the plugin's eps)."""
    d = np.linalg.norm(uv.reshape(-1, 2)[None].astype(np.float64) - q[:, None], axis=2)
    nearest = np.argsort(d, axis=1)[:, :count]
    wgt = 1.0 / (np.take_along_axis(d, nearest, 1) + KnnUVParams().eps)
    return np.einsum("nk,nkc->nc", wgt / wgt.sum(1, keepdims=True), values.reshape(-1, values.shape[-1])[nearest])


def test_the_candidate_blends_candidate_k_pixels_and_the_track_fits_k():
    assert KnnUVParams().candidate_k == 16 and KnnUVParams().k == 5
    h, w = 24, 24
    uv = linear_uv(h, w)[None]
    mask = np.ones((1, h, w), np.float32)
    pts = np.random.default_rng(5).normal(size=(1, h, w, 3)).astype(np.float32)
    q = np.random.default_rng(6).uniform(0.2, 0.8, size=(50, 2))
    wide = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100))
    same = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100, candidate_k=0))  # the reference: K for both
    np.testing.assert_allclose(wide["points"][0], _idw_blend(q, uv[0], pts[0], 16), atol=1e-5)
    np.testing.assert_allclose(same["points"][0], _idw_blend(q, uv[0], pts[0], 5), atol=1e-5)
    for name in ("tracks", "visible", "uv_distance"):  # the track, its visibility and distance use the K nearest only
        np.testing.assert_array_equal(wide[name], same[name])


def test_a_wider_candidate_averages_the_backbones_pixel_noise():
    h, w = 40, 40
    uv = linear_uv(h, w)[None]
    mask = np.ones((1, h, w), np.float32)
    ys, xs = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    plane = np.stack([xs, ys, 0.1 * xs + 0.05 * ys + 3.0], -1)[None]  # a tilted plane, in pixels along x, y
    noisy = (plane + np.random.default_rng(7).normal(0.0, 0.5, size=plane.shape)).astype(np.float32)
    q = np.random.default_rng(8).uniform(0.15, 0.85, size=(400, 2))
    truth = np.stack([q[:, 0] * w, q[:, 1] * h, 0.1 * q[:, 0] * w + 0.05 * q[:, 1] * h + 3.0], -1)

    def rms(params):
        out = knn_uv_tracks(q, uv, mask, noisy, params)
        return float(np.sqrt(np.mean((out["points"][0, :, 2] - truth[:, 2]) ** 2)))

    assert rms(KnnUVParams(percentile=100)) < 0.7 * rms(KnnUVParams(percentile=100, candidate_k=0))


def test_a_small_view_blends_the_pixels_it_has():
    h, w = 8, 8
    uv = linear_uv(h, w)[None]
    mask = np.zeros((1, h, w), np.float32)
    mask[0, 2:5, 2:5] = 1.0  # 9 face pixels: at least k = 5, fewer than candidate_k = 16
    pts = np.random.default_rng(9).normal(size=(1, h, w, 3)).astype(np.float32)
    q = np.array([[3.3 / w, 3.6 / h]])
    out = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100))
    face = mask[0].reshape(-1) > 0.5
    expected = _idw_blend(q, uv[0].reshape(-1, 2)[face], pts[0].reshape(-1, 3)[face], 9)
    np.testing.assert_allclose(out["points"][0], expected, atol=1e-5)
    assert np.isfinite(out["tracks"]).all()


@pytest.mark.parametrize("fit", ["idw", "affine"])
def test_mask_excludes_pixels_and_visibility_uses_the_percentile(fit):
    h, w = 20, 20
    uv = linear_uv(h, w)[None]
    mask = np.zeros((1, h, w), np.float32)
    mask[0, :, :10] = 0.9  # only the left half is face
    pts = np.zeros((1, h, w, 3), np.float32)
    rng = np.random.default_rng(1)
    q = rng.uniform(0.02, 0.98, size=(200, 2))
    out = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(k=5, percentile=40, fit=fit))
    if fit == "idw":
        assert np.all(out["tracks"][0, :, 0] < 10.0)  # a blend of masked pixels lands in the masked half
    else:  # the fit extrapolates for the far (invisible) vertices; the visible ones are where their UV is
        vis = out["visible"][0]
        np.testing.assert_allclose(out["tracks"][0][vis], q[vis] * [w, h], atol=0.02)
    d = out["uv_distance"][0]
    np.testing.assert_array_equal(out["visible"][0], d < np.percentile(d, 40))
    assert out["visible"][0].sum() == pytest.approx(0.4 * 200, abs=2)
    right = q[:, 0] > 0.6
    assert not out["visible"][0][right].any()  # far from any masked pixel in UV


def test_view_with_too_few_masked_pixels_sees_nothing():
    uv = linear_uv(8, 8)[None].repeat(2, 0)
    mask = np.ones((2, 8, 8), np.float32)
    mask[1] = 0.0
    mask[1, 3, 2:5] = 1.0  # 3 face pixels, fewer than k = 5
    q = np.random.default_rng(3).uniform(0.05, 0.95, size=(40, 2))
    out = knn_uv_tracks(q, uv, mask, np.zeros((2, 8, 8, 3), np.float32), KnnUVParams(k=5, percentile=100))
    assert out["visible"][0].sum() == 39  # the full view: all but the farthest (strictly below the maximum)
    assert not out["visible"][1].any()
    assert np.isfinite(out["uv_distance"]).all()
    assert np.all(out["uv_distance"][1] == np.finfo(np.float32).max)


def test_default_visibility_keeps_90_percent_of_a_view_within_the_absolute_gate():
    assert KnnUVParams().percentile == 90.0
    assert KnnUVParams().max_distance_factor == 5.0
    h, w = 32, 32
    uv = linear_uv(h, w)[None]
    mask = np.ones((1, h, w), np.float32)
    q = np.random.default_rng(4).uniform(0.02, 0.98, size=(500, 2))
    out = knn_uv_tracks(q, uv, mask, np.zeros((1, h, w, 3), np.float32))
    d = out["uv_distance"][0]
    # a view that sees the whole face: the gate drops nothing, the percentile 10 %
    np.testing.assert_array_equal(out["visible"][0], d < np.percentile(d, 90))
    assert out["visible"][0].sum() == 450  # distinct distances: exactly 90 % of 500
    reference = KnnUVParams(percentile=70, max_distance_factor=0)  # the official rule
    assert knn_uv_tracks(q, uv, mask, np.zeros((1, h, w, 3), np.float32), reference)["visible"].sum() == 350
    # a view that sees a third of the face: vertices far off its face pixels (here 5 x 0.04 UV) fail the gate, which
    # the percentile admits
    side = mask.copy()
    side[0, :, : w * 2 // 3] = 0.0
    out = knn_uv_tracks(q, uv, side, np.zeros((1, h, w, 3), np.float32))
    on_face = q[:, 0] > 2 / 3 + 1.5 / w
    off_face = q[:, 0] < 0.4
    assert out["visible"][0][on_face].mean() > 0.95
    assert not out["visible"][0][off_face].any()
    loose = knn_uv_tracks(q, uv, side, np.zeros((1, h, w, 3), np.float32), KnnUVParams(max_distance_factor=0))
    assert loose["visible"][0][off_face].sum() > 100


def test_plugin_refuses_uv_and_geometry_with_different_view_counts():
    from vggtface.plugin import UserError
    from vggtface.plugins.tracks.knn_uv import KnnUVTracks

    verts = np.zeros((4, 3), np.float32)
    inputs = {
        "template": {
            "vertices": verts,
            "faces": np.array([[0, 1, 2]], np.int32),
            "uvs": np.full((4, 2), 0.5, np.float32),
        },
        "geometry": {"points": np.zeros((4, 16, 16, 3), np.float32)},
        "uv": {"uv": linear_uv(16, 16)[None].repeat(3, 0), "mask": np.ones((3, 16, 16), np.float32)},
    }
    with pytest.raises(
        UserError,
        match="The uv artifact has 3 views but the geometry artifact has 4; re-run both stages on the same frames",
    ):
        KnnUVTracks().run(inputs, KnnUVParams())


def test_resample_512_to_518_keeps_a_linear_uv_map_in_the_interior():
    src = linear_uv(512, 512)[None]
    dst = resample(src, 518, 518)
    ref = linear_uv(518, 518)
    np.testing.assert_allclose(dst[0, 5:-5, 5:-5], ref[5:-5, 5:-5], atol=1e-5)


def test_masked_resampling_keeps_off_face_uv_out_of_silhouette_pixels():
    from vggtface.plugins.tracks.knn_uv import resample_masked_uv

    uv = np.zeros((1, 64, 64, 2), np.float32)
    uv[0, :, :32] = 0.25  # face: UV 0.25 everywhere
    uv[0, :, 32:] = 0.9  # off the face: garbage UV
    mask = np.zeros((1, 64, 64), np.float32)
    mask[0, :, :32] = 1.0
    plain = resample(uv, 70, 70)
    masked, m = resample_masked_uv(uv, mask, 70, 70)
    edge = (m[0] > 0.5) & (m[0] < 1.0)  # silhouette pixels kept by the 0.5 threshold
    assert edge.any()
    assert np.abs(plain[0][edge] - 0.25).max() > 0.02  # plain bilinear blends in the garbage (0.65 x the mask drop)
    np.testing.assert_allclose(masked[0][m[0] > 0.5], 0.25, atol=1e-6)


def test_max_distance_factor_drops_far_matches_that_the_percentile_keeps():
    h, w = 20, 20
    uv = linear_uv(h, w)[None]
    mask = np.zeros((1, h, w), np.float32)
    mask[0, :, :10] = 1.0
    pts = np.zeros((1, h, w, 3), np.float32)
    q = np.random.default_rng(2).uniform(0.02, 0.98, size=(300, 2))
    loose = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100))
    gated = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100, max_distance_factor=3))
    d = loose["uv_distance"][0]
    assert loose["visible"][0][q[:, 0] > 0.7].any()
    np.testing.assert_array_equal(gated["visible"][0], (d < 3 * np.percentile(d, 20)) & loose["visible"][0])
    assert not gated["visible"][0][q[:, 0] > 0.7].any()


def test_plugin_on_a_store_with_a_recomputed_point_map_unprojects_only_the_neighbours(tmp_path, monkeypatch):
    from tests.helpers import write_artifact
    from vggtface.artifacts import Workspace
    from vggtface.artifacts import DERIVED
    from vggtface.geometry import look_at, unproject_depths
    from vggtface.plugins.tracks.knn_uv import KnnUVTracks

    rng = np.random.default_rng(3)
    v, h, w = 2, 24, 24
    k = np.tile(np.array([[40.0, 0.0, 12.0], [0.0, 40.0, 12.0], [0.0, 0.0, 1.0]]), (v, 1, 1))
    ext = np.stack([look_at(np.array([0.3 * i, 0.1, 2.0]), np.zeros(3)) for i in range(v)]).astype(np.float32)
    depth = rng.uniform(1.8, 2.2, size=(v, h, w)).astype(np.float32)
    points = unproject_depths(depth, k, ext)
    ws = Workspace(tmp_path / "ws")
    geo = {
        "depth": depth,
        "depth_conf": np.ones_like(depth),
        "extrinsic": ext,
        "intrinsic": k.astype(np.float32),
        "points": points,
    }
    write_artifact(ws, "geometry", "g" * 16, geo)
    art = ws.current("geometry")
    assert art.recomputed("points")  # the store keeps only its checksum
    uvs = rng.uniform(0.1, 0.9, size=(30, 2)).astype(np.float32)
    inputs = {
        "template": {"vertices": np.zeros((30, 3), np.float32), "faces": np.array([[0, 1, 2]], np.int32), "uvs": uvs},
        "uv": {"uv": np.repeat(linear_uv(h, w)[None], v, 0), "mask": np.ones((v, h, w), np.float32)},
    }
    full = KnnUVTracks().run({**inputs, "geometry": geo}, KnnUVParams())
    sources = DERIVED["geometry"]["points"][0]
    monkeypatch.setitem(
        DERIVED["geometry"], "points", (sources, lambda *a: pytest.fail("the full point map was computed"))
    )
    lazy = KnnUVTracks().run({**inputs, "geometry": art}, KnnUVParams())
    for name, value in full.arrays.items():
        np.testing.assert_array_equal(lazy.arrays[name], value, err_msg=name)


def test_affine_fit_is_sub_pixel_where_the_blend_is_biased():
    """A smooth, curved UV map: the affine fit of the neighbours finds each query's pixel
    position to a few thousandths of a pixel; the blend is off by a tenth."""
    h, w = 40, 50
    ys, xs = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")

    def warp(x, y):
        return np.stack([x / w + 0.05 * np.sin(y / h * 3), y / h + 0.03 * (x / w) ** 2], -1)

    uv = warp(xs, ys).astype(np.float32)[None]
    pts = np.stack([xs * 0.01, ys * 0.01, np.full_like(xs, 2.0)], -1).astype(np.float32)[
        None
    ]  # a plane, 1 cm per pixel
    rng = np.random.default_rng(0)
    px, py = rng.uniform(5, w - 5, 300), rng.uniform(5, h - 5, 300)
    q = warp(px, py)
    truth = np.stack([px, py], -1)
    mask = np.ones((1, h, w), np.float32)
    affine = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100))  # the default fit
    idw = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100, fit="idw"))
    err_affine = np.linalg.norm(affine["tracks"][0] - truth, axis=1)
    err_idw = np.linalg.norm(idw["tracks"][0] - truth, axis=1)
    assert err_affine.max() < 0.01 and err_idw.mean() > 0.05
    np.testing.assert_array_equal(affine["points"], idw["points"])  # the candidate stays the blend of real points
    # a large ridge flattens the slopes: the fit tends to the blend
    flat = knn_uv_tracks(q, uv, mask, pts, KnnUVParams(percentile=100, ridge=1e6))
    np.testing.assert_allclose(flat["tracks"], idw["tracks"], atol=1e-3)


@pytest.mark.parametrize("mode", ["masked", "bilinear"])
def test_maps_at_another_size_are_resampled_per_view_to_the_same_tracks_on_any_number_of_threads(mode):
    """knn_uv_tracks resamples each view just before its KD-tree (the resampled maps of all
    views never exist at once): the same bits as resampling every view first, on 1 or 3 threads."""
    from vggtface.plugins.tracks.knn_uv import resample_masked_uv

    rng = np.random.default_rng(4)
    views, hu, h = 5, 40, 46
    uv = np.stack([linear_uv(hu, hu) + rng.normal(0, 0.002, (hu, hu, 2)).astype(np.float32) for _ in range(views)])
    mask = np.zeros((views, hu, hu), np.float32)
    for i in range(views):
        mask[i, 4 + i : 34, 6 : 36 - i] = 1.0
    pts = rng.normal(size=(views, h, h, 3)).astype(np.float32)
    q = rng.uniform(0.15, 0.85, size=(300, 2))
    params = KnnUVParams(resample=mode)
    if mode == "masked":
        uv_b, mask_b = resample_masked_uv(uv, mask, h, h)
    else:
        uv_b, mask_b = resample(uv, h, h), resample(mask, h, h)
    first = knn_uv_tracks(q, uv_b, mask_b, pts, params, workers=1)
    assert first["visible"].sum() > 0.5 * views * len(q)
    for workers in (1, 3):
        again = knn_uv_tracks(q, uv, mask, pts, params, workers=workers)
        for name, value in first.items():
            np.testing.assert_array_equal(again[name], value, err_msg=f"{name}, {workers} threads")
