"""The ``phone`` family (the held-out one): a hand-held video sweep with a zoom, a region- and
yaw-dependent UV bias, flattened depth, motion-blurred views, and the official layout on disk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vggtface.plugins.template.procedural import face_surface
from vggtface.synth.capture import make_capture
from vggtface.synth.face import face_frame
from vggtface.synth.families import face_uv_of_view
from vggtface.synth.phone import (
    PHONE_LEVELS,
    _motion,
    phone_cameras,
    phone_detail,
    phone_geometry,
    phone_uv,
    region_bias,
    region_centres,
    view_yaw_deg,
    write_phone_layout,
    yaw_bias,
)
from vggtface.synth.selfie import uv_per_mm


@pytest.fixture(scope="module")
def surface():
    return face_surface(spacing=0.006)


def _capture(surface, views=5, level="typical", detail=True, seed=3):
    verts, faces, uvs = surface
    return make_capture(
        verts,
        faces,
        uvs,
        views=views,
        size=160,
        uv_size=128,
        seed=seed,
        cameras=phone_cameras(level),
        detail=phone_detail(level) if detail else None,
    )


@pytest.fixture(scope="module")
def capture(surface):
    return _capture(surface)


def _centres(cap):
    return np.stack([-e[:, :3].T @ e[:, 3] for e in cap.extrinsic])


def test_observations_are_deterministic_given_level_and_seed(surface, capture):
    again = _capture(surface)
    np.testing.assert_array_equal(again.extrinsic, capture.extrinsic)
    np.testing.assert_array_equal(again.vertices_gt, capture.vertices_gt)
    g1, g2 = phone_geometry(capture, "typical", 0), phone_geometry(again, "typical", 0)
    u1, u2 = phone_uv(capture, "typical", 0), phone_uv(again, "typical", 0)
    for name in g1:
        np.testing.assert_array_equal(g1[name], g2[name])
    for name in u1:
        np.testing.assert_array_equal(u1[name], u2[name])
    assert not np.array_equal(phone_uv(capture, "typical", 1)["uv"], u1["uv"])
    assert not np.array_equal(phone_geometry(capture, "hard", 0)["depth"], g1["depth"])


@pytest.mark.parametrize("seed", [3, 4])
def test_the_sweep_is_a_close_one_sided_arc_with_a_focal_per_view(surface, seed):
    cap = _capture(surface, views=6, seed=seed, detail=False)
    lv = PHONE_LEVELS["typical"]
    dist = np.linalg.norm(_centres(cap) - cap.vertices_gt.mean(0), axis=1)
    assert lv.distance[0] - 0.01 <= dist.min() and dist.max() <= lv.distance[1] + 0.01
    assert abs(dist[-1] - dist[0]) > 0.1  # the arm pulled in or out along the sweep, in time order
    yaw = view_yaw_deg(cap)
    side = np.sign(yaw[np.argmax(np.abs(yaw))])
    assert 20.0 < np.ptp(yaw) < 55.0 and np.min(side * yaw) > -15.0  # one-sided: little of the other side
    f518 = cap.intrinsic[:, 0, 0] * 518 / 160
    assert f518.max() / f518.min() > 1.4 and 350 < f518.min() and f518.max() < 1500
    assert len(np.unique(np.round(f518))) == 6
    assert cap.coverage.mean((1, 2)).min() > 0.1  # the face is in every frame


def test_detail_is_local_asymmetric_and_recorded(surface):
    plain = _capture(surface, detail=False)
    rich = _capture(surface, detail=True)
    d = np.linalg.norm(rich.vertices_gt - plain.vertices_gt, axis=1) * 1000.0
    amp = PHONE_LEVELS["typical"].detail_mm
    assert 0.5 * amp < d.max() < 2.5 * amp
    assert np.median(d) < 0.2 * d.max()
    np.testing.assert_allclose(rich.detail * 1000.0, d, atol=1e-9)
    # the jaw ridge is on one side only: the lower face's detail is lopsided
    frame = face_frame(*surface)
    x, y = ((surface[0] - frame.center) @ frame.axes.T)[:, :2].T
    low = y < -0.3 * frame.height
    left, right = d[low & (x < 0)].sum(), d[low & (x > 0)].sum()
    assert max(left, right) > 2.0 * min(left, right)


def test_the_uv_error_is_the_region_bias_plus_the_yaw_shift_in_every_sharp_view(capture):
    """In every view without motion blur the UV error is the view-consistent region bias plus
    the shift of that view's yaw, up to the per-pixel noise; a blurred view departs from it."""
    per_mm = uv_per_mm(capture)
    lv = PHONE_LEVELS["typical"]
    uv = phone_uv(capture, "typical", 0)["uv"]
    yaw = view_yaw_deg(capture)
    blurred = _motion(capture, "typical", 0)
    assert len(blurred) == lv.blurred
    residual, size = {}, {}
    for i in range(capture.views):
        cov, uv_t = face_uv_of_view(capture, i)
        inner = cov & (np.abs(uv_t - 0.5).max(-1) < 0.45)  # away from the [0,1] clip
        model = region_bias(capture, "typical", 0, uv_t) + yaw_bias(capture, "typical", 0, uv_t, float(yaw[i]))
        residual[i] = np.median(np.linalg.norm((uv[i] - uv_t - model)[inner], axis=-1)) / per_mm
        size[i] = np.median(np.linalg.norm((uv[i] - uv_t)[inner], axis=-1)) / per_mm
    sharp = [i for i in range(capture.views) if i not in blurred]
    assert max(residual[i] for i in sharp) < 1.5 * lv.uv_noise_mm
    assert min(size[i] for i in sharp) > 1.0  # millimetres of bias every view shares
    assert all(residual[i] > 2.0 * max(residual[j] for j in sharp) for i in blurred)


def test_the_bias_depends_on_the_region_and_the_yaw_only(capture):
    per_mm = uv_per_mm(capture)
    lv = PHONE_LEVELS["typical"]
    verts_uv = np.asarray(capture.uvs, dtype=np.float64)
    rb = region_bias(capture, "typical", 0, verts_uv) / per_mm
    rms = float(np.sqrt(np.mean(np.sum(rb**2, axis=1))))
    assert 0.5 * lv.uv_region_mm < rms < 1.6 * lv.uv_region_mm
    at_centres = region_bias(capture, "typical", 0, region_centres(capture)) / per_mm
    assert np.linalg.norm(at_centres - at_centres.mean(0), axis=1).mean() > 0.5 * lv.uv_region_mm  # own per region
    assert np.abs(yaw_bias(capture, "typical", 0, verts_uv, 0.0)).max() == 0.0
    y30 = np.linalg.norm(yaw_bias(capture, "typical", 0, verts_uv, 30.0), axis=1) / per_mm
    y15 = np.linalg.norm(yaw_bias(capture, "typical", 0, verts_uv, 15.0), axis=1) / per_mm
    np.testing.assert_allclose(y15, y30 * np.sin(np.deg2rad(15.0)) / 0.5)
    assert 0.8 * lv.uv_yaw_mm < np.sqrt(np.mean(y30**2)) < 1.3 * lv.uv_yaw_mm
    assert np.ptp(y30) > 0.5 * lv.uv_yaw_mm  # growing across the face


def test_the_backbone_flattens_the_depth_and_lowers_the_rim_confidence(capture):
    from scipy.ndimage import distance_transform_edt

    lv = PHONE_LEVELS["typical"]
    g = phone_geometry(capture, "typical", 0)
    blurred = _motion(capture, "typical", 0)
    dist = np.linalg.norm(_centres(capture) - capture.vertices_gt.mean(0), axis=1)
    for i in range(capture.views):
        valid = capture.depth[i] > 0
        inner = distance_transform_edt(valid) > 3
        true, rep = capture.depth[i][inner].astype(np.float64), g["depth"][i][inner].astype(np.float64)
        slope = np.polyfit(true, rep, 1)[0] / (np.median(rep) / np.median(true))
        if i not in blurred:  # relief compressed by about flatten x 0.35 m / distance
            expected = lv.flatten * 0.35 / dist[i]
            assert 0.4 * expected < 1.0 - slope < 2.5 * expected
        rim = valid & (distance_transform_edt(valid) <= 2)
        assert g["depth_conf"][i][rim].mean() < 0.5 * g["depth_conf"][i][inner].mean()
    sharp = [i for i in range(capture.views) if i not in blurred]
    conf = [g["depth_conf"][i][distance_transform_edt(capture.depth[i] > 0) > 15].mean() for i in range(capture.views)]
    assert all(conf[i] < 0.8 * min(conf[j] for j in sharp) for i in blurred)


def test_the_reported_focal_lags_behind_the_zoom(surface):
    """Per view the backbone's focal over the true one; its trend across the sweep follows the zoom's
    change from the previous frame (a lag), beside a common and a small per-view error."""
    cap = _capture(surface, views=8, detail=False, seed=5)
    g = phone_geometry(cap, "typical", 0)
    ratio = np.log(g["intrinsic"][:, 0, 0] / cap.intrinsic[:, 0, 0])
    log_f = np.log(cap.intrinsic[:, 0, 0])
    change = np.concatenate([[0.0], log_f[:-1] - log_f[1:]])
    lag = np.polyfit(change, ratio - ratio.mean(), 1)[0]
    assert abs(lag - PHONE_LEVELS["typical"].focal_lag) < 0.12


def test_layout_has_the_official_files_blurred_images_and_the_detail(tmp_path, capture):
    out = write_phone_layout(tmp_path / "phone", capture, "typical", 0)
    from PIL import Image

    names = sorted(p.stem for p in (out / "mv_image").glob("*.png"))
    assert names == [f"view_{i:02d}" for i in range(capture.views)]
    assert np.load(out / "uv" / "view_00_uv.npy").shape == (128, 128, 2)
    assert np.load(out / "mask" / "view_00.npy").shape == (160, 160)
    blurred = _motion(capture, "typical", 0)
    for i in range(capture.views):
        image = np.asarray(Image.open(out / "mv_image" / f"view_{i:02d}.png"))
        assert np.array_equal(image, capture.images[i]) == (i not in blurred)
    with np.load(out / "vggt_pred.npz") as z:
        np.testing.assert_allclose(z["extrinsic"][0], np.eye(3, 4), atol=1e-6)
        f = z["intrinsic"][:, 0, 0]
        assert np.ptp(f) > 0.3 * np.ptp(capture.intrinsic[:, 0, 0])  # each view keeps its own focal
        assert (z["depth"] > 0).all() and z["depth"].shape == (capture.views, 160, 160)
    info = json.loads((out / "capture.json").read_text())
    assert info["family"] == "phone" and info["generator"] == "phone/1" and info["views"] == capture.views
    assert info["magnitudes"]["uv_region_mm"] == PHONE_LEVELS["typical"].uv_region_mm
    with np.load(out / "truth.npz") as z:
        np.testing.assert_allclose(z["detail_mm"], 1000.0 * capture.detail)
