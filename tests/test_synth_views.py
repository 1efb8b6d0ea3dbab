"""The per-view loop of the observation models (vggtface/synth/views.py): views in order with
their true arrays, and the reported scene in view 0's frame at unit mean distance."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from vggtface.geometry import look_at, pixel_centers, unproject_pixels
from vggtface.synth.views import observe_views, scaled_focal, unit_scene

SIZE = 8


def _capture(views: int = 3) -> SimpleNamespace:
    k = np.array([[20.0, 0, SIZE / 2], [0, 20.0, SIZE / 2], [0, 0, 1]])
    ext = np.stack(
        [look_at(np.array([0.3 * i, 0.0, -2.0]), np.zeros(3), up=np.array([0.0, -1.0, 0.0])) for i in range(views)]
    )
    depth = np.full((views, SIZE, SIZE), 2.0)
    depth[:, :2] = 0.0  # off the surface
    return SimpleNamespace(views=views, size=SIZE, depth=depth, intrinsic=np.repeat(k[None], views, 0), extrinsic=ext)


def test_the_model_sees_each_view_in_order_with_its_true_arrays():
    cap = _capture()
    seen = []

    def model(view):
        seen.append(view.index)
        np.testing.assert_array_equal(view.extrinsic, cap.extrinsic[view.index])
        assert view.valid.sum() == (SIZE - 2) * SIZE and np.all(view.depth[view.valid] == 2.0)
        return (
            view.depth * (1 + view.index),
            np.full(view.depth.shape, 5.0),
            scaled_focal(view.intrinsic, 2.0),
            view.extrinsic,
        )

    depth, conf, intr, extr = observe_views(cap, model)
    assert seen == [0, 1, 2]
    assert (
        depth[2, 5, 5] == 6.0
        and np.all(conf == 5.0)
        and np.all(intr[:, 0, 0] == 40.0)
        and np.all(intr[:, 1, 1] == 40.0)
    )
    assert np.all(intr[:, 0, 2] == SIZE / 2)  # the principal point is kept


def test_the_reported_scene_is_in_view_0s_frame_at_unit_mean_distance():
    cap = _capture()
    surface = cap.depth > 0
    out = unit_scene(cap.depth * 3.0, np.ones_like(cap.depth), cap.intrinsic, cap.extrinsic, surface)
    np.testing.assert_allclose(out["extrinsic"][0], np.eye(3, 4), atol=1e-7)
    pix = pixel_centers(SIZE, SIZE)
    pts = np.concatenate(
        [
            unproject_pixels(
                pix[surface[i]],
                out["depth"][i][surface[i]].astype(np.float64),
                out["intrinsic"][i].astype(np.float64),
                out["extrinsic"][i].astype(np.float64),
            )
            for i in range(3)
        ]
    )
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1).mean(), 1.0, rtol=1e-5)
    assert all(out[k].dtype == np.float32 for k in ("depth", "depth_conf", "extrinsic", "intrinsic"))
