"""The benchmark's independent capture families: official layout on disk, and the error
structures each family is meant to have."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vggtface.synth.families import FAMILIES, UV_PER_MM, write_layout
from vggtface.plugins.template.procedural import face_surface
from vggtface.synth.capture import make_capture


@pytest.fixture(scope="module")
def capture():
    verts, faces, uvs = face_surface(spacing=0.008)
    return make_capture(verts, faces, uvs, views=3, size=160, uv_size=128, seed=2)


@pytest.mark.parametrize("family", [*sorted(FAMILIES), "drift"])
def test_layout_files_and_shapes(tmp_path, capture, family):
    from vggtface.synth.drift import write_drift_layout

    if family == "drift":
        out = write_drift_layout(tmp_path / family, capture, "typical", 0)
    else:
        out = write_layout(tmp_path / family, capture, family, "typical", 0)
    stems = sorted(p.stem for p in (out / "mv_image").glob("*.png"))
    assert stems == ["view_00", "view_01", "view_02"]
    for s in stems:
        assert np.load(out / "uv" / f"{s}_uv.npy").shape == (128, 128, 2)
        m = np.load(out / "mask" / f"{s}.npy")
        assert m.shape == (160, 160) and 0.0 <= m.min() and m.max() <= 1.0
    with np.load(out / "vggt_pred.npz") as z:
        assert (
            z["depth"].shape == (3, 160, 160)
            and z["extrinsic"].shape == (3, 3, 4)
            and z["intrinsic"].shape == (3, 3, 3)
        )
        np.testing.assert_allclose(z["extrinsic"][0], np.eye(3, 4), atol=1e-6)  # world = reported view 0
        assert (z["depth"] > 0).all()
    assert json.loads((out / "capture.json").read_text())["family"] == family


def _uv_errors(capture, uv_maps):
    cov = capture.coverage
    return np.linalg.norm(uv_maps - capture.uv, axis=-1)[cov], cov


def test_blobs_family_has_structured_uv_outliers_and_bend_few(tmp_path, capture):
    """blobs: isolated random UVs (3 % of the face) and shifted blobs far beyond the smooth
    warp; bend: a smooth warp of about its magnitude and almost no outliers."""
    from vggtface.synth.families import uv_observation

    far = 0.06  # UV units: far beyond both families' smooth warps (even 2.5x in the eye/mouth windows)
    blobs = uv_observation(capture, "blobs", "typical", 0)["uv"]
    bend = uv_observation(capture, "bend", "typical", 0)["uv"]
    e_blobs, _ = _uv_errors(capture, blobs)
    e_bend, _ = _uv_errors(capture, bend)
    assert (e_blobs > far).mean() >= 0.02
    assert (e_bend > far).mean() < 0.5 * (e_blobs > far).mean()
    lv = FAMILIES["bend"]["typical"]
    rms_bend = float(np.sqrt(np.mean(e_bend[e_bend < far] ** 2))) / UV_PER_MM
    assert 0.5 * lv.uv_warp < rms_bend < 1.5 * lv.window_bias * lv.uv_warp
