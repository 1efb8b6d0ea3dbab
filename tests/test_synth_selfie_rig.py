"""The ``selfie`` and ``rig`` families: focal lengths per view, a UV bias every view shares, fine
person-specific detail, and the official layout on disk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vggtface.synth.rig import LENSES_518, RIG_LEVELS, rig_cameras, rig_detail, rig_uv, write_rig_layout
from vggtface.synth.selfie import (
    SELFIE_LEVELS,
    selfie_cameras,
    selfie_detail,
    selfie_uv,
    uv_per_mm,
    write_selfie_layout,
)
from vggtface.plugins.template.procedural import face_surface
from vggtface.synth.capture import make_capture

FAMILIES = {
    "selfie": (selfie_cameras, selfie_detail, selfie_uv, write_selfie_layout),
    "rig": (rig_cameras, rig_detail, rig_uv, write_rig_layout),
}


@pytest.fixture(scope="module")
def surface():
    return face_surface(spacing=0.006)


def _capture(surface, family, views=4, detail=True, seed=3):
    cams, det, _, _ = FAMILIES[family]
    verts, faces, uvs = surface
    return make_capture(
        verts,
        faces,
        uvs,
        views=views,
        size=160,
        uv_size=128,
        seed=seed,
        cameras=cams("typical"),
        detail=det("typical") if detail else None,
    )


def test_a_capture_without_hooks_is_the_phone_sweep_with_one_focal(surface):
    verts, faces, uvs = surface
    cap = make_capture(verts, faces, uvs, views=3, size=160, uv_size=128, seed=3)
    assert np.ptp(cap.intrinsic[:, 0, 0]) == 0.0


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_each_view_has_the_focal_of_its_distance_or_lens(surface, family):
    cap = _capture(surface, family, views=6)
    f518 = cap.intrinsic[:, 0, 0] * 518 / 160
    assert f518.max() / f518.min() > 1.5  # zoom crops or separate lenses: focals far apart
    centres = np.stack([-e[:, :3].T @ e[:, 3] for e in cap.extrinsic])
    dist = np.linalg.norm(centres - cap.vertices_gt.mean(0), axis=1)
    # the face fills a similar share of every frame: focal / distance about constant
    share = f518 / dist
    assert share.max() / share.min() < (1.6 if family == "selfie" else 1.15)
    if family == "rig":
        assert all(np.min(np.abs(f / np.array(LENSES_518) - 1)) < 0.05 for f in f518)
    assert cap.coverage.mean((1, 2)).min() > 0.15  # the face is in every view


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_detail_is_fine_and_of_its_magnitude(surface, family):
    """The same person with and without detail: the difference is localised (not a smooth
    change) and about the level's detail amplitude."""
    plain = _capture(surface, family, detail=False)
    rich = _capture(surface, family, detail=True)
    d = np.linalg.norm(rich.vertices_gt - plain.vertices_gt, axis=1) * 1000.0
    amp = SELFIE_LEVELS["typical"].detail_mm if family == "selfie" else RIG_LEVELS["typical"].feature_mm
    assert 0.4 * amp < d.max() < 2.0 * amp
    assert np.median(d) < 0.35 * d.max()  # most of the face is untouched: the detail is local
    assert plain.detail is None
    np.testing.assert_allclose(rich.detail * 1000.0, d, atol=1e-9)  # what the bench's ``detail`` group reads


def _uv_error_by_true_uv(cap, uv_maps, bins=12):
    """Mean UV error [bins,bins,2] per cell of the true UV, per view (nan where unseen); errors
    beyond 10 mm (blobs, random UVs) left out."""
    out = np.full((cap.views, bins, bins, 2), np.nan)
    for i in range(cap.views):
        cov = cap.coverage[i] & (np.linalg.norm(uv_maps[i] - cap.uv[i], axis=-1) < 10.0 * uv_per_mm(cap))
        true = cap.uv[i][cov]
        err = (uv_maps[i] - cap.uv[i])[cov]
        lo, hi = cap.uvs.min(0), cap.uvs.max(0)
        cell = np.clip(((true - lo) / (hi - lo) * bins).astype(int), 0, bins - 1)
        flat = cell[:, 1] * bins + cell[:, 0]
        for c in range(2):
            s = np.bincount(flat, err[:, c], bins * bins)
            n = np.bincount(flat, minlength=bins * bins)
            with np.errstate(invalid="ignore"):
                out[i, ..., c] = np.where(n > 20, s / np.maximum(n, 1), np.nan).reshape(bins, bins)
    return out


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_the_uv_bias_is_shared_by_the_views(surface, family):
    """Binned by the true UV, the UV error of one view predicts the other views': most of it is
    the same in every view (what no reprojection cost can see), and it is millimetres large."""
    cap = _capture(surface, family, views=4)
    uv = FAMILIES[family][2](cap, "typical", 0)["uv"]
    e = _uv_error_by_true_uv(cap, uv)
    both = np.isfinite(e[0]) & np.isfinite(e[2])
    assert both.sum() > 40
    a, b = e[0][both], e[2][both]
    corr = float(np.corrcoef(a, b)[0, 1])
    assert corr > 0.6
    mm = np.sqrt(np.mean(a**2 + b**2) / 2) / uv_per_mm(cap)
    assert 0.7 < mm < 8.0


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_layout_has_the_official_files_and_per_view_backbone_focals(tmp_path, surface, family):
    cap = _capture(surface, family, views=4)
    out = FAMILIES[family][3](tmp_path / family, cap, "typical", 0)
    assert sorted(p.stem for p in (out / "mv_image").glob("*.png")) == [f"view_{i:02d}" for i in range(4)]
    assert np.load(out / "uv" / "view_00_uv.npy").shape == (128, 128, 2)
    with np.load(out / "vggt_pred.npz") as z:
        np.testing.assert_allclose(z["extrinsic"][0], np.eye(3, 4), atol=1e-6)
        f = z["intrinsic"][:, 0, 0]
        true = cap.intrinsic[:, 0, 0]
        rel = f / true
        # off by a few percent, but each view keeps its own focal
        assert np.all(np.abs(rel / np.median(rel) - 1) < 0.1) and np.ptp(f) > 0.3 * np.ptp(true)
        assert (z["depth"] > 0).all()
    assert json.loads((out / "capture.json").read_text())["family"] == family
    with np.load(out / "truth.npz") as z:
        np.testing.assert_allclose(z["detail_mm"], 1000.0 * cap.detail)


def test_a_written_capture_keeps_its_detail(tmp_path, surface):
    from vggtface.synth.capture import load_capture, write_capture

    cap = _capture(surface, "selfie", views=2)
    back = load_capture(write_capture(cap, tmp_path / "cap"), images=False)
    np.testing.assert_array_equal(back.detail, cap.detail)
    np.testing.assert_array_equal(back.intrinsic, cap.intrinsic)
